"""The IK's derivatives, convergence, limits, and what scenario B frees."""

import numpy as np
import pinocchio as pin
import pytest

from services.planner.core.ik import CellIK, IKParams
from services.planner.core.planner import Planner


def _targets_at(cell, q, rng, rot_noise=0.0):
    poses = cell.tool_poses(q)
    if rot_noise:
        poses = [p * pin.exp6(np.r_[0, 0, 0, rng.normal(0, rot_noise, 3)]) for p in poses]
    rot_T = np.array([p.rotation.T for p in poses])
    pos = np.array([p.translation for p in poses])
    return poses, rot_T, pos


def test_error_jacobian_matches_finite_differences(cell, rng, random_q):
    ik = CellIK(cell)
    for _ in range(3):
        q = random_q(cell, rng)
        _, rot_T, pos = _targets_at(cell, random_q(cell, rng), rng)
        # keep the rotation error well inside the log map's domain
        _, rot_T, pos = _targets_at(cell, q + rng.normal(0, 0.2, q.shape), rng)
        ev = ik.evaluate(q, rot_T, pos)
        eps = 1e-6
        fd = np.empty_like(ev.jac)
        for j in range(cell.nq):
            dq = np.zeros(cell.nq)
            dq[j] = eps
            ep = ik.evaluate(q + dq, rot_T, pos).err.ravel()
            em = ik.evaluate(q - dq, rot_T, pos).err.ravel()
            fd[:, j] = (ep - em) / (2 * eps)
        np.testing.assert_allclose(ev.jac, fd, atol=1e-6)


def _enters_a_zone(ik, ev, step, free):
    q_new = ev.q + step
    inside = (ev.q >= ik.lo_m) & (ev.q <= ik.hi_m)
    if np.any(inside & ((q_new > ik.hi_m) | (q_new < ik.lo_m))):
        return True
    if free:
        phi = ev.err[:, 3]
        dphi = ev.jac[3::6] @ step
        return bool(np.any((np.abs(phi) <= ik.params.free_bound) & (np.abs(phi + dphi) > ik.params.free_bound)))
    return False


@pytest.mark.parametrize("free", [False, True])
def test_compiled_newton_system_matches_numpy_reference(cell, rng, random_q, free):
    """Cost and gradient always; the step wherever it enters no penalty zone (there the kernel re-solves)."""
    checked_steps = 0
    # some joints in the limit band and the rest pose far; then no joint near a limit and small motions only
    for margin, bound, noise, far in ((-0.02, 0.2, 0.05, True), (0.3, 3.0, 0.01, False)):
        ik = CellIK(cell, IKParams.from_cell(cell, free_bound=bound))
        q = random_q(cell, rng, margin=margin)
        _, rot_T, pos = _targets_at(cell, q + rng.normal(0, noise, q.shape), rng)
        ev = ik.evaluate(q, rot_T, pos)
        q_ref = cell.rest_q if far else q
        cost, gnorm, step = ik.newton(ev, q_ref, free)
        ik.objective_reference(ev, q_ref, free)
        np.testing.assert_allclose(cost, ev.cost, rtol=1e-10)
        g = ev.grad
        np.testing.assert_allclose(
            gnorm, [np.linalg.norm(g[b:e]) for b, e in zip(ik.block_start, ik.block_stop)], rtol=1e-9
        )
        reference_step = np.linalg.solve(ev.hess, -g)
        if not _enters_a_zone(ik, ev, reference_step, free):
            np.testing.assert_allclose(step, reference_step, rtol=1e-6, atol=1e-9)
            checked_steps += 1
    assert checked_steps >= 1


def test_a_step_into_the_free_angle_bound_stops_near_it(cell):
    """From just inside the bound with the regulariser pulling outwards, the plain Newton step leaps far past
    the bound (its model cannot see the penalty); the kernel's step stops close to it."""
    planner = Planner(cell, "B", regularization="rest")
    planner.start()
    targets = cell.handle_targets(cell.home)
    ik = CellIK(cell, IKParams.from_cell(cell, free_bound=0.05))
    rot_T = np.array([t.rotation.T for t in targets])
    pos = np.array([t.translation for t in targets])
    # A free angle of 0.04 rad inside a 0.05 rad bound, pulled outwards by a rest pose turned 0.5 rad about the bar.
    q_in = ik.solve(
        [t * pin.SE3(pin.rpy.rpyToMatrix(0.04, 0, 0), np.zeros(3)) for t in targets],
        planner.q,
        planner.q,
        free=False,
        max_iterations=50,
    ).q
    q_far = ik.solve(
        [t * pin.SE3(pin.rpy.rpyToMatrix(0.5, 0, 0), np.zeros(3)) for t in targets],
        planner.q,
        planner.q,
        free=False,
        max_iterations=50,
    ).q
    ev = ik.evaluate(q_in, rot_T, pos)
    _, _, step = ik.newton(ev, q_far, True)
    ik.objective_reference(ev, q_far, True)
    plain = np.linalg.solve(ev.hess, -ev.grad)
    phi = ev.err[:, 3]
    assert np.all(np.abs(phi + ev.jac[3::6] @ plain) > 0.2)
    assert np.all(np.abs(phi + ev.jac[3::6] @ step) < 0.06)


