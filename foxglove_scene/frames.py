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
from kinematics.joint_kernels import JointTables

from . import frame_kernel, json_kernel
from .channels import ROOT_FRAME
from .frame_kernel import frame_poses
from .json_kernel import IntTemplate

_TS = "\x00"  # the timestamp's place in a template, filled per message
_POSE = '"translation":{"x":%de-6,"y":%de-6,"z":%de-6},"rotation":{"x":%de-6,"y":%de-6,"z":%de-6,"w":%de-6}}'


def _quote(name: str) -> str:
    return json.dumps(name)


@cache
def transform_template(parent: str, child: str) -> str:
    """One transform with the timestamp to fill in and %-placeholders for x, y, z, qx, qy, qz, qw."""
    head = f'{{"timestamp":{_TS},"parent_frame_id":{_quote(parent)},"child_frame_id":{_quote(child)},'
    return head.replace("%", "%%") + _POSE


def timestamp_json(stamp_ns: int) -> str:
    sec, nsec = divmod(max(0, int(stamp_ns)), 1_000_000_000)
    return f'{{"sec":{sec},"nsec":{nsec}}}'


def _message_template(transforms: str) -> IntTemplate:
    """A FrameTransforms message of ``transforms`` (transform_template's, joined), its timestamps' seconds and
    nanoseconds holes too: per transform 9 integers, sec, nsec, then the pose's 7."""
    return IntTemplate('{"transforms":[' + transforms.replace(_TS, '{"sec":%d,"nsec":%d}') + "]}")


def _message_ints(millionths: np.ndarray, stamps_ns: list[int]) -> np.ndarray:
    """(n, T, 7) integer poses and n stamps -> (n, 9 T): a :func:`_message_template`'s holes, row by row."""
    n, t = millionths.shape[:2]
    stamps = np.array([divmod(max(0, int(s)), 1_000_000_000) for s in stamps_ns], dtype=np.int64).reshape(n, 1, 2)
    return np.concatenate((np.broadcast_to(stamps, (n, t, 2)), millionths), axis=2).reshape(n, 9 * t)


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
        # the kernels compiled (or loaded from numba's cache) here, where a recorder starts, not at its first step
        frame_kernel.load()
        json_kernel.load()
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
        self._message = _message_template(self._template)
        self._arm_idx = {a.name: a.q_idx for a in cell.arms}
        # the compiled pass (frame_kernel.py), or None where a joint is not one it covers: pinocchio's then
        tables = JointTables.of(model)
        self._kernel_args: tuple | None = None
        if tables is not None:
            frames = [model.frames[i] for i in self._moving]
            self._kernel_args = (
                tables.parent,
                tables.kind,
                tables.idx_q,
                tables.rot,
                tables.trans,
                np.zeros((model.njoints, 3, 3)),
                np.zeros((model.njoints, 3)),
                np.zeros((6, model.nv)),
                np.array([f.parentJoint for f in frames], dtype=np.int64),
                np.ascontiguousarray([f.placement.rotation for f in frames], dtype=float).reshape(-1, 3, 3),
                np.ascontiguousarray([f.placement.translation for f in frames], dtype=float).reshape(-1, 3),
            )

    def set_arm(self, arm: str, q_arm: np.ndarray) -> None:
        self.q[self._arm_idx[arm]] = q_arm

    def static_poses(self) -> list[tuple[str, str, list[float]]]:
        """(parent, child, pose) of the fixed frames, for :func:`pose_transforms_json`."""
        return list(self._static)

    def set_cell(self, q: np.ndarray) -> None:
        """The whole cell's configuration at once (nq,)."""
        self.q[:] = q

    def poses(self, qs: np.ndarray) -> np.ndarray:
        """(n, 7 F): x, y, z, qx, qy, qz, qw of every moving frame (``moving``'s order) at each of the cell
        configurations ``qs`` (n, nq), as ``pin.SE3ToXYZQUAT(data.oMf[f])`` after pinocchio's forward kinematics."""
        model, data = self.model, self.data
        qs = np.ascontiguousarray(qs, dtype=float).reshape(-1, model.nq)
        out = np.empty((len(qs), 7 * len(self._moving)))
        if self._kernel_args is not None:
            frame_poses(qs, *self._kernel_args, out)
            return out
        for s, q in enumerate(qs):
            pin.forwardKinematics(model, data, q)
            pin.updateFramePlacements(model, data)
            out[s] = np.concatenate([pin.SE3ToXYZQUAT(data.oMf[i]) for i in self._moving])
        return out

    def transforms_json(self, stamp_ns: int) -> bytes | None:
        """The moving frames at the current configuration, stamped ``stamp_ns``; None if FK is not finite."""
        return self.transforms_json_many(self.q[None], [stamp_ns])[0]

    def transforms_json_many(self, qs: np.ndarray, stamps_ns: list[int]) -> list[bytes | None]:
        """:meth:`transforms_json` at each of the cell configurations ``qs`` (n, nq), stamped ``stamps_ns``:
        one compiled call for them all (the offline replay's block of frames)."""
        values = self.poses(qs)
        finite = np.isfinite(values).all(axis=1)
        if not finite.all():
            values[~finite] = 0.0  # those rows are answered None; zeros keep the integer conversion quiet
        ints = np.rint(values * 1e6).astype(np.int64).reshape(len(values), len(self._moving), 7)
        messages = self._message.fill_many(_message_ints(ints, stamps_ns))
        return [m if ok else None for m, ok in zip(messages, finite.tolist())]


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
    # every pose in one conversion (as the moving frames', a row per pose): value for value the same
    ints: list[list[int]] = np.rint(np.array(rows) * 1e6).astype(np.int64).tolist() if rows else []
    parts = [transform_template(parent, child) % tuple(v) for (parent, child, _), v in zip(children, ints)]
    return ('{"transforms":[' + ",".join(parts).replace(_TS, timestamp_json(stamp_ns)) + "]}").encode()


def pose_transforms_json_many(
    frames: list[tuple[str, str]], poses: np.ndarray, stamps_ns: list[int]
) -> list[bytes | None]:
    """:func:`pose_transforms_json` of the same ``(parent, child)`` frames at each of n stamps, ``poses`` (n, P, 7):
    the same bytes, the arithmetic a block at a time (the offline replay's payload and handle targets)."""
    p = np.asarray(poses, dtype=float)
    x, y, z, qx, qy, qz, qw = (p[..., i] for i in range(7))
    n = np.sqrt(qx * qx + qy * qy + qz * qz + qw * qw)  # the same operations, in pose_transforms_json's order
    with np.errstate(invalid="ignore", divide="ignore"):
        ok = (np.isfinite(x + y + z) & np.isfinite(n) & (n > 1e-9)).all(axis=1)
        rows = np.stack((x, y, z, qx / n, qy / n, qz / n, qw / n), axis=-1)
    rows[~ok] = 0.0
    template = _many_template(tuple(frames))
    ints = np.rint(rows * 1e6).astype(np.int64).reshape(len(p), len(frames), 7)
    messages = template.fill_many(_message_ints(ints, stamps_ns))
    return [m if good else None for m, good in zip(messages, ok.tolist())]


@cache
def _many_template(frames: tuple[tuple[str, str], ...]) -> IntTemplate:
    return _message_template(",".join(transform_template(parent, child) for parent, child in frames))
