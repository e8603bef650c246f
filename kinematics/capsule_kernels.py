"""Capsule distances and their gradients over q, compiled (numba): the capsule model's clearances (kinematics/
capsules.py holds the capsules and pairs).

A pair's distance is |p - p'| - r - r' between the closest points of the two segments (or of a segment and the
payload sphere's centre, the sphere's radius as r'); its gradient over q is the unit normal n = (p - p') / |p - p'|
times the difference of the two points' velocities, each point held fixed on its link (the closest points slide,
but to first order that changes nothing: the distance is minimal over them). A point p on joint j's body moves
with every joint on j's chain: column c of the world Jacobian (joint_kernels: the joint's spatial velocity at the
world origin, linear part v, angular w) moves it at v + w x p.
"""

from __future__ import annotations

import numba as nb
import numpy as np

from kinematics import numba_cache  # noqa: F401  (keys numba's cache by all kernel sources)

from .capsules import SPHERE, CellCapsules
from .cell_model import CellModel
from .joint_kernels import JointTables, joint_jacobians


@nb.njit(cache=True)
def _clamp01(x: float) -> float:
    return 0.0 if x < 0.0 else (1.0 if x > 1.0 else x)


@nb.njit(cache=True)
def segment_point(
    a0: float, a1: float, a2: float, b0: float, b1: float, b2: float, c0: float, c1: float, c2: float
) -> float:
    """The parameter t in [0, 1] of the point of segment a-b closest to c (scalars: numba allocates a slice's
    difference, and a pair's few flops cost less than that)."""
    d0, d1, d2 = b0 - a0, b1 - a1, b2 - a2
    dd = d0 * d0 + d1 * d1 + d2 * d2
    if dd <= 1e-18:
        return 0.0
    return _clamp01(((c0 - a0) * d0 + (c1 - a1) * d1 + (c2 - a2) * d2) / dd)


@nb.njit(cache=True)
def segment_segment(P: np.ndarray, i: int, j: int) -> tuple[float, float]:
    """(s, t): the closest points a_i + s (b_i - a_i) and a_j + t (b_j - a_j) of segments i and j of ``P`` (C, 6:
    a then b) (Ericson, Real-Time Collision Detection, 5.1.9)."""
    u0, u1, u2 = P[i, 3] - P[i, 0], P[i, 4] - P[i, 1], P[i, 5] - P[i, 2]
    v0, v1, v2 = P[j, 3] - P[j, 0], P[j, 4] - P[j, 1], P[j, 5] - P[j, 2]
    r0, r1, r2 = P[i, 0] - P[j, 0], P[i, 1] - P[j, 1], P[i, 2] - P[j, 2]
    a = u0 * u0 + u1 * u1 + u2 * u2
    e = v0 * v0 + v1 * v1 + v2 * v2
    f = v0 * r0 + v1 * r1 + v2 * r2
    eps = 1e-18
    if a <= eps and e <= eps:
        return 0.0, 0.0
    if a <= eps:
        return 0.0, _clamp01(f / e)
    c = u0 * r0 + u1 * r1 + u2 * r2
    if e <= eps:
        return _clamp01(-c / a), 0.0
    b = u0 * v0 + u1 * v1 + u2 * v2
    denom = a * e - b * b
    s = _clamp01((b * f - c * e) / denom) if denom > eps else 0.0
    t = (b * s + f) / e
    if t < 0.0:
        t = 0.0
        s = _clamp01(-c / a)
    elif t > 1.0:
        t = 1.0
        s = _clamp01((b - c) / a)
    return s, t


@nb.njit(cache=True)
def _add_point_velocity(
    J: np.ndarray,
    parent: np.ndarray,
    idx_q: np.ndarray,
    joint: int,
    p: np.ndarray,
    n: np.ndarray,
    sign: float,
    grad: np.ndarray,
    k: int,
) -> None:
    """grad[k] += sign * n . (velocity of point p fixed to ``joint``'s body) per joint of its chain."""
    j = joint
    while j > 0:
        c = idx_q[j]
        v0 = J[0, c] + (J[4, c] * p[2] - J[5, c] * p[1])
        v1 = J[1, c] + (J[5, c] * p[0] - J[3, c] * p[2])
        v2 = J[2, c] + (J[3, c] * p[1] - J[4, c] * p[0])
        grad[k, c] += sign * (n[0] * v0 + n[1] * v1 + n[2] * v2)
        j = parent[j]


