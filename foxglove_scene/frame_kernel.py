"""The 3D channels' moving frames for many configurations in one compiled call (numba), bit for bit pinocchio's.

Per configuration the joints' pass is ``kinematics.joint_kernels``' compiled copy of pinocchio's (the same doubles);
each moving frame is its parent joint's placement times the frame's fixed placement, ``oMf = oMi * placement``, as
``updateFramePlacements`` composes it (Eigen's SSE2 product order, as joint_kernels describes), and its rotation
becomes a quaternion by Eigen's own rule (``Quaternion(Matrix3)``: Shoemake's, the trace branch or the largest
diagonal's), which is what ``pin.SE3ToXYZQUAT`` returns. From Python the same values cost a pinocchio pass and
then about two microseconds per frame taken out of ``data.oMf``: for 18 frames of three UR5 most of what the
offline replay's writer spent on the 3D channels (docs/results.md). tests/test_foxglove_batch.py holds the values
equal to pinocchio's on random configurations of every cell.
"""

from __future__ import annotations

import numba as nb
import numpy as np

from kinematics import numba_cache  # noqa: F401  (keys numba's cache by all kernel sources)
from kinematics.joint_kernels import joint_jacobians


@nb.njit(cache=True)
def quaternion_into(R: np.ndarray, out: np.ndarray, at: int) -> None:
    """x, y, z, w of rotation ``R`` into out[at:at + 4], as Eigen's ``Quaternion(R)``."""
    t = R[0, 0] + (R[1, 1] + R[2, 2])  # Eigen's trace: its unrolled sum splits the diagonal 1 + 2
    if t > 0.0:
        t = np.sqrt(t + 1.0)
        out[at + 3] = 0.5 * t
        t = 0.5 / t
        out[at + 0] = (R[2, 1] - R[1, 2]) * t
        out[at + 1] = (R[0, 2] - R[2, 0]) * t
        out[at + 2] = (R[1, 0] - R[0, 1]) * t
    else:
        i = 0
        if R[1, 1] > R[0, 0]:
            i = 1
        if R[2, 2] > R[i, i]:
            i = 2
        j = (i + 1) % 3
        k = (j + 1) % 3
        t = np.sqrt(((R[i, i] - R[j, j]) - R[k, k]) + 1.0)
        out[at + i] = 0.5 * t
        t = 0.5 / t
        out[at + 3] = (R[k, j] - R[j, k]) * t
        out[at + j] = (R[j, i] + R[i, j]) * t
        out[at + k] = (R[k, i] + R[i, k]) * t


@nb.njit(cache=True)
def rotation_quaternions(R: np.ndarray, out: np.ndarray) -> None:
    """R (n, 3, 3) -> out (n, 4): x, y, z, w of each, as Eigen's ``Quaternion(R)``."""
    for s in range(R.shape[0]):
        quaternion_into(R[s], out[s], 0)


@nb.njit(cache=True)
def frame_poses(
    qs: np.ndarray,
    parent: np.ndarray,
    kind: np.ndarray,
    idx_q: np.ndarray,
    P_rot: np.ndarray,
    P_trans: np.ndarray,
    o_rot: np.ndarray,
    o_trans: np.ndarray,
    Jw: np.ndarray,
    frame_joint: np.ndarray,
    f_rot: np.ndarray,
    f_trans: np.ndarray,
    out: np.ndarray,
) -> None:
    """qs (n, nq) configurations; frame f is carried by joint frame_joint[f] at placement (f_rot[f], f_trans[f]).
    Writes out (n, 7 F): per frame x, y, z, qx, qy, qz, qw, frames in order, as ``pin.SE3ToXYZQUAT(data.oMf[f])``
    after ``forwardKinematics`` and ``updateFramePlacements``. o_rot, o_trans, Jw: work arrays of the joints'
    pass (joint_jacobians')."""
    R = np.empty((3, 3))
    for s in range(qs.shape[0]):
        joint_jacobians(qs[s], parent, kind, idx_q, P_rot, P_trans, o_rot, o_trans, Jw)
        row = out[s]
        for f in range(frame_joint.shape[0]):
            j = frame_joint[f]
            A = o_rot[j]
            B = f_rot[f]
            for cc in range(3):
                for r in range(2):
                    R[r, cc] = (A[r, 0] * B[0, cc] + A[r, 1] * B[1, cc]) + A[r, 2] * B[2, cc]
                R[2, cc] = A[2, 0] * B[0, cc] + (A[2, 1] * B[1, cc] + A[2, 2] * B[2, cc])
            p0, p1, p2 = f_trans[f, 0], f_trans[f, 1], f_trans[f, 2]
            at = 7 * f
            for r in range(2):
                row[at + r] = o_trans[j, r] + ((A[r, 0] * p0 + A[r, 1] * p1) + A[r, 2] * p2)
            row[at + 2] = o_trans[j, 2] + (A[2, 0] * p0 + (A[2, 1] * p1 + A[2, 2] * p2))
            quaternion_into(R, row, at + 3)


def load() -> None:
    """Compile the kernels (or load them from numba's cache) now: a replay does so before it forks its writer,
    which then inherits them instead of compiling them inside the timed loop."""
    rotation_quaternions(np.eye(3)[None], np.empty((1, 4)))
    z = np.zeros(1, dtype=np.int64)
    frame_poses(
        np.zeros((1, 1)),
        np.zeros(2, dtype=np.int64),
        np.array([-1, 2], dtype=np.int64),
        z.repeat(2),
        np.zeros((2, 3, 3)),
        np.zeros((2, 3)),
        np.zeros((2, 3, 3)),
        np.zeros((2, 3)),
        np.zeros((6, 1)),
        np.ones(1, dtype=np.int64),
        np.eye(3)[None],
        np.zeros((1, 3)),
        np.empty((1, 7)),
    )
