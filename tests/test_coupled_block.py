"""A YuMi on a mobile base: one IK block of 3 base + 7 + 7 joints holding both arms' residuals. The generic IK,
manipulability and scenario D tests run again on the coupled cell (they are imported here, where ``cell`` is
it), and the block's own behaviour is checked: its Jacobian, its free-rotation step, its limits, pybullet's
forward kinematics of a YuMi moved by its base, and both arms following one base."""

import numpy as np
import pinocchio as pin
import pytest

from kinematics.cell_model import CellModel
from schemas.cell import load_cell_file
from services.planner.core.ik import CellIK, FreeAngleTerms
from services.planner.core.manip_gradient import log_manipulability
from services.planner.core.planner import Planner
from services.simulator.world import World
from tests.test_ik import (  # noqa: F401  (collected again with this module's cell)
    test_compiled_newton_system_matches_numpy_reference,
    test_converges_to_residual_from_nearby_starts,
    test_error_jacobian_matches_finite_differences,
    test_free_angle_stays_within_its_bound,
    test_never_leaves_joint_limits,
    test_objective_gradient_matches_finite_differences,
    test_scenario_b_leaves_the_handle_axis_rotation_free,
)
from tests.test_manip_gradient import (  # noqa: F401
    test_gradient_matches_central_differences,
    test_log_m_is_the_log_of_m,
)
from tests.test_manipulability import (  # noqa: F401
    test_manipulability_matches_numpy_and_compiled,
    test_the_compiled_step_is_the_numpy_statement_to_the_bit,
)
from tests.test_scenario_d import (  # noqa: F401
    test_kernel_with_d_terms_matches_the_numpy_reference,
    test_no_terms_and_zero_terms_give_the_same_bits,
)

COUPLED = ("yumi_pair_omni", "yumi_pair_diffdrive")


@pytest.fixture(scope="module", params=COUPLED)
def cell(request) -> CellModel:
    return CellModel.load(request.param)


def _moved(cell: CellModel, q: np.ndarray) -> np.ndarray:
    """``q`` with every base away from its start: 0.4 m, -0.3 m and 0.6 rad."""
    q = q.copy()
    for b in cell.bases:
        q[b.q_idx] += [0.4, -0.3, 0.6]
    return q


def test_the_loader_accepts_the_cells_and_each_yumi_is_one_block(cell):
    assert load_cell_file(cell.config.name).name == cell.config.name
    ik = CellIK(cell)
    np.testing.assert_array_equal(ik.blocks.arm_block, [0, 0, 1, 1])
    assert (ik.block_start.tolist(), ik.block_stop.tolist()) == ([0, 17], [17, 34])
    for b in cell.bases:
        left, right = (cell.arms[i] for i in b.arms)
        np.testing.assert_array_equal(left.base_idx, b.q_idx)
        np.testing.assert_array_equal(right.base_idx, b.q_idx)
        assert not set(left.q_idx[3:]) & set(right.q_idx[3:])
    assert len(ik.base_q) == 6  # each base's joints once, its weight applied once
    weight = cell.bases[0].config.weight
    np.testing.assert_allclose(ik.w_reg[ik.base_q], cell.config.ik.w_reg * weight)


def test_an_arms_jacobian_is_zero_on_the_other_arms_joints_and_moving_the_base_moves_both(cell):
    ik = CellIK(cell)
    q = _moved(cell, cell.rest_q)
    _, _, jac = ik.tools.compute(q)
    for i, a in enumerate(cell.arms):
        other = np.setdiff1d(np.arange(cell.nq), a.q_idx)
        assert np.all(jac[i][:, other] == 0.0)
        assert np.abs(jac[i][:, a.base_idx]).max() > 0.1
    # both arms of a YuMi move rigidly with its base
    before, after = cell.tool_poses(cell.rest_q), cell.tool_poses(q)
    for b in cell.bases:
        x0, y0, _ = cell.rest_q[b.q_idx]
        move = pin.SE3(pin.rpy.rpyToMatrix(0, 0, 0.6), np.array([x0 + 0.4, y0 - 0.3, 0.0])) * pin.SE3(
            np.eye(3), -np.array([x0, y0, 0.0])
        )
        for i in b.arms:
            np.testing.assert_allclose(after[i].homogeneous, (move * before[i]).homogeneous, atol=1e-12)


