"""Robots on mobile bases: base joints in the cell's q, their Jacobians, the differential drive's constraint,
their limits; and the fixed cells untouched."""

import numpy as np
import pinocchio as pin
import pytest
import yaml

from kinematics.cell_model import BASE_JOINTS, CellModel
from kinematics.command_check import CommandCheck
from schemas.cell import CellConfig, cell_path
from services.planner.core import manip_gradient
from services.planner.core.ik import CellIK
from services.planner.core.planner import Planner

MOBILE = ("ur5_trio_omni", "ur5_trio_diffdrive")


@pytest.fixture(scope="module", params=MOBILE)
def mobile(request) -> CellModel:
    return CellModel.load(request.param)


@pytest.fixture(scope="module")
def diff() -> CellModel:
    return CellModel.load("ur5_trio_diffdrive")


def _payload(x=0.0, y=0.0, yaw_deg=0.0, cell=None):
    rel = pin.SE3(pin.rpy.rpyToMatrix(0, 0, np.deg2rad(yaw_deg)), np.array([x, y, 0.0]))
    return cell.home * rel


def test_base_joints_lead_each_arm_and_start_where_the_fixed_cell_has_its_robots(mobile):
    fixed = CellModel.load("ur5_trio")
    for a in mobile.arms:
        assert a.joint_names[:3] == BASE_JOINTS and a.n_base == 3
        mb = a.mobile_base
        assert mb is not None
        np.testing.assert_allclose(a.velocity[:3], [mb.velocity[0], mb.velocity[0], mb.velocity[1]])
        np.testing.assert_allclose(a.acceleration[:3], [mb.acceleration[0], mb.acceleration[0], mb.acceleration[1]])
        np.testing.assert_allclose(a.jerk[:3], np.array(mb.acceleration)[[0, 0, 1]] / 0.05)
        np.testing.assert_allclose(a.rest_q[:2], a.base.xyz[:2])
    for p, f in zip(mobile.tool_poses(mobile.rest_q), fixed.tool_poses(fixed.rest_q)):
        np.testing.assert_allclose(p.homogeneous, f.homogeneous, atol=1e-7)  # rest pans given to 7 digits


def test_moving_a_base_moves_its_arm_rigidly(mobile):
    q = mobile.rest_q.copy()
    a = mobile.arms[0]
    before = mobile.tool_poses(q)[0]
    q[a.base_idx] += [0.4, -0.3, 0.5]
    after = mobile.tool_poses(q)[0]
    x0, y0, t0 = mobile.rest_q[a.base_idx]
    move = pin.SE3(pin.rpy.rpyToMatrix(0, 0, 0.5), np.zeros(3))
    # about the base's start point: translate there, turn, translate back, then move
    expected = (
        pin.SE3(np.eye(3), np.array([x0 + 0.4, y0 - 0.3, 0.0]))
        * move
        * pin.SE3(np.eye(3), -np.array([x0, y0, 0.0]))
        * before
    )
    np.testing.assert_allclose(after.homogeneous, expected.homogeneous, atol=1e-12)
    assert t0 == pytest.approx(a.rest_q[2])


def test_base_jacobian_columns_match_finite_differences(mobile, rng):
    ik = CellIK(mobile)
    q = mobile.rest_q + rng.normal(0, 0.2, mobile.nq)
    poses = mobile.tool_poses(mobile.rest_q + rng.normal(0, 0.1, mobile.nq))
    rot_T = np.array([p.rotation.T for p in poses])
    pos = np.array([p.translation for p in poses])
    ik.base_ref = mobile.rest_q + rng.normal(0, 0.05, mobile.nq)
    ev = ik.evaluate(q, rot_T, pos)
    eps = 1e-6
    for a in mobile.arms:
        for j in a.base_idx:
            dq = np.zeros(mobile.nq)
            dq[j] = eps
            ep, em = ik.evaluate(q + dq, rot_T, pos), ik.evaluate(q - dq, rot_T, pos)
            np.testing.assert_allclose(ev.jac[:, j], (ep.err.ravel() - em.err.ravel()) / (2 * eps), atol=1e-6)
    # log m over the whole block, base columns included (prismatic joints in the Lie-bracket formula)
    _, grad = manip_gradient.log_manipulability(ev.jac_local, ik.arm_start, ik.arm_stop)
    for j in (0, 1, 2, 3, 5):
        dq = np.zeros(mobile.nq)
        dq[j] = eps
        lp = manip_gradient.log_manipulability(ik.tools.compute(q + dq)[2], ik.arm_start, ik.arm_stop)[0]
        lm = manip_gradient.log_manipulability(ik.tools.compute(q - dq)[2], ik.arm_start, ik.arm_stop)[0]
        assert grad[j] == pytest.approx((lp[0] - lm[0]) / (2 * eps), rel=1e-5, abs=1e-7)


