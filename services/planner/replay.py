"""Offline replay: a trajectory (bundled name or CSV) or a recorded log's payload targets, through the planner,
into a new log in the live format.

Offline means in-process and deterministic: frames are stepped as fast as the planner goes, and every stamp is
the sample's time since the run start, so two runs of the same input give the same commands. Only the
diagnostics' frame and solve times are wall-clock durations.

Timing: ``rate`` is the planner's frame rate and sets dq = (q - q_prev) * rate, as the live planner's fixed-rate
loop would. A trajectory is stepped sample by sample at its own rate, or resampled onto a uniform grid when a
different ``rate`` is asked for. A log's payload targets are taken in order with their own stamps (they are
what the live planner saw); ``rate`` then defaults to their median rate.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import signal
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pinocchio as pin
from tqdm import tqdm

from kinematics.cell_model import CellModel, se3_from_xyz_quat
from kinematics.trajectory import Trajectory, TrajectoryError, load_trajectory
from schemas.cell import CellFileError
from schemas.options import REGULARIZATIONS, SCENARIOS, WARM_STARTS
from schemas.ranges import RateHz, Threshold
from services.runtime.argtypes import ranged
from services.runtime.mcap_log import is_mcap

from .core.limiter import JointLimiter, LimiterError
from .core.planner import RESEED_POS_M, Planner
from .log_targets import Frames, ReplayError, carried_over, read_targets
from .replay_writer import Writers

# A frame whose solver position residual exceeds this missed its target (an arm on its grasp solves to ~1e-5 m):
# the planner's own off-grasp threshold.
UNREACHED_M = RESEED_POS_M
# Two rates closer than this are the same rate: the bundled files store t rounded to 12 digits.
RATE_RTOL = 1e-6


def replay(
    input: str | Path,
    cell: str | None,
    scenario: str,
    out: str | Path,
    regularization: str | None = None,
    progress: bool = True,
    rate: float | None = None,
    theta_m: float | None = None,
    warm_start: str | None = None,
    force: bool = False,
    foxglove: bool = True,
    limit_commands: bool = False,
    planner_factory=None,
    separate_writer: bool = True,
) -> dict:
    """Run ``input`` through the planner offline and write the log ``out``; return a summary of the run.

    ``cell``: a cell name or YAML path; None means the input log's own cell (required for a trajectory).
    ``theta_m`` overrides the cell's manipulability threshold (the ablation; None keeps the paper's value);
    ``warm_start`` the cell's ik.warm_start (``previous`` is the paper's plain warm start).
    ``force`` lets ``out`` replace an existing file; ``foxglove`` adds the Foxglove 3D channels (foxglove_scene/)
    beside the registry's. ``limit_commands`` passes the planner's solutions through the acceleration- and
    jerk-limiter (``core/limiter.py``, the cell's limits) and logs what it commands. ``planner_factory`` (cell
    model -> a planner-like stepper with ``scenario``) runs something else in the planner's place: the report's
    peer. ``separate_writer``: the log is written by a child process beside the planner's loop (the same log;
    ``replay_writer.py``), else in this one.
    Raises :class:`ReplayError` for input it cannot use, before anything is written.
    """
    check_out(out, force)
    frames, cell_model, planner = _prepare(
        input, cell, scenario, regularization, rate, theta_m, warm_start, planner_factory
    )
    scenario = planner.scenario
    limiter = None
    if limit_commands:
        try:
            # every joint but the differential-drive bases', which the heading planner bounds (core/limiter.py)
            lim = cell_model.limited_q()
            v, acc, jerk = cell_model.joint_limits()
            limiter = JointLimiter(
                v[lim], acc[lim], jerk[lim], lower=cell_model.lower[lim], upper=cell_model.upper[lim]
            )
        except ValueError as e:
            raise ReplayError(str(e)) from None
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    run_meta = {
        "scenario": scenario,
        "regularization": planner.regularization,
        "trajectory": frames.name,
        "input": str(input),
        "input_kind": frames.kind,
        "cell": cell_model.config.name,
        "rate_hz": f"{frames.rate_hz:g}",
        "frames": str(len(frames)),
        "source": "offline",
        "theta_m": f"{planner.manip.theta_m:g}",
        "dt": f"{planner.manip.dt:g}",
        "warm_start": planner.warm_start,
        "limiter": "on" if limiter else "off",
    }
    # Written beside the target and renamed at the end: a failed run never leaves a plausible-looking log, and
    # replaying a log onto its own path works.
    tmp = out.with_name(f".{out.name}.{os.getpid()}.part")
    t0 = time.perf_counter()
    try:
        with Writers(
            tmp, cell_model, run_meta, frames, scenario, foxglove, limiter is not None, separate_writer
        ) as writer:
            stats = _run(frames, cell_model, planner, writer, progress, limiter)
        _raise_if_interrupted()  # a Ctrl-C while the log was finished: not written either
        os.replace(tmp, out)
    finally:
        tmp.unlink(missing_ok=True)
    wall = time.perf_counter() - t0
    return {
        "out": str(out),
        "cell": cell_model.config.name,
        "scenario": scenario,
        "regularization": planner.regularization,
        "trajectory": frames.name,
        "input_kind": frames.kind,
        "frames": len(frames),
        "rate_hz": frames.rate_hz,
        "duration_s": float(frames.t_ns[-1]) / 1e9,
        "wall_s": wall,
        "frames_per_s": len(frames) / wall if wall > 0 else float("inf"),
        "bytes": out.stat().st_size,
        **stats,
    }


def check_out(out: str | Path, force: bool) -> None:
    """Refuse an ``out`` that cannot or should not be written, before the replay runs."""
    out = Path(out)
    if out.is_dir():
        raise ReplayError(f"--out {out} is a directory; give the log's file name")
    if out.exists() and not force:
        raise ReplayError(f"--out {out} exists; give --force to replace it")
    if out.parent.exists() and not out.parent.is_dir():
        raise ReplayError(f"--out {out}: {out.parent} is not a directory")


def _prepare(
    input, cell, scenario, regularization, rate, theta_m=None, warm_start=None, planner_factory=None
) -> tuple[Frames, CellModel, Planner]:
    if planner_factory is None and scenario not in SCENARIOS:
        raise ReplayError(f"unknown scenario {scenario!r}; choose one of {', '.join(SCENARIOS)}")
    if regularization not in (None, *REGULARIZATIONS):
        raise ReplayError(f"unknown regularization {regularization!r}; choose one of {', '.join(REGULARIZATIONS)}")
    if theta_m is not None and not (np.isfinite(theta_m) and theta_m >= 0):
        raise ReplayError(f"theta_m must be a number >= 0, got {theta_m!r}")
    if rate is not None and not (np.isfinite(rate) and rate > 0):
        raise ReplayError(f"rate must be a positive number of Hz, got {rate!r}")
    if is_mcap(input) or Path(str(input)).suffix == ".mcap":
        frames, cell_model = frames_from_log(Path(input), cell, rate)
    else:
        if cell is None:
            raise ReplayError("a trajectory needs --cell (only a log input brings its own cell)")
        cell_model = _load_cell(cell)
        frames = _frames_from_trajectory(input, cell_model.home, rate)
    if planner_factory is not None:
        return frames, cell_model, planner_factory(cell_model)
    try:
        planner = Planner(cell_model, scenario, regularization, theta_m=theta_m, warm_start=warm_start)
    except ValueError as e:
        raise ReplayError(str(e)) from None
    return frames, cell_model, planner


def _load_cell(cell: str) -> CellModel:
    try:
        return CellModel.load(cell)
    except (CellFileError, ValueError, OSError) as e:
        # A cell file's validation report spans lines; the CLI promises one.
        raise ReplayError("; ".join(line.strip() for line in str(e).splitlines())) from None


def _frames_from_trajectory(input, home: pin.SE3, rate: float | None) -> Frames:
    try:
        traj = load_trajectory(input)
    except TrajectoryError as e:
        raise ReplayError(str(e)) from None
    native = traj.rate_hz
    if rate is None or abs(rate - native) <= RATE_RTOL * native:
        rate = native
    else:
        t = traj.t - traj.t[0]
        grid = np.arange(int(np.floor(t[-1] * rate + 1e-9)) + 1) / rate
        traj = Trajectory(traj.name, grid, *_resample(t, traj.position, traj.quat_xyzw, grid))
    position, quat = traj.in_cell_frame(home.translation, pin.Quaternion(home.rotation).coeffs())
    s = str(input)
    kind = "csv" if s.endswith(".csv") or "/" in s or "\\" in s else "trajectory"
    return Frames(traj.name, kind, np.round((traj.t - traj.t[0]) * 1e9).astype(np.int64), position, quat, float(rate))


def _resample(t, p, q, grid) -> tuple[np.ndarray, np.ndarray]:
    """Linear interpolation of positions and normalised linear interpolation of (sign-continuous) quaternions:
    between samples 1/144 s apart nlerp and slerp differ far below the IK tolerance."""
    p_out = np.stack([np.interp(grid, t, p[:, i]) for i in range(3)], axis=1)
    q_out = np.stack([np.interp(grid, t, q[:, i]) for i in range(4)], axis=1)
    return p_out, q_out / np.linalg.norm(q_out, axis=1, keepdims=True)


def frames_from_log(path: Path, cell: str | None, rate: float | None) -> tuple[Frames, CellModel]:
    """A log's payload targets, and the cell to plan them on: the log's own (from its metadata and URDFs), or
    ``cell`` with the targets carried over to its payload home."""
    logged = read_targets(path, rate)
    if cell is None:
        try:
            return logged.frames, CellModel.from_meta(logged.cell_meta, logged.urdf_texts or None)
        except ValueError as e:
            raise ReplayError(f"{path}: cannot rebuild the log's cell: {e}") from None
    cell_model = _load_cell(cell)
    return carried_over(logged.frames, logged.config.payload.home, cell_model.config.payload.home), cell_model


# Set by the command line's SIGINT handler (_sigint_sets_flag): the loop raises KeyboardInterrupt where it checks,
# should the handler's own have been swallowed.
_INTERRUPTED = threading.Event()


def _raise_if_interrupted() -> None:
    if _INTERRUPTED.is_set():
        raise KeyboardInterrupt


def _in_compile_callback(frame) -> bool:
    """Whether ``frame`` runs inside llvmlite's object-cache hooks, which C calls through ctypes (numba compiling)."""
    while frame is not None:
        if frame.f_code.co_name.startswith("_raw_object_cache") and "llvmlite" in frame.f_code.co_filename:
            return True
        frame = frame.f_back
    return False