@nb.njit(cache=True)
def pair_distances(
    q: np.ndarray,
    joints: np.ndarray,
    placements: np.ndarray,
    capsules: np.ndarray,
    cap_joint: np.ndarray,
    pairs: np.ndarray,
    centre: np.ndarray,
    sphere_r: float,
    grad_within: float,
    far: float,
    dist: np.ndarray,
    grad: np.ndarray,
    W: np.ndarray,
) -> None:
    """Every pair's distance into ``dist`` (P,) and, for the pairs closer than ``grad_within``, its gradient over q
    into ``grad`` (P, nq; the other rows are left as they were: a caller reads a row only where the distance
    says it was written). ``joints`` (3, nj): JointTables' parent, kind and idx_q;
    ``placements`` (nj, 3, 4): its rotations and translations; ``capsules`` (C, 8): a, b, radius and the radius
    of the sphere about the segment's middle that holds the capsule; ``cap_joint`` (C,); ``pairs`` (P, 2): two
    capsules, or a capsule and SPHERE. Two capsules whose spheres are further apart than ``far`` get that gap as
    their distance (a lower bound) and no gradient. ``W`` (C, 6): each capsule's segment ends in the world, written
    too. (Packed: numba's dispatch costs about as much an argument as a pair's arithmetic.)"""
    parent, kind, idx_q = joints[0], joints[1], joints[2]
    nj = parent.shape[0]
    o_rot = np.empty((nj, 3, 3))
    o_trans = np.empty((nj, 3))
    J = np.empty((6, q.shape[0]))
    for r in range(3):
        o_trans[0, r] = 0.0
        for c in range(3):
            o_rot[0, r, c] = 1.0 if r == c else 0.0
    joint_jacobians(q, parent, kind, idx_q, placements[:, :, :3], placements[:, :, 3], o_rot, o_trans, J)
    C = cap_joint.shape[0]
    # W (C, 6): each segment's ends in the world, written for the caller too (how far a capsule moved)
    half = np.empty(C)  # each capsule's bounding sphere about its segment's middle
    for k in range(C):
        R = o_rot[cap_joint[k]]
        t = o_trans[cap_joint[k]]
        for i in range(3):
            W[k, i] = t[i] + R[i, 0] * capsules[k, 0] + R[i, 1] * capsules[k, 1] + R[i, 2] * capsules[k, 2]
            W[k, 3 + i] = t[i] + R[i, 0] * capsules[k, 3] + R[i, 1] * capsules[k, 4] + R[i, 2] * capsules[k, 5]
        half[k] = capsules[k, 7]
    p = np.empty(3)
    p2 = np.empty(3)
    n = np.empty(3)
    for k in range(pairs.shape[0]):
        i, j = pairs[k, 0], pairs[k, 1]
        if j >= 0:  # two capsules' bounding spheres further apart than ``far``: that bound is the distance
            m0 = 0.5 * (W[i, 0] + W[i, 3] - W[j, 0] - W[j, 3])
            m1 = 0.5 * (W[i, 1] + W[i, 4] - W[j, 1] - W[j, 4])
            m2 = 0.5 * (W[i, 2] + W[i, 5] - W[j, 2] - W[j, 5])
            bound = np.sqrt(m0 * m0 + m1 * m1 + m2 * m2) - half[i] - half[j]
            if bound > far:
                dist[k] = bound
                continue
        if j < 0:
            s = segment_point(W[i, 0], W[i, 1], W[i, 2], W[i, 3], W[i, 4], W[i, 5], centre[0], centre[1], centre[2])
            for x in range(3):
                p[x] = W[i, x] + s * (W[i, 3 + x] - W[i, x])
                p2[x] = centre[x]
            r2 = sphere_r
        else:
            s, t = segment_segment(W, i, j)
            for x in range(3):
                p[x] = W[i, x] + s * (W[i, 3 + x] - W[i, x])
                p2[x] = W[j, x] + t * (W[j, 3 + x] - W[j, x])
            r2 = capsules[j, 6]
        n0, n1, n2 = p[0] - p2[0], p[1] - p2[1], p[2] - p2[2]
        norm = np.sqrt(n0 * n0 + n1 * n1 + n2 * n2)
        d = norm - capsules[i, 6] - r2
        dist[k] = d
        if d < grad_within and norm > 1e-12:
            for c in range(grad.shape[1]):
                grad[k, c] = 0.0
            n[0], n[1], n[2] = n0 / norm, n1 / norm, n2 / norm
            _add_point_velocity(J, parent, idx_q, cap_joint[i], p, n, 1.0, grad, k)
            if j >= 0:
                _add_point_velocity(J, parent, idx_q, cap_joint[j], p2, n, -1.0, grad, k)


