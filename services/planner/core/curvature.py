"""The term Gauss-Newton drops, for the IK's coupled blocks: w_err * sum_i r_i * Hessian(r_i), in one compiled call.

The IK's Hessian is Gauss-Newton's, 2 w_err J^T J plus the regulariser's 2 w_reg and the barriers'. On one arm that
is enough: its 6 (UR5) or 7 (YuMi) joints leave at most one direction the task does not see. A YuMi on a mobile
base is one block of 3 + 7 + 7 joints and two arms' residuals (kinematics/blocks.py), which leave 5-7 directions
the tasks do not see, curved in the model only by 2 w_reg = 0.02; the rest pose's pull leaves ~3e-5 of residual,
and the term r * Hessian(r) times 2 w_err is as large as that: along those directions the true curvature is
0.004-0.028 where the model says 0.02. Newton's steps were up to 5 times too short or 1.8 times too long there:
yumi_pair_omni's B crawled through 4-5 iterations a frame and C ran to its 10 on every frame, each step 0.8 of the
last.

Second derivatives of the pose error, for joints j <= k of one arm's chain (j upstream; q's order is the chains'):
- position (world): d2p/dq_j dq_k = w_j x dp/dq_k, with w_j joint j's axis (zero for a prismatic joint), so
  r_p . d2p = (R^T r_p) . (omega_j x v_k) in the tool frame's LOCAL Jacobian (omega, v);
- rotation, e = log3(R*^T R), de/dq_k = Jr^-1(e) omega_k (omega in the tool frame; Jr^-1 is jlog3): a joint k
  downstream of j turns omega_j (d omega_j / dq_k = omega_j x omega_k), an upstream one does not, and Jr^-1
  varies with e: d2e/dq_k dq_j = D Jr^-1(e)[de/dq_k] omega_j + Jr^-1(e) (omega_j x omega_k), with
  Jr^-1(e) = I + [e]x / 2 + beta(theta) [e]x^2 and D Jr^-1(e)[u] = [u]x / 2 + (beta'/theta) (e . u) [e]x^2
  + beta ([u]x [e]x + [e]x [u]x). In the free mode (B, C, D) the residual is e's y and z: e's x (the free angle,
  up to the bound) is not small, so this is kept exact in e, not its small-angle limit.
The tests hold the Hessian with this term to central differences of the gradient.
"""

from __future__ import annotations

import numba as nb
import numpy as np

from kinematics import numba_cache  # noqa: F401  (keys numba's cache by all kernel sources)

_SERIES = 1e-2  # rad: below this beta and beta'/theta from their series (exact to ~1e-14 there)


@nb.njit(cache=True)
def _cross(a0, a1, a2, b0, b1, b2):
    return a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0


@nb.njit(cache=True)
def _beta(theta):
    """beta(theta) = 1/theta^2 - (1 + cos theta) / (2 theta sin theta) and beta'(theta) / theta."""
    t2 = theta * theta
    if theta < _SERIES:
        return 1.0 / 12.0 + t2 / 720.0 + t2 * t2 / 30240.0, 1.0 / 360.0 + t2 / 7560.0
    half = 0.5 * theta
    cot = np.cos(half) / np.sin(half)
    csc2 = 1.0 / (np.sin(half) * np.sin(half))
    beta = 1.0 / t2 - cot / (2.0 * theta)
    dbeta = -2.0 / (t2 * theta) + csc2 / (4.0 * theta) + cot / (2.0 * t2)
    return beta, dbeta / theta