def test_pybullet_puts_a_yumi_moved_by_its_base_where_pinocchio_does(cell, rng):
    with World(cell, gravity=False) as world:
        for _ in range(3):
            q = rng.uniform(np.maximum(cell.lower, -np.pi), np.minimum(cell.upper, np.pi))
            for b in cell.bases:
                q[b.q_idx] = cell.rest_q[b.q_idx] + rng.uniform(-1.0, 1.0, 3)
            world.reset(q)
            for a, ours in zip(cell.arms, cell.tool_poses(q)):
                theirs = world.tool_pose(a.name)
                assert np.linalg.norm(theirs.translation - ours.translation) < 1e-9
                assert np.linalg.norm(pin.log3(theirs.rotation.T @ ours.rotation)) < 1e-9
            np.testing.assert_allclose(world.q(), q, atol=1e-12)


def test_the_simulated_base_follows_either_arms_command_and_carries_both(cell):
    with World(cell, gravity=False) as world:
        b = cell.bases[0]
        left, right = (cell.arms[i] for i in b.arms)
        goal = cell.rest_q.copy()
        goal[b.q_idx] += [0.2, 0.0, 0.3]
        world.command(right.name, goal[right.q_idx])  # the right arm's command alone moves the base
        world.step(1500)
        q_left, q_right = world.joint_state(left.name)[0], world.joint_state(right.name)[0]
        np.testing.assert_array_equal(q_left[:3], q_right[:3])
        assert q_left[2] == pytest.approx(goal[b.q_idx[2]], abs=1e-9)
        q = world.q()
        for a, ours in zip(cell.arms, cell.tool_poses(q)):
            assert np.linalg.norm(world.tool_pose(a.name).translation - ours.translation) < 2e-3


def test_the_blocks_free_rotation_turns_one_tool_and_holds_the_other(cell, rng):
    planner = Planner(cell, "B")
    q = _moved(cell, planner.start())
    _, _, jac = planner.ik.tools.compute(q)
    planner.manip.damping = 1e-6
    m, dq = planner.manip.steps(jac, 1.0)
    for i, a in enumerate(cell.arms):
        for k in range(len(cell.arms)):
            want = [0, 0, 0, 1, 0, 0] if k == i else np.zeros(6)
            np.testing.assert_allclose(jac[k] @ dq[i], want, atol=1e-5)
        assert np.abs(dq[i][a.base_idx]).max() > 0  # the base helps
    direct = [np.sqrt(np.linalg.det(J @ J.T)) for J in jac]
    np.testing.assert_allclose(m, direct, rtol=1e-9)


def test_the_manipulability_step_never_lowers_a_blocks_m(cell, rng):
    """Judged by the arms' own m (their 7 joints' columns), summed over the block (whose gains here, 0.1 rad off
    the start, are ~1e-4: below the cell's theta_m, so smaller ones are tried)."""
    for theta in (0.0, 5e-5):
        planner = Planner(cell, "C", theta_m=theta)
        step, blocks = planner.manip, planner.blocks
        q0 = planner.start()
        fired = 0
        for _ in range(5):
            q = np.clip(q0 + rng.normal(0, 0.1, cell.nq), cell.lower, cell.upper)
            jac = planner.ik.tools.compute(q)[2]
            res = step(q, jac)
            m_next = blocks.sum(step.m_own(planner.ik.tools.compute(res.q_next)[2]))
            m_now = blocks.sum(step.m_own(jac))
            for b in range(blocks.n):
                arms = blocks.arms[blocks.arm_ptr[b] : blocks.arm_ptr[b + 1]]
                if not res.choice[arms].any():
                    assert m_next[b] == pytest.approx(m_now[b], rel=1e-9)
                    continue
                fired += 1
                # each chosen step gained over theta alone; added, they still raise the block's m
                assert m_next[b] > m_now[b]
        assert fired > 0


