"""Supervision: a launcher run (``python -m services.launch``, simulated headset) with each service killed in turn
by SIGKILL. Real processes, real zenoh sessions, real MCAP files.

The pipeline keeps going (the headset plays on, nothing stops); each service is started again and its health
token is back; no command in the log moves a joint further than the velocity bound allows over the time since
the previous command, and a restarted planner's first command is one frame's step at most from where the arms
were; the restarted simulator starts with the arms where they were, the restarted bridge holds the payload where
it was, the restarted recorder writes the run's second segment and teleop-report reads both as one run. How fast
a service is back is printed (and kept out of pass/fail: the machine is shared); the bound on it is generous.

The restart policy itself (limit, window, doubling delay) and the segments' names are checked without processes.
"""

from __future__ import annotations

import ast
import bisect
import itertools
import json
import os
import re
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from support import free_port

from kinematics.cell_model import CellModel
from services.launch import isolated_bridge_args
from services.launch.restarts import RestartBook, RestartPolicy
from services.planner.service import PlannerServiceConfig
from services.runtime.mcap_log import read_log
from services.runtime.segments import first_segment, later_segments, segment_number, segment_path

REPO = Path(__file__).resolve().parent.parent
CELL = "ur5_trio"
KILL_ORDER = ("planner", "simulator", "input_bridge", "recorder")
RUN_ON_S = 3.0  # how long the pipeline runs with a restarted service before the next one is killed
BACK_WITHIN_S = 90.0  # generous: the figure is printed; a busy machine must not fail the test


# --- the policy and the names, without processes ----------------------------------------------------------------
def test_restarts_are_limited_per_window_with_a_doubling_delay():
    book = RestartBook(RestartPolicy(limit=3, window_s=60.0, delay_s=0.25, max_delay_s=0.6))
    delays = [book.on_death("planner", -9, t) for t in (0.0, 1.0, 2.0)]
    assert [r.due_at - r.died_at for r in delays] == pytest.approx([0.25, 0.5, 0.6])  # doubled, then capped
    assert [r.number for r in delays] == [1, 2, 3]
    assert book.on_death("planner", -9, 3.0) is None  # a fourth death within the window: left dead
    assert book.on_death("simulator", 1, 3.0) is not None  # counted per service
    later = book.on_death("planner", -9, 61.5)  # the first two have left the window
    assert later is not None and later.due_at - later.died_at == pytest.approx(0.5) and later.number == 4
    assert book.died("planner") == 5 and book.died("recorder") == 0
    assert RestartBook(RestartPolicy(limit=0)).on_death("planner", -9, 0.0) is None  # 0: no restarts


def test_segments_are_named_in_order_beside_the_first(tmp_path):
    first = tmp_path / "ur5_trio_C_20260101-120000.mcap"
    assert segment_path(first, 1) == first and segment_path(first, 2).name == "ur5_trio_C_20260101-120000_seg02.mcap"
    for n in (11, 2, 3):
        segment_path(first, n).write_bytes(b"")
    (tmp_path / "other_seg02.mcap").write_bytes(b"")
    assert [segment_number(p) for p in later_segments(first)] == [2, 3, 11]
    assert first_segment(segment_path(first, 11)) == first and first_segment(first) == first
    with pytest.raises(ValueError):
        segment_path(first, 0)


# --- the launcher run -------------------------------------------------------------------------------------------
def _env() -> dict[str, str]:
    e = {**os.environ, "PYTHONPATH": os.pathsep.join(p for p in (str(REPO), os.environ.get("PYTHONPATH")) if p)}
    e.pop("TELEOP_PAIRING_CODE", None)
    return e


def _wait_for(out: Path, proc: subprocess.Popen, pattern: str, after: int, timeout_s: float) -> re.Match:
    """The first match of ``pattern`` in the launcher's output past offset ``after``."""
    deadline = time.monotonic() + timeout_s
    while True:
        text = out.read_text()
        m = re.compile(pattern, re.MULTILINE).search(text, after)
        if m:
            return m
        assert proc.poll() is None, f"the launcher exited {proc.returncode}:\n{text[-4000:]}"
        assert time.monotonic() < deadline, f"no {pattern!r} within {timeout_s:g} s:\n{text[-4000:]}"
        time.sleep(0.1)


def _pid(text: str, name: str) -> int:
    return int(re.findall(rf"\b{name} (?:restarted \()?pid (\d+)", text)[-1])


