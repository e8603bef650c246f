"""What the planner and pink runs share: the per-frame payload poses and how a timing series is summarised."""

from __future__ import annotations

import socket

import numpy as np
import pinocchio as pin

from kinematics.cell_model import CellModel
from kinematics.trajectory import load_trajectory

DT = 1.0 / 144.0  # the paper's frame rate, and the bundled trajectories' sample rate


def payload_poses(cell: CellModel, trajectory: str = "circle", frames: int | None = None) -> list[pin.SE3]:
    traj = load_trajectory(trajectory)
    home = cell.home
    positions, quats = traj.in_cell_frame(home.translation, pin.Quaternion(home.rotation).coeffs())
    poses = [pin.XYZQUATToSE3(np.r_[p, q]) for p, q in zip(positions, quats)]
    return poses if frames is None else poses[:frames]


def ms_stats(seconds: np.ndarray) -> dict:
    ms = np.asarray(seconds) * 1e3
    return {"p50": float(np.percentile(ms, 50)), "p99": float(np.percentile(ms, 99)), "mean": float(ms.mean())}


def error_stats(pos_err_m: np.ndarray, rot_err_rad: np.ndarray) -> dict:
    """Over every frame and arm. ``frames_over_1mm`` separates a few unreachable targets from a sloppy solver,
    which the mean alone cannot (the YuMi cell cannot hold the full pose over part of the circle)."""
    return {
        "pos_err_mm": {"mean": float(pos_err_m.mean() * 1e3), "max": float(pos_err_m.max() * 1e3)},
        "rot_err_deg": {"mean": float(np.rad2deg(rot_err_rad.mean())), "max": float(np.rad2deg(rot_err_rad.max()))},
        "frames_over_1mm": float(np.mean(pos_err_m.max(axis=1) > 1e-3)),
    }


def motion_stats(cell: CellModel, q: np.ndarray, m: np.ndarray) -> dict:
    """Mean and minimum m over frames and arms, and the jerk's p99 (backward differences at the frame rate, the
    norm of each arm's joint jerk, as the report's), of a pass's commanded configurations q (N, nq)."""
    jerk = np.concatenate([np.linalg.norm(np.diff(q[:, a.q_idx], 3, axis=0) / DT**3, axis=1) for a in cell.arms])
    return {
        "m_mean": float(m.mean()),
        "m_min": float(m.min()),
        "jerk_p99": float(np.percentile(jerk, 99)) if jerk.size else float("nan"),
    }


def free_port(kind: int = socket.SOCK_STREAM) -> int:
    """A port free on 127.0.0.1 right now (TCP by default; socket.SOCK_DGRAM for UDP)."""
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]
