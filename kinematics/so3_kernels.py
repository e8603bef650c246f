"""The IK's pose error and its Jacobian for all arms in one compiled call (numba).

Calling pinocchio's log3 and Jlog3 and slicing its Jacobians per arm from Python cost ~18 us an arm per IK
iteration on a 7-DOF arm, four times the kinematics themselves; here they are a few hundred flops. The maths is
pinocchio's: ``log3`` of a rotation and ``Jlog3``, the derivative of log3(R exp(d)) by d at d = 0 (the inverse
right Jacobian of SO(3)). The tests hold both equal to pinocchio's, near 0 and near pi too.
"""

from __future__ import annotations

import numba as nb
import numpy as np

from kinematics import numba_cache  # noqa: F401  (keys numba's cache by all kernel sources)

_SMALL = 1e-5  # below this angle the series are exact to rounding
_NEAR_PI = 1e-3  # within this of pi, sin(theta) is too small to divide by: the axis from the symmetric part


@nb.njit(cache=True)
def log3(R: np.ndarray, out: np.ndarray) -> None:
    tr = R[0, 0] + R[1, 1] + R[2, 2]
    c = min(1.0, max(-1.0, 0.5 * (tr - 1.0)))
    theta = np.arccos(c)
    vx, vy, vz = R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]
    if theta < _SMALL:
        f = 0.5 * (1.0 + theta * theta / 6.0)
        out[0], out[1], out[2] = f * vx, f * vy, f * vz
    elif theta < np.pi - _NEAR_PI:
        f = 0.5 * theta / np.sin(theta)
        out[0], out[1], out[2] = f * vx, f * vy, f * vz
    else:
        # R = I + (1 - c) a a^T + sin [a]x: the largest diagonal of the symmetric part gives a well-conditioned
        # axis component, the others follow from the off-diagonals, the antisymmetric part gives the sign
        d = 1.0 - c
        i = 0
        if R[1, 1] > R[i, i]:
            i = 1
        if R[2, 2] > R[i, i]:
            i = 2
        a = np.zeros(3)
        a[i] = np.sqrt(max(0.0, (R[i, i] - c) / d))
        for j in range(3):
            if j != i:
                a[j] = 0.5 * (R[i, j] + R[j, i]) / (d * a[i])
        v = (vx, vy, vz)
        if a[0] * v[0] + a[1] * v[1] + a[2] * v[2] < 0.0:
            a = -a
        n = np.sqrt(a[0] * a[0] + a[1] * a[1] + a[2] * a[2])
        for j in range(3):
            out[j] = theta * a[j] / n


@nb.njit(cache=True)
def jlog3(w: np.ndarray, out: np.ndarray) -> None:
    """I + [w]x / 2 + k [w]x^2, k = 1/theta^2 - (1 + cos theta) / (2 theta sin theta)."""
    t2 = w[0] * w[0] + w[1] * w[1] + w[2] * w[2]
    theta = np.sqrt(t2)
    k = 1.0 / 12.0 + t2 / 720.0 if theta < _SMALL else 1.0 / t2 - (1.0 + np.cos(theta)) / (2.0 * theta * np.sin(theta))
    W = np.array([[0.0, -w[2], w[1]], [w[2], 0.0, -w[0]], [-w[1], w[0], 0.0]])
    W2 = W @ W
    for i in range(3):
        for j in range(3):
            out[i, j] = 0.5 * W[i, j] + k * W2[i, j]
        out[i, i] += 1.0


@nb.njit(cache=True)
def pose_errors(
    rot: np.ndarray,
    pos: np.ndarray,
    jac_local: np.ndarray,
    rot_T: np.ndarray,
    pos_t: np.ndarray,
    err: np.ndarray,
    jac: np.ndarray,
    jinv: np.ndarray,
) -> None:
    """Per arm a (tool pose rot[a], pos[a]; its LOCAL Jacobian jac_local[a]; target rot_T[a] = R*^T, pos_t[a]):
    err[a] = [p - p*, log3(R*^T R)] and rows 6a..6a+5 of jac its derivative: the linear rows in world axes
    (R times the LOCAL linear rows), the angular ones Jlog3 times the LOCAL angular rows; Jlog3 itself into
    ``jinv[a]`` (the IK's residual curvature takes it again)."""
    nv = jac_local.shape[2]
    w = np.empty(3)
    for a in range(rot.shape[0]):
        Rerr = rot_T[a] @ rot[a]
        log3(Rerr, w)
        J = jinv[a]
        jlog3(w, J)
        for i in range(3):
            err[a, i] = pos[a, i] - pos_t[a, i]
            err[a, 3 + i] = w[i]
        r0 = 6 * a
        R = rot[a]
        for k in range(nv):
            l0, l1, l2 = jac_local[a, 0, k], jac_local[a, 1, k], jac_local[a, 2, k]
            w0, w1, w2 = jac_local[a, 3, k], jac_local[a, 4, k], jac_local[a, 5, k]
            for i in range(3):
                jac[r0 + i, k] = R[i, 0] * l0 + R[i, 1] * l1 + R[i, 2] * l2
                jac[r0 + 3 + i, k] = J[i, 0] * w0 + J[i, 1] * w1 + J[i, 2] * w2
