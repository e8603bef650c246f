"""A cell loaded into one Pinocchio model: every robot placed at its base, every arm's joints and tool frame.

One model for the whole cell means one forward-kinematics and one Jacobian pass per evaluation, however many
arms there are; the arms stay independent because each owns its own columns of q, except that the arms of a
robot on a mobile base share the base's three (kinematics/blocks.py).
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass
from functools import cache

import numpy as np
import pinocchio as pin
from numpy.typing import ArrayLike

from schemas.cell import ArmConfig, CellConfig, MobileBaseConfig, Placement, RobotConfig, load_cell_file

from .handles import handle_frame
from .robots import urdf_path, urdf_text


def placement_se3(p: Placement) -> pin.SE3:
    roll, pitch, yaw = np.deg2rad(p.rpy_deg)
    return pin.SE3(pin.rpy.rpyToMatrix(roll, pitch, yaw), np.asarray(p.xyz, dtype=float))


def joint_chain(model: pin.Model, joint: int) -> list[int]:
    """The joints that move ``joint``'s frame: from the root's first joint down to ``joint`` itself."""
    chain = []
    while joint > 0:
        chain.append(joint)
        joint = model.parents[joint]
    return chain[::-1]


def se3_from_xyz_quat(xyz: ArrayLike, quat_xyzw: Iterable[float]) -> pin.SE3:
    """Normalised here: a message's (or pybullet's) quaternion is only as unit as its sender made it."""
    x, y, z, w = quat_xyzw
    # SE3(quaternion, t) takes the quaternion's matrix() itself: the same doubles, one array fewer per call
    return pin.SE3(pin.Quaternion(w, x, y, z).normalized(), np.asarray(xyz, dtype=float))


def handle_in_payload(azimuth_deg: float, radius: float) -> pin.SE3:
    """The nominal grasp (kinematics.handles.handle_frame) as an SE3."""
    return pin.SE3(*handle_frame(azimuth_deg, radius))


BASE_JOINTS = ("base_x", "base_y", "base_yaw")  # a mobile base's joints, first in its arm's block of q


def base_start(p: Placement) -> np.ndarray:
    """A mobile base's start configuration (x, y, yaw) from the robot's ``base`` placement."""
    return np.array([p.xyz[0], p.xyz[1], np.deg2rad(p.rpy_deg[2])])


def add_mobile_base(model: pin.Model, robot: RobotConfig, base: MobileBaseConfig) -> int:
    """Append x, y (prismatic) and yaw (revolute about z) joints at the cell's origin, and a frame on the yaw
    joint that the robot is mounted to, at the placement's height, roll and pitch: with q_base = the placement's
    x, y and yaw the robot sits where a fixed cell would put it. Returns the mount frame's id."""
    start = base_start(robot.base)
    v_lin, v_yaw = base.velocity
    turn = 2 * np.pi * base.turns
    spans = (base.travel, base.travel, turn)
    parent = 0
    for name, joint, v, s0, span in zip(
        BASE_JOINTS, (pin.JointModelPX(), pin.JointModelPY(), pin.JointModelRZ()), (v_lin, v_lin, v_yaw), start, spans
    ):
        parent = model.addJoint(
            parent,
            joint,
            pin.SE3.Identity(),
            f"{robot.name}/{name}",
            np.array([1e6]),
            np.array([v]),
            np.array([s0 - span]),
            np.array([s0 + span]),
        )
    roll, pitch, _ = np.deg2rad(robot.base.rpy_deg)
    mount = pin.SE3(pin.rpy.rpyToMatrix(roll, pitch, 0.0), np.array([0.0, 0.0, robot.base.xyz[2]]))
    return model.addFrame(pin.Frame(f"{robot.name}/mobile_base", parent, 0, mount, pin.FrameType.OP_FRAME))


@cache
def robot_model(kind: str) -> pin.Model:
    """The kinematic model of one robot, in its own base frame. Cached: callers copy before changing it."""
    return pin.buildModelFromUrdf(str(urdf_path(kind)))


def model_from_urdf_text(xml: str) -> pin.Model:
    return pin.buildModelFromXML(xml)


@dataclass(frozen=True, eq=False)
class Arm:
    name: str
    robot: str
    kind: str
    joint_names: tuple[str, ...]
    q_idx: np.ndarray
    tool_frame: int
    tool_parent: str
    tool_offset: Placement
    lower: np.ndarray
    upper: np.ndarray
    velocity: np.ndarray
    acceleration: np.ndarray | None  # the limiter's bounds (rad/s^2, rad/s^3), None where the cell gives none
    jerk: np.ndarray | None
    rest_q: np.ndarray
    handle: pin.SE3  # nominal grasp in the payload frame
    base: Placement  # on a mobile base: where it starts
    mobile_base: MobileBaseConfig | None = None  # its x, y, yaw are then the first three of joint_names

    @property
    def nq(self) -> int:
        return len(self.q_idx)

    @property
    def n_base(self) -> int:
        """How many of the arm's joints are its base's (0 on a fixed base)."""
        return 0 if self.mobile_base is None else len(BASE_JOINTS)

    @property
    def base_idx(self) -> np.ndarray:
        """The base's x, y, yaw in the cell's q (empty on a fixed base)."""
        return self.q_idx[: self.n_base]