@nb.njit(cache=True)
def residual_curvature(
    err, jac, jac_local, rot, jinv, free, w_err, block_start, block_stop, arm_ptr, block_arms, curved, held, out
):
    """``out``'s (nq, nq) entries of every block b with ``curved[b]``: 2 w_err sum over the block's arms and their
    residual rows (the free mode drops each arm's row 3, as the objective does) of r * d2r / dq dq. Entries of
    other blocks are left as they are. A ``held`` joint's row and column stay zero: the Newton system gives it a
    unit row and column whatever its curvature (a differential-drive base the heading planner drives: 3 of each
    arm's 10 columns, whose pairs were half of this term's work). ``jinv`` (A, 3, 3): each arm's Jr^-1(e), as the
    pose errors computed it (so3_kernels.pose_errors)."""
    e = np.empty(3)
    n_max = 0
    for b in range(block_start.shape[0]):
        n_max = max(n_max, block_stop[b] - block_start[b])
    cols = np.empty(n_max, dtype=np.int64)
    W = np.empty((n_max, 3))  # omega (tool frame), per column of the arm
    V = np.empty((n_max, 3))  # v (tool frame)
    U = np.empty((n_max, 3))  # de / dq
    Y = np.empty((n_max, 3))  # [e]x omega
    Z = np.empty((n_max, 3))  # [e]x^2 omega
    for b in range(block_start.shape[0]):
        if not curved[b]:
            continue
        s0, s1 = block_start[b], block_stop[b]
        for j in range(s0, s1):
            for k in range(s0, s1):
                out[j, k] = 0.0
        for ia in range(arm_ptr[b], arm_ptr[b + 1]):
            a = block_arms[ia]
            r0 = 6 * a
            R = rot[a]
            # the position residual in the tool frame
            p0 = R[0, 0] * err[a, 0] + R[1, 0] * err[a, 1] + R[2, 0] * err[a, 2]
            p1 = R[0, 1] * err[a, 0] + R[1, 1] * err[a, 1] + R[2, 1] * err[a, 2]
            p2 = R[0, 2] * err[a, 0] + R[1, 2] * err[a, 1] + R[2, 2] * err[a, 2]
            e[0], e[1], e[2] = err[a, 3], err[a, 4], err[a, 5]
            t0 = 0.0 if free else e[0]  # the rotation residual: the free mode has no row 3
            t1, t2 = e[1], e[2]
            Jinv = jinv[a]
            # rho = Jr^-1(e)^T r_rot
            h0 = Jinv[0, 0] * t0 + Jinv[1, 0] * t1 + Jinv[2, 0] * t2
            h1 = Jinv[0, 1] * t0 + Jinv[1, 1] * t1 + Jinv[2, 1] * t2
            h2 = Jinv[0, 2] * t0 + Jinv[1, 2] * t1 + Jinv[2, 2] * t2
            theta = np.sqrt(e[0] * e[0] + e[1] * e[1] + e[2] * e[2])
            beta, gamma = _beta(theta)
            m = 0  # the arm's columns (its chain's joints), in q's order, which is the chain's
            for k in range(s0, s1):
                if held[k]:
                    continue
                nz = False
                for i in range(6):
                    if jac_local[a, i, k] != 0.0:
                        nz = True
                if not nz:
                    continue
                cols[m] = k
                for i in range(3):
                    V[m, i] = jac_local[a, i, k]
                    W[m, i] = jac_local[a, 3 + i, k]
                    U[m, i] = jac[r0 + 3 + i, k]
                Y[m, 0], Y[m, 1], Y[m, 2] = _cross(e[0], e[1], e[2], W[m, 0], W[m, 1], W[m, 2])
                Z[m, 0], Z[m, 1], Z[m, 2] = _cross(e[0], e[1], e[2], Y[m, 0], Y[m, 1], Y[m, 2])
                m += 1
            scale = 2.0 * w_err
            for kk in range(m):  # k downstream of (or at) j
                k = cols[kk]
                u0, u1, u2 = U[kk, 0], U[kk, 1], U[kk, 2]
                eu = gamma * (e[0] * u0 + e[1] * u1 + e[2] * u2)
                for jj in range(kk + 1):
                    j = cols[jj]
                    wj0, wj1, wj2 = W[jj, 0], W[jj, 1], W[jj, 2]
                    # position: r_p . (omega_j x v_k)
                    c0, c1, c2 = _cross(wj0, wj1, wj2, V[kk, 0], V[kk, 1], V[kk, 2])
                    val = p0 * c0 + p1 * c1 + p2 * c2
                    # rotation: r . D Jr^-1(e)[u] omega_j + rho . (omega_j x omega_k), u = de/dq_k
                    x0, x1, x2 = _cross(u0, u1, u2, wj0, wj1, wj2)  # [u]x omega_j
                    m0, m1, m2 = _cross(u0, u1, u2, Y[jj, 0], Y[jj, 1], Y[jj, 2])  # [u]x [e]x omega_j
                    n0, n1, n2 = _cross(e[0], e[1], e[2], x0, x1, x2)  # [e]x [u]x omega_j
                    val += 0.5 * (t0 * x0 + t1 * x1 + t2 * x2)
                    val += eu * (t0 * Z[jj, 0] + t1 * Z[jj, 1] + t2 * Z[jj, 2])
                    val += beta * (t0 * (m0 + n0) + t1 * (m1 + n1) + t2 * (m2 + n2))
                    c0, c1, c2 = _cross(wj0, wj1, wj2, W[kk, 0], W[kk, 1], W[kk, 2])
                    val += h0 * c0 + h1 * c1 + h2 * c2
                    val *= scale
                    out[k, j] += val
                    if j != k:
                        out[j, k] += val
