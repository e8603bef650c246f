"""Our planner over a trajectory: one warm-up pass, then a measured pass, both from the settled home pose."""

from __future__ import annotations

import time

import numpy as np
import pinocchio as pin

from kinematics.cell_model import CellModel
from schemas.messages import Scenario
from services.planner.core.planner import Planner

from .common import DT, error_stats, motion_stats, ms_stats


def _pass(planner: Planner, poses: list[pin.SE3]) -> dict:
    n, A = len(poses), len(planner.cell.arms)
    frame, wall = np.empty(n), np.empty(n)
    iters, pos_err, rot_err = np.empty((n, A)), np.empty((n, A)), np.empty((n, A))
    q, m = np.empty((n, planner.cell.nq)), np.empty((n, A))
    planner.start()  # the trajectory ends away from home: every pass starts from the same state
    for k, pose in enumerate(poses):
        t0 = time.perf_counter()
        out = planner.step(pose, DT)
        wall[k] = time.perf_counter() - t0
        frame[k] = out.frame_time_s
        iters[k], pos_err[k], rot_err[k] = out.iterations, out.pos_err, out.rot_err
        q[k], m[k] = out.q, out.manipulability
    return {"frame": frame, "wall": wall, "iters": iters, "pos_err": pos_err, "rot_err": rot_err, "q": q, "m": m}


def run_planner(cell: CellModel, scenario: Scenario, poses: list[pin.SE3]) -> dict:
    planner = Planner(cell, scenario)
    _pass(planner, poses)
    r = _pass(planner, poses)
    err = error_stats(r["pos_err"], r["rot_err"])
    return {
        **ms_stats(r["frame"]),
        "frames": len(poses),
        # The arms are solved as one batched system, so a frame costs as many Newton solves as its
        # slowest arm takes; the per-arm mean is kept beside it.
        "iterations_mean": float(r["iters"].max(axis=1).mean()),
        "iterations_arm_mean": float(r["iters"].mean()),
        "pos_err_mm_mean": err["pos_err_mm"]["mean"],
        "pos_err_mm_max": err["pos_err_mm"]["max"],
        "rot_err_deg_mean": err["rot_err_deg"]["mean"],  # B and C: the constrained directions only
        "frames_over_1mm": err["frames_over_1mm"],
        **motion_stats(cell, r["q"], r["m"]),
        "wall_ms": ms_stats(r["wall"]),
    }


def start_configuration(cell: CellModel) -> np.ndarray:
    """Scenario A's settled home pose, so pink starts where our A does."""
    return Planner(cell, "A").start()
