"""Pinocchio's ``computeJointJacobians`` for a chain of single-axis joints, compiled (numba), bit for bit.

An IK evaluation from Python paid more for entering pinocchio (the pass itself, then ``data.oMi[j].homogeneous``
per arm) than for the kinematics; compiled here, the whole Newton loop runs without leaving native code (ik_loop).
The arithmetic is pinocchio 4's, operation for operation, so every placement and Jacobian entry is the same double
(the tests hold them equal on random configurations of every cell; the IK's results must not move by a bit):

- a revolute joint about axis k: ``liMi = jointPlacement * M(q)`` through ``TransformRevolute::se3Action``: the
  two columns the rotation mixes are ``cos * col + sin * col``, the third their cross product in the order
  Eigen's ``cross`` takes (``col0 x col1`` for x, ``col1 x col2`` for y, ``col2 x col0`` for z); its translation is
  the placement's. A prismatic joint along k: the placement, its translation plus ``R.col(k) * q``.
- ``oMi = oMi[parent] * liMi``: Eigen's 3x3 products as its assignment loop runs them on SSE2 (the wheel's
  target, no FMA): rows 0-1 of each column as one packet, ``(a0 b0 + a1 b1) + a2 b2``, row 2 by its unrolled
  reduction, ``a0 b0 + (a1 b1 + a2 b2)``; the same for ``p + R p_l``.
- the Jacobian column ``oMi.act(S)``: revolute ``[p x R.col(k), R.col(k)]``, prismatic ``[R.col(k), 0]``.

sin and cos are the C library's, as pinocchio's ``sincos`` is. Joint types other than these (a free flyer, a
spherical or an unaligned axis) are not compiled: ``JointTables.of`` says None, and the caller keeps pinocchio.
"""

from __future__ import annotations

from dataclasses import dataclass

import numba as nb
import numpy as np
import pinocchio as pin

from kinematics import numba_cache  # noqa: F401  (keys numba's cache by all kernel sources)

# joint kinds: revolute about x, y, z; prismatic along x, y, z
_KINDS = {
    "JointModelRX": 0,
    "JointModelRY": 1,
    "JointModelRZ": 2,
    "JointModelPX": 3,
    "JointModelPY": 4,
    "JointModelPZ": 5,
}


@dataclass(frozen=True, eq=False)
class JointTables:
    """The model's joints as arrays (index 0 the universe): parent joint, kind, index in q, fixed placement."""

    parent: np.ndarray  # (nj,) int64
    kind: np.ndarray  # (nj,) int64, -1 for the universe
    idx_q: np.ndarray  # (nj,) int64
    rot: np.ndarray  # (nj, 3, 3) jointPlacements' rotations
    trans: np.ndarray  # (nj, 3)

    @classmethod
    def of(cls, model: pin.Model) -> JointTables | None:
        """The tables, or None if some joint is of a type not compiled here (the caller keeps pinocchio)."""
        n = model.njoints
        kinds = [-1]
        for i in range(1, n):
            k = _KINDS.get(model.joints[i].shortname())
            if k is None or model.joints[i].nq != 1 or model.joints[i].nv != 1:
                return None
            kinds.append(k)
        return cls(
            np.array(model.parents, dtype=np.int64),
            np.array(kinds, dtype=np.int64),
            np.array([0] + [model.joints[i].idx_q for i in range(1, n)], dtype=np.int64),
            np.ascontiguousarray([model.jointPlacements[i].rotation for i in range(n)], dtype=float),
            np.ascontiguousarray([model.jointPlacements[i].translation for i in range(n)], dtype=float),
        )