def test_the_step_is_judged_by_the_arms_own_m_not_with_the_base(cell):
    """At the settled start on yumi_pair_omni's circle the right arms rest on their -45 degree free-angle bound;
    their step off it raises m over arm + base by more than theta_m while the arm's own m falls: it is not taken
    (it was, on every frame, and the rest-regularised solve took it back)."""
    planner = Planner(cell, "C")
    q = planner.start()
    step, b = planner.manip, planner.blocks
    jac = planner.ik.tools.compute(q)[2]
    res = step(q, jac)
    m_base, dq = step.steps(jac, step.dt)
    own = step.m_own(jac)
    assert np.all(own < 0.1) and np.all(m_base > 0.5)  # the base's columns dominate m over arm + base
    raised_with_base = False
    for a in range(len(cell.arms)):
        for sign in (1.0, -1.0):
            q_s = np.clip(q + sign * dq[a], cell.lower, cell.upper)
            jac_s = planner.ik.tools.compute(q_s)[2]
            gain_base = b.sum(step.m_of(jac_s))[b.arm_block[a]] - b.sum(m_base)[b.arm_block[a]]
            gain_own = b.sum(step.m_own(jac_s))[b.arm_block[a]] - b.sum(own)[b.arm_block[a]]
            raised_with_base |= gain_base > step.theta_m and gain_own < step.theta_m
            if res.choice[a] == sign:
                assert gain_own > step.theta_m
    assert raised_with_base or cell.config.name != "yumi_pair_omni"


def test_log_m_gradient_of_a_shared_base_is_both_arms(cell, rng):
    ik = CellIK(cell)
    q = _moved(cell, cell.rest_q) + rng.normal(0, 0.1, cell.nq)
    jac = ik.tools.compute(q)[2]
    _, total = log_manipulability(jac, ik.arm_start, ik.arm_stop)
    per_arm = [log_manipulability(jac[i : i + 1], ik.arm_start[i : i + 1], ik.arm_stop[i : i + 1])[1] for i in range(4)]
    np.testing.assert_allclose(total, np.sum(per_arm, axis=0), rtol=1e-12, atol=1e-15)
    b = cell.bases[0]
    assert np.all(np.abs(per_arm[0][b.q_idx[2:]]) > 0) and np.all(np.abs(per_arm[1][b.q_idx[2:]]) > 0)


def test_a_non_finite_block_stays_put_and_the_other_converges(cell, rng):
    ik = CellIK(cell)
    q_star = Planner(cell, "B").start()
    targets = cell.handle_targets(cell.home)
    q0 = q_star + rng.normal(0, 0.05, q_star.shape)
    grad = np.zeros(cell.nq)
    grad[cell.arms[1].q_idx[-1]] = np.nan  # the right arm of yumi_a: its whole block has no step
    terms = FreeAngleTerms(np.zeros(4), np.zeros(4), w_m=1e-4, tangent=(q0.copy(), grad))
    r = ik.solve(targets, q0, q0, True, max_iterations=30, terms=terms)
    block = np.arange(ik.block_start[0], ik.block_stop[0])
    np.testing.assert_array_equal(r.q[block], ik.clip(q0)[block])
    assert r.pos_err[2:].max() < 1e-4


def test_c_on_the_omni_yumi_takes_no_step_it_would_undo_on_the_circle():
    """yumi_pair_omni's C on circle (its approach and the first part of the loop) takes B's solutions at B's
    Newton iterations: no step the rest-regularised solve would take back (it took 4.1 iterations a frame
    for them, against B's 0.95, with C's solutions B's to 4e-6 rad)."""
    from bench.common import DT, payload_poses

    cell = CellModel.load("yumi_pair_omni")
    poses = payload_poses(cell, "circle", 700)
    runs = {}
    for scenario in ("B", "C"):
        planner = Planner(cell, scenario)
        planner.start()
        outs = [planner.step(pose, DT) for pose in poses]
        runs[scenario] = outs
    assert not any(o.manip_choice.any() for o in runs["C"])
    q_b, q_c = (np.array([o.q for o in runs[s]]) for s in "BC")
    assert np.abs(q_c - q_b).max() < 1e-5
    it_b, it_c = (np.mean([o.iterations.max() for o in runs[s]]) for s in "BC")
    assert it_c <= it_b + 0.05 and it_c < 1.5
    assert max(o.pos_err.max() for o in runs["C"]) < 1e-4