@pytest.mark.parametrize("free", [False, True])
def test_objective_gradient_matches_finite_differences(cell, rng, random_q, free):
    ik = CellIK(cell, IKParams.from_cell(cell, free_bound=0.1))
    q = random_q(cell, rng, margin=-0.02)
    _, rot_T, pos = _targets_at(cell, q + rng.normal(0, 0.3, q.shape), rng)
    ev = ik.evaluate(q, rot_T, pos)
    ik.objective_reference(ev, cell.rest_q, free)
    eps = 1e-7
    fd = np.empty(cell.nq)
    for j in range(cell.nq):
        dq = np.zeros(cell.nq)
        dq[j] = eps
        cp = ik.evaluate(q + dq, rot_T, pos)
        cm = ik.evaluate(q - dq, rot_T, pos)
        ik.objective_reference(cp, cell.rest_q, free)
        ik.objective_reference(cm, cell.rest_q, free)
        fd[j] = (cp.cost.sum() - cm.cost.sum()) / (2 * eps)
    np.testing.assert_allclose(ev.grad, fd, rtol=1e-5, atol=1e-4)


@pytest.mark.parametrize("free", [False, True])
def test_converges_to_residual_from_nearby_starts(cell, rng, free):
    ik = CellIK(cell)
    planner = Planner(cell, "A")
    q_star = planner.start()
    targets = cell.handle_targets(cell.home)
    for _ in range(5):
        q0 = q_star + rng.normal(0, 0.05, q_star.shape)
        r = ik.solve(targets, q0, q_star, free, max_iterations=30)
        assert r.converged.all(), r.iterations
        assert r.pos_err.max() < 1e-5
        assert r.rot_err.max() < 1e-4


def test_never_leaves_joint_limits(cell, rng, random_q):
    ik = CellIK(cell)
    for _ in range(10):
        q_goal = rng.uniform(cell.lower, cell.upper)  # targets anywhere, limits included
        poses = cell.tool_poses(q_goal)
        q0 = rng.uniform(cell.lower, cell.upper)
        for free in (False, True):
            r = ik.solve(poses, q0, cell.rest_q, free)
            assert np.all(r.q >= cell.lower) and np.all(r.q <= cell.upper)


def test_scenario_b_leaves_the_handle_axis_rotation_free(cell):
    """Rotating every target about its own x (the handle bar) changes nothing for B, and moves A."""
    planner = Planner(cell, "B", regularization="previous")
    q_b = planner.start()
    targets = cell.handle_targets(cell.home)
    turned = [t * pin.SE3(pin.rpy.rpyToMatrix(0.3, 0, 0), np.zeros(3)) for t in targets]
    ik = planner.ik
    r_b = ik.solve(turned, q_b, q_b, free=True)
    # The gradient tolerance (1e-5) against the regulariser's curvature (2 w_reg) leaves up to ~5e-4 rad of
    # slack in directions the task does not see: "unchanged" means within that.
    np.testing.assert_allclose(r_b.q, q_b, atol=1e-3)
    assert r_b.pos_err.max() < 1e-5
    np.testing.assert_allclose(r_b.free_angle, ik.solve(targets, q_b, q_b, True).free_angle - 0.3, atol=1e-6)
    r_a = ik.solve(turned, q_b, q_b, free=False, max_iterations=50)
    assert np.abs(r_a.q - q_b).max() > 0.05
    assert r_a.rot_err.max() < 1e-4


def test_free_angle_stays_within_its_bound(cell):
    bound = np.deg2rad(cell.config.ik.free_angle_bound_deg)
    planner = Planner(cell, "B", regularization="rest")
    planner.start()
    targets = cell.handle_targets(cell.home)
    r = planner.ik.solve(targets, planner.q, cell.rest_q, True, max_iterations=200)
    assert np.all(np.abs(r.free_angle) < bound + 0.02)


def test_an_arm_whose_newton_system_is_not_finite_stays_put_and_the_others_converge(cell, rng):
    # D's log m term at a singular configuration (m = 0) has no finite gradient; a NaN step would reach the
    # kinematics, whose rotation kernel then raised (seen on D's twin after an upside-down payload target)
    from services.planner.core.ik import FreeAngleTerms

    ik = CellIK(cell)
    q_star = Planner(cell, "B").start()
    targets = cell.handle_targets(cell.home)
    q0 = q_star + rng.normal(0, 0.05, q_star.shape)
    grad = np.zeros(cell.nq)
    stuck = cell.arms[1].q_idx
    grad[stuck] = np.nan
    A = len(cell.arms)
    terms = FreeAngleTerms(np.zeros(A), np.zeros(A), w_m=1e-4, tangent=(q0.copy(), grad))
    r = ik.solve(targets, q0, q0, True, max_iterations=30, terms=terms)
    assert np.all(np.isfinite(r.q))
    np.testing.assert_array_equal(r.q[stuck], ik.clip(q0)[stuck])
    others = [i for i in range(A) if i != 1]
    assert r.pos_err[others].max() < 1e-4
