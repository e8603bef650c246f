"""log m(q) and its analytic gradient per arm, from the tool frames' LOCAL Jacobians alone.

m = sqrt(det(J J^T)) and d log m / dq_j = tr((J J^T)^-1 J dJ/dq_j^T) = sum_i Y_i . dJ_i/dq_j with Y = (J J^T)^-1 J.
For a serial chain of revolute joints, the body (LOCAL) Jacobian's column i changes only with the joints after
it, by the Lie bracket dJ_i/dq_j = ad(J_i) J_j for i < j (Pinocchio's kinematic Hessian, ``getJointKinematicHessian``,
holds the same numbers; the tests compare both and central differences). With ad([v; w]) [v'; w'] =
[w x v' + v x w'; w x w'] the sum collapses to prefix sums over the chain:

    g_j = v_j . sum_{i<j} (y_i^v x w_i)  +  w_j . sum_{i<j} (y_i^v x v_i + y_i^w x w_i)

so the gradient costs one 6x6 factorisation and O(n) work per arm beyond the Jacobian itself. m is the same for
every frame fixed to the last link (a change of frame multiplies J by an adjoint, determinant 1), so the tool's
LOCAL Jacobian serves.
"""

from __future__ import annotations

import numba as nb
import numpy as np

from kinematics import numba_cache  # noqa: F401  (keys numba's cache by all kernel sources)

from . import kernels


@nb.njit(cache=True)
def log_m_and_grad(jac_local, arm_start, arm_stop, floor, logm_out, grad_out):
    """Per arm a: logm_out[a] = log sqrt(det(J J^T + floor I)), and its gradient over the arm's block s:e added
    to grad_out (which holds the gradient of sum_a log m_a once the caller zeroed it: arms sharing a mobile base
    add theirs on its joints). ``floor`` (>= 0) keeps both finite at a singularity; 0 is the exact log m. The
    block's columns outside the arm's chain are zero in its Jacobian and add nothing. The work arrays are
    allocated once for all arms (an allocation a few of them cost as much as an arm's arithmetic)."""
    n_max = 0
    for a in range(arm_start.shape[0]):
        n_max = max(n_max, arm_stop[a] - arm_start[a])
    M, L = np.empty((6, 6)), np.empty((6, 6))
    Y = np.empty((6, n_max))
    col, y = np.empty(6), np.empty(6)
    sv, sw = np.empty(3), np.empty(3)
    nz = np.empty(n_max, dtype=np.int64)
    for a in range(arm_start.shape[0]):
        s, e = arm_start[a], arm_stop[a]
        # the arm's columns of its block (a YuMi on a base: the base's and its own, not the other arm's, whose
        # zeros add nothing to J J^T, to Y or to the prefix sums: the same doubles over these alone)
        n = 0
        for c in range(s, e):
            for i in range(6):
                if jac_local[a, i, c] != 0.0:
                    nz[n] = c
                    n += 1
                    break
        for i in range(6):
            for j in range(i + 1):
                t = 0.0
                for k in range(n):
                    t += jac_local[a, i, nz[k]] * jac_local[a, j, nz[k]]
                M[i, j] = t
                M[j, i] = t
        for i in range(6):
            M[i, i] += floor
        L[:] = M
        # log det from the Cholesky factor; Y = M^-1 J column by column with the same factor
        col[:] = 0.0
        kernels._cholesky_solve(L, col, y)  # factorises L in place (rhs zero)
        logdet = 0.0
        for i in range(6):
            logdet += 2.0 * np.log(L[i, i])
        logm_out[a] = 0.5 * logdet
        for k in range(n):
            for i in range(6):
                col[i] = jac_local[a, i, nz[k]]
            kernels._solve_factored(L, col, y)
            for i in range(6):
                Y[i, k] = y[i]
        sv[:] = 0.0  # sum_{i<j} y_i^v x w_i
        sw[:] = 0.0  # sum_{i<j} y_i^v x v_i + y_i^w x w_i
        for k in range(n):
            c = nz[k]
            vx, vy, vz = jac_local[a, 0, c], jac_local[a, 1, c], jac_local[a, 2, c]
            wx, wy, wz = jac_local[a, 3, c], jac_local[a, 4, c], jac_local[a, 5, c]
            grad_out[c] += vx * sv[0] + vy * sv[1] + vz * sv[2] + wx * sw[0] + wy * sw[1] + wz * sw[2]
            ax, ay, az = Y[0, k], Y[1, k], Y[2, k]
            bx, by, bz = Y[3, k], Y[4, k], Y[5, k]
            sv[0] += ay * wz - az * wy
            sv[1] += az * wx - ax * wz
            sv[2] += ax * wy - ay * wx
            sw[0] += (ay * vz - az * vy) + (by * wz - bz * wy)
            sw[1] += (az * vx - ax * vz) + (bz * wx - bx * wz)
            sw[2] += (ax * vy - ay * vx) + (bx * wy - by * wx)


def log_manipulability(
    jac_local: np.ndarray, arm_start: np.ndarray, arm_stop: np.ndarray, floor: float = 0.0
) -> tuple[np.ndarray, np.ndarray]:
    """(log m per arm (A,), gradient of their sum (nq,)) for the stacked LOCAL Jacobians (A, 6, nq) of one
    configuration."""
    A = len(arm_start)
    logm, grad = np.empty(A), np.zeros(jac_local.shape[2])
    log_m_and_grad(jac_local, arm_start, arm_stop, floor, logm, grad)
    return logm, grad


def log_manipulability_and_own(
    jac_local: np.ndarray, arm_start: np.ndarray, arm_stop: np.ndarray, own_start: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``log_manipulability`` (floor 0) and m of each arm's own joints (``own_start[a]``: its first past its
    mobile base's; kernels.manipulability), in one compiled call: the same doubles."""
    A = len(arm_start)
    logm, grad, own = np.empty(A), np.zeros(jac_local.shape[2]), np.empty(A)
    _log_m_and_own(jac_local, arm_start, arm_stop, own_start, logm, grad, own)
    return logm, grad, own


@nb.njit(cache=True)
def _log_m_and_own(jac_local, arm_start, arm_stop, own_start, logm, grad, own):
    log_m_and_grad(jac_local, arm_start, arm_stop, 0.0, logm, grad)
    kernels.manipulability(jac_local, own_start, arm_stop, own)