def _carry(cell, scenario, length=1.2, yaw_deg=0.0, n=600):
    s = 0.5 * (1 - np.cos(np.linspace(0, np.pi, n)))
    planner = Planner(cell, scenario)
    planner.start()
    qs, errs = [planner.q.copy()], []
    for k in s:
        rel = pin.SE3(pin.rpy.rpyToMatrix(0, 0, np.deg2rad(yaw_deg * k)), np.array([length * k, 0.0, 0.0]))
        out = planner.step(cell.home * rel)
        qs.append(out.q.copy())
        errs.append(out.pos_err)
        assert np.all(out.manipulability_arm <= out.manipulability + 1e-12)
    qs = np.array(qs)
    assert np.all(qs >= cell.lower - 1e-12) and np.all(qs <= cell.upper + 1e-12)
    for b in cell.bases:
        assert np.hypot(*(qs[-1, b.q_idx[:2]] - qs[0, b.q_idx[:2]])) > 0.3  # every base went along
        d = np.abs(np.diff(qs[:, b.q_idx], axis=0)) * 144
        assert np.all(d <= cell.arms[b.arms[0]].velocity[:3] * (1 + 1e-9))
    return planner, qs, np.array(errs)


@pytest.mark.parametrize("scenario", ["A", "B", "C", "D"])
def test_both_arms_carry_the_payload_beyond_their_reach_on_one_omni_base(scenario):
    cell = CellModel.load("yumi_pair_omni")
    _, _, errs = _carry(cell, scenario, yaw_deg=90.0)  # 1.2 m along x with a quarter turn
    assert errs.max() < 1e-3


@pytest.mark.parametrize("scenario", ["B", "D"])
def test_a_differential_drive_yumi_never_moves_sideways(scenario):
    cell = CellModel.load("yumi_pair_diffdrive")
    _, qs, errs = _carry(cell, scenario)
    assert errs.max() < 5e-3
    for b in cell.bases:
        q = qs[:, b.q_idx]
        d = np.diff(q, axis=0)
        mid = 0.5 * (q[1:, 2] + q[:-1, 2])
        assert np.abs(np.cos(mid) * d[:, 1] - np.sin(mid) * d[:, 0]).max() < 1e-12


@pytest.mark.parametrize("scenario", ["B", "D"])
def test_a_differential_drive_yumi_holds_both_handles_through_a_quarter_turn(scenario):
    """The payload carried 1.2 m with a quarter turn its bases, heading along the carry, do not make: the arms
    take the whole +90 degrees of relative yaw. With the right arms' axis 6 at rest at -180 degrees (the cell file
    before) the right wrist started on its -229 degree limit and the arms lost the handles (B: 134 mm, D: 99 mm
    at worst); at rest at 0 it turns as far as it needs with room to spare."""
    cell = CellModel.load("yumi_pair_diffdrive")
    _, qs, errs = _carry(cell, scenario, yaw_deg=90.0)
    assert errs.max() < 1e-3  # every handle, every frame
    for b in cell.bases:
        right = cell.arms[b.arms[1]]
        j = right.q_idx[right.joint_names.index("yumi_joint_6_r")]
        assert np.all(np.minimum(qs[:, j] - cell.lower[j], cell.upper[j] - qs[:, j]) > 1.0)


