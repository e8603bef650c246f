"""Forward kinematics of many cell configurations at once, for the offline tools: logged joint vectors put in
each arm's joint order, then per sample the frame placements, joint origins and tool Jacobians asked for.

One ``computeJointJacobians`` + ``updateFramePlacements`` pass per sample serves every arm and frame.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from .cell_model import Arm, CellModel

LOCAL = pin.ReferenceFrame.LOCAL


class MissingJoints(ValueError):
    """Joint names that do not cover an arm's joints; ``missing`` lists the arm's joints not named."""

    def __init__(self, arm: Arm, missing: set[str]):
        self.missing = sorted(missing)
        super().__init__(f"arm {arm.name!r}: no joints {self.missing}")


def joint_order(names: Sequence[str], arm: Arm) -> np.ndarray:
    """Indices taking a message's q (in the order of its ``names``) to the arm's joint order.

    Messages may name joints with or without the robot prefix the cell model adds (``ur5_0/elbow_joint``)."""
    short = [n.split("/", 1)[1] if n.startswith(f"{arm.robot}/") else n for n in names]
    missing = set(arm.joint_names) - set(short)
    if missing:
        raise MissingJoints(arm, missing)
    return np.array([short.index(j) for j in arm.joint_names], dtype=int)


def cell_configurations(cell: CellModel, arms: Sequence[Arm], q_arms: Sequence[np.ndarray]) -> np.ndarray:
    """(N, nq) cell configurations: the rest pose with each arm's columns set from its (N, n_a) samples."""
    q = np.tile(cell.rest_q, (len(q_arms[0]), 1))
    for arm, qa in zip(arms, q_arms, strict=True):
        q[:, arm.q_idx] = qa
    return q


@dataclass
class FKSamples:
    frame_xyz: np.ndarray  # (N, F, 3) placements of the frames asked for, in the cell frame
    frame_rot: np.ndarray  # (N, F, 3, 3)
    joint_xyz: np.ndarray  # (N, J, 3) origins of the joints asked for
    jacobians: list[np.ndarray]  # per arm asked for: (N, 6, n_a), its tool frame's LOCAL Jacobian, its own columns


def batch_fk(
    cell: CellModel,
    q: np.ndarray,
    frames: Sequence[int] = (),
    joints: Sequence[int] = (),
    jacobian_arms: Sequence[Arm] = (),
    rotations: bool = True,
) -> FKSamples:
    """Frame placements, joint origins and tool Jacobians at every configuration of ``q`` (N, nq).
    ``rotations=False``: no frame rotations (``frame_rot`` is empty): the report's FK needs positions only, and
    each value taken out of Pinocchio per sample costs about a microsecond."""
    model, data = cell.model, cell.model.createData()
    n = len(q)
    frame_xyz = np.empty((n, len(frames), 3))
    frame_rot = np.empty((n, len(frames), 3, 3) if rotations else (0, len(frames), 3, 3))
    joint_xyz = np.empty((n, len(joints), 3))
    full = [np.empty((n, 6, model.nv)) for _ in jacobian_arms]  # every column; each arm's own taken after
    compute, update, jacobian, oMf, oMi = (
        pin.computeJointJacobians,
        pin.updateFramePlacements,
        pin.getFrameJacobian,
        data.oMf,
        data.oMi,
    )
    tools = [arm.tool_frame for arm in jacobian_arms]
    for k in range(n):
        compute(model, data, q[k])
        update(model, data)
        for i, f in enumerate(frames):
            placement = oMf[f]
            frame_xyz[k, i] = placement.translation
            if rotations:
                frame_rot[k, i] = placement.rotation
        for i, j in enumerate(joints):
            joint_xyz[k, i] = oMi[j].translation
        for jac, tool in zip(full, tools):
            jac[k] = jacobian(model, data, tool, LOCAL)
    jacobians = [jac[:, :, arm.q_idx] for jac, arm in zip(full, jacobian_arms)]
    return FKSamples(frame_xyz, frame_rot, joint_xyz, jacobians)
