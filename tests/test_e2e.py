"""End to end: ``python -m services.launch`` with real processes and real zenoh sessions (a private rendezvous
endpoint and UDP port), a few seconds of the teleoperation trajectory sent by the simulated headset over UDP.

From the log alone: every topic is there; nothing was lost between the bridge and the recorder (header seq
numbers contiguous, every controller sample the headset sent, every payload target the bridge published, and
those it superseded counted by it); every command
traces back to the payload target it followed; forward kinematics of the simulator's joint states follows the
handle targets; the live log goes through teleop-report as it is. Then the two other ways a run ends: Ctrl-C
(SIGINT to the launcher) and, without restarts, a service dying. Pass/fail never depends on timing.
"""

from __future__ import annotations

import itertools
import json
import os
import re
import signal
import socket
import subprocess
import sys
import time
from dataclasses import dataclass
from datetime import datetime
from pathlib import Path

import numpy as np
import pytest
from support import free_port

from kinematics.cell_model import CellModel
from kinematics.trajectory import Trajectory, load_trajectory, save_trajectory
from services.input_bridge.grab import grip_holds
from services.launch import isolated_bridge_args
from services.launch.cli import main as launch_main
from services.runtime.mcap_log import LogData, read_log

REPO = Path(__file__).resolve().parent.parent
CELL = "ur5_trio"
SECONDS = 5.0  # of the teleop trajectory: 1.5 s still, then a reach peaking at ~0.38 m/s
ARMS = ("ur5_0", "ur5_1", "ur5_2")
# The simulated arms against the commands: before the acceleration limiter, the same run measured mean 0.27 mm,
# median 0.05 mm per arm against the handle targets (max ~6 mm at the reach's peak speed, where the
# position-controlled arms lag their commands by a few ms). The bounds leave ~7-10x margin.
MEAN_TRACKING_MM = 2.0
MEDIAN_TRACKING_MM = 0.5
# Against the handle targets, with the limiter on (the live default): the reach asks the UR5 joints for more
# than the cell's 5 rad/s^2 and the tracker's jitter for more than its jerk limit, so the commands fall behind
# while it lasts (measured 6.3-8.1 mm mean, 0.27-0.31 mm median, 54-57 mm max per arm); still or slow, the
# arms are back on the targets.
MEAN_TARGET_MM = 15.0
# ... and their median. Each state is compared with the handle target of the command it follows, not with the
# newest one the recorder had: that takes the pipeline's latency out, and moved the median by 0.01 mm at most (7
# runs, load 6-9). What is left is the limiter's: the states sit within 0.03 mm of their commands at the median, the
# commands behind their own targets while the reach lasts, by how the live steps fall: 0.04-0.45 mm per arm
# over those runs (0.53 against the newest target in a fresh clone's CI run); the command's 0.5 mm left no margin
MEDIAN_TARGET_MM = 1.0
STOP_ORDER = ("input_bridge", "planner", "simulator", "recorder")


def env() -> dict[str, str]:
    e = {**os.environ, "PYTHONPATH": os.pathsep.join(p for p in (str(REPO), os.environ.get("PYTHONPATH")) if p)}
    e.pop("TELEOP_PAIRING_CODE", None)  # the launcher makes a fresh code for the bridge and the headset
    return e


def launch_argv(tmp: Path, *extra: str) -> list[str]:
    bridge = [f"--bridge-arg={a}" for a in isolated_bridge_args(tmp / "bridge_state")]
    return [
        sys.executable,
        "-m",
        "services.launch",
        "--cell",
        CELL,
        "--scenario",
        "C",
        "--logs",
        str(tmp / "logs"),
        "--udp-port",
        str(free_port(socket.SOCK_DGRAM)),
        "--bus-rendezvous",
        f"tcp/127.0.0.1:{free_port()}",
        *bridge,
        *extra,
    ]


@dataclass
class Run:
    proc: subprocess.CompletedProcess
    run_dir: Path
    mcap: Path
    log: LogData

    def service_log(self, name: str) -> str:
        return (self.run_dir / f"{name}.log").read_text()