@pytest.mark.parametrize("free", [False, True])
def test_compiled_newton_system_matches_the_reference_with_base_terms(mobile, rng, free):
    ik = CellIK(mobile)
    ik.base_ref = mobile.rest_q + rng.normal(0, 0.02, mobile.nq)
    q = mobile.rest_q + rng.normal(0, 0.05, mobile.nq)
    poses = mobile.tool_poses(q + rng.normal(0, 0.01, mobile.nq))
    rot_T = np.array([p.rotation.T for p in poses])
    pos = np.array([p.translation for p in poses])
    ev = ik.evaluate(q, rot_T, pos)
    q_ref = ik.regularization_target(mobile.rest_q)
    cost, _, step = ik.newton(ev, q_ref, free)
    ik.objective_reference(ev, q_ref, free)
    np.testing.assert_allclose(cost, ev.cost, rtol=1e-10)
    np.testing.assert_allclose(step, np.linalg.solve(ev.hess, -ev.grad), rtol=1e-5, atol=1e-10)
    # the bases are held towards their last pose, never pulled back to where they started
    np.testing.assert_array_equal(q_ref[ik.base_q], ik.base_ref[ik.base_q])


def _run(cell, scenario, payloads):
    planner = Planner(cell, scenario)
    planner.start()
    qs, errs = [planner.q.copy()], []
    for p in payloads:
        out = planner.step(p)
        qs.append(out.q.copy())
        errs.append(out.pos_err)
        assert out.manipulability_arm is not None
        assert np.all(out.manipulability_arm <= out.manipulability + 1e-12)
    return planner, np.array(qs), np.array(errs)


def test_omni_bases_carry_the_payload_beyond_the_arms_reach():
    cell = CellModel.load("ur5_trio_omni")
    n = 700  # 1.4 m along x with a quarter turn, at 0.3 m/s and up to 64 deg/s
    s = 0.5 * (1 - np.cos(np.linspace(0, np.pi, n)))
    _, qs, errs = _run(cell, "B", [_payload(1.4 * k, 0.0, 90 * k, cell) for k in s])
    assert errs.max() < 1e-3
    for a in cell.arms:
        assert qs[-1, a.base_idx[0]] - qs[0, a.base_idx[0]] > 0.5  # every base went along
    assert np.all(qs >= cell.lower - 1e-12) and np.all(qs <= cell.upper + 1e-12)


def test_differential_drive_bases_never_move_sideways(diff):
    n = 500
    s = 0.5 * (1 - np.cos(np.linspace(0, np.pi, n)))
    _, qs, errs = _run(diff, "C", [_payload(1.0 * k, 0.0, 0.0, diff) for k in s])
    assert errs.max() < 1e-3
    for a in diff.arms:
        b = qs[:, a.base_idx]
        d = np.diff(b, axis=0)
        mid = 0.5 * (b[1:, 2] + b[:-1, 2])
        sideways = -np.sin(mid) * d[:, 0] + np.cos(mid) * d[:, 1]
        forward = np.cos(mid) * d[:, 0] + np.sin(mid) * d[:, 1]
        assert np.abs(sideways).max() < 1e-12
        assert np.abs(forward).sum() > 0.9  # it drove along (the heading planner follows the handle)
        assert np.all(np.abs(d) * 144 <= a.velocity[:3])  # within its velocity bounds


def test_base_limits_reach_the_command_check(mobile):
    check = CommandCheck(mobile, mobile.rest_q)
    a = mobile.arms[0]
    q = mobile.rest_q[a.q_idx].copy()
    q[0] += 0.9 * a.velocity[0] * check.max_step_s
    assert check(a.name, list(a.joint_names), q.tolist()).accepted
    q[0] += 2.0 * a.velocity[0] * check.max_step_s
    assert check(a.name, list(a.joint_names), q.tolist()).reason == "too_fast"
    far = mobile.rest_q[a.q_idx].copy()
    far[0] = a.upper[0] + 1.0
    assert check(a.name, list(a.joint_names), far.tolist()).reason == "outside_limits"
    v, acc, jerk = mobile.joint_limits()
    np.testing.assert_allclose(v[a.base_idx], a.velocity[:3])
    np.testing.assert_allclose(acc[a.base_idx], a.acceleration[:3])
    np.testing.assert_allclose(jerk[a.base_idx], a.jerk[:3])


