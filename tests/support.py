"""What the tests over real processes and sockets share: free local ports and waiting for a condition."""

from __future__ import annotations

import time

from bench.common import free_port  # noqa: F401  (one copy, shared with the benches)


def until(predicate, timeout: float = 20.0, poll: float = 0.01) -> bool:
    """Whether ``predicate()`` became true within ``timeout`` seconds. Generous by default: a wait ends as soon as
    the condition holds, so only a failing test pays for the margin a busy machine needs."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(poll)
    return predicate()


def replayed_circle(directory, cell: str, scenario: str, frames: int):
    """The first ``frames`` frames of the circle trajectory through the planner offline: an MCAP log with every
    planner topic (``directory``/circle_<frames>_<scenario>.mcap)."""
    from kinematics.trajectory import Trajectory, load_trajectory, save_trajectory
    from services.planner.replay import replay

    full = load_trajectory("circle")
    name = f"circle_{frames}"
    n = frames
    cut = Trajectory(name, full.t[:n].copy(), full.position[:n].copy(), full.quat_xyzw[:n].copy())
    out = directory / f"{name}_{scenario}.mcap"
    replay(save_trajectory(cut, directory / f"{name}.csv"), cell, scenario, out, progress=False)
    return out
