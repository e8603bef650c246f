"""Differential-drive bases through the command limiter and the velocity guard: the commands stay on arcs and
within the bounds, and the limiter plans on from what was commanded (its state is the command)."""

import numpy as np
import pytest

from bench.common import payload_poses
from kinematics.cell_model import CellModel
from services.planner.core.heading import BaseBounds, HeadingPlanner
from services.planner.core.limiter import JointLimiter
from services.planner.service import PlannerService, PlannerServiceConfig

DT = 1.0 / 144.0
V = np.array([1.5, 1.5, 2.0, 3.15])
A = np.array([1.5, 1.5, 3.0, 5.0])
J = np.array([30.0, 30.0, 60.0, 100.0])
# backward differences of commands that follow one jerk-limited trajectory stay within its bounds; put on arcs
# frame by frame they may exceed the acceleration bound by the projection's own change (measured below)
ACCEL_SLACK = 1.05


def _sideways(b: np.ndarray) -> np.ndarray:
    d = np.diff(b, axis=0)
    mid = b[:-1, 2] + 0.5 * d[:, 2]
    return np.abs(np.cos(mid) * d[:, 1] - np.sin(mid) * d[:, 0])


def _use(x: np.ndarray, order: int, bound: np.ndarray, dt: float = DT) -> float:
    return float(np.max(np.abs(np.diff(x, order, axis=0)) / dt**order / bound))


def _base_targets(n: int) -> np.ndarray:
    """A base driven by the heading planner along a path that turns (its handle along x, then y)."""
    hp = HeadingPlanner(np.zeros((1, 2)), BaseBounds(*(np.array([x]) for x in (1.5, 2.0, 1.5, 3.0, 30.0, 60.0))))
    hp.reset(np.zeros((1, 3)))
    t = np.arange(n) * DT
    ref = np.column_stack([np.minimum(0.4 * t, 1.0), np.maximum(0.0, 0.4 * (t - 3.0))])
    return np.array([hp.step(r[None], DT)[0] for r in ref])


def test_the_limiter_keeps_a_differential_drive_base_on_its_arcs_and_its_state_on_the_command():
    n = 1500
    targets = np.zeros((n, 4))
    targets[:, :3] = _base_targets(n)
    targets[:, 3] = 0.3 * np.sin(np.arange(n) * DT)
    targets[400:, 3] += 1.0  # the arm joint jumps: the limiter cuts into every joint's step (synchronised)
    targets[900:, 0] += 0.1  # and the base target jumps sideways (it drives along y by then)
    lim = JointLimiter(V, A, J, arcs=np.array([[0, 1, 2]]))
    lim.reset(np.zeros(4))
    out = [lim.q.copy()]
    for q in targets:
        step = lim(q, DT)
        np.testing.assert_array_equal(lim.q, step.q)  # the state it plans on from is what it commanded
        c, s = np.cos(lim.q[2]), np.sin(lim.q[2])
        assert abs(c * lim.v[1] - s * lim.v[0]) < 1e-12  # and so is the state's velocity: along the heading
        out.append(step.q)
    out = np.array(out)
    assert lim.limited_steps > 100  # the jumps were limited
    assert _sideways(out[:, :3]).max() < 1e-12
    assert _use(out, 1, V) <= 1.0 + 1e-9
    assert _use(out, 2, A) <= ACCEL_SLACK
    # the arm joint caught up with its jump (within the velocity loop's lag of a moving target)
    assert abs(out[-1, 3] - targets[-1, 3]) < 0.02


def test_without_arcs_the_same_limiter_would_move_the_base_sideways():
    n = 600
    targets = np.zeros((n, 4))
    targets[:, :3] = _base_targets(n)
    targets[200:, 3] += 1.0
    lim = JointLimiter(V, A, J)
    lim.reset(np.zeros(4))
    out = np.array([lim(q, DT).q for q in targets])
    assert _sideways(out[:, :3]).max() > 1e-6


@pytest.mark.parametrize(("factor", "jump"), [(1.0, 0.0), (1.0, 0.15), (0.6, 0.0)])
def test_the_services_commands_keep_the_bases_on_arcs_and_within_the_limits(factor, jump):
    """square2m's first side and corner through the service's limiter and guard: as planned (1.0), with the
    payload jumping 0.15 m sideways for a moment (a tracker's glitch: the limiter cuts into every joint's step),
    and at 0.6 of the velocity bounds (slower than the heading planner's bases: the limiter and the guard cut)."""
    cell = CellModel.load("ur5_trio_diffdrive")
    svc = PlannerService(PlannerServiceConfig(cell=cell.config.name, scenario="B", velocity_factor=factor), cell=cell)
    assert svc.limiter is not None
    step_ns = round(DT * 1e9)
    svc.settle(cell.rest_q, stamp_ns=0)
    qs, cut = [svc.q_command.copy()], []
    for k, pose in enumerate(payload_poses(cell, "square2m", 2400)):
        if 600 <= k < 610:
            pose = pose.copy()
            pose.translation = pose.translation + [0.0, jump, 0.0]
        svc.planner.step(pose, DT)
        q, _, g = svc.next_command((k + 1) * step_ns)
        qs.append(q)
        cut.append(g.limited)
        np.testing.assert_array_equal(svc.limiter.q, q[svc._guard_idx])  # it plans on from the command
    qs = np.array(qs)
    v, acc, _ = cell.joint_limits()
    # the guard's cut stops the arms where it cut (the limiter then starts again at rest): no acceleration bound
    # holds across it, by design; every other frame's does
    free = ~(np.convolve(np.r_[False, cut], np.ones(3), "same") > 0)[1:-1]
    for a in cell.arms:
        b = qs[:, a.base_idx]
        assert (_sideways(b) / DT).max() <= 1e-6  # the bound, m/s
        assert _use(b, 1, factor * v[a.base_idx]) <= 1.0 + 1e-9
        second = np.abs(np.diff(b, 2, axis=0)) / DT**2 / acc[a.base_idx]
        assert second[free].max() <= ACCEL_SLACK
        assert abs(b[-1, 2] - b[0, 2]) > 1.0  # they turned at the corner
    assert svc.limiter.limited_steps > 50
