"""Every arm's tool pose and LOCAL frame Jacobian from one pinocchio pass, in one compiled call (numba).

``pin.getFrameJacobian`` and ``data.oMf[f]`` cost about a microsecond each from Python, per arm and per IK
evaluation, more than the kinematics. One ``computeJointJacobians`` already holds all of it: the joint placements
``data.oMi`` and the world Jacobian ``data.J`` (column k: joint k's motion as a spatial velocity at the world
origin). A tool frame is its parent joint's placement times a fixed offset, oMf = oMi * iMf, and its LOCAL
Jacobian is the world one moved to the frame: angular R^T w, linear R^T (v - p x w), over the joints that carry
it. Each arm here is a serial chain over its own joints in q (``columns``: by default its contiguous block
``arm_start:arm_stop``; an arm sharing a mobile base with another has the base's joints and its own, within the
block the two share); the constructor checks that against the model's supports, and the tests hold the result
equal to pinocchio's. The other columns of the block stay zero.

Where every joint of the model is one ``joint_kernels`` compiles (all the cells' are), the pinocchio pass is that
compiled copy of it, bit for bit, and ``tool_kinematics`` is the whole of ``compute`` in one native call, which
the IK's compiled loop (services/planner/core/ik_loop.py) calls without Python in between.
"""

from __future__ import annotations

import numba as nb
import numpy as np
import pinocchio as pin

from kinematics import numba_cache  # noqa: F401  (keys numba's cache by all kernel sources)

from .joint_kernels import JointTables, joint_jacobians


@nb.njit(cache=True)
def tool_frames(
    oMi: np.ndarray,
    iMf: np.ndarray,
    Jw: np.ndarray,
    col_ptr: np.ndarray,
    cols: np.ndarray,
    rot: np.ndarray,
    pos: np.ndarray,
    jac_local: np.ndarray,
) -> None:
    """oMi, iMf: (A, 4, 4) parent-joint placements and the fixed joint-to-tool offsets; Jw: (6, nv) world
    Jacobian; arm a's joints are cols[col_ptr[a]:col_ptr[a + 1]]. Writes rot (A, 3, 3), pos (A, 3) and
    jac_local (A, 6, nv), zero outside each arm's joints."""
    jac_local[:] = 0.0
    for a in range(oMi.shape[0]):
        for i in range(3):
            pos[a, i] = oMi[a, i, 3]
            for j in range(3):
                s = 0.0
                for k in range(3):
                    s += oMi[a, i, k] * iMf[a, k, j]
                rot[a, i, j] = s
                pos[a, i] += oMi[a, i, j] * iMf[a, j, 3]
        R = rot[a]
        px, py, pz = pos[a, 0], pos[a, 1], pos[a, 2]
        for k in range(col_ptr[a], col_ptr[a + 1]):
            c = cols[k]
            vx, vy, vz = Jw[0, c], Jw[1, c], Jw[2, c]
            wx, wy, wz = Jw[3, c], Jw[4, c], Jw[5, c]
            # velocity of the point at the tool: v - p x w
            ux, uy, uz = vx - (py * wz - pz * wy), vy - (pz * wx - px * wz), vz - (px * wy - py * wx)
            for i in range(3):
                jac_local[a, i, c] = R[0, i] * ux + R[1, i] * uy + R[2, i] * uz
                jac_local[a, 3 + i, c] = R[0, i] * wx + R[1, i] * wy + R[2, i] * wz


@nb.njit(cache=True)
def tool_kinematics(
    q: np.ndarray,
    parent: np.ndarray,
    kind: np.ndarray,
    idx_q: np.ndarray,
    P_rot: np.ndarray,
    P_trans: np.ndarray,
    o_rot: np.ndarray,
    o_trans: np.ndarray,
    Jw: np.ndarray,
    tool_joint: np.ndarray,
    oMi: np.ndarray,
    iMf: np.ndarray,
    col_ptr: np.ndarray,
    cols: np.ndarray,
    rot: np.ndarray,
    pos: np.ndarray,
    jac_local: np.ndarray,
) -> None:
    """``ToolFrames.compute`` compiled: the joints' pass (joint_kernels) into the work arrays o_rot, o_trans, Jw,
    each tool's parent joint's placement (``tool_joint``) into ``oMi``, then ``tool_frames``."""
    joint_jacobians(q, parent, kind, idx_q, P_rot, P_trans, o_rot, o_trans, Jw)
    for a in range(tool_joint.shape[0]):
        j = tool_joint[a]
        for i in range(3):
            for k in range(3):
                oMi[a, i, k] = o_rot[j, i, k]
            oMi[a, i, 3] = o_trans[j, i]
    tool_frames(oMi, iMf, Jw, col_ptr, cols, rot, pos, jac_local)


