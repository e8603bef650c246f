"""How much mean m any choice of free angle could give, per (cell, trajectory): the bound on scenario D's m.

The oracle knows every frame's m at every free angle on a grid within the bound B and D share, and takes each
arm's best every frame, with no regard to smoothness: jumps from one bound to the other in a frame included. Per
grid angle phi the fully constrained IK holds each handle target turned by phi about its bar (``landscape.py``'s
measurement, along the trajectory), warm-started from the same angle's solution of the frame before; at the
start pose the angles are walked out from B's start solution, so every angle's solution is on B's branch.

``--bounds 45,60,90`` measures other bounds than the cell's (issue 9: is the bound what keeps D from 1.05 x B on
the UR5?): one grid out to the widest, and per bound the oracle, the best single angle per arm held for the whole
run (no jumps at all), where each arm's best angle lies (its range over the run, and how often it is at the
bound rather than inside it), and B run again under that bound (B's free angle shares it): the oracle against
B's m at the cell's bound and at the same bound.

    python -m analysis.d_oracle [--cells ur5_trio] [--trajectories circle,square,teleop,teleop_heldout]
                                [--bounds 45,90] [--step 5]
"""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from kinematics.cell_model import CellModel
from services.planner.core.ik import CellIK
from services.planner.core.planner import Planner

from .d_candidates import cell_with_bound, payload_poses

STEP_DEG = 5.0


@dataclass
class Grid:
    """m at each grid angle along a trajectory: ``m`` (N, K, A) over frames, angles [deg] (K,) and arms; B's
    own m (N, A); ``q`` (N, K, nq) the solutions, if kept (``keep_q``)."""

    angles_deg: np.ndarray
    m: np.ndarray
    m_b: np.ndarray
    q: np.ndarray | None = None


def grid(
    cell: CellModel, trajectory: str, step_deg: float = STEP_DEG, span_deg: float | None = None, keep_q: bool = False
) -> Grid:
    """Every frame's m at every free angle in +-``span_deg`` (default the cell's bound) on a ``step_deg`` grid."""
    span = cell.config.ik.free_angle_bound_deg if span_deg is None else span_deg
    if not 0.0 < span < 180.0:
        raise ValueError(f"the span must be in (0, 180) degrees (log3 is singular at 180), got {span}")
    angles_deg = np.arange(-span, span + 1e-9, step_deg)
    angles = np.deg2rad(angles_deg)
    ik = CellIK(cell)
    b = Planner(cell, "B")
    q_b = b.start()
    poses = payload_poses(cell, trajectory)
    turns = [pin.SE3(pin.rpy.rpyToMatrix(float(a), 0, 0), np.zeros(3)) for a in angles]
    qs: list[np.ndarray] = [q_b] * len(angles)
    targets = cell.handle_targets(poses[0])
    order = np.argsort(np.abs(angles), kind="stable")  # outwards from 0, each seeded by its inner neighbour's solution
    for n, k in enumerate(order):
        inner = [j for j in order[:n] if np.sign(angles[j]) in (0, np.sign(angles[k]))]
        seed = qs[inner[-1]] if inner else q_b
        qs[k] = ik.solve([t * turns[k] for t in targets], seed, seed, free=False, max_iterations=300).q
    m = np.empty((len(poses), len(angles), len(cell.arms)))
    m_b = np.empty((len(poses), len(cell.arms)))
    q_all = np.empty((len(poses), len(angles), cell.nq)) if keep_q else None
    for i, pose in enumerate(poses):
        targets = cell.handle_targets(pose)
        for k, turn in enumerate(turns):
            r = ik.solve([t * turn for t in targets], qs[k], qs[k], free=False)
            qs[k] = r.q
            m[i, k] = b.manip.m_of(r.evaluation.jac_local)
            if q_all is not None:
                q_all[i, k] = r.q
        m_b[i] = b.step(pose).manipulability
    return Grid(angles_deg, m, m_b, q_all)


def b_run(cell: CellModel, trajectory: str) -> tuple[np.ndarray, np.ndarray]:
    """Scenario B along the trajectory: m (N, A) and the free angle (N, A) [deg]."""
    b = Planner(cell, "B")
    b.start()
    out = [b.step(pose) for pose in payload_poses(cell, trajectory)]
    return np.array([o.manipulability for o in out]), np.rad2deg(np.array([o.free_angle for o in out]))