@pytest.mark.slow
@pytest.mark.slow
def test_each_service_killed_comes_back_and_no_command_jumps(tmp_path):
    cell = CellModel.load(CELL)
    planner_cfg = PlannerServiceConfig(cell=CELL)
    bridge = [f"--bridge-arg={a}" for a in isolated_bridge_args(tmp_path / "bridge_state")]
    argv = [
        *(sys.executable, "-m", "services.launch", "--cell", CELL, "--scenario", "C"),
        *("--logs", str(tmp_path / "logs"), "--duration", "600"),
        *("--udp-port", str(free_port(socket.SOCK_DGRAM)), "--bus-rendezvous", f"tcp/127.0.0.1:{free_port()}"),
        *bridge,
    ]
    out = tmp_path / "launch.out"
    with open(out, "w") as f:
        proc = subprocess.Popen(argv, cwd=tmp_path, env=_env(), stdout=f, stderr=subprocess.STDOUT, text=True)
    back, killed_at = {}, {}
    try:
        up = _wait_for(out, proc, r"simulated headset: ", 0, 240).end()
        # every restart from a standby process here (one that comes before its standby has warmed up starts the
        # service cold, as every restart does with --no-standby: tests/test_standby.py)
        ready = _wait_for(out, proc, r"standby processes ready for restarts: (.*)$", up, 240)
        assert set(ready.group(1).split(", ")) >= set(KILL_ORDER), ready.group(0)
        time.sleep(RUN_ON_S)  # the payload is held and moving
        offset = ready.end()
        for name in KILL_ORDER:
            pid = _pid(out.read_text(), name)
            killed_at[name] = time.time_ns()
            os.kill(pid, signal.SIGKILL)
            m = _wait_for(
                out,
                proc,
                rf"{name} is back: its health token ([0-9.]+) s after it died \(([0-9.]+) s after its restart\)",
                offset,
                BACK_WITHIN_S,
            )
            back[name] = (float(m.group(1)), float(m.group(2)))
            offset = m.end()
            time.sleep(RUN_ON_S)
        proc.send_signal(signal.SIGINT)
        proc.wait(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    text = out.read_text()
    # the pipeline kept going: nothing stopped it but the Ctrl-C, and the headset played on
    assert "stopping (SIGINT)" in text and " died)" not in text.split("stopping (")[1].split("\n")[0], text[-3000:]
    assert re.search(r"launch:\s+headset\s+interrupted", text), text[-3000:]
    for name in KILL_ORDER:
        assert re.search(rf"launch:\s+{name}\s+exited 0  <-- died 1 time", text), text[-3000:]
        assert re.search(rf"launch: {name} restarted \(pid \d+, its standby process\)", text), text[-3000:]
    assert proc.returncode == 1 and re.search(r"FAILED: .*planner", text)  # a death is still a failure

    (run_dir,) = (tmp_path / "logs").iterdir()
    (first,) = [p for p in run_dir.glob("*.mcap") if segment_number(p) == 1]
    segments = [first, *later_segments(first)]
    assert len(segments) == 2, segments
    logs = [read_log(p, topics=["command", "state", "payload_target"]) for p in segments]
    assert logs[0].truncated and not logs[1].truncated  # killed, then closed by the Ctrl-C
    assert logs[0].run_meta["run_id"] == logs[1].run_meta["run_id"]
    messages = [m for log in logs for m in log.messages()]

    # --- no command beyond the bound -----------------------------------------------------------------------
    frame_s = 1.0 / planner_cfg.catch_up_rate_hz
    worst_ratio, restart_steps, resync_steps = 0.0, [], []
    for arm in cell.arms:
        v = arm.velocity
        commands = sorted(
            (m.msg for m in messages if m.topic_name == "command" and m.arm == arm.name),
            key=lambda c: c.header.stamp_ns,
        )
        states = sorted(
            (m.msg for m in messages if m.topic_name == "state" and m.arm == arm.name),
            key=lambda st: st.header.stamp_ns,
        )
        state_stamps = [st.header.stamp_ns for st in states]
        resyncs = 0
        starts = [i for i, c in enumerate(commands) if c.header.seq == 0]
        assert len(starts) == 2, (arm.name, starts)  # the first planner and the restarted one
        for prev, cur in itertools.pairwise(commands):
            step = np.abs(np.subtract(cur.q, prev.q))
            dt = (cur.header.stamp_ns - prev.header.stamp_ns) * 1e-9
            if cur.header.seq == 0:  # a restarted planner's first command: one frame from where the arms were
                restart_steps.append(float(step.max()))
                assert np.all(step <= v * frame_s + 2e-3), (arm.name, step, v * frame_s)
            elif cur.header.seq == prev.header.seq + 1:  # the guard's bound over the time since the last one
                bound = v * min(dt, planner_cfg.guard_max_dt_s)
                if cur.header.stamp_ns > killed_at["simulator"] and not np.all(step <= bound * (1 + 1e-9) + 1e-12):
                    # the restarted simulator's arms stood still while it was away: the planner's commands go on
                    # from their measured state (the newest state before the command), one frame's step from it
                    measured = states[bisect.bisect_right(state_stamps, cur.header.stamp_ns) - 1]
                    from_arm = np.abs(np.subtract(cur.q, measured.q))
                    resync_steps.append(float(from_arm.max()))
                    assert np.all(from_arm <= v * frame_s + 2e-3), (arm.name, from_arm, v * frame_s)
                    resyncs += 1
                    continue
                assert np.all(step <= bound * (1 + 1e-9) + 1e-12), (arm.name, cur.step, step, bound)
                worst_ratio = max(worst_ratio, float(np.max(step / np.maximum(bound, 1e-12))))
            else:  # commands the recorder missed while it restarted: only the uncapped bound is checkable
                assert np.all(step <= v * dt * (1 + 1e-9) + 1e-12), (arm.name, step, v * dt)
        assert resyncs <= 1, (arm.name, resyncs)  # once, after the simulator's restart (if the arms had moved)

    # --- the restarted simulator's arms where they were; the restarted bridge's payload where it was --------
    sim_restart_ns = killed_at["simulator"]
    sim_jump = 0.0
    for arm in cell.arms:
        states = [m.msg for m in messages if m.topic_name == "state" and m.arm == arm.name]
        k = next(i for i, s in enumerate(states) if s.header.stamp_ns > sim_restart_ns and s.header.seq == 0)
        sim_jump = max(sim_jump, float(np.max(np.abs(np.subtract(states[k].q, states[k - 1].q)))))
    targets = [m.msg for m in messages if m.topic_name == "payload_target"]
    k = next(i for i, t in enumerate(targets) if t.header.stamp_ns > killed_at["input_bridge"])
    target_jump_m = float(
        np.linalg.norm(np.subtract(targets[k].pose.position.as_list(), targets[k - 1].pose.position.as_list()))
    )
    assert sim_jump < 0.01, sim_jump  # the arms did not fall back to rest
    # and it followed the commands after that, instead of refusing them as too far from where its arms stood (it
    # refuses those the planner sent before it learnt that the simulator was back: a few per arm)
    stopped = re.findall(r"(\d+) commands applied \(refused: (none|\{.*?\})\)", (run_dir / "simulator.log").read_text())
    assert len(stopped) == 1, stopped  # the killed one said nothing, the restarted one when the run stopped
    applied, refused = int(stopped[0][0]), {} if stopped[0][1] == "none" else ast.literal_eval(stopped[0][1])
    assert refused.get("too_fast", 0) * 20 < applied, stopped[-1]
    assert target_jump_m < 0.01, target_jump_m  # the payload did not fall back to home

    # --- one run in the report --------------------------------------------------------------------------------
    rep = subprocess.run(
        [sys.executable, "-m", "analysis.report", str(first), "--json", str(tmp_path / "r.json"), "--no-progress"],
        cwd=REPO,
        env=_env(),
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert rep.returncode == 0, rep.stderr
    (run,) = json.loads((tmp_path / "r.json").read_text())["runs"]
    notes = " ".join(run["notes"])
    assert "2 segments" in notes and "planner started 2 times" in notes, notes

    first_command_after = {}
    for name, t_kill in killed_at.items():
        later = [
            m.msg.header.stamp_ns for m in messages if m.topic_name == "command" and m.msg.header.stamp_ns > t_kill
        ]
        first_command_after[name] = (min(later) - t_kill) * 1e-9 if later else None
    print(
        "\nback (health token) after the kill / after the restart [s]: "
        + ", ".join(f"{n} {a:.1f} / {b:.1f}" for n, (a, b) in back.items())
        + f"\nplanner's first command {first_command_after['planner']:.1f} s after its kill; restarted planner's "
        f"first step {max(restart_steps):.4f} rad (one frame's bound {cell.arms[0].velocity.min() * frame_s:.4f}); "
        f"largest step / guard bound {worst_ratio:.3f}; simulator's state jump at its restart {sim_jump:.2e} rad; "
        f"payload target jump at the bridge's restart {target_jump_m * 1e3:.2f} mm; the planner's first command after "
        f"the simulator's restart {max(resync_steps, default=0.0):.4f} rad from the measured state; the restarted "
        f"simulator applied {applied} commands, refused {refused}"
    )