def _finish(proc: subprocess.CompletedProcess, tmp: Path) -> Run:
    run_dirs = sorted((tmp / "logs").iterdir())
    assert len(run_dirs) == 1, (run_dirs, proc.stdout, proc.stderr)
    mcaps = list(run_dirs[0].glob("*.mcap"))
    assert len(mcaps) == 1, (proc.stdout, proc.stderr)
    return Run(proc, run_dirs[0], mcaps[0], read_log(mcaps[0]))


@pytest.fixture(scope="module")
def headset_run(tmp_path_factory) -> Run:
    tmp = tmp_path_factory.mktemp("e2e")
    full = load_trajectory("teleop")
    n = round(SECONDS * full.rate_hz) + 1
    cut = save_trajectory(
        Trajectory("teleop_cut", full.t[:n].copy(), full.position[:n].copy(), full.quat_xyzw[:n].copy()),
        tmp / "teleop_cut.csv",
    )
    # cwd: the temporary directory, so nothing a service writes relative to it lands in the checkout
    proc = subprocess.run(
        launch_argv(tmp, "--trajectory", str(cut)), cwd=tmp, env=env(), capture_output=True, text=True, timeout=180
    )
    assert proc.returncode == 0, f"launcher exited {proc.returncode}\n{proc.stdout}\n{proc.stderr}"
    return _finish(proc, tmp)


def _sigint_times(run: Run) -> dict[str, datetime]:
    """When each service logged that it received SIGINT (lifecycle.py), from its output file."""
    out = {}
    for name in STOP_ORDER:
        m = re.search(
            r"^(\d{4}-\d\d-\d\d \d\d:\d\d:\d\d,\d{3}) \S+ INFO received SIGINT", run.service_log(name), re.MULTILINE
        )
        if m:
            out[name] = datetime.strptime(m.group(1), "%Y-%m-%d %H:%M:%S,%f")
    return out


def _assert_stopped_in_order(run: Run, names=STOP_ORDER) -> None:
    times = _sigint_times(run)
    assert set(names) <= set(times), (times, run.proc.stdout)
    ordered = [times[n] for n in names]
    assert ordered == sorted(ordered), dict(zip(names, ordered))


# --- the headset run ----------------------------------------------------------------------------------------
@pytest.mark.slow
def test_launcher_says_where_the_log_is_and_stops_in_order(headset_run):
    out = headset_run.proc.stdout
    log = str(headset_run.mcap.relative_to(headset_run.run_dir.parents[1]))  # shown relative to the cwd
    assert "pipeline up" in out and "simulated headset finished" in out
    # up once the planner said its start walk was over; stopped once the pipeline had taken every packet
    assert re.search(r"pipeline up in .*; the start walk: [0-9.e+-]+ rad in [0-9.]+ s\)", out), out
    assert re.search(r"simulated headset finished \(\d+ packets\)", out) and "has not followed" not in out, out
    assert f"log:    {log}" in out
    # the follow-up commands in absolute paths, to work pasted into a fresh shell (tests/test_launch_errors.py)
    for what in ("report", "view"):
        line = next(x for x in out.splitlines() if x.startswith(f"launch: {what}:"))
        command, given = line.split(":", 2)[2].split()[:2]
        assert Path(command).is_absolute() and given == str(headset_run.mcap.resolve()), line
    for name in (*STOP_ORDER, "headset"):
        assert re.search(rf"launch:\s+{name}\s+exited 0", out), out
    _assert_stopped_in_order(headset_run)
    assert not headset_run.log.truncated
    assert headset_run.log.metadata["recorder"]["decode_errors"] == "0"
    meta = headset_run.log.run_meta
    assert meta["source"] == "live" and meta["scenario"] == "C" and meta["launcher"] == "services.launch"
    assert meta["trajectory"].endswith("teleop_cut.csv")


