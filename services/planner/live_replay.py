"""Live replay: a recorded log's payload targets published on zenoh at their recorded pace, for the running
planner (and whoever else listens) to take as if a person were moving the payload.

    python -m services.planner.live_replay LOG.mcap [--cell ur5_trio] [--speed 1.0] [--wait-for planner]

Unlike the offline ``teleop-replay``, nothing here is deterministic: the live services step on their own clocks,
and the recorder makes the new log. Each target is published with a fresh header (seq from 0, stamp = now) and
source "replay"; the schedule keeps the gaps between the recorded stamps, divided by ``speed``. Publishing
starts only once the services named in ``wait_for`` are up and someone subscribes to the targets, because
zenoh drops what is put before a subscriber is known, and, when the planner is among them, once its
``planner/status`` says ``following``: targets sent while it walks the arms to the start would be superseded.
"""

from __future__ import annotations

import argparse
import contextlib
import logging
import math
import sys
import time
from pathlib import Path

import numpy as np
import zenoh

from schemas.cell import CellFileError, load_cell_file
from schemas.geometry import Pose
from schemas.messages import PayloadTarget
from schemas.ranges import Speed, TimeoutS
from services.runtime.argtypes import ranged
from services.runtime.bus import (
    BusConfig,
    FollowingWatch,
    HealthWatch,
    TypedPublisher,
    add_bus_arguments,
    bus_config_from_args,
    open_session,
)
from services.runtime.lifecycle import Lifecycle, add_log_level_argument, setup_logging

from .log_targets import ReplayError, carried_over, read_targets

log = logging.getLogger("live_replay")

SOURCE = "replay"
DEFAULT_WAIT_S = 20.0


def live_replay(
    log_path: str | Path,
    bus_config: BusConfig | None = None,
    cell: str | None = None,
    speed: float = 1.0,
    *,
    session: zenoh.Session | None = None,
    wait_for: tuple[str, ...] = (),
    wait_timeout_s: float = DEFAULT_WAIT_S,
    life: Lifecycle | None = None,
) -> dict:
    """Publish ``log_path``'s payload targets on the bus; returns what was sent and how late.

    ``cell``: publish under another cell, the motion carried over to its payload home (as offline replay does);
    None keeps the log's own cell. ``speed``: 2 plays twice as fast, ``math.inf`` as fast as possible.
    Raises :class:`ReplayError` for a log it cannot use, TimeoutError if nobody is listening.
    """
    if not speed > 0:
        raise ReplayError(f"speed must be > 0 (math.inf for no pacing), got {speed!r}")
    logged = read_targets(Path(log_path), None)
    frames, name = logged.frames, logged.config.name
    if cell is not None:
        try:
            config = load_cell_file(cell)
        except CellFileError as e:
            raise ReplayError("; ".join(line.strip() for line in str(e).splitlines())) from None
        frames, name = carried_over(frames, logged.config.payload.home, config.payload.home), config.name
    # Sorted by log time already; a stamp going backwards (clock step, a second source) must not reorder.
    offsets_s = np.maximum.accumulate(frames.t_ns).astype(float) / 1e9 / speed
    poses = [Pose.from_xyz_quat(p, q) for p, q in zip(frames.position, frames.quat_xyzw)]

    own = session is None
    session = session or open_session(bus_config)
    try:
        # BLOCK: a replay that silently loses targets under congestion would replay something else
        publisher: TypedPublisher[PayloadTarget] = TypedPublisher(
            session, "payload_target", name, congestion_control=zenoh.CongestionControl.BLOCK
        )
        with publisher as pub:
            _wait_for_listeners(session, name, pub, wait_for, wait_timeout_s)
            late = _publish(pub, poses, offsets_s, life)
            published = pub.published
    finally:
        if own:
            session.close()
    late_ms = np.asarray(late) * 1e3
    return {
        "log": str(log_path),
        "cell": name,
        "key": pub.key,
        "published": published,
        "frames": len(frames),
        "speed": speed,
        "duration_s": float(offsets_s[-1]),
        "late_ms_p50": float(np.median(late_ms)) if len(late_ms) else math.nan,
        "late_ms_max": float(late_ms.max()) if len(late_ms) else math.nan,
        "stopped_early": published < len(frames),
    }