def test_a_base_under_two_arms_is_one_block_of_the_ik_and_bad_bounds_are_refused():
    data = yaml.safe_load(cell_path("yumi_pair").read_text())
    data["robots"][0]["mobile_base"] = {"kind": "omni", "velocity": [1, 1], "acceleration": [1, 1], "weight": 1}
    cell = CellModel(CellConfig.model_validate(data))
    ik = CellIK(cell)
    # yumi_a: base + both arms one block of 3 + 7 + 7; yumi_b's arms apart, as in yumi_pair
    np.testing.assert_array_equal(ik.blocks.arm_block, [0, 0, 1, 2])
    assert (ik.block_start.tolist(), ik.block_stop.tolist()) == ([0, 17, 24], [17, 24, 31])
    assert [b.arms for b in cell.bases] == [(0, 1)] and cell.bases[0].q_idx.tolist() == [0, 1, 2]
    assert cell.arms[1].q_idx.tolist() == [0, 1, 2, *range(10, 17)]
    data = yaml.safe_load(cell_path("ur5_trio_omni").read_text())
    data["robots"][0]["mobile_base"]["velocity"] = [0.0, 1.0]
    with pytest.raises(ValueError, match="velocity must be finite and positive"):
        CellConfig.model_validate(data)


def test_on_arcs_drops_only_the_sideways_motion_and_keeps_within_its_bounds(rng):
    from kinematics.mobile_base import on_arcs

    prev = rng.normal(0, 1, (50, 3))
    new = prev + rng.normal(0, 0.05, (50, 3))
    arcs, dropped = on_arcs(prev, new)
    d = arcs - prev
    mid = prev[:, 2] + 0.5 * d[:, 2]
    np.testing.assert_allclose(np.cos(mid) * d[:, 1] - np.sin(mid) * d[:, 0], 0.0, atol=1e-15)
    np.testing.assert_allclose(arcs[:, 2], new[:, 2])  # the turn is kept
    again, none = on_arcs(prev, arcs)  # a step on its arc stays as it is
    np.testing.assert_allclose(again, arcs, atol=1e-15)
    assert none.max() < 1e-15 and dropped.max() > 1e-3
    bound = np.full((50, 3), 0.01)
    short, _ = on_arcs(prev, new, bound)
    assert np.all(np.abs(short - prev) <= bound + 1e-15)
    d = short - prev
    mid = prev[:, 2] + 0.5 * d[:, 2]
    np.testing.assert_allclose(np.cos(mid) * d[:, 1] - np.sin(mid) * d[:, 0], 0.0, atol=1e-15)


def test_drive_towards_follows_a_commanded_arc_drives_backwards_and_turns_on_the_spot_when_far_off_axis():
    from kinematics.mobile_base import drive_towards

    pose = np.array([1.0, 2.0, 0.3])
    for v, turn in ((0.002, 0.01), (-0.002, 0.01), (0.002, 0.0)):  # forwards, backwards, straight
        mid = pose[2] + 0.5 * turn
        goal = np.array([pose[0] + v * np.cos(mid), pose[1] + v * np.sin(mid), pose[2] + turn])
        np.testing.assert_allclose(drive_towards(pose, goal, 1.0, 1.0), goal, atol=1e-12)
        part = drive_towards(pose, goal, 1e-4, 1.0)  # shortened, still on the arc: reaches the goal from there
        assert np.hypot(*(part[:2] - pose[:2])) == pytest.approx(1e-4, rel=1e-3)
        np.testing.assert_allclose(drive_towards(part, goal, 1.0, 1.0), goal, atol=1e-12)
    # a goal to the left: a turn on the spot towards it (forwards or backwards), by at most max_turn
    beside = np.array([pose[0] - np.sin(pose[2] + 0.1), pose[1] + np.cos(pose[2] + 0.1), pose[2]])
    np.testing.assert_allclose(drive_towards(pose, beside, 1.0, 0.1), pose + [0.0, 0.0, -0.1], atol=1e-15)
    # at the goal's position: on the spot to its heading
    np.testing.assert_allclose(drive_towards(pose, pose + [0.0, 0.0, 0.05], 1.0, 1.0), pose + [0.0, 0.0, 0.05])
