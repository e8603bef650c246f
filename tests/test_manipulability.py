"""m(q), the free-rotation step, and the rule that the step never lowers m."""

import numpy as np
import pinocchio as pin

from kinematics.manipulability import manipulability
from services.planner.core.ik import CellIK
from services.planner.core.manipulability import ManipulabilityStep, free_rotation_step
from services.planner.core.planner import Planner


def _local_jacobians(cell, q):
    data = cell.model.createData()
    pin.computeJointJacobians(cell.model, data, q)
    return np.array([pin.getFrameJacobian(cell.model, data, a.tool_frame, pin.LOCAL) for a in cell.arms])


def _step(cell, dt=0.01, theta=0.0):
    ik = CellIK(cell)
    return ManipulabilityStep(cell.model, ik.frames, ik.blocks, dt, theta, 1e-4, cell.lower, cell.upper)


def test_manipulability_matches_numpy_and_compiled(cell, rng, random_q):
    step = _step(cell)
    for _ in range(5):
        jac = _local_jacobians(cell, random_q(cell, rng))
        direct = np.array([np.sqrt(np.linalg.det(J @ J.T)) for J in jac])
        np.testing.assert_allclose(manipulability(jac), direct, rtol=1e-9)
        np.testing.assert_allclose(step.m_of(jac), direct, rtol=1e-9)


def test_manipulability_is_independent_of_the_reference_frame(cell, rng, random_q):
    q = random_q(cell, rng)
    data = cell.model.createData()
    pin.computeJointJacobians(cell.model, data, q)
    pin.updateFramePlacements(cell.model, data)
    for a in cell.arms:
        ms = [
            manipulability(pin.getFrameJacobian(cell.model, data, a.tool_frame, ref))
            for ref in (pin.LOCAL, pin.WORLD, pin.LOCAL_WORLD_ALIGNED)
        ]
        np.testing.assert_allclose(ms, ms[0], rtol=1e-9)


def test_free_rotation_step_is_a_pure_rotation_about_local_x(cell, rng, random_q):
    jac = _local_jacobians(cell, random_q(cell, rng))
    dq = free_rotation_step(jac, damping=1e-6)
    for J, d in zip(jac, dq):
        np.testing.assert_allclose(J @ d, [0, 0, 0, 1, 0, 0], atol=1e-6)
    # the compiled version agrees with the numpy one
    step = _step(cell, dt=1.0)
    step.damping = 1e-6
    _, dq_c = step.steps(jac, 1.0)
    np.testing.assert_allclose(dq_c, free_rotation_step(jac, 1e-6), atol=1e-8)


def test_step_never_lowers_m_and_respects_theta(cell, rng, random_q):
    for theta in (0.0, 1e-4):
        step = _step(cell, dt=0.01, theta=theta)
        for _ in range(10):
            q = random_q(cell, rng)
            res = step(q, _local_jacobians(cell, q))
            m_next = step.m_at(res.q_next)
            moved = res.choice != 0
            assert np.all(m_next[moved] > res.m[moved] + theta - 1e-12)
            np.testing.assert_allclose(m_next[~moved], res.m[~moved], rtol=1e-9)


def test_scenario_c_raises_m_at_rest_where_the_step_fires(cell):
    """Settling C at home (the paper's Fig. 3) never ends below B's m, arm by arm."""
    b = Planner(cell, "B", regularization="previous")
    b.start()
    c = Planner(cell, "C", regularization="previous", theta_m=0.0)
    c.start(settle_steps=200)
    m_b = b.step(cell.home).manipulability
    m_c = c.step(cell.home).manipulability
    assert np.all(m_c >= m_b - 1e-9)


def test_the_compiled_step_is_the_numpy_statement_to_the_bit(cell, rng, random_q):
    """``ManipulabilityStep.__call__`` (one compiled call) and ``reference`` (numpy): the same next guess, m, m at
    both candidates and choice, at random configurations, with thresholds that let none, some and all fire."""
    planner = Planner(cell, "C")
    step = planner.manip
    assert step.compiled
    fired = 0
    for _ in range(20):
        q = random_q(cell, rng)
        jac = planner.ik.tools.compute(q)[2]
        for theta in (0.0, 1e-4, 1e-3):
            step.theta_m = theta
            a, b = step(q, jac), step.reference(q, jac)
            for field in ("q_next", "m", "m_plus", "m_minus", "choice"):
                np.testing.assert_array_equal(getattr(a, field), getattr(b, field), err_msg=field)
            fired += int(np.count_nonzero(a.choice))
    assert fired > 0