@pytest.mark.slow
def test_the_log_holds_every_topic(headset_run):
    prefix = f"teleop/{CELL}/"
    want = {"input/controller", "input/diagnostics", "payload/target", "planner/diagnostics", "simulator/diagnostics"}
    want |= {"planner/status"}
    want |= {f"arm/{a}/{t}" for a in ARMS for t in ("state", "command", "handle_target")}
    have = {k[len(prefix) :] for k, n in headset_run.log.counts.items() if n > 0}
    assert want <= have, sorted(want - have)
    # the planner said its start walk was over before the headset's first target (the launcher waited for it)
    status = list(headset_run.log.messages("planner_status"))
    changes = [m for m in status if not m.msg.repeat]
    assert [(m.msg.phase, m.msg.cause) for m in changes] == [("walking", "start"), ("following", "start")]
    # each repeat (about once a second, for late joiners) says the phase of the change before it
    current = changes[0].msg
    for m in status:
        current = current if m.msg.repeat else m.msg
        assert (m.msg.phase, m.msg.cause, m.msg.step) == (current.phase, current.cause, current.step)
    first_target = next(headset_run.log.messages("payload_target"))
    assert changes[-1].log_time_ns < first_target.log_time_ns


@pytest.mark.slow
def test_no_message_lost_between_bridge_and_recorder(headset_run):
    log = headset_run.log
    controller = sorted(log.by_topic("controller"), key=lambda m: m.header.seq)
    targets = sorted(log.by_topic("payload_target"), key=lambda m: m.header.seq)
    final = max(log.by_topic("bridge_diagnostics"), key=lambda m: m.header.seq)
    assert [m.header.seq for m in controller] == list(range(len(controller)))
    assert [m.header.seq for m in targets] == list(range(len(targets)))
    assert final.accepted == len(controller) and sum(final.dropped.values()) == 0 and not final.grabbed
    sent = int(re.search(r"sent (\d+) packets", headset_run.service_log("headset")).group(1))
    assert len(controller) == sent  # and none lost on the loopback UDP hop either
    assert [m.sender_seq for m in controller] == list(range(sent))

    # the clutch replayed over the recorded grips: every sample the payload was held on became a payload target,
    # or was superseded by a newer one that reached the bridge in the same turn (latest wins: the planner is only
    # ever sent the newest, and the bridge counts the others); the last one always goes out
    grabbed, expected = False, []
    for m in controller:
        grabbed = grip_holds(m.grip, grabbed)
        if grabbed and m.hand == "right":
            expected.append(m.sender_stamp_ns)
    # most of the trajectory is held (a 0.3 s still lead-in and tail, the grip ramps): of what the headset sent,
    # however many frames a busy machine let it send at 144 Hz
    assert len(expected) > 0.5 * sent
    published = [t.origin_stamp_ns for t in targets]
    assert set(published) <= set(expected) and published == sorted(published) and published[-1] == expected[-1]
    assert len(published) + final.counts["targets_superseded"] == len(expected)


@pytest.mark.slow
def test_every_command_traces_back_to_the_target_it_followed(headset_run):
    """Each planner step follows one payload target, newer than the last step's (latest-wins: a target that a
    newer one replaced before the planner was free is skipped, more of them the busier the machine, which is the
    latency bench's ``skipped_by_planner``, not a pass/fail figure), and the last target is followed: nothing
    newer replaced it, so only a planner that lost it would not. Every command of a step names its target."""
    log = headset_run.log
    origin = {t.header.seq: t.origin_stamp_ns for t in log.by_topic("payload_target")}
    steps = {d.step: d for d in log.by_topic("planner_diagnostics")}
    followed_by_arm = {}
    for arm, commands in log.by_arm("command").items():
        followed = [c for c in commands if c.target_seq is not None]
        assert followed, arm
        assert all(origin[c.target_seq] == c.origin_stamp_ns for c in followed)
        assert all(c.step in steps for c in followed)
        target_of_step = {}
        for c in followed:  # catch-up commands repeat their step's target
            assert target_of_step.setdefault(c.step, c.target_seq) == c.target_seq, (arm, c.step)
        ordered = [target_of_step[k] for k in sorted(target_of_step)]
        assert all(a < b for a, b in itertools.pairwise(ordered)), arm  # never an older target, never one twice
        assert ordered[-1] == max(origin), (arm, ordered[-1], max(origin))
        followed_by_arm[arm] = target_of_step
    # the arms are one planner: the same steps, each on the same target
    assert all(t == followed_by_arm[ARMS[0]] for t in followed_by_arm.values())
    assert set(followed_by_arm[ARMS[0]]) == {k for k in steps if k > 0}  # every step after the start followed one


