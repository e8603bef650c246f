"""Scenario D held to B's side of the free angle (``free_angle.range_deg``) against the cell's unheld D and B, on
the UR5 cells (issue 9; docs/mobile_bases.md has the table): per cell, variant and trajectory, from the planner
core's solutions (no limiter, 144 Hz) mean and minimum m (the arm's own joints), mean position error, jerk p99, the
smallest own-link distance (kinematics/self_contact.py's tables, every frame) and payload clearance (the
simulator's collision hulls by pybullet, every ``--every``-th frame; the exact meshes too on fixed bases); then the
live planner's commands offline (analysis.self_contact_margin.service_run: limiter, guard, both contact checks)
and the commands its self-contact check steered or held.

    python -m analysis.held_d [--cells ur5_ring8] [--variants D held B] [--trajectories circle square teleop]

A variant is the cell file with ``free_angle`` changed (``VARIANTS``) and a scenario; ``D`` is the file's own.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

import numpy as np

from kinematics.cell_model import CellModel
from kinematics.self_contact import SelfContact

from .clearance import along
from .d_candidates import cell_with_free_angle, payload_poses, solve
from .self_contact_margin import service_run

CELLS = ("ur5_ring8", "ur5_trio_omni", "ur5_trio_diffdrive")
TRAJECTORIES = ("circle", "square", "teleop")
# ur5_trio's held D: its state formulation's bounds (jerk 300 deg/s^3, 0.1 deg margin), no switch, B's side
HELD = {"formulation": "state", "switching": False, "range_deg": (-45.0, -40.0), "max_jerk_deg_s3": 300.0,
        "bound_margin_deg": 0.1}  # fmt: skip
UNHELD = {"formulation": "objective", "switching": True, "range_deg": None, "max_jerk_deg_s3": 600.0,
          "bound_margin_deg": 0.5}  # fmt: skip
# name -> (scenario, free_angle changes); "D" is the cell file's own section
VARIANTS: dict[str, tuple[str, dict]] = {
    "D": ("D", {}),
    "held": ("D", HELD),
    "held_soft": ("D", {**HELD, "w_phi": 0.1}),  # a spring 100x softer: the free angle goes where the pose needs it
    "unheld": ("D", UNHELD),
    "objective_noswitch": ("D", {**UNHELD, "switching": False}),
    "state_unheld": ("D", {**HELD, "switching": True, "range_deg": None}),  # ur5_trio's D before its range
    "B": ("B", {}),
}


def core_run(cell: CellModel, scenario: str, trajectory: str, every: int) -> dict:
    poses = payload_poses(cell, trajectory)
    solved = solve(cell, scenario, poses)  # type: ignore[arg-type]
    check = SelfContact(cell)
    own = [check.distances(q) for q in solved.q]
    row = {
        **solved.figures(cell, solved.m_arm),
        "m_with_base_mean": float(np.mean(solved.m)),  # arm + base on a mobile cell (what D climbs)
        "own_min_mm": float(min(d.min() for d in own) * 1e3),
        "own_frames_under_min": sum(bool((d < check.min_distance).any()) for d in own),
    }
    fixed = all(r.mobile_base is None for r in cell.config.robots)
    c = along(cell, solved.q, poses, every=every, mesh=fixed)
    row["payload_hull_mm"] = float(c.dist["payload"].min() * 1e3)
    row["self_hull_mm"] = float(c.dist["self"].min() * 1e3)
    if fixed:
        row["payload_mesh_mm"] = float(c.dist["payload_mesh"].min() * 1e3)
        row["self_mesh_mm"] = float(c.dist["self_mesh"].min() * 1e3)
    return row


def bench(names: list[str], variants: list[str], trajectory: str, frames: int, rounds: int) -> None:
    """The planner step p50 of each variant (bench.planner_step.run_planner: a pass to warm up, one timed), the
    variants alternating within each round; the median round per variant."""
    from bench.common import payload_poses as bench_poses
    from bench.planner_step import run_planner

    for name in names:
        cells = {v: cell_with_free_angle(name, VARIANTS[v][1]) for v in variants}
        poses = bench_poses(cells[variants[0]], trajectory, frames)
        p50: dict[str, list[float]] = {v: [] for v in variants}
        load = [os.getloadavg()[0]]
        for _ in range(rounds):
            for v in variants:
                p50[v].append(run_planner(cells[v], VARIANTS[v][0], poses)["p50"])  # type: ignore[arg-type]
            load.append(os.getloadavg()[0])
        row = {v: {"p50_ms": float(np.median(r)), "rounds": [round(x, 4) for x in r]} for v, r in p50.items()}
        print(json.dumps({"cell": name, "bench": trajectory, "frames": frames, "load": load, **row}), flush=True)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--cells", nargs="+", default=list(CELLS))
    ap.add_argument("--variants", nargs="+", default=["D", "held", "B"], choices=list(VARIANTS))
    ap.add_argument("--trajectories", nargs="+", default=list(TRAJECTORIES))
    ap.add_argument("--every", type=int, default=6, help="the clearance check's frame step")
    ap.add_argument("--no-service", action="store_true", help="the planner core only")
    ap.add_argument("--bench", type=int, metavar="FRAMES", help="time the step instead, FRAMES of the first trajectory")
    ap.add_argument("--rounds", type=int, default=3)
    args = ap.parse_args(argv)
    if args.bench:
        bench(args.cells, args.variants, args.trajectories[0], args.bench, args.rounds)
        return 0
    for name in args.cells:
        for variant in args.variants:
            scenario, changes = VARIANTS[variant]
            cell = cell_with_free_angle(name, changes)
            for trajectory in args.trajectories:
                t0 = time.perf_counter()
                row: dict = {"cell": name, "variant": variant, "trajectory": trajectory}
                row.update(core_run(cell, scenario, trajectory, args.every))
                if not args.no_service:
                    svc = service_run(cell, scenario, trajectory)  # type: ignore[arg-type]
                    row["steers"] = svc["self_holds"]
                    row["all_held"] = svc["all_held"]
                    row["tool_offset_max_mm"] = svc["tool_offset_max_mm"]
                row["wall_s"] = round(time.perf_counter() - t0, 1)
                row["load"] = round(os.getloadavg()[0], 2)
                print(json.dumps(row), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