@nb.njit(cache=True)
def furthest_move(before: np.ndarray, after: np.ndarray) -> float:
    """How far the furthest segment end moved [m] between two of ``pair_distances``' ``W`` (C, 6): compiled, as
    numpy's small-array calls cost 9 us here, more than the kinematics."""
    worst = 0.0
    for k in range(before.shape[0]):
        for e in (0, 3):
            d0 = after[k, e] - before[k, e]
            d1 = after[k, e + 1] - before[k, e + 1]
            d2 = after[k, e + 2] - before[k, e + 2]
            worst = max(worst, d0 * d0 + d1 * d1 + d2 * d2)
    return np.sqrt(worst)


class CapsuleModel:
    """``distances(q, centre)`` -> (dist (P,), grad (P, nq) or None) of the pairs of ``caps`` (capsules.py's
    ``cell_capsules``)."""

    def __init__(self, cell: CellModel, caps: CellCapsules):
        self.cell = cell
        self.caps = caps
        t = JointTables.of(cell.model)
        if t is None:
            raise ValueError(f"cell {cell.config.name!r}: a joint the compiled kinematics does not cover")
        c = self.caps
        self.joints = np.ascontiguousarray([t.parent, t.kind, t.idx_q], dtype=np.int64)
        self.placements = np.ascontiguousarray(np.concatenate([t.rot, t.trans[:, :, None]], axis=2))
        self.capsules = np.ascontiguousarray(
            np.c_[c.a, c.b, c.radius, 0.5 * np.linalg.norm(c.b - c.a, axis=1) + c.radius]
        )
        self.cap_joint = c.joint
        self.pairs = np.ascontiguousarray(np.c_[c.pair_i, c.pair_j], dtype=np.int64)
        self.sphere_r = cell.config.payload.diameter / 2
        self.dist = np.empty(c.n_pairs)
        self.grad = np.zeros((c.n_pairs, cell.model.nv))
        self._args = (self.joints, self.placements, self.capsules, self.cap_joint, self.pairs)
        self._no_centre = np.zeros(3)
        self.world = np.empty((len(c.joint), 6))  # every capsule's segment ends in the world at the last call

    def distances(
        self, q: np.ndarray, centre: np.ndarray, grad: bool = False, within: float = np.inf
    ) -> tuple[np.ndarray, np.ndarray | None]:
        """Copies (the model's buffers are written again at the next call); ``grad``: the gradients of the pairs
        closer than ``within`` (the others' rows zero)."""
        self.fill(q, centre, within if grad else -np.inf, np.inf)
        return self.dist.copy(), self.grad.copy() if grad else None

    def fill(self, q: np.ndarray, centre: np.ndarray, within: float, far: float) -> None:
        """Into ``self.dist`` and ``self.grad`` (the rows of the pairs closer than ``within``); two capsules
        further than ``far`` apart by their bounding spheres: that bound."""
        pair_distances(
            np.asarray(q, dtype=float), *self._args, np.asarray(centre, dtype=float), self.sphere_r, within, far,
            self.dist, self.grad, self.world,
        )  # fmt: skip

    def fill_pairs(
        self, q: np.ndarray, pairs: np.ndarray, far: float, dist: np.ndarray, within: float = -np.inf
    ) -> None:
        """Into ``dist`` the distances of ``pairs`` (some of the model's capsule pairs, no sphere) and, for those
        closer than ``within``, their gradients into ``self.grad``'s first rows; further than ``far`` apart by
        their bounding spheres: that bound."""
        pair_distances(
            np.asarray(q, dtype=float), *self._args[:4], pairs, self._no_centre, 0.0, within, far, dist, self.grad,
            self.world,
        )  # fmt: skip


def without_touching_at_rest(cell: CellModel, caps: CellCapsules, margin: float) -> CellCapsules:
    """``caps`` without the self pairs no further apart than ``margin`` [m] at the cell's rest pose: there the
    capsules overlap where the meshes do not (the fit's excess), and no steering could part them."""
    d, _ = CapsuleModel(cell, caps).distances(cell.rest_q, cell.home.translation)
    keep = ~caps.pair_self | (d > margin)
    return CellCapsules(
        caps.joint,
        caps.a,
        caps.b,
        caps.radius,
        caps.arm,
        caps.names,
        caps.pair_i[keep],
        caps.pair_j[keep],
        caps.pair_arm[keep],
        caps.pair_self[keep],
    )


__all__ = [
    "SPHERE",
    "CapsuleModel",
    "furthest_move",
    "pair_distances",
    "segment_point",
    "segment_segment",
    "without_touching_at_rest",
]
