"""teleop-replay's refusals and warnings as a user meets them: one stderr line, no traceback, the exit code."""

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from kinematics.trajectory import Trajectory, load_trajectory, save_trajectory
from services.planner.replay import main

REPO = Path(__file__).resolve().parents[1]
CELL = "ur5_trio"


def _cli() -> list[str]:
    script = Path(sys.executable).parent / "teleop-replay"
    return [str(script)] if script.exists() else [sys.executable, "-m", "services.planner.replay"]


def _one_line(err: str) -> str:
    lines = err.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in err, err
    return lines[0]


@pytest.fixture(scope="module")
def short_csv(tmp_path_factory) -> Path:
    full = load_trajectory("circle")
    n = 73  # 0.5 s at 144 Hz
    cut = Trajectory("circle_05s", full.t[:n].copy(), full.position[:n].copy(), full.quat_xyzw[:n].copy())
    return save_trajectory(cut, tmp_path_factory.mktemp("traj") / "circle_05s.csv")


def test_out_a_directory_is_refused_before_the_replay_runs(short_csv, tmp_path, capsys):
    t0 = time.perf_counter()
    assert main([str(short_csv), "--cell", CELL, "--scenario", "A", "--out", str(tmp_path), "--no-progress"]) == 2
    line = _one_line(capsys.readouterr().err)
    assert line.startswith("teleop-replay: error: ") and "is a directory" in line
    assert list(tmp_path.iterdir()) == []
    # refused before the planner is even built, let alone stepped
    assert time.perf_counter() - t0 < 60


def test_an_existing_out_is_kept_without_force_and_replaced_with_it(short_csv, tmp_path, capsys):
    out = tmp_path / "x.mcap"
    out.write_bytes(b"precious")
    argv = [str(short_csv), "--cell", CELL, "--scenario", "A", "--out", str(out), "--no-progress"]
    assert main(argv) == 2
    line = _one_line(capsys.readouterr().err)
    assert "exists" in line and "--force" in line
    assert out.read_bytes() == b"precious"
    assert main([*argv, "--force"]) == 0
    assert out.read_bytes() != b"precious" and out.stat().st_size > 1000


def test_an_unreachable_stretch_warns_with_its_frames_and_fails_with_strict(short_csv, tmp_path, capsys):
    traj = load_trajectory(short_csv)
    position = traj.position.copy()
    position[30:40, 0] += 3.0  # 3 m out: beyond every arm's reach for ten frames
    far = save_trajectory(Trajectory("far", traj.t, position, traj.quat_xyzw), tmp_path / "far.csv")
    argv = [str(far), "--cell", CELL, "--scenario", "A", "--no-progress"]
    assert main([*argv, "--out", str(tmp_path / "warn.mcap")]) == 0
    lines = capsys.readouterr().err.strip().splitlines()
    assert "Traceback" not in "\n".join(lines)
    warning = [line for line in lines if "not reached" in line]
    assert len(warning) == 1 and warning[0].startswith("teleop-replay: warning: ")
    first, last = (int(x) for x in warning[0].split("(frames ")[1].split(",")[0].split("-"))
    assert 30 <= first <= 32 and last >= 39, warning[0]
    worst_mm = float(warning[0].split("worst ")[1].split(" mm")[0])
    assert worst_mm > 1000

    assert main([*argv, "--out", str(tmp_path / "strict.mcap"), "--strict"]) == 1
    err = capsys.readouterr().err
    assert "teleop-replay: error: target not reached" in err and "Traceback" not in err

    # a reachable trajectory passes --strict
    assert (
        main(
            [
                str(short_csv),
                "--cell",
                CELL,
                "--scenario",
                "A",
                "--no-progress",
                "--strict",
                "--out",
                str(tmp_path / "ok.mcap"),
            ]
        )
        == 0
    )
    assert "not reached" not in capsys.readouterr().err


