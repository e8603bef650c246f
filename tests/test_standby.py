"""Standby processes (services/runtime/standby.py, services/launch/child.py's Standby): a process started ahead
with a service's imports done becomes the service it is handed, its output appended to the service's log after
the launcher's command line; one that does not fit (another module, another environment) is not used; one never
handed anything exits without running its service; a failing warm-up does not keep it from running;
one that dies warming up is never taken as ready and says why.

Real processes; the module run is the health check's command line (``--help``: no bus needed) and, for the
warm-up, the planner's.
"""

from __future__ import annotations

import io
import sys

import pytest
from support import until

from services.launch.child import Child, Standby
from services.runtime.standby import read_order

HEALTH = [sys.executable, "-m", "services.runtime.health"]
PLANNER = [sys.executable, "-m", "services.planner.service"]


def _finished(child: Child) -> int:
    assert child.proc is not None
    return child.proc.wait(timeout=60)


def test_a_standby_becomes_the_service_it_is_handed(tmp_path):
    standby = Standby("health", [*HEALTH, "--cell", "ur5_trio", "recorder"])
    assert until(standby.check_ready, timeout=60)
    log = tmp_path / "health.log"
    log.write_bytes(b"the earlier process's output\n")
    waiting = standby.proc
    child = Child("health", [*HEALTH, "--help"], log).start(append=True, standby=standby)
    assert standby.handed and child.proc is waiting  # no second process started
    assert _finished(child) == 0
    lines = log.read_text().splitlines()
    assert lines[0] == "the earlier process's output"
    assert lines[1].startswith("$ ") and lines[1].endswith("services.runtime.health --help")
    assert any(line.startswith("usage: python -m services.runtime.health") for line in lines[2:]), lines
    assert "ready" not in lines  # its word to the launcher goes to the launcher only
    assert child.tail(1000)[0].startswith("usage:")  # its own lines, the command line left out


def test_a_standby_that_does_not_fit_is_left_alone_and_the_service_starts_cold(tmp_path):
    standby = Standby("health", [*HEALTH, "--cell", "ur5_trio", "recorder"], env={"A": "1"})
    try:
        for argv, env in (([*PLANNER, "--help"], {"A": "1"}), ([*HEALTH, "--help"], {"A": "2"})):
            child = Child("x", argv, tmp_path / "x.log", env).start(standby=standby)
            assert not standby.handed and standby.running
            assert _finished(child) == 0
    finally:
        standby.close()
    assert standby.proc is None


def test_a_standby_never_handed_anything_runs_nothing(tmp_path):
    standby = Standby("health", [*HEALTH, "--cell", "ur5_trio", "recorder"])
    proc = standby.proc
    assert proc is not None
    until(lambda: standby.check_ready() or not standby.running, timeout=60)
    assert standby.ready, f"it died warming up: {standby.error()}"
    standby.close()
    assert proc.returncode == 0  # it read the end of its input and left, with no bus session ever opened


def test_a_failing_warm_up_still_leaves_a_standby_that_runs(tmp_path):
    # the planner's warm-up needs --cell: without one it fails (argparse), and the standby waits all the same
    standby = Standby("planner", [*PLANNER])
    assert until(standby.check_ready, timeout=60)
    child = Child("planner", [*PLANNER, "--help"], tmp_path / "planner.log").start(standby=standby)
    assert standby.handed and _finished(child) == 0
    assert "usage: python -m services.planner.service" in (tmp_path / "planner.log").read_text()


def test_a_standby_that_dies_warming_up_is_never_ready_and_says_why():
    standby = Standby("x", [sys.executable, "-m", "no_such_module_here"])
    until(lambda: not standby.running, timeout=60)
    assert not standby.check_ready()
    assert "No module named 'no_such_module_here'" in standby.error()
    standby.close()


@pytest.mark.parametrize(
    "line",
    ['{"argv": "--help", "log": "x"}\n', '{"argv": [1], "log": "x"}\n', '{"argv": []}\n', "[]\n", "{\n"],
)
def test_an_order_is_a_command_line_and_a_log_path_or_nothing(line):
    with pytest.raises(ValueError):
        read_order(io.StringIO(line))
    assert read_order(io.StringIO("")) is None
    assert read_order(io.StringIO('{"argv": ["--help"], "log": "/tmp/x"}\n')) == (["--help"], "/tmp/x")
