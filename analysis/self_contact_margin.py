"""How close an arm's own links come in normal operation, and how often the self-contact check
(kinematics/self_contact.py, the cell's ``arm_contact.self_min_distance_m``) trips: per cell, scenario and
trajectory, the smallest tabulated pair distance over every frame of the planner core's solution, the frames under
the minimum and the frames whose solution the check would refuse against the one before; with ``--service``, the
live planner's own commands as well (services/planner/service.py without a bus: limiter, velocity guard, the
arm-contact check and this one, targets at 144 Hz), its holds counted and the commands' SHA-256 beside the same
run with the self-contact check off (equal wherever it never held).

    python -m analysis.self_contact_margin [--cells ur5_trio] [--scenarios D] [--trajectories teleop] [--service]
"""

from __future__ import annotations

import argparse
import hashlib
import json
import sys
import time

import numpy as np

from kinematics.cell_model import CellModel
from kinematics.self_contact import SelfContact
from schemas.options import SCENARIOS, Scenario
from services.planner.core.planner import Planner

from .d_candidates import DT, payload_poses

CELLS = ("ur5_trio", "ur5_ring8", "ur5_trio_omni", "ur5_trio_diffdrive")
TRAJECTORIES = ("circle", "square", "teleop")
AFTER_WALK = 432  # frames: 3 s, the start walk from the rest pose is over (1.7 s on ur5_trio)


def core_margin(cell: CellModel, check: SelfContact, scenario: Scenario, trajectory: str) -> dict:
    """The planner core's solutions: smallest pair distance, frames under the minimum, frames the check refuses."""
    planner = Planner(cell, scenario)
    prev = planner.start()
    home = check.distances(prev)
    best, frame, pair = np.inf, -1, -1
    under = trips = 0
    first_trip = -1
    for k, pose in enumerate(payload_poses(cell, trajectory)):
        q = planner.step(pose, DT).q
        d = check.distances(q)
        i = int(np.argmin(d))
        if d[i] < best:
            best, frame, pair = float(d[i]), k, i
        under += bool((d < check.min_distance).any())
        if check.too_close(prev, q) is not None:
            trips += 1
            first_trip = k if first_trip < 0 else first_trip
        prev = q.copy()
    h = int(np.argmin(home))
    return {
        "min_m": best, "frame": frame, "pair": check.names[pair], "frames_under_min": under, "core_trips": trips,
        "first_trip": first_trip, "home_min_m": float(home[h]), "home_pair": check.names[h],
    }  # fmt: skip


def service_run(cell: CellModel, scenario: Scenario, trajectory: str, self_check: bool = True) -> dict:
    """The live planner's commands (no bus) for the trajectory's targets at 144 Hz from the rest pose."""
    from services.planner.service import PlannerService, PlannerServiceConfig

    svc = PlannerService(PlannerServiceConfig(cell=cell.config.name, scenario=scenario), cell=cell)
    if not self_check:
        svc.commands.self_contact = None
    step_ns = round(DT * 1e9)
    svc.settle(cell.rest_q, stamp_ns=0)
    sha = hashlib.sha256()
    held_frames, first_hold, holds_before, all_held, offset = [], -1, 0, 0, 0.0
    last = np.array(svc.q_command)
    for k, pose in enumerate(payload_poses(cell, trajectory)):
        stamp = (k + 1) * step_ns
        svc.planner.step(pose, DT, svc._base_dt(stamp))
        q, _, _ = svc.next_command(stamp)
        sha.update(q.tobytes())
        if svc.self_contact_holds > holds_before:
            held_frames.append(k)
            first_hold = k if first_hold < 0 else first_hold
            holds_before = svc.self_contact_holds
            all_held += bool(np.array_equal(q, last))  # else steered off the pair
        # how far the commanded tools are from the solution's after the start walk (the limiter's lag included)
        solution = svc.planner.q
        assert solution is not None
        if k >= AFTER_WALK:
            ours, theirs = cell.tool_poses(q), cell.tool_poses(solution)
            offset = max(offset, *(float(np.linalg.norm(a.translation - b.translation)) for a, b in zip(ours, theirs)))
        last = q.copy()
    runs, start, length, longest = 0, -2, 0, 0
    for k in held_frames:  # stretches of consecutive held frames
        length = length + 1 if k == start + 1 else 1
        runs += length == 1
        longest = max(longest, length)
        start = k
    return {
        "self_holds": svc.self_contact_holds, "all_held": all_held, "tool_offset_max_mm": round(offset * 1e3, 1),
        "held_stretches": runs, "longest_s": round(longest * DT, 2),
        "first_hold": first_hold,
        "last_hold": held_frames[-1] if held_frames else -1, "arm_holds": svc.contact_holds,
        "sha256": sha.hexdigest()[:16],
    }  # fmt: skip


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--cells", nargs="+", default=list(CELLS))
    p.add_argument("--trajectories", nargs="+", default=list(TRAJECTORIES))
    p.add_argument("--scenarios", nargs="+", default=list(SCENARIOS), choices=SCENARIOS)
    p.add_argument("--service", action="store_true", help="also run the live planner's commands (slower)")
    p.add_argument("--compare-off", action="store_true", help="with --service: the same with the check off")
    args = p.parse_args(argv)
    for name in args.cells:
        cell = CellModel.load(name)
        check = SelfContact(cell)
        for scenario in args.scenarios:
            for trajectory in args.trajectories:
                t0 = time.perf_counter()
                row = {"cell": name, "scenario": scenario, "trajectory": trajectory, "n_frames": 0}
                row.update(core_margin(cell, check, scenario, trajectory))
                row["n_frames"] = len(payload_poses(cell, trajectory))
                if args.service:
                    row["service"] = service_run(cell, scenario, trajectory)
                    if args.compare_off:
                        row["service_off"] = service_run(cell, scenario, trajectory, self_check=False)
                row["wall_s"] = round(time.perf_counter() - t0, 1)
                print(json.dumps(row), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