def test_the_rerun_view_poses_each_link_by_the_arm_whose_chain_holds_it(cell):
    from analysis.view import _links_moved_by
    from kinematics.cell_model import joint_chain

    model = cell.model
    moved_by = _links_moved_by(cell)
    for a in cell.arms:
        chain = set(joint_chain(model, model.frames[a.tool_frame].parentJoint))
        for f in moved_by[a.name]:
            support = set(joint_chain(model, model.frames[f].parentJoint))
            assert support <= chain, (a.name, model.frames[f].name)
    right_links = [model.frames[f].name for f in moved_by["yumi_a_right"]]
    assert any("_r" in n for n in right_links) and not any("link_1_l" in n for n in right_links)


@pytest.mark.parametrize("free", [False, True])
def test_the_residual_curvature_makes_the_newton_hessian_the_objectives(free):
    """On a block of two arms (the omni YuMi's) the Newton model is Gauss-Newton's plus curvature.py's term, and
    the sum is the objective's Hessian: central differences of its gradient, near a solution (where the rest pose's
    pull leaves ~3e-5 of residual and Gauss-Newton alone is off by up to 5x in the tasks' null space) and far from
    one. The penalties are off (the free-angle bound's and the joint limits' are C1: no second derivative at
    their edges)."""
    from dataclasses import replace

    cell = CellModel.load("yumi_pair_omni")
    planner = Planner(cell, "B" if free else "A")
    q0 = planner.start()
    ik = planner.ik
    ik.params = replace(ik.params, w_lim=0.0)
    targets = cell.handle_targets(cell.home)
    rot_T = np.array([t.rotation.T for t in targets])
    pos_t = np.array([t.translation for t in targets])
    rng = np.random.default_rng(3)

    def grad(q):
        ev = ik.evaluate(q, rot_T, pos_t)
        ik.objective_reference(ev, cell.rest_q, free)
        return ev

    curved = ik._curved.copy()
    for noise in (0.0, 0.1):
        q = q0 + noise * rng.normal(size=cell.nq)
        ev = grad(q)
        with_term = ev.hess
        ik._curved[:] = False
        gauss_newton = grad(q).hess
        ik._curved[:] = curved
        term = ik.residual_curvature(ev, free).copy()  # the IK's own array, which the next evaluation overwrites
        h = 1e-6
        fd = np.empty_like(ev.hess)
        for j in range(cell.nq):
            dq = np.zeros(cell.nq)
            dq[j] = h
            fd[:, j] = (grad(q + dq).grad - grad(q - dq).grad) / (2 * h)
        assert np.abs(fd - gauss_newton).max() > 1e-2  # the term matters here
        # to the differences' truncation and rounding (measured 6e-7 near the solution)
        np.testing.assert_allclose(gauss_newton + term, fd, rtol=1e-5, atol=1e-5)
        if noise == 0.0:  # near the solution the sum is positive definite: the model is the objective's
            np.testing.assert_array_equal(with_term, gauss_newton + term)


def test_d_leaves_the_residual_curvature_out_of_a_held_bases_block_only():
    """The diff-drive YuMi's D solves with Gauss-Newton's Hessian on its held blocks (B and C keep the term); the
    omni YuMi's D keeps it."""
    diff, omni = CellModel.load("yumi_pair_diffdrive"), CellModel.load("yumi_pair_omni")
    b, d = Planner(diff, "B"), Planner(diff, "D")
    assert b.ik._curved.all() and Planner(diff, "C").ik._curved.all() and not d.ik._curved.any()
    assert Planner(omni, "D").ik._curved.all()
    q = b.start()  # at B's solution, where its Newton model takes the term
    d.ik.hold = b.ik.hold
    targets = diff.handle_targets(diff.home)
    rot_T, pos_t = np.array([t.rotation.T for t in targets]), np.array([t.translation for t in targets])
    evs = []
    for ik in (b.ik, d.ik):
        evs.append(ik.evaluate(q, rot_T, pos_t))
        ik.objective_reference(evs[-1], diff.rest_q, True)
    np.testing.assert_array_equal(evs[0].grad, evs[1].grad)
    assert np.abs(evs[0].hess - evs[1].hess).max() > 1e-3