@pytest.mark.slow
def test_simulated_arms_track_the_handle_targets(headset_run):
    log = headset_run.log
    cell = CellModel.from_meta(log.cell_meta, log.urdf_texts)
    summary = {}
    for i, arm in enumerate(cell.arms):
        handle_of_step = {m.step: m.pose.position.as_list() for m in log.by_topic("handle_target", arm.name)}
        commands = sorted(log.by_topic("command", arm.name), key=lambda m: m.header.stamp_ns)
        t_command = np.array([m.header.stamp_ns for m in commands])
        q = cell.rest_q.copy()
        xyz_command = []
        for m in commands:
            q[arm.q_idx] = [m.q[m.names.index(n)] for n in arm.joint_names]
            xyz_command.append(cell.tool_poses(q)[i].translation.copy())
        to_target, to_command = [], []
        # Each state against the command it follows and that command's own handle target (its step's), so the
        # pipeline's latency times the handle's speed is not counted. Nothing in a joint state says which command
        # the simulator had applied, so it is the newest command stamped before the state (planner and simulator
        # stamp with the same machine's clock). States before the first handle target (the start walk) are left out.
        for m in log.by_topic("state", arm.name):
            c = int(np.searchsorted(t_command, m.header.stamp_ns, side="right")) - 1
            if c < 0 or commands[c].step not in handle_of_step:
                continue
            q[arm.q_idx] = [m.q[m.names.index(n)] for n in arm.joint_names]
            tool = cell.tool_poses(q)[i].translation
            to_target.append(np.linalg.norm(tool - handle_of_step[commands[c].step]))
            to_command.append(np.linalg.norm(tool - xyz_command[c]))
        mm, cmd_mm = np.array(to_target) * 1e3, np.array(to_command) * 1e3
        assert len(mm) > 125 * SECONDS, arm.name  # states (250 Hz) over the whole motion, even on a busy machine
        summary[arm.name] = {
            "target": (float(mm.mean()), float(np.median(mm)), float(mm.max())),
            "command": (float(cmd_mm.mean()), float(np.median(cmd_mm)), float(cmd_mm.max())),
        }
    print("tracking error mm (mean, median, max):", summary)
    for name, s in summary.items():
        assert s["command"][0] < MEAN_TRACKING_MM and s["command"][1] < MEDIAN_TRACKING_MM, (name, summary)
        assert s["target"][0] < MEAN_TARGET_MM and s["target"][1] < MEDIAN_TARGET_MM, (name, summary)


@pytest.mark.slow
def test_the_live_log_goes_through_teleop_report(headset_run, tmp_path):
    script = Path(sys.executable).parent / "teleop-report"
    cmd = [str(script)] if script.exists() else [sys.executable, "-m", "analysis.report"]
    proc = subprocess.run(
        [
            *cmd,
            str(headset_run.mcap),
            "--md",
            str(tmp_path / "r.md"),
            "--json",
            str(tmp_path / "r.json"),
            "--no-progress",
        ],
        capture_output=True,
        text=True,
        timeout=120,
        env=env(),
    )
    assert proc.returncode == 0, proc.stderr
    (run,) = json.loads((tmp_path / "r.json").read_text())["runs"]
    assert run["cell"] == CELL and run["scenario"] == "C" and run["trajectory"] == "teleop_cut"
    assert run["frames"] == len(headset_run.log.by_topic("planner_diagnostics"))
    assert "teleop_cut" in (tmp_path / "r.md").read_text()