def at_bound(g: Grid, bound_deg: float, m_b_same: np.ndarray | None = None) -> dict:
    """The oracle within +-``bound_deg`` (which must lie on the grid), the best angle held all run, and where the
    per-frame best angles lie; ``m_b_same`` (N, A): B's m under this bound (default: the grid's B)."""
    inside = np.abs(g.angles_deg) <= bound_deg + 1e-9
    angles, m = g.angles_deg[inside], g.m[:, inside]
    b_mean = float(np.mean(g.m_b))
    b_same = b_mean if m_b_same is None else float(np.mean(m_b_same))
    best = m.max(axis=1)  # (N, A)
    arg = angles[m.argmax(axis=1)]  # (N, A) deg
    fixed = m.mean(axis=0)  # (K, A): each angle held all run
    at_edge = np.abs(arg) >= bound_deg - 1e-9
    arms = [
        {
            "best_deg_p5_p50_p95": [float(v) for v in np.percentile(arg[:, a], [5, 50, 95])],
            "best_at_bound_share": float(at_edge[:, a].mean()),
            "sides_changes": int(np.count_nonzero(np.diff(np.sign(arg[:, a])) != 0)),
            "fixed_best_deg": float(angles[int(np.argmax(fixed[:, a]))]),
            "fixed_best_m_mean": float(fixed[:, a].max()),
        }
        for a in range(m.shape[2])
    ]
    fixed_mean = float(np.mean([a["fixed_best_m_mean"] for a in arms]))
    return {
        "bound_deg": float(bound_deg),
        "oracle_m_mean": float(np.mean(best)),
        "B_m_mean": b_mean,
        "ratio": float(np.mean(best)) / b_mean,
        "fixed_ratio": fixed_mean / b_mean,
        "B_same_bound_m_mean": b_same,
        "ratio_same_bound": float(np.mean(best)) / b_same,
        "fixed_ratio_same_bound": fixed_mean / b_same,
        "oracle_m_min": float(best.min()),
        "B_m_min": float(g.m_b.min()),
        "arms": arms,
    }


def oracle(cell: CellModel, trajectory: str, step_deg: float = STEP_DEG, bound_deg: float | None = None) -> dict:
    """Mean over frames and arms of each arm's best m over the grid, and the same for B, on one trajectory."""
    bound = cell.config.ik.free_angle_bound_deg if bound_deg is None else bound_deg
    out = at_bound(grid(cell, trajectory, step_deg, bound), bound)
    out["step_deg"] = step_deg
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m analysis.d_oracle", description=__doc__.splitlines()[0])
    ap.add_argument("--cells", default="ur5_trio")
    ap.add_argument("--trajectories", default="circle,square,teleop,teleop_heldout")
    ap.add_argument("--bounds", default="", help="comma-separated bounds [deg] (default: the cell's)")
    ap.add_argument("--step", type=float, default=STEP_DEG, help="grid step [deg]")
    args = ap.parse_args(argv)
    if not (np.isfinite(args.step) and 0.0 < args.step <= 90.0):
        ap.error(f"--step must be in (0, 90] degrees, got {args.step}")
    out = {}
    for name in args.cells.split(","):
        cell = CellModel.load(name)
        try:
            bounds = [float(s) for s in args.bounds.split(",") if s.strip()] or [cell.config.ik.free_angle_bound_deg]
        except ValueError:
            ap.error(f"--bounds: comma-separated numbers, got {args.bounds!r}")
        for bd in bounds:
            if not (0.0 < bd < 180.0) or abs(bd / args.step - round(bd / args.step)) > 1e-9:
                ap.error(f"--bounds: each in (0, 180) and a multiple of --step, got {bd}")
        for traj in args.trajectories.split(","):
            g = grid(cell, traj, args.step, max(bounds))
            for bd in bounds:
                m_b, phi_b = g.m_b, None
                if bd != cell.config.ik.free_angle_bound_deg:
                    m_b, phi_b = b_run(cell_with_bound(name, bd), traj)
                out[f"{name}|{traj}|{bd:g}"] = r = at_bound(g, bd, m_b)
                r["step_deg"] = args.step
                if phi_b is not None:
                    r["B_same_bound_at_bound_share"] = float(np.mean(np.abs(phi_b) >= bd - 0.5))
                where = "; ".join(
                    f"{a['best_deg_p5_p50_p95'][0]:+.0f}/{a['best_deg_p5_p50_p95'][1]:+.0f}/"
                    f"{a['best_deg_p5_p50_p95'][2]:+.0f} ({100 * a['best_at_bound_share']:.0f} % at the bound, "
                    f"fixed {a['fixed_best_deg']:+.0f})"
                    for a in r["arms"]
                )
                print(
                    f"{name} {traj} +-{bd:g}: oracle {r['oracle_m_mean']:.4f}, B {r['B_m_mean']:.4f}, "
                    f"{r['ratio']:.3f} x B; best fixed angle {r['fixed_ratio']:.3f} x B; B under this bound "
                    f"{r['B_same_bound_m_mean']:.4f}: oracle {r['ratio_same_bound']:.3f} x, best fixed angle "
                    f"{r['fixed_ratio_same_bound']:.3f} x; per arm best angle p5/p50/p95 {where}",
                    flush=True,
                )
    print(json.dumps(out, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