@nb.njit(cache=True)
def joint_jacobians(
    q: np.ndarray,
    parent: np.ndarray,
    kind: np.ndarray,
    idx_q: np.ndarray,
    P_rot: np.ndarray,
    P_trans: np.ndarray,
    o_rot: np.ndarray,
    o_trans: np.ndarray,
    J: np.ndarray,
) -> None:
    """oMi of every joint (o_rot (nj, 3, 3), o_trans (nj, 3); entry 0 untouched) and the world Jacobian J (6, nv)
    at q, as pinocchio's computeJointJacobians (module docstring)."""
    Rl = np.empty((3, 3))
    for i in range(1, parent.shape[0]):
        k = kind[i]
        x = q[idx_q[i]]
        M = P_rot[i]
        pl0, pl1, pl2 = P_trans[i, 0], P_trans[i, 1], P_trans[i, 2]
        if k < 3:
            s = np.sin(x)
            c = np.cos(x)
            if k == 0:
                for r in range(3):
                    Rl[r, 0] = M[r, 0]
                    Rl[r, 1] = c * M[r, 1] + s * M[r, 2]
                Rl[0, 2] = Rl[1, 0] * Rl[2, 1] - Rl[2, 0] * Rl[1, 1]
                Rl[1, 2] = Rl[2, 0] * Rl[0, 1] - Rl[0, 0] * Rl[2, 1]
                Rl[2, 2] = Rl[0, 0] * Rl[1, 1] - Rl[1, 0] * Rl[0, 1]
            elif k == 1:
                for r in range(3):
                    Rl[r, 2] = c * M[r, 2] + s * M[r, 0]
                    Rl[r, 1] = M[r, 1]
                Rl[0, 0] = Rl[1, 1] * Rl[2, 2] - Rl[2, 1] * Rl[1, 2]
                Rl[1, 0] = Rl[2, 1] * Rl[0, 2] - Rl[0, 1] * Rl[2, 2]
                Rl[2, 0] = Rl[0, 1] * Rl[1, 2] - Rl[1, 1] * Rl[0, 2]
            else:
                for r in range(3):
                    Rl[r, 0] = c * M[r, 0] + s * M[r, 1]
                    Rl[r, 2] = M[r, 2]
                Rl[0, 1] = Rl[1, 2] * Rl[2, 0] - Rl[2, 2] * Rl[1, 0]
                Rl[1, 1] = Rl[2, 2] * Rl[0, 0] - Rl[0, 2] * Rl[2, 0]
                Rl[2, 1] = Rl[0, 2] * Rl[1, 0] - Rl[1, 2] * Rl[0, 0]
        else:
            for r in range(3):
                for cc in range(3):
                    Rl[r, cc] = M[r, cc]
            a = k - 3
            pl0 += M[0, a] * x
            pl1 += M[1, a] * x
            pl2 += M[2, a] * x
        par = parent[i]
        if par == 0:
            for r in range(3):
                for cc in range(3):
                    o_rot[i, r, cc] = Rl[r, cc]
            o_trans[i, 0], o_trans[i, 1], o_trans[i, 2] = pl0, pl1, pl2
        else:
            A = o_rot[par]
            for cc in range(3):
                for r in range(2):
                    o_rot[i, r, cc] = (A[r, 0] * Rl[0, cc] + A[r, 1] * Rl[1, cc]) + A[r, 2] * Rl[2, cc]
                o_rot[i, 2, cc] = A[2, 0] * Rl[0, cc] + (A[2, 1] * Rl[1, cc] + A[2, 2] * Rl[2, cc])
            for r in range(2):
                o_trans[i, r] = o_trans[par, r] + ((A[r, 0] * pl0 + A[r, 1] * pl1) + A[r, 2] * pl2)
            o_trans[i, 2] = o_trans[par, 2] + (A[2, 0] * pl0 + (A[2, 1] * pl1 + A[2, 2] * pl2))
        col = idx_q[i]
        if k < 3:
            w0, w1, w2 = o_rot[i, 0, k], o_rot[i, 1, k], o_rot[i, 2, k]
            p0, p1, p2 = o_trans[i, 0], o_trans[i, 1], o_trans[i, 2]
            J[0, col] = p1 * w2 - p2 * w1
            J[1, col] = p2 * w0 - p0 * w2
            J[2, col] = p0 * w1 - p1 * w0
            J[3, col], J[4, col], J[5, col] = w0, w1, w2
        else:
            a = k - 3
            J[0, col], J[1, col], J[2, col] = o_rot[i, 0, a], o_rot[i, 1, a], o_rot[i, 2, a]
            J[3, col], J[4, col], J[5, col] = 0.0, 0.0, 0.0