@dataclass(frozen=True, eq=False)
class MobileBase:
    """A robot's mobile base: its x, y, yaw in the cell's q, shared by every arm of the robot."""

    robot: str
    q_idx: np.ndarray  # (3,)
    config: MobileBaseConfig
    arms: tuple[int, ...]  # the arms it carries, indices into CellModel.arms


class CellModel:
    def __init__(self, config: CellConfig, urdf_xml: dict[str, str] | None = None):
        """``urdf_xml`` (robot kind -> URDF text) overrides the repository's URDFs, e.g. those stored in a log."""
        self.config = config
        model = pin.Model()
        arms: list[Arm] = []
        for robot in config.robots:
            base_model = (
                model_from_urdf_text(urdf_xml[robot.kind])
                if urdf_xml and robot.kind in urdf_xml
                else robot_model(robot.kind)
            )
            sub = _prefixed(base_model, robot.name)
            if robot.mobile_base is None:
                model = pin.appendModel(model, sub, 0, placement_se3(robot.base))
            else:
                mount = add_mobile_base(model, robot, robot.mobile_base)
                model = pin.appendModel(model, sub, mount, pin.SE3.Identity())
            for arm_cfg in robot.arms:
                arms.append(self._make_arm(model, robot, arm_cfg))
        self.model = model
        self.data = model.createData()
        # Frame ids shift when later robots are appended: resolve them again on the final model.
        self.arms = [self._rebind(a) for a in arms]
        self.home = placement_se3(config.payload.home)
        self.nq = model.nq
        self.lower = model.lowerPositionLimit.copy()
        self.upper = model.upperPositionLimit.copy()
        self.rest_q = pin.neutral(model)
        for a in self.arms:
            self.rest_q[a.q_idx] = a.rest_q
        self.bases = [
            MobileBase(
                r.name,
                next(a.base_idx for a in self.arms if a.robot == r.name).copy(),
                r.mobile_base,
                tuple(i for i, a in enumerate(self.arms) if a.robot == r.name),
            )
            for r in config.robots
            if r.mobile_base is not None
        ]

    @classmethod
    def load(cls, name_or_path: str) -> CellModel:
        return cls(load_cell_file(name_or_path))

    def arm(self, name: str) -> Arm:
        for a in self.arms:
            if a.name == name:
                return a
        raise KeyError(f"no arm {name!r} in cell {self.config.name!r}; arms: {', '.join(self.config.arm_names)}")

    def meta(self) -> dict:
        """What a log needs to be checked without the repository: the cell as given, and per arm the robot,
        base pose, joint names, tool frame parent and offset, and nominal grasp."""
        return {
            "config": self.config.model_dump(mode="json"),
            "arms": [
                {
                    "name": a.name,
                    "robot": a.robot,
                    "kind": a.kind,
                    "base": a.base.model_dump(mode="json"),
                    "joint_names": list(a.joint_names),
                    "tool_parent": a.tool_parent,
                    "tool_offset": a.tool_offset.model_dump(mode="json"),
                    "handle_in_payload": {
                        "xyz": a.handle.translation.tolist(),
                        "quat_xyzw": pin.Quaternion(a.handle.rotation).coeffs().tolist(),
                    },
                    "lower": a.lower.tolist(),
                    "upper": a.upper.tolist(),
                    "velocity": a.velocity.tolist(),
                    "mobile_base": None if a.mobile_base is None else a.mobile_base.kind,
                }
                for a in self.arms
            ],
        }

    def urdf_texts(self) -> dict[str, str]:
        return {kind: urdf_text(kind) for kind in sorted({r.kind for r in self.config.robots})}

    @classmethod
    def from_meta(cls, meta: dict, urdf_xml: dict[str, str] | None = None) -> CellModel:
        return cls(CellConfig.model_validate(meta["config"]), urdf_xml)

    @property
    def has_limits(self) -> bool:
        return all(a.acceleration is not None for a in self.arms)

    def joint_limits(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(velocity, acceleration, jerk) bounds over the cell's q; raises if the cell file gives none."""
        missing = [a.name for a in self.arms if a.acceleration is None]
        if missing:
            raise ValueError(
                f"cell {self.config.name!r} gives no acceleration and jerk limits for arm(s) {', '.join(missing)}"
                " (limits: in the cell file); the command limiter needs them"
            )
        v, acc, jerk = np.empty(self.nq), np.empty(self.nq), np.empty(self.nq)
        for a in self.arms:
            v[a.q_idx], acc[a.q_idx], jerk[a.q_idx] = a.velocity, a.acceleration, a.jerk
        return v, acc, jerk

    def handle_targets(self, payload: pin.SE3) -> list[pin.SE3]:
        return [payload * a.handle for a in self.arms]

    def tool_poses(self, q: np.ndarray) -> list[pin.SE3]:
        pin.framesForwardKinematics(self.model, self.data, q)
        return [pin.SE3(self.data.oMf[a.tool_frame]) for a in self.arms]

    @property
    def diff_drive_q(self) -> np.ndarray:
        """(k, 3): each differential-drive base's x, y, yaw in q (k = 0: none)."""
        d = [b.q_idx for b in self.bases if b.config.kind == "diff_drive"]  # once a robot, whatever its arms
        return np.array(d, dtype=int).reshape(-1, 3)

    def limited_q(self) -> np.ndarray:
        """The joints a command limiter bounds: all but the differential-drive bases' (their heading planner
        bounds those, along their arcs, services/planner/core/heading.py), in q's order."""
        return np.setdiff1d(np.arange(self.nq), self.diff_drive_q.ravel())

    @property
    def mobile(self) -> bool:
        return any(a.mobile_base is not None for a in self.arms)

    def _make_arm(self, model: pin.Model, robot: RobotConfig, cfg: ArmConfig) -> Arm:
        robot_name, kind, base, mb = robot.name, robot.kind, robot.base, robot.mobile_base
        parent_name = f"{robot_name}/{cfg.tool_parent}"
        if not model.existFrame(parent_name):
            raise ValueError(f"arm {cfg.name!r}: tool_parent {cfg.tool_parent!r} is not a link or frame of {kind}")
        parent_id = model.getFrameId(parent_name)
        parent = model.frames[parent_id]
        chain = joint_chain(model, parent.parentJoint)
        joint_names = tuple(model.names[j].split("/", 1)[1] for j in chain)
        q_idx = np.array([model.joints[j].idx_q for j in chain], dtype=int)
        given = dict(cfg.rest_q)
        n_base = 0 if mb is None else len(BASE_JOINTS)
        if mb is not None:
            if joint_names[:n_base] != BASE_JOINTS:
                raise ValueError(f"arm {cfg.name!r}: the URDF of {kind} names a joint like a mobile base's")
            given.update(zip(BASE_JOINTS, base_start(base).tolist()))
        missing = set(joint_names) - set(given)
        extra = set(given) - set(joint_names)
        if missing or extra:
            raise ValueError(
                f"arm {cfg.name!r}: rest_q must name exactly the joints {list(joint_names)}"
                f" (missing {sorted(missing)}, unknown {sorted(extra)})"
            )
        rest = np.array([given[n] for n in joint_names])
        acc = jerk = None
        arm_joints = joint_names[n_base:]
        if cfg.limits is not None:
            for what, values in (("acceleration", cfg.limits.acceleration), ("jerk", cfg.limits.jerk)):
                if set(values) != set(arm_joints):
                    raise ValueError(
                        f"arm {cfg.name!r}: limits.{what} must name exactly the joints {list(arm_joints)}"
                        f" (missing {sorted(set(arm_joints) - set(values))},"
                        f" unknown {sorted(set(values) - set(arm_joints))})"
                    )
            acc = np.array([cfg.limits.acceleration[n] for n in arm_joints])
            jerk = np.array([cfg.limits.jerk[n] for n in arm_joints])
            if mb is not None:
                (a_lin, a_yaw), (j_lin, j_yaw) = mb.acceleration, mb.jerk_bounds
                acc = np.concatenate([[a_lin, a_lin, a_yaw], acc])
                jerk = np.concatenate([[j_lin, j_lin, j_yaw], jerk])
        lower, upper = model.lowerPositionLimit[q_idx], model.upperPositionLimit[q_idx]
        if np.any(rest < lower) or np.any(rest > upper):
            raise ValueError(f"arm {cfg.name!r}: rest_q outside the joint limits")
        tool_name = f"tool/{cfg.name}"
        model.addFrame(
            pin.Frame(
                tool_name,
                parent.parentJoint,
                parent_id,
                parent.placement * placement_se3(cfg.tool_offset),
                pin.FrameType.OP_FRAME,
            )
        )
        radius = self.config.payload.handle_radius
        return Arm(
            cfg.name,
            robot_name,
            kind,
            joint_names,
            q_idx,
            -1,
            cfg.tool_parent,
            cfg.tool_offset,
            lower.copy(),
            upper.copy(),
            model.velocityLimit[q_idx].copy(),
            acc,
            jerk,
            rest,
            handle_in_payload(cfg.handle_azimuth_deg, radius),
            base,
            mb,
        )

    def _rebind(self, arm: Arm) -> Arm:
        from dataclasses import replace

        return replace(arm, tool_frame=self.model.getFrameId(f"tool/{arm.name}"))


def _prefixed(model: pin.Model, prefix: str) -> pin.Model:
    """A copy of ``model`` with every joint and frame name under ``prefix/``, so robots of one kind can coexist."""
    out = pin.Model(model)
    for i in range(out.njoints):
        if i > 0:
            out.names[i] = f"{prefix}/{out.names[i]}"
    for i in range(len(out.frames)):
        f = out.frames[i]
        if f.name != "universe":
            f.name = f"{prefix}/{f.name}"
            out.frames[i] = f
    return out
