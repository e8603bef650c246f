"""``foxglove.FrameTransforms`` as JSON: every link of every robot from one forward-kinematics pass, and poses.

Built for the recorder's writer thread, where it runs once per planner step: one Pinocchio pass over the whole
cell, the links no joint moves rendered once at construction, and each message one string formatting over
prebuilt templates. Numbers are written as integer millionths with an exponent (``123456e-6``, a JSON number):
formatting integers takes half the time of fixed decimals and a third of ``repr``, and 1 µm and 1e-6 rad are far
below anything a viewer shows. Only the first link of each moving joint is sent per step; every other frame is
fixed to one of those (or to ``world``) and sent once, on the static channel.
"""

from __future__ import annotations

import json
import math
from functools import cache

import numpy as np
import pinocchio as pin

from kinematics.cell_model import CellModel

from .channels import ROOT_FRAME

_TS = "\x00"  # the timestamp's place in a template, filled per message
_POSE = '"translation":{"x":%de-6,"y":%de-6,"z":%de-6},"rotation":{"x":%de-6,"y":%de-6,"z":%de-6,"w":%de-6}}'


def _quote(name: str) -> str:
    return json.dumps(name)


@cache
def transform_template(parent: str, child: str) -> str:
    """One transform with the timestamp to fill in and %-placeholders for x, y, z, qx, qy, qz, qw."""
    head = f'{{"timestamp":{_TS},"parent_frame_id":{_quote(parent)},"child_frame_id":{_quote(child)},'
    return head.replace("%", "%%") + _POSE


def _millionths(values: np.ndarray) -> list[int]:
    return np.rint(values * 1e6).astype(np.int64).tolist()


def timestamp_json(stamp_ns: int) -> str:
    sec, nsec = divmod(max(0, int(stamp_ns)), 1_000_000_000)
    return f'{{"sec":{sec},"nsec":{nsec}}}'


def se3_pose(m: pin.SE3) -> list[float]:
    """x, y, z, qx, qy, qz, qw of a placement."""
    return pin.SE3ToXYZQUAT(m).tolist()


class CellFrames:
    """The whole cell's configuration, set arm by arm, and its frames as FrameTransforms messages.

    Frames: each robot's links (``<robot>/<link>``, every link of its URDF) and each arm's tool (``tool/<arm>``).
    Per moving joint, the first link it carries is a child of ``world`` posed by forward kinematics
    (:meth:`transforms_json`, ``moving``); every other frame is fixed to one of those or to ``world`` (URDF fixed
    joints, the robots' bases, the tool offsets) and given once (:meth:`static_poses`, ``static``). One tree,
    one root, and per step only as many transforms as the cell has moving joints."""

    def __init__(self, cell: CellModel):
        model = cell.model
        self.cell = cell
        self.model, self.data = model, model.createData()
        self.q = cell.rest_q.copy()
        names = {i: f.name for i, f in enumerate(model.frames) if f.type == pin.FrameType.BODY}
        self.links = list(names.values())  # Pinocchio's <robot>/<link>: the URDF's link names
        names.update({a.tool_frame: f"tool/{a.name}" for a in cell.arms})
        primary: dict[int, int] = {}  # joint -> its first link
        for i in names:
            j = model.frames[i].parentJoint
            if j > 0 and model.frames[i].type == pin.FrameType.BODY:
                primary.setdefault(j, i)
        self._moving = list(primary.values())
        pin.framesForwardKinematics(model, self.data, self.q)
        self._static = []
        for i, name in names.items():
            f = model.frames[i]
            if f.parentJoint == 0:
                self._static.append((ROOT_FRAME, name, se3_pose(self.data.oMf[i])))
            elif i != primary.get(f.parentJoint):
                base = primary[f.parentJoint]
                rel = model.frames[base].placement.actInv(f.placement)
                self._static.append((names[base], name, se3_pose(rel)))
        self.moving = [names[i] for i in self._moving]
        self.static = [child for _, child, _ in self._static]
        self._template = ",".join(transform_template(ROOT_FRAME, names[i]) for i in self._moving)
        self._arm_idx = {a.name: a.q_idx for a in cell.arms}

    def set_arm(self, arm: str, q_arm: np.ndarray) -> None:
        self.q[self._arm_idx[arm]] = q_arm

    def static_poses(self) -> list[tuple[str, str, list[float]]]:
        """(parent, child, pose) of the fixed frames, for :func:`pose_transforms_json`."""
        return list(self._static)

    def transforms_json(self, stamp_ns: int) -> bytes | None:
        """The moving frames at the current configuration, stamped ``stamp_ns``; None if FK is not finite."""
        model, data = self.model, self.data
        pin.forwardKinematics(model, data, self.q)
        pin.updateFramePlacements(model, data)
        oMf = data.oMf
        values = np.concatenate([pin.SE3ToXYZQUAT(oMf[i]) for i in self._moving])
        if not np.isfinite(values).all():
            return None
        body = self._template % tuple(_millionths(values))
        return ('{"transforms":[' + body.replace(_TS, timestamp_json(stamp_ns)) + "]}").encode()


def pose_transforms_json(children: list[tuple[str, str, list[float]]], stamp_ns: int) -> bytes | None:
    """FrameTransforms of ``(parent, child, [x, y, z, qx, qy, qz, qw])`` poses; the quaternions are normalised,
    and None is returned for a non-finite pose or a zero quaternion (input is not trusted)."""
    rows = []
    for _, _, pose in children:
        x, y, z, qx, qy, qz, qw = (float(v) for v in pose)
        n = math.sqrt(qx * qx + qy * qy + qz * qz + qw * qw)
        if not (math.isfinite(x + y + z) and math.isfinite(n) and n > 1e-9):
            return None
        rows.append((x, y, z, qx / n, qy / n, qz / n, qw / n))
    # every pose in one conversion (as _millionths, a row per pose): value for value the same
    ints: list[list[int]] = np.rint(np.array(rows) * 1e6).astype(np.int64).tolist() if rows else []
    parts = [transform_template(parent, child) % tuple(v) for (parent, child, _), v in zip(children, ints)]
    return ('{"transforms":[' + ",".join(parts).replace(_TS, timestamp_json(stamp_ns)) + "]}").encode()
