"""Rigid transforms (unit quaternion + translation), one sample at a time, in plain floats.

numpy only at the edges: the bridge must not pull a kinematics library into its loop, and on its per-packet path
numpy's dispatch on 3x3 matrices was most of the work. The bridge's controller and payload poses of a packet
(BridgeCore._accept), thread CPU time, three alternating process pairs at load 9: with matrices 37-39 us back to
back and 193-264 us paced at 144 Hz (each call after a sleep pays for the code and data it touches again), in
plain floats 18 and 111-125 us. ``rotation`` and ``translation`` are
still numpy arrays for the callers that want matrices (tests, the headset simulator, the page's description);
a Transform made from a matrix keeps its rotation as the matrix's quaternion. Quaternions are x, y, z, w
(Foxglove's and Pinocchio's order); the ones given out have w >= 0, as kinematics.rotations' are.
"""

from __future__ import annotations

import math
from collections.abc import Iterable

import numpy as np

from kinematics.rotations import matrix_to_quat_floats, quat_to_matrix_floats, rpy_to_matrix
from schemas.cell import Placement
from schemas.geometry import Pose

Quat = tuple[float, float, float, float]
Vec = tuple[float, float, float]


def quat_mul(a: Quat, b: Quat) -> Quat:
    """The Hamilton product a * b (x, y, z, w)."""
    ax, ay, az, aw = a
    bx, by, bz, bw = b
    return (
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
        aw * bw - ax * bx - ay * by - az * bz,
    )


def quat_rotate(q: Quat, v: Vec) -> Vec:
    """``v`` rotated by the unit quaternion ``q``: v + 2 w (u x v) + 2 u x (u x v), u the vector part."""
    x, y, z, w = q
    vx, vy, vz = v
    cx, cy, cz = y * vz - z * vy, z * vx - x * vz, x * vy - y * vx
    dx, dy, dz = y * cz - z * cy, z * cx - x * cz, x * cy - y * cx
    return (vx + 2.0 * (w * cx + dx), vy + 2.0 * (w * cy + dy), vz + 2.0 * (w * cz + dz))


def unit_quat(q: Iterable[float]) -> Quat:
    """``q`` scaled to unit norm, its sign chosen so that w >= 0."""
    x, y, z, w = (float(v) for v in q)
    n = math.sqrt(x * x + y * y + z * z + w * w)
    if w < 0.0:
        n = -n
    return (x / n, y / n, z / n, w / n)


class Transform:
    """x_parent = R(q) x_child + t. ``Transform(rotation_matrix, translation)`` as before; ``from_quat`` without
    a matrix."""

    __slots__ = ("q", "t")
    q: Quat
    t: Vec

    def __init__(self, rotation, translation) -> None:
        self._set(tuple(matrix_to_quat_floats(rotation)), translation)  # type: ignore[arg-type]

    def _set(self, q: Quat, t: Iterable[float]) -> None:
        object.__setattr__(self, "q", q)
        x, y, z = t
        object.__setattr__(self, "t", (float(x), float(y), float(z)))

    @classmethod
    def _of(cls, q: Quat, t: Vec) -> Transform:
        """From a unit quaternion of products of unit ones (their norm is 1 to rounding) with its sign made
        w >= 0, and a translation of floats: no check, no normalisation."""
        out = cls.__new__(cls)
        object.__setattr__(out, "q", q if q[3] >= 0.0 else (-q[0], -q[1], -q[2], -q[3]))
        object.__setattr__(out, "t", t)
        return out

    def __setattr__(self, name, value) -> None:
        raise AttributeError("a Transform is immutable")

    @classmethod
    def from_quat(cls, q_xyzw: Iterable[float], translation: Iterable[float]) -> Transform:
        """From a quaternion (normalised here) and a translation."""
        out = cls.__new__(cls)
        out._set(unit_quat(q_xyzw), translation)
        return out

    @classmethod
    def identity(cls) -> Transform:
        return cls.from_quat((0.0, 0.0, 0.0, 1.0), (0.0, 0.0, 0.0))

    @classmethod
    def from_xyz_quat(cls, xyz, quat_xyzw) -> Transform:
        return cls.from_quat(quat_xyzw, xyz)

    @classmethod
    def from_pose(cls, pose: Pose) -> Transform:
        return cls.from_quat(pose.orientation.as_list(), pose.position.as_list())

    @classmethod
    def from_placement(cls, placement: Placement) -> Transform:
        return cls(rpy_to_matrix(*np.radians(placement.rpy_deg)), placement.xyz)

    @property
    def rotation(self) -> np.ndarray:
        return quat_to_matrix_floats(self.q)

    @property
    def translation(self) -> np.ndarray:
        return np.array(self.t)

    def __matmul__(self, other: Transform) -> Transform:
        t = quat_rotate(self.q, other.t)
        a = self.t
        return Transform._of(quat_mul(self.q, other.q), (t[0] + a[0], t[1] + a[1], t[2] + a[2]))

    def inverse(self) -> Transform:
        x, y, z, w = self.q
        conj = (-x, -y, -z, w)
        t = quat_rotate(conj, self.t)
        return Transform._of(conj, (-t[0], -t[1], -t[2]))

    def with_translation(self, translation: Vec) -> Transform:
        return Transform._of(self.q, translation)

    def quat_xyzw(self) -> np.ndarray:
        return np.array(self.q)

    def to_pose(self, like_quat=None) -> Pose:
        """The Pose; with ``like_quat`` the quaternion sign is picked to lie in its hemisphere, so a stream of
        poses never flips between q and -q (the same rotation) from one message to the next."""
        q = self.q
        if like_quat is not None and sum(a * b for a, b in zip(q, like_quat)) < 0.0:
            q = (-q[0], -q[1], -q[2], -q[3])
        return Pose.from_xyz_quat(self.t, q)

    def __repr__(self) -> str:
        return f"Transform(q={self.q}, t={self.t})"