@pytest.mark.parametrize("compiling", [False, pytest.param(True, marks=pytest.mark.slow)])
def test_ctrl_c_during_a_replay_is_one_line_and_leaves_no_log(tmp_path, compiling):
    """``compiling``: numba's cache is an empty directory, so the signal, sent as the log opens, finds the kernels
    compiling (under load the 0.5 s delay did too): Python's KeyboardInterrupt raised inside llvmlite's ctypes
    callback was swallowed there and the replay went on; the replay's handler also sets a flag its loop checks."""
    # teleop looped (15 min at 144 Hz): the replay must still be stepping when the signal arrives, and the
    # compiled planner got through teleop's 90 s alone before it on the loaded machine
    t = load_trajectory("teleop")
    loops = 10
    period = t.t[-1] - t.t[0] + (t.t[1] - t.t[0])
    long = Trajectory(
        "long",
        np.concatenate([t.t + k * period for k in range(loops)]),
        np.tile(t.position, (loops, 1)),
        np.tile(t.quat_xyzw, (loops, 1)),
    )
    src = save_trajectory(long, tmp_path / "input" / "long.csv")
    tmp_path = tmp_path / "run"
    tmp_path.mkdir()
    out = tmp_path / "long.mcap"
    env = {**os.environ, "NUMBA_CACHE_DIR": str(tmp_path.parent / "numba")} if compiling else None
    proc = subprocess.Popen(
        _cli() + [str(src), "--cell", CELL, "--scenario", "C", "--out", str(out), "--no-progress"],
        stderr=subprocess.PIPE,
        text=True,
        cwd=REPO,
        env=env,
    )
    try:
        deadline = time.monotonic() + 120
        # the part file appears once the writer opened the log: the loop about to run (its kernels loading, or
        # compiling), or running; the signal must do the same wherever it lands
        while not any(p.name.endswith(".part") for p in tmp_path.iterdir()):
            assert proc.poll() is None, proc.stderr.read()
            assert time.monotonic() < deadline, "the replay never started writing"
            time.sleep(0.05)
        if not compiling:
            time.sleep(0.5)
        proc.send_signal(signal.SIGINT)
        # compiling: at once, or (the interrupt swallowed in a compile callback) at the loop's first check
        _, err = proc.communicate(timeout=300 if compiling else 60)
    finally:
        if proc.poll() is None:
            os.kill(proc.pid, signal.SIGKILL)
    assert proc.returncode == 130, err
    line = _one_line(err)
    assert line.startswith("teleop-replay: interrupted") and str(out) in line
    assert list(tmp_path.iterdir()) == []


def _children(pid: int) -> list[int]:
    text = Path(f"/proc/{pid}/task/{pid}/children").read_text()
    return [int(c) for c in text.split()]


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except FileNotFoundError:
        return False
    return state != "Z"


@pytest.mark.skipif(not Path("/proc/self/task").exists(), reason="reads the process tree from /proc")
def test_a_replay_killed_outright_leaves_no_writer_process_behind(tmp_path):
    """SIGKILL gives the replay no chance to tell its forked log writer; the writer must still see the pipe close
    and end (before, it held the parent's end of the pipe itself and waited in recv for ever)."""
    t = load_trajectory("teleop")
    src = save_trajectory(t, tmp_path / "input" / "teleop.csv")
    run = tmp_path / "run"
    run.mkdir()
    proc = subprocess.Popen(
        _cli() + [str(src), "--cell", CELL, "--scenario", "B", "--out", str(run / "t.mcap"), "--no-progress"],
        stderr=subprocess.DEVNULL,
        cwd=REPO,
    )
    writers: list[int] = []
    try:
        deadline = time.monotonic() + 120
        while not writers:
            assert proc.poll() is None, "the replay ended before its writer was seen"
            assert time.monotonic() < deadline, "no writer process appeared"
            if any(p.name.endswith(".part") for p in run.iterdir()):
                writers = _children(proc.pid)
            time.sleep(0.05)
    finally:
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait()
    deadline = time.monotonic() + 30
    while any(_alive(w) for w in writers) and time.monotonic() < deadline:
        time.sleep(0.1)
    left = [w for w in writers if _alive(w)]
    for w in left:
        os.kill(w, signal.SIGKILL)
    assert not left, f"writer process(es) {left} outlived the killed replay"