def _wait_for_listeners(session, cell: str, pub: TypedPublisher, wait_for, timeout_s: float) -> None:
    deadline = time.monotonic() + timeout_s
    with contextlib.ExitStack() as stack:
        # opened first, so the change to following is seen even if it comes while the tokens are awaited
        following = stack.enter_context(FollowingWatch(session, cell)) if "planner" in wait_for else None
        if wait_for:
            with HealthWatch(session, cell) as watch:
                if not watch.wait_for(lambda alive: set(wait_for) <= alive, timeout_s):
                    missing = sorted(set(wait_for) - watch.alive)
                    raise TimeoutError(
                        f"after {timeout_s:g} s no health token from {', '.join(missing)} on cell "
                        f"{cell!r} (up: {', '.join(sorted(watch.alive)) or 'nobody'})"
                    )
        if following is not None and not following.wait(deadline - time.monotonic()):
            raise TimeoutError(
                f"after {timeout_s:g} s the planner is not following yet (planner/status: it is walking the arms "
                "to its solution, or it predates that topic: --wait-for none skips the wait)"
            )
    # A second publisher on the same key sees the same subscribers; TypedPublisher does not expose its own.
    probe = session.declare_publisher(pub.key)
    try:
        while not probe.matching_status.matching:
            if time.monotonic() >= deadline:
                raise TimeoutError(f"after {timeout_s:g} s nobody subscribes to {pub.key}")
            time.sleep(0.01)
    finally:
        probe.undeclare()


def _publish(pub: TypedPublisher, poses: list[Pose], offsets_s: np.ndarray, life: Lifecycle | None) -> list[float]:
    """Put each pose at ``t0 + offset``; returns how late each went out [s]."""
    late = []
    t0 = time.perf_counter()
    for pose, offset in zip(poses, offsets_s):
        delay = t0 + offset - time.perf_counter()
        if life is not None:
            if not (life.wait(delay) if delay > 0 else life.running):
                break
        elif delay > 0:
            time.sleep(delay)
        late.append(max(0.0, time.perf_counter() - t0 - offset))
        pub.put(PayloadTarget(header=pub.next_header(), pose=pose, source=SOURCE))
    return late


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="teleop-replay --live", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("input", help="an MCAP log holding payload/target messages")
    parser.add_argument("--live", action="store_true", help=argparse.SUPPRESS)  # so teleop-replay can hand over argv
    parser.add_argument("--cell", help="publish under this cell (default: the log's own)")
    parser.add_argument(
        "--speed", type=ranged(Speed, allow_inf=True), default=1.0, help="playback speed; 'inf' for no pacing"
    )
    parser.add_argument(
        "--wait-for",
        action="append",
        metavar="SERVICE",
        help="health token to wait for before publishing, repeatable (default: planner; "
        "'none' to wait only for a subscriber)",
    )
    parser.add_argument(
        "--wait-timeout", type=ranged(TimeoutS), default=DEFAULT_WAIT_S, help="seconds to wait for listeners"
    )
    add_log_level_argument(parser)
    add_bus_arguments(parser)
    args, unknown = parser.parse_known_args(argv)
    if unknown:
        # options of the offline replay (--scenario, --out, ...) mean nothing here: say so rather than guess
        parser.error(f"not used by a live replay: {' '.join(unknown)}")
    setup_logging(args.log_level)
    wait_for = tuple(w for w in (args.wait_for or ["planner"]) if w.lower() != "none")
    try:
        with Lifecycle() as life:
            s = live_replay(
                args.input,
                bus_config_from_args(args),
                args.cell,
                args.speed,
                wait_for=wait_for,
                wait_timeout_s=args.wait_timeout,
                life=life,
            )
    except (ReplayError, TimeoutError) as e:
        print(f"teleop-replay --live: error: {e}", file=sys.stderr)
        return 2
    print(
        f"teleop-replay --live: {s['published']}/{s['frames']} payload targets of {s['log']} on {s['key']} over "
        f"{s['duration_s']:.1f} s (speed {s['speed']:g}); late p50 {s['late_ms_p50']:.2f} ms, "
        f"max {s['late_ms_max']:.1f} ms{'; stopped early' if s['stopped_early'] else ''}",
        file=sys.stderr,
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