class ToolFrames:
    """``compute(q)`` -> (rot, pos, jac_local) of every arm's tool frame, with a pinocchio data of its own."""

    def __init__(
        self,
        model: pin.Model,
        frames: list[int],
        arm_start: np.ndarray,
        arm_stop: np.ndarray,
        columns: list[np.ndarray] | None = None,
    ):
        """``columns``: each arm's joints (default its block, ``arm_start[a]:arm_stop[a]``), within the block."""
        self.model, self.data = model, model.createData()
        self.parents = [model.frames[f].parentJoint for f in frames]
        self.arm_start = np.ascontiguousarray(arm_start, dtype=np.int64)
        self.arm_stop = np.ascontiguousarray(arm_stop, dtype=np.int64)
        if columns is None:
            columns = [np.arange(b, e) for b, e in zip(self.arm_start, self.arm_stop)]
        for f, j, b, e, cols in zip(frames, self.parents, self.arm_start, self.arm_stop, columns):
            carried = sorted(
                model.joints[s].idx_v + k for s in model.supports[j] if s > 0 for k in range(model.joints[s].nv)
            )
            mine = sorted(int(c) for c in cols)
            if carried != mine or (mine and (mine[0] < b or mine[-1] >= e)):
                raise ValueError(
                    f"tool frame {model.frames[f].name!r} is carried by the joints at q {carried}, not "
                    f"by its arm's joints {mine} within its block {b}..{e - 1}: "
                    "each arm must be a serial chain of its own"
                )
        self.cols = np.ascontiguousarray(np.concatenate([np.sort(c) for c in columns]), dtype=np.int64)
        self.col_ptr = np.concatenate([[0], np.cumsum([len(c) for c in columns])]).astype(np.int64)
        self.iMf = np.array([model.frames[f].placement.homogeneous for f in frames])
        A = len(frames)
        self._oMi = np.empty((A, 4, 4))
        self._oMi[:, 3] = (0.0, 0.0, 0.0, 1.0)
        self.tool_joint = np.array(self.parents, dtype=np.int64)
        # the compiled pass (None: some joint is not one joint_kernels compiles; pinocchio's then)
        self.joints = JointTables.of(model)
        nj = model.njoints
        self._o_rot, self._o_trans, self._Jw = np.zeros((nj, 3, 3)), np.zeros((nj, 3)), np.zeros((6, model.nv))

    def kernel_args(self) -> tuple[np.ndarray, ...]:
        """``tool_kinematics``' arguments after q and before its outputs (requires ``joints``)."""
        t = self.joints
        if t is None:
            raise RuntimeError("the model has joints the compiled pass does not cover")
        return (
            t.parent,
            t.kind,
            t.idx_q,
            t.rot,
            t.trans,
            self._o_rot,
            self._o_trans,
            self._Jw,
            self.tool_joint,
            self._oMi,
            self.iMf,
            self.col_ptr,
            self.cols,
        )

    def compute(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        A = len(self.parents)
        rot, pos, jac_local = np.empty((A, 3, 3)), np.empty((A, 3)), np.empty((A, 6, self.model.nv))
        if self.joints is not None:
            args = (np.asarray(q, dtype=float), *self.kernel_args(), rot, pos, jac_local)
            tool_kinematics(*args)
            return rot, pos, jac_local
        data = self.data
        pin.computeJointJacobians(self.model, data, q)
        oMi = self._oMi
        for a, j in enumerate(self.parents):
            oMi[a] = data.oMi[j].homogeneous
        tool_frames(oMi, self.iMf, data.J, self.col_ptr, self.cols, rot, pos, jac_local)
        return rot, pos, jac_local