# --- the other two ways a run ends ----------------------------------------------------------------------------
def _start_waiting(tmp: Path, *extra: str) -> tuple[subprocess.Popen, Path]:
    out = tmp / "launch.out"
    with open(out, "w") as f:
        proc = subprocess.Popen(
            launch_argv(tmp, "--wait-for-headset", "--duration", "120", *extra),
            cwd=tmp,
            env=env(),
            stdout=f,
            stderr=subprocess.STDOUT,
            text=True,
        )
    deadline = time.monotonic() + 120
    while "pipeline up" not in out.read_text():
        assert proc.poll() is None and time.monotonic() < deadline, out.read_text()
        time.sleep(0.1)
    return proc, out


def _completed(proc: subprocess.Popen, out: Path) -> subprocess.CompletedProcess:
    try:
        proc.wait(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    return subprocess.CompletedProcess(proc.args, proc.returncode, out.read_text(), "")


@pytest.mark.slow
def test_ctrl_c_stops_every_service_in_order_and_closes_the_log(tmp_path):
    proc, out = _start_waiting(tmp_path)
    proc.send_signal(signal.SIGINT)
    run = _finish(_completed(proc, out), tmp_path)
    assert run.proc.returncode == 0, run.proc.stdout
    assert "stopping (SIGINT)" in run.proc.stdout
    _assert_stopped_in_order(run)
    assert not run.log.truncated and "recorder" in run.log.metadata
    assert run.log.run_meta["input"] == "udp"  # waiting for a real headset: no trajectory
    assert run.log.counts[f"teleop/{CELL}/arm/ur5_0/state"] > 0


@pytest.mark.slow
def test_without_restarts_a_dying_service_fails_the_run_and_the_rest_still_stop_in_order(tmp_path):
    """--restarts 0: a death stops the pipeline (with restarts, tests/test_supervision.py)."""
    proc, out = _start_waiting(tmp_path, "--restarts", "0")
    pid = int(re.search(r"planner pid (\d+)", out.read_text()).group(1))
    os.kill(pid, signal.SIGKILL)
    run = _finish(_completed(proc, out), tmp_path)
    assert run.proc.returncode == 1, run.proc.stdout
    assert "planner died" in run.proc.stdout and "FAILED: planner" in run.proc.stdout
    assert "last lines of" in run.proc.stdout  # what the dead service printed last
    _assert_stopped_in_order(run, ("input_bridge", "simulator", "recorder"))
    assert not run.log.truncated


def test_a_taken_port_is_refused_before_anything_starts(tmp_path, capsys):
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as held:
        held.bind(("127.0.0.1", 0))
        held.listen()
        rendezvous = f"tcp/127.0.0.1:{held.getsockname()[1]}"
        assert launch_main(["--cell", CELL, "--logs", str(tmp_path), "--bus-rendezvous", rendezvous]) == 2
    assert "in use" in capsys.readouterr().err
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as held:
        held.bind(("127.0.0.1", 0))
        assert (
            launch_main(
                [
                    "--cell",
                    CELL,
                    "--logs",
                    str(tmp_path),
                    "--udp-port",
                    str(held.getsockname()[1]),
                    "--bus-rendezvous",
                    f"tcp/127.0.0.1:{free_port()}",
                ]
            )
            == 2
        )
    assert "UDP port" in capsys.readouterr().err
    assert not any(tmp_path.iterdir())  # no run directory for a run that never started


@pytest.mark.parametrize(
    "option, value, message",
    [
        ("--udp-port", "0", "--udp-port must be >= 1, got 0"),
        ("--udp-port", "70000", "--udp-port must be <= 65535, got 70000"),
        ("--duration", "-1", "--duration must be >= 0, got -1"),
        ("--startup-timeout", "0", "--startup-timeout must be > 0, got 0"),
        ("--headset-rate", "nan", "--headset-rate must be a finite number, got nan"),
        ("--theta-m", "inf", "--theta-m must be a finite number, got inf"),
    ],
)
def test_a_bad_option_is_one_line_naming_it(capsys, option, value, message):
    with pytest.raises(SystemExit):
        launch_main(["--cell", CELL, option, value])
    assert capsys.readouterr().err.splitlines()[-1] == f"python -m services.launch: error: {message}"