@contextlib.contextmanager
def _sigint_sets_flag() -> Iterator[None]:
    """SIGINT raises KeyboardInterrupt as Python's own handler does, and also sets a flag that the replay loop
    checks every frame (and once the log is done): where the interrupt is swallowed, inside numba's compile
    callbacks (llvmlite's ctypes object-cache hook: "Exception ignored on calling ctypes callback function ...
    KeyboardInterrupt", a traceback on stderr), the handler does not raise but sends the signal again 50 ms later,
    and the flag stops the replay should that never land outside (under load, the signal 0.5 s after the log
    opened found the kernels compiling: tests/test_replay_errors.py's Ctrl-C test, 2 of 4 runs at load 17)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def on_sigint(signum, frame) -> None:
        _INTERRUPTED.set()
        if _in_compile_callback(frame):
            # raised here, ctypes prints it ("Exception ignored ...") and drops it: ask again once it returned
            threading.Timer(0.05, os.kill, (os.getpid(), signal.SIGINT)).start()
            return
        raise KeyboardInterrupt

    _INTERRUPTED.clear()
    before = signal.signal(signal.SIGINT, on_sigint)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, before)
        _INTERRUPTED.clear()


def _run(
    frames: Frames,
    cell: CellModel,
    planner: Planner,
    writer: Writers,
    progress: bool,
    limiter: JointLimiter | None = None,
) -> dict:
    """The planner's half of the replay: each frame stepped (and limited), checked, and handed to ``writer``."""
    name, scenario = cell.config.name, planner.scenario
    q_prev = planner.start().copy()
    limited_q = cell.limited_q()
    if limiter is not None:
        limiter.reset(q_prev[limited_q])
    stats = _Stats()
    t_prev = 0
    bar = tqdm(
        total=len(frames),
        unit="frame",
        file=sys.stderr,
        leave=False,
        dynamic_ncols=True,
        disable=not progress or not sys.stderr.isatty(),
        desc=f"{name} {scenario}",
    )
    stamps, quats = frames.t_ns.tolist(), frames.quat_xyzw.tolist()  # Python numbers: no numpy scalar a frame
    planner_s, t_loop = 0.0, time.perf_counter()
    for k in range(len(frames)):
        _raise_if_interrupted()
        stamp = stamps[k]
        p, q = frames.position[k], quats[k]
        # the frame's duration: the stamps' own spacing (a log's targets), the rate's for the first frame
        dt = (stamp - t_prev) * 1e-9 if k > 0 and stamp > t_prev else 1.0 / frames.rate_hz
        t_prev = stamp
        out = planner.step(se3_from_xyz_quat(p, q), dt)
        planner_s += out.frame_time_s
        q_cmd, lag = out.q, None
        if limiter is not None:
            try:
                step = limiter(out.q[limited_q], dt)
            except LimiterError as e:
                raise ReplayError(f"frame {k}: {e}") from None
            q_cmd = out.q.copy()
            q_cmd[limited_q] = step.q
            lag = step.lag
        dq = (q_cmd - q_prev) * frames.rate_hz
        q_prev = q_cmd.copy()
        # q_prev is finite (the last frame's check, or the start's nan/inf passed on into dq): a command that is
        # not makes dq not finite, so dq's check is both
        if not np.isfinite(dq).all():
            raise ReplayError(f"frame {k}: the planner's command is not finite")
        block = writer.add(out, q_prev, dq, lag)
        if block is not None:
            stats.add(block)
        bar.update()
    last, written_at, messages, writer_s = writer.finish()
    if last is not None:
        stats.add(last)
    # the loop ends when its last frame is in the log, wherever the writer ran
    loop_s = written_at - t_loop
    bar.close()
    return {
        "loop_s": loop_s,
        "loop_frames_per_s": len(frames) / loop_s if loop_s > 0 else float("inf"),
        # the planner steps' own time (StepOutput.frame_time_s) within loop_s: the rest is the log's
        "planner_s": planner_s,
        # the writer's time on the frames' messages: in its own process by default, beside the loop's
        "writer_s": writer_s,
        "limited_frames": limiter.limited_steps if limiter else 0,
        "mean_manipulability": stats.m_sum / len(frames),
        "max_pos_err_m": stats.pos_err_max,
        "worst_frame": stats.worst_frame,
        "unreached_frames": len(stats.missed),
        "unreached_first": stats.missed[0] if stats.missed else None,
        "unreached_last": stats.missed[-1] if stats.missed else None,
        "manip_steps": stats.manip_steps,
        "messages": messages,
    }


