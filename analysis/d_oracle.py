"""How much mean m any choice of free angle could give, per (cell, trajectory): the bound on scenario D's m.

The oracle knows every frame's m at every free angle on a grid within the bound B and D share, and takes each
arm's best every frame, with no regard to smoothness: jumps from one bound to the other in a frame included. Per
grid angle phi the fully constrained IK holds each handle target turned by phi about its bar (``landscape.py``'s
measurement, along the trajectory), warm-started from the same angle's solution of the frame before; at the
start pose the angles are walked out from B's start solution, so every angle's solution is on B's branch.

    python -m analysis.d_oracle [--cells ur5_trio] [--trajectories circle,square,teleop,teleop_heldout]
"""

from __future__ import annotations

import argparse
import json
import sys

import numpy as np
import pinocchio as pin

from kinematics.cell_model import CellModel
from services.planner.core.ik import CellIK
from services.planner.core.planner import Planner

from .d_candidates import payload_poses

STEP_DEG = 5.0


def oracle(cell: CellModel, trajectory: str, step_deg: float = STEP_DEG) -> dict:
    """Mean over frames and arms of each arm's best m over the grid, and the same for B, on one trajectory."""
    bound = cell.config.ik.free_angle_bound_deg
    angles = np.deg2rad(np.arange(-bound, bound + 1e-9, step_deg))
    ik = CellIK(cell)
    b = Planner(cell, "B")
    q_b = b.start()
    poses = payload_poses(cell, trajectory)
    turns = [pin.SE3(pin.rpy.rpyToMatrix(float(a), 0, 0), np.zeros(3)) for a in angles]
    qs: list[np.ndarray] = [q_b] * len(angles)
    targets = cell.handle_targets(poses[0])
    order = np.argsort(np.abs(angles))  # outwards from 0, each angle seeded by its inner neighbour's solution
    for k in order:
        inner = [j for j in order[: list(order).index(k)] if np.sign(angles[j]) in (0, np.sign(angles[k]))]
        seed = qs[inner[-1]] if inner else q_b
        qs[k] = ik.solve([t * turns[k] for t in targets], seed, seed, free=False, max_iterations=300).q
    best, m_b = [], []
    for pose in poses:
        targets = cell.handle_targets(pose)
        m = np.empty((len(angles), len(cell.arms)))
        for k, turn in enumerate(turns):
            r = ik.solve([t * turn for t in targets], qs[k], qs[k], free=False)
            qs[k] = r.q
            m[k] = b.manip.m_of(r.evaluation.jac_local)
        best.append(m.max(axis=0))
        m_b.append(b.step(pose).manipulability)
    oracle_mean, b_mean = float(np.mean(best)), float(np.mean(m_b))
    return {"oracle_m_mean": oracle_mean, "B_m_mean": b_mean, "ratio": oracle_mean / b_mean, "step_deg": step_deg}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m analysis.d_oracle", description=__doc__.splitlines()[0])
    ap.add_argument("--cells", default="ur5_trio")
    ap.add_argument("--trajectories", default="circle,square,teleop,teleop_heldout")
    args = ap.parse_args(argv)
    out = {}
    for name in args.cells.split(","):
        cell = CellModel.load(name)
        for traj in args.trajectories.split(","):
            out[f"{name}|{traj}"] = r = oracle(cell, traj)
            print(
                f"{name} {traj}: oracle {r['oracle_m_mean']:.4f}, B {r['B_m_mean']:.4f}, {r['ratio']:.3f} x B",
                flush=True,
            )
    print(json.dumps(out, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
