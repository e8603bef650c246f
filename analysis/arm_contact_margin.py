"""How close the arms come to one another in normal operation: the smallest capsule gap between different arms
(kinematics/arm_contact.py's watched pairs, exact distances) over every frame of the planner core's solution,
per cell, scenario and trajectory, so that the arm-against-arm check's minimum (schemas/cell.py,
``arm_contact.min_distance_m``) is chosen from what it must never refuse. Also the gap at the home grasp.

    python -m analysis.arm_contact_margin [--cells ur5_trio yumi_pair] [--trajectories circle square]
"""

from __future__ import annotations

import argparse
import json
import sys
import time

import numpy as np

from kinematics.arm_contact import ArmContact
from kinematics.cell_model import CellModel
from schemas.cell import CELLS_DIR
from schemas.options import SCENARIOS, Scenario
from services.planner.core.planner import Planner

from .d_candidates import DT, payload_poses

TRAJECTORIES = ("circle", "square", "teleop", "teleop_heldout")


def smallest_gap(cell: CellModel, contact: ArmContact, scenario: Scenario, trajectory: str) -> dict:
    planner = Planner(cell, scenario)
    home = contact.distances(planner.start())
    best, frame, pair = np.inf, -1, -1
    for k, pose in enumerate(payload_poses(cell, trajectory)):
        d = contact.distances(planner.step(pose, DT).q)
        i = int(np.argmin(d))
        if d[i] < best:
            best, frame, pair = float(d[i]), k, i
    h = int(np.argmin(home))
    return {
        "cell": cell.config.name,
        "scenario": scenario,
        "trajectory": trajectory,
        "min_m": best,
        "frame": frame,
        "pair": contact.names[pair],
        "home_min_m": float(home[h]),
        "home_pair": contact.names[h],
    }


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--cells", nargs="+", default=sorted(f.stem for f in CELLS_DIR.glob("*.yaml")))
    p.add_argument("--trajectories", nargs="+", default=list(TRAJECTORIES))
    p.add_argument("--scenarios", nargs="+", default=list(SCENARIOS), choices=SCENARIOS)
    args = p.parse_args(argv)
    for name in args.cells:
        cell = CellModel.load(name)
        contact = ArmContact(cell)
        for scenario in args.scenarios:
            for trajectory in args.trajectories:
                t0 = time.perf_counter()
                row = smallest_gap(cell, contact, scenario, trajectory)
                row["wall_s"] = round(time.perf_counter() - t0, 1)
                print(json.dumps(row), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
