"""log m(q) and its analytic gradient (scenario D's objective term) against central differences and against
Pinocchio's kinematic Hessians."""

import numpy as np
import pinocchio as pin

from kinematics.manipulability import manipulability
from services.planner.core.ik import CellIK
from services.planner.core.manip_gradient import log_manipulability


def _log_m(ik, q):
    return log_manipulability(ik.tools.compute(q)[2], ik.arm_start, ik.arm_stop)


def test_log_m_is_the_log_of_m(cell, rng, random_q):
    ik = CellIK(cell)
    for _ in range(3):
        q = random_q(cell, rng)
        jac = ik.tools.compute(q)[2]
        logm, _ = log_manipulability(jac, ik.arm_start, ik.arm_stop)
        m = np.array([manipulability(jac[i][:, a.q_idx]) for i, a in enumerate(cell.arms)])
        np.testing.assert_allclose(np.exp(logm), m, rtol=1e-10)


def test_gradient_matches_central_differences(cell, rng, random_q):
    ik = CellIK(cell)
    h = 1e-5
    for _ in range(3):
        q = random_q(cell, rng)
        _, grad = _log_m(ik, q)
        fd = np.empty(cell.nq)
        for j in range(cell.nq):
            dq = np.zeros(cell.nq)
            dq[j] = h
            fd[j] = (_log_m(ik, q + dq)[0].sum() - _log_m(ik, q - dq)[0].sum()) / (2 * h)  # of sum_a log m_a
        np.testing.assert_allclose(grad, fd, rtol=1e-6, atol=1e-6)


def _hessian(model, data, joint) -> np.ndarray:
    """Pinocchio's LOCAL kinematic Hessian as H[:, i, k] = dJ[:, i] / dq_k. The Python binding (pin 4.1) hands
    Eigen's column-major tensor over as a C-ordered array of the same shape; of the two readings of its buffer,
    the right one is the one with the body Jacobian's structure: column i moves only with the joints after i, and
    with no joint outside the chain."""
    raw = np.asarray(pin.getJointKinematicHessian(model, data, joint, pin.LOCAL))
    support = [model.joints[j].idx_v for j in model.supports[joint][1:]]
    for H in (raw, raw.reshape(-1).reshape(raw.shape, order="F")):
        sub = H[:, support][:, :, support]
        before = all(np.allclose(sub[:, i, : i + 1], 0.0) for i in range(len(support)))
        if before and not np.allclose(sub, 0.0) and np.allclose(np.delete(H, support, axis=2)[:, support], 0.0):
            return H
    raise AssertionError("neither reading of the kinematic Hessian has the body Jacobian's structure")


def test_gradient_matches_pinocchio_kinematic_hessians(cell, rng, random_q):
    """d log m / dq_j = tr((J J^T)^-1 J dJ/dq_j^T) with dJ/dq from Pinocchio's own kinematic Hessian of each
    arm's last joint (m is the same for every frame on the last link)."""
    ik = CellIK(cell)
    model, data = cell.model, cell.model.createData()
    q = random_q(cell, rng)
    pin.computeJointJacobians(model, data, q)
    pin.computeJointKinematicHessians(model, data, q)
    _, grad = _log_m(ik, q)
    for a in cell.arms:
        joint = model.frames[a.tool_frame].parentJoint
        J = pin.getJointJacobian(model, data, joint, pin.LOCAL)[:, a.q_idx]
        H = _hessian(model, data, joint)
        Y = np.linalg.solve(J @ J.T, J)
        expected = [np.sum(Y * H[:, a.q_idx, j]) for j in a.q_idx]
        np.testing.assert_allclose(grad[a.q_idx], expected, rtol=1e-8, atol=1e-10)


def test_floor_keeps_a_singular_arm_finite(cell):
    ik = CellIK(cell)
    q = cell.rest_q.copy()
    for a in cell.arms:
        q[a.q_idx] = 0.0  # every UR5 and YuMi arm is singular stretched out / with aligned axes
    logm, grad = log_manipulability(ik.tools.compute(q)[2], ik.arm_start, ik.arm_stop, 1e-6)
    assert np.all(np.isfinite(logm)) and np.all(np.isfinite(grad))