class _Stats:
    """The run's summary, a block of frames at a time (the writer's arrays: no numpy call per frame)."""

    def __init__(self) -> None:
        self.m_sum, self.pos_err_max, self.manip_steps = 0.0, 0.0, 0
        self.worst_frame = -1
        self.missed: list[int] = []

    def add(self, block: dict) -> None:
        k0 = block["k0"]
        for v in block["m"].mean(axis=1).tolist():  # frame by frame, in order: the sum as it always was
            self.m_sum += v
        err = block["pos_err"].max(axis=1)
        for i, e in enumerate(err.tolist()):
            if e > self.pos_err_max:
                self.pos_err_max, self.worst_frame = e, k0 + i
        self.missed += (k0 + np.flatnonzero(err > UNREACHED_M)).tolist()
        self.manip_steps += int(np.count_nonzero(block["choice"]))


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="teleop-replay",
        description="Run a payload trajectory or a recorded log's payload targets through the planner offline "
        "and write a log in the live format.",
    )
    parser.add_argument(
        "input",
        help="a bundled trajectory name (circle, square, teleop), a CSV file "
        "(t,x,y,z,qx,qy,qz,qw), or an MCAP log holding payload/target messages",
    )
    parser.add_argument("--cell", help="cell name or YAML path (default for a log input: the log's own cell)")
    parser.add_argument("--scenario", required=True, choices=SCENARIOS)
    parser.add_argument("--out", required=True, help="the MCAP log to write")
    parser.add_argument(
        "--regularization",
        choices=REGULARIZATIONS,
        help="default: the cell's ik.regularization (see services/planner/core/planner.py)",
    )
    parser.add_argument(
        "--theta-m", type=ranged(Threshold), help="manipulability threshold; default: the cell's (the paper's)"
    )
    parser.add_argument(
        "--warm-start",
        choices=WARM_STARTS,
        help="where each frame's Newton solve starts: the last solution (previous, the paper's) or "
        "the last solution plus the last frame's motion (extrapolate); default: the cell's",
    )
    parser.add_argument(
        "--rate",
        type=ranged(RateHz),
        help="planner frame rate [Hz], sets dq; default: the input's own "
        "rate (144 for the bundled trajectories). A trajectory is "
        "resampled to it; a log's targets keep their own timing",
    )
    parser.add_argument("--force", action="store_true", help="replace --out if it exists")
    parser.add_argument(
        "--limit-commands",
        action="store_true",
        help="pass the planner's solutions through the acceleration- and jerk-limiter (the cell's limits) "
        "and log its commands (the live planner's default; off here, so the paper's runs stay as written)",
    )
    parser.add_argument(
        "--strict",
        action="store_true",
        help=f"exit 1 if any frame's target was not reached (solver position error above {UNREACHED_M * 1e3:g} mm)",
    )
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    parser.add_argument(
        "--no-foxglove", action="store_true", help="leave out the Foxglove 3D channels (/foxglove/...) of the log"
    )
    parser.add_argument(
        "--live",
        action="store_true",
        help="publish the log's payload targets on zenoh at their recorded pace for the running "
        "services instead (options: python -m services.planner.live_replay -h)",
    )
    # Before parse_args: --scenario and --out are required offline but mean nothing live.
    if "--live" in (sys.argv[1:] if argv is None else argv):
        from .live_replay import main as live_main  # only then: it needs none of the planner's kinematics

        return live_main([a for a in (sys.argv[1:] if argv is None else argv) if a != "--live"])
    args = parser.parse_args(argv)
    try:
        with _sigint_sets_flag():
            s = replay(
                args.input,
                args.cell,
                args.scenario,
                args.out,
                args.regularization,
                progress=not args.no_progress,
                rate=args.rate,
                theta_m=args.theta_m,
                warm_start=args.warm_start,
                force=args.force,
                foxglove=not args.no_foxglove,
                limit_commands=args.limit_commands,
            )
    except ReplayError as e:
        print(f"teleop-replay: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        # replay() has removed its part file: nothing half-written is left under the --out name
        print(f"teleop-replay: interrupted; {args.out} not written", file=sys.stderr)
        return 130
    print(
        f"teleop-replay: {s['out']}: {s['frames']} frames ({s['duration_s']:.1f} s at {s['rate_hz']:g} Hz) of "
        f"{s['trajectory']} on {s['cell']}, scenario {s['scenario']} ({s['regularization']}); "
        f"mean m {s['mean_manipulability']:.4g}, max solver pos err {s['max_pos_err_m'] * 1e3:.3g} mm, "
        f"{s['manip_steps']} manipulability steps; {s['frames_per_s']:.0f} frames/s, "
        f"{s['bytes'] / 1e6:.2f} MB",
        file=sys.stderr,
    )
    if s["unreached_frames"]:
        print(
            f"teleop-replay: {'error' if args.strict else 'warning'}: target not reached on "
            f"{s['unreached_frames']} of {s['frames']} frames (frames {s['unreached_first']}-{s['unreached_last']}, "
            f"solver position error above {UNREACHED_M * 1e3:g} mm); worst {s['max_pos_err_m'] * 1e3:.4g} mm "
            f"at frame {s['worst_frame']}",
            file=sys.stderr,
        )
        if args.strict:
            return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
