"""pink (pin-pink, daqp) as the peer, timed on the same cell model and per-frame handle targets as our planner.

Its two set-ups are analysis/pink_peer.py's: ``A`` (scenario A's costs: one FrameTask per tool frame with equal
position and orientation costs and a PostureTask to the rest pose with cost sqrt(w_reg / w_err); configuration
limits only, as our solver has joint-limit barriers but no velocity limit) and ``manipulability`` (the peer of our
scenario D: ManipulabilityTask and LowAccelerationTask, the free angle left free within our bound). On a mobile
cell, ``run_pink_omni``: the OmniwheelTask peer (analysis/omni_peer.py: scenario A's costs, the bases' velocity
bounds, every wheel rolling), which ``bench/mobile.py`` times beside our scenarios.
"""

from __future__ import annotations

import time

import numpy as np
import pinocchio as pin

from analysis.omni_peer import OmniPeer, PinkOmniPlanner
from analysis.pink_peer import SOLVER, PinkPeer
from kinematics.cell_model import CellModel
from kinematics.manipulability import manipulability
from services.planner.core.ik import CellIK

from .common import DT, error_stats, motion_stats, ms_stats


def _pass(cell: CellModel, q0: np.ndarray, poses: list[pin.SE3], solves: int, setup: str) -> tuple[dict, int]:
    peer = PinkPeer(cell, q0, setup)
    n, A = len(poses), len(cell.arms)
    times, pos_err, rot_err = np.empty(n), np.empty((n, A)), np.empty((n, A))
    q, m = np.empty((n, cell.nq)), np.empty((n, A))
    tools = CellIK(cell).tools
    for k, pose in enumerate(poses):
        t0 = time.perf_counter()
        peer.step(pose, solves)
        times[k] = time.perf_counter() - t0
        pos_err[k], rot_err[k] = peer.errors()
        q[k] = peer.configuration.q
        jac = tools.compute(q[k])[2]
        m[k] = [manipulability(jac[i][:, a.q_idx]) for i, a in enumerate(cell.arms)]
    return {"time": times, "pos_err": pos_err, "rot_err": rot_err, "q": q, "m": m}, peer.failures


def run_pink(cell: CellModel, q0: np.ndarray, poses: list[pin.SE3], solves: int, mode: str, setup: str = "A") -> dict:
    """Time per frame covers the targets, ``solves`` QP solves and integrations (forward kinematics and
    Jacobians included, as in our step); the error, m and the commanded q are read after the frame, outside the
    timer. ``setup``: pink's scenario A costs, or ``manipulability`` (its ManipulabilityTask and
    LowAccelerationTask, the peer of our D; analysis/pink_peer.py), timed with pink's own task code."""
    _pass(cell, q0, poses, solves, setup)
    r, failures = _pass(cell, q0, poses, solves, setup)
    return {
        **ms_stats(r["time"]),
        "frames": len(poses),
        **error_stats(r["pos_err"], r["rot_err"]),
        **motion_stats(cell, r["q"], r["m"]),
        "mode": mode,
        "setup": setup,
        "solves_per_frame": solves,
        "failures": failures,
        "solver": SOLVER,
        "dt": DT,
    }


def run_pink_omni(cell: CellModel, poses: list[pin.SE3]) -> dict:
    """pink's OmniwheelTask peer (analysis/omni_peer.py) on a mobile cell, one QP solve a frame, from where it
    settles at home. Time per frame as ``run_pink``'s (targets, the solve, the integration); after the frame,
    outside the timer: the errors, m of each arm alone and with its base, the wheels' speeds and how far pink's
    solution is off its OmniwheelTasks (|J v| of their rows, every 10th frame)."""
    start = PinkOmniPlanner(cell).start()
    _omni_pass(cell, start, poses)
    return _omni_pass(cell, start, poses)


def _omni_pass(cell: CellModel, start: np.ndarray, poses: list[pin.SE3]) -> dict:
    peer = OmniPeer(cell, start)
    n, A = len(poses), len(cell.arms)
    times, pos_err, rot_err = np.empty(n), np.empty((n, A)), np.empty((n, A))
    q, m, m_base = np.empty((n, cell.nq)), np.empty((n, A)), np.empty((n, A))
    wheel_speed, rolling = 0.0, 0.0
    tools = CellIK(cell).tools
    wheel_v = np.array([w.v_idx for w in peer.wheeled.wheels], dtype=int)
    for k, pose in enumerate(poses):
        t0 = time.perf_counter()
        peer.step(pose)
        times[k] = time.perf_counter() - t0
        pos_err[k], rot_err[k], _ = peer.errors()
        q[k] = peer.wheeled.cell_q(peer.configuration.q)
        jac = tools.compute(q[k])[2]
        m[k] = [manipulability(jac[i][:, a.q_idx[a.n_base :]]) for i, a in enumerate(cell.arms)]
        m_base[k] = [manipulability(jac[i][:, a.q_idx]) for i, a in enumerate(cell.arms)]
        wheel_speed = max(wheel_speed, float(np.max(np.abs(peer.velocity[wheel_v]))))
        if k % 10 == 0:
            rolling = max(rolling, peer.rolling_residual())
    base_rate = [np.abs(np.diff(q[:, a.base_idx], axis=0)) / DT / a.velocity[: a.n_base] for a in cell.arms]
    return {
        **ms_stats(times),
        "frames": n,
        **error_stats(pos_err, rot_err),
        **motion_stats(cell, q, m_base),  # m over arm + base, as our run_planner's (StepOutput.manipulability)
        "m_arm_mean": float(m.mean()),
        "base_velocity_use_max": float(max(np.max(r) for r in base_rate)) if n > 1 else float("nan"),
        "wheel_speed_max_rad_s": wheel_speed,
        "rolling_residual_max_m_s": rolling,
        "failures": peer.failures,
        "solver": SOLVER,
        "solves_per_frame": 1,
    }
