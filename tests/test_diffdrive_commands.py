"""Differential-drive bases in the service's command path: the heading planner bounds them (the limiter takes
every other joint, since limited joint by joint a base leaves its arc), the velocity guard checks them last; the
commands stay on arcs and within the bounds, and the bases on the planned path."""

import numpy as np
import pytest

from bench.common import payload_poses
from kinematics.cell_model import CellModel
from services.planner.core.heading import BaseBounds, HeadingPlanner
from services.planner.core.limiter import JointLimiter
from services.planner.core.planner import Planner
from services.planner.service import PlannerService, PlannerServiceConfig

DT = 1.0 / 144.0
V = np.array([1.5, 1.5, 2.0, 3.15])
A = np.array([1.5, 1.5, 3.0, 5.0])
J = np.array([30.0, 30.0, 60.0, 100.0])
# the heading planner plans with 0.9 of the acceleration bounds
ACCEL_SLACK = 1.0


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


def test_a_limiter_cutting_into_a_bases_step_joint_by_joint_moves_it_sideways():
    """Why the limiter does not take the bases: an arm joint's jump makes it cut into every joint's step."""
    n = 600
    targets = np.zeros((n, 4))
    targets[:, :3] = _base_targets(n)
    targets[200:, 3] += 1.0
    lim = JointLimiter(V, A, J)
    lim.reset(np.zeros(4))
    out = np.array([lim(q, DT).q for q in targets])
    assert _sideways(out[:, :3]).max() > 1e-6  # m per frame
    assert _sideways(targets[:, :3]).max() < 1e-12


@pytest.mark.parametrize(("factor", "jump", "catch_up"), [(1.0, 0.0, False), (1.0, 0.15, False), (0.6, 0.0, True)])
def test_the_services_commands_keep_the_bases_on_arcs_and_within_the_limits(factor, jump, catch_up):
    """square2m's first side, corner and part of the second through the service's limiter and guard: at the full
    velocity bounds, with the payload jumping 0.15 m sideways for a moment (a tracker's glitch: the limiter cuts
    into every arm joint's step), and at 0.6 of them (the heading planner then drives the bases at that) with a
    catch-up command between every other pair of targets, as the service sends while the arms lag (the bases
    drive on in it, ``Planner.advance_bases``, so the next target's step is no longer than the guard credits)."""
    cell = CellModel.load("ur5_trio_diffdrive")
    svc = PlannerService(PlannerServiceConfig(cell=cell.config.name, scenario="B", velocity_factor=factor), cell=cell)
    assert svc.limiter is not None
    step_ns = round(DT * 1e9)
    svc.settle(cell.rest_q, stamp_ns=0)
    qs, cut, ts = [svc.q_command.copy()], [], [0]
    d = cell.diff_drive_q
    for k, pose in enumerate(payload_poses(cell, "square2m", 2400)):
        if 600 <= k < 610:
            pose = pose.copy()
            pose.translation = pose.translation + [0.0, jump, 0.0]
        stamp = (k + 1) * step_ns
        if catch_up and k % 2:  # a command between the last target and this one, halfway
            svc.planner.advance_bases(svc._base_dt(stamp - step_ns // 2))
            q, _, g = svc.next_command(stamp - step_ns // 2)
            qs.append(q)
            cut.append(g.limited)
            ts.append(stamp - step_ns // 2)
        svc.planner.step(pose, DT, svc._base_dt(stamp))
        q, _, g = svc.next_command(stamp)
        qs.append(q)
        cut.append(g.limited)
        ts.append(stamp)
        np.testing.assert_array_equal(svc.limiter.q, q[cell.limited_q()])  # the limiter's state is the command
        if not g.limited:  # the bases as the heading planner drove them
            np.testing.assert_array_equal(q[d], svc.planner.q[d])
    qs = np.array(qs)
    v, acc, _ = cell.joint_limits()
    assert not any(cut)  # the bases' steps are what the guard credits
    dt = np.diff(ts) * 1e-9
    for a in cell.arms:
        b = qs[:, a.base_idx]
        assert (_sideways(b) / dt).max() <= 1e-6  # the bound, m/s
        rate = np.diff(b, axis=0) / dt[:, None]
        assert np.max(np.abs(rate) / (factor * v[a.base_idx])) <= 1.0 + 1e-9
        second = np.abs(np.diff(rate, axis=0)) / dt[1:, None] / acc[a.base_idx]  # a step changes its rate
        assert second.max() <= ACCEL_SLACK
        assert abs(b[-1, 2] - b[0, 2]) > 1.0  # they turned at the corner
        # and drive on along the second side, not beside it (a base cut short would: measured 4-5 cm offline)
        assert abs(b[-1, 0] - b[0, 0] - 2.0) < 0.01
    assert svc.limiter.limited_steps > 50


@pytest.mark.parametrize("scenario", ["B", "C", "D"])
def test_a_catch_up_command_solves_the_arms_where_the_bases_drove(scenario):
    """Between targets the live service drives the bases on (``Planner.advance_bases``); the arms are solved again
    for the last targets with the bases there, so the commanded tools stay on their handles. (Left as they were,
    the tools went where the bases took them: live, 0.3 m off their handles once the targets stopped.)"""
    cell = CellModel.load("ur5_trio_diffdrive")
    planner = Planner(cell, scenario)
    planner.start()
    d = cell.diff_drive_q
    moved, worst = 0.0, 0.0
    for k, pose in enumerate(payload_poses(cell, "square2m", 900)):
        out = planner.step(pose, DT, DT / 2)
        if k % 2:
            continue
        assert planner.q is not None
        before = planner.q.copy()
        planner.advance_bases(DT / 2)  # a catch-up command halfway to the next target
        moved = max(moved, float(np.abs(planner.q[d] - before[d]).max()))
        tools = cell.tool_poses(planner.q)
        err = max(np.linalg.norm(t.translation - h.translation) for t, h in zip(tools, out.targets))
        worst = max(worst, err - float(out.pos_err.max()))
    assert moved > 5e-4  # m (or rad) in one catch-up: the bases drive on
    assert worst < 1e-4  # m beyond the step's own residual
