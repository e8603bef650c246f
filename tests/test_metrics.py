import numpy as np
import pinocchio as pin
import pytest

from analysis import metrics
from analysis.runs import _joint_order, kinematics_of
from kinematics.cell_model import CellModel
from services.planner.core.planner import Planner

# --- finite differences ----------------------------------------------------------------------------------


@pytest.mark.parametrize("order", [1, 2, 3])
def test_backward_derivative_of_sine_matches_analytic_at_the_lagged_time(order):
    # A backward difference of order n is a second-order estimate of the derivative at t_k - n h / 2.
    h = 1e-3
    t = np.arange(0.0, 2.0, h)
    d = metrics.backward_derivative(np.sin(t), t, order)
    lagged = t[order:] - order * h / 2
    exact = [np.cos, lambda x: -np.sin(x), lambda x: -np.cos(x)][order - 1](lagged)
    assert d.shape == (len(t) - order,)
    np.testing.assert_allclose(d, exact, atol=5 * h * h)
    # and within first order of the derivative at t_k itself
    at_k = [np.cos, lambda x: -np.sin(x), lambda x: -np.cos(x)][order - 1](t[order:])
    np.testing.assert_allclose(d, at_k, atol=order * h)


def test_backward_derivative_is_exact_for_a_cubic_on_a_uniform_grid():
    h = 1 / 144
    t = np.arange(200) * h
    q = t**3
    np.testing.assert_allclose(metrics.backward_derivative(q, t, 3), 6.0, rtol=1e-6)
    # (q_k - 2 q_{k-1} + q_{k-2}) / h^2 of t^3 is 6 t_k - 6 h
    np.testing.assert_allclose(metrics.backward_derivative(q, t, 2), 6 * t[2:] - 6 * h, atol=1e-7)


def test_backward_derivative_uses_each_step_of_non_uniform_stamps():
    rng = np.random.default_rng(3)
    t = np.cumsum(rng.uniform(0.004, 0.010, 300))
    q = np.stack([2.0 * t + 1.0, -0.5 * t], axis=1)
    np.testing.assert_allclose(metrics.backward_derivative(q, t, 1), [[2.0, -0.5]] * 299, atol=1e-9)
    np.testing.assert_allclose(metrics.backward_derivative(q, t, 2), 0.0, atol=1e-6)


def test_backward_derivative_rejects_stamps_that_do_not_increase():
    t = np.array([0.0, 0.01, 0.01, 0.03])
    with pytest.raises(ValueError, match="sample 2"):
        metrics.backward_derivative(np.zeros(4), t, 1)
    with pytest.raises(ValueError, match="order 3"):
        metrics.backward_derivative(np.zeros(3), t[:3] + [0, 0, 0.01], 3)


def test_derivative_norms_are_per_arm_euclidean_norms():
    h = 1e-3
    t = np.arange(0.0, 1.0, h)
    circle = np.stack([np.sin(t), np.cos(t)], axis=1)  # |d/dt| = 1 everywhere
    still = np.zeros((len(t), 3))
    ramp = np.stack([3 * t, 4 * t, 0 * t, 0 * t], axis=1)  # |d/dt| = 5
    v = metrics.derivative_norms([circle, still, ramp], t, 1)
    assert v.shape == (len(t) - 1, 3)
    np.testing.assert_allclose(v[:, 0], 1.0, atol=1e-6)
    np.testing.assert_allclose(v[:, 1], 0.0)
    np.testing.assert_allclose(v[:, 2], 5.0, rtol=1e-9)
    # per-arm stamps give the same answer when they agree
    np.testing.assert_allclose(metrics.derivative_norms([circle, still, ramp], np.stack([t] * 3, 1), 1), v)


# --- statistics ------------------------------------------------------------------------------------------


def test_statistics_pool_frames_and_arms_with_population_std():
    x = np.array([[1.0, 3.0], [5.0, 7.0]])
    assert metrics.mean_std(x) == {"mean": 4.0, "std": pytest.approx(np.sqrt(5.0))}
    assert metrics.mean_std_min(x)["min"] == 1.0
    ft = metrics.frame_time_stats_ms(np.arange(1, 101) * 1000.0)  # 1..100 ms
    assert ft["mean"] == pytest.approx(50.5)
    assert ft["p50"] == pytest.approx(50.5)
    assert ft["p99"] == pytest.approx(99.01)
    assert np.isnan(metrics.mean_std(np.empty(0))["mean"])


# --- position error and manipulability from the kinematics -------------------------------------------------


@pytest.fixture(scope="module")
def ur5_solution():
    cell = CellModel.load("ur5_trio")
    q = Planner(cell, "A").start()
    return cell, q


def _tool(cell, q):
    return kinematics_of(cell, [q[None, a.q_idx] for a in cell.arms])[0]


def test_position_error_is_zero_at_an_exact_ik_solution_and_the_offset_when_shifted(ur5_solution):
    cell, q = ur5_solution
    # targets placed where this q puts the tools: q solves them exactly
    targets = np.array([[p.translation for p in cell.tool_poses(q)]])
    assert metrics.position_error_mm(_tool(cell, q), targets).max() < 1e-9
    offset = np.array([0.003, -0.004, 0.0])  # 5 mm
    np.testing.assert_allclose(metrics.position_error_mm(_tool(cell, q), targets + offset), 5.0, rtol=1e-9)
    # one arm moved off the solution: only its error grows, by its own tool's displacement
    q2 = q.copy()
    q2[cell.arms[0].q_idx[0]] += 0.01
    err = metrics.position_error_mm(_tool(cell, q2), targets)
    moved = cell.tool_poses(q2)[0].translation
    assert err[0, 0] == pytest.approx(1000 * np.linalg.norm(moved - targets[0, 0]), rel=1e-9)
    assert err[0, 0] > 1.0 and err[0, 1:].max() < 1e-9


def test_position_error_of_the_planners_solution_equals_its_own_residual(ur5_solution):
    cell, _ = ur5_solution
    planner = Planner(cell, "B")
    planner.start()
    payload = cell.home * pin.SE3(np.eye(3), np.array([0.05, -0.03, 0.02]))
    out = planner.step(payload)
    targets = np.array([[t.translation for t in out.targets]])
    np.testing.assert_allclose(
        metrics.position_error_mm(_tool(cell, out.q), targets)[0], 1000 * out.pos_err, rtol=1e-6, atol=1e-9
    )


def test_a_mobile_cells_m_is_its_arms_own_and_with_its_base():
    cell, fixed = CellModel.load("ur5_trio_omni"), CellModel.load("ur5_trio")
    rng = np.random.default_rng(1)
    qs = np.tile(cell.rest_q, (4, 1))
    qs[:, 3:9] = fixed.rest_q[:6] + rng.normal(0, 0.3, (4, 6))
    _, m, m_with_base = kinematics_of(cell, [qs[:, a.q_idx] for a in cell.arms])
    _, m_fixed, _ = kinematics_of(fixed, [qs[:, a.q_idx[3:]] for a in cell.arms])
    np.testing.assert_allclose(m, m_fixed, rtol=1e-9)
    assert np.all(m_with_base > m)  # three more columns in J J^T


def test_manipulability_matches_a_direct_numpy_computation():
    cell = CellModel.load("yumi_pair")
    rng = np.random.default_rng(0)
    qs = rng.uniform(cell.lower, cell.upper, size=(5, cell.nq))
    _, m, m_with_base = kinematics_of(cell, [qs[:, a.q_idx] for a in cell.arms])
    np.testing.assert_array_equal(m, m_with_base)  # no mobile base: the same numbers
    data = cell.model.createData()
    for k, q in enumerate(qs):
        for i, arm in enumerate(cell.arms):
            J = pin.computeFrameJacobian(cell.model, data, q, arm.tool_frame, pin.LOCAL_WORLD_ALIGNED)[:, arm.q_idx]
            # product of singular values: independent of the sqrt(det(J J^T)) the code uses, and of the frame
            assert m[k, i] == pytest.approx(np.prod(np.linalg.svd(J, compute_uv=False)), rel=1e-9)
    J = rng.normal(size=(3, 4, 6, 7))
    direct = np.sqrt(np.linalg.det(np.einsum("...ij,...kj->...ik", J, J)))
    np.testing.assert_allclose(metrics.manipulability(J), direct, rtol=1e-12)


def test_commands_in_another_joint_order_are_reordered(ur5_solution):
    cell, _ = ur5_solution
    arm = cell.arms[1]
    names = list(reversed(arm.joint_names))
    order = _joint_order(names, arm, "x.mcap")
    assert [names[i] for i in order] == list(arm.joint_names)
    with pytest.raises(ValueError, match="lack joints"):
        _joint_order(names[1:], arm, "x.mcap")


def test_limit_use_says_how_far_a_command_went_past_a_position_limit():
    t = np.arange(5) / 144.0
    lim = (np.full(2, 10.0), np.full(2, 1e4), np.full(2, 1e7))
    bounds = (np.array([-1.0, -0.5]), np.array([1.0, 0.5]))
    inside = np.array([[0.0, 0.0], [0.5, -0.5], [1.0, 0.2], [0.9, 0.5], [0.0, 0.0]])
    assert metrics.limit_use([inside], t, [lim], [bounds])["position"] == 0.0
    past = inside.copy()
    past[2, 0], past[3, 1] = 1.03, -0.6  # 0.03 over the upper limit of joint 0, 0.1 under the lower of joint 1
    use = metrics.limit_use([inside, past], t, [lim, lim], [bounds, bounds])
    assert use["position"] == pytest.approx(0.1)
    assert "position" not in metrics.limit_use([inside], t, [lim])  # no bounds given, no check


def test_payload_deformation_is_zero_for_a_rigidly_moved_arrangement_and_the_bend_otherwise():
    rng = np.random.default_rng(2)
    targets = rng.normal(0, 0.3, (5, 3, 3))  # 5 frames, 3 arms
    rot = pin.exp3(np.array([0.3, -0.2, 0.5]))
    tools = targets @ rot.T + np.array([0.1, 0.0, -0.2])  # the payload lagging, turned and shifted as a whole
    assert np.max(metrics.payload_deformation_mm(tools, targets)) < 1e-9
    assert np.max(metrics.payload_drift_mm(tools, targets)) > 10.0  # the drift counts the turn, deformation not
    bent = tools.copy()
    bent[:, 0] += [0.0, 0.0, 0.01]  # one tool 10 mm off the rigid arrangement
    d = metrics.payload_deformation_mm(bent, targets)
    assert np.all(d > 2.0) and np.all(d <= 10.0 + 1e-9)  # the best fit spreads the bend over the arms
