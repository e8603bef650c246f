"""The cell as a pybullet world: every robot at its base, each arm's joints position-controlled towards its last
command, a visual payload sphere. No network; the service steps it in real time.

A robot on a mobile base (kinematics/cell_model.py) is moved kinematically, not by wheels and contacts: each
physics step its base pose goes towards the commanded x, y, yaw at most at the base's velocity bounds (in real
time: what a stalled stepping loop dropped, the bases make up, ``World.lost``), along the straight line (omni) or,
never sideways (diff_drive), along the arc from its heading through the commanded position and then on the spot
to the commanded heading (kinematics/mobile_base.py's ``drive_towards``: a command on an arc from the one before,
as the planner's are, is that arc), and pybullet's fixed base is put there (resetBasePositionAndOrientation); the
arm's joints stay motor-driven on top. A base is the robot's: a YuMi's two
arms ride one, which goes towards the base part of the last command of either arm (the planner sends both the
same base joints).

Joint order everywhere is the cell's (``CellModel.arms[i].joint_names``); pybullet's joint indices are looked up
by name once, so a URDF that orders its joints differently still lines up.
"""

from __future__ import annotations

import re
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pinocchio as pin
import pybullet

from kinematics.cell_model import CellModel, placement_se3, se3_from_xyz_quat
from kinematics.mobile_base import drive_towards
from kinematics.robots import urdf_path
from kinematics.rotations import matrix_to_quat_floats

# The real time a stalled stepping loop dropped, which the kinematic bases drive on top of their physics steps
# (World.lost): up to this many physics steps' worth more a step, and at most this much kept.
LOST_TIME_SHARE = 3.0
MAX_LOST_S = 2.0


class WorldError(ValueError):
    """A cell the world cannot be built from, or a command it cannot take; the message says which and why."""


@dataclass(frozen=True)
class Gains:
    """pybullet's POSITION_CONTROL motor: a velocity constraint solved each step with
    v* = position_gain * (q* - q) / dt - velocity_gain * dq, capped at the URDF velocity limit, its impulse capped
    by force * dt.

    position_gain 0.3 at 1 ms gives a correction time constant of about 3 ms, well below a 144 Hz command
    period. Measured with gravity on (3 UR5, 2 YuMi): a 1.3 rad step settles to < 1e-6 rad within 0.5 s, and a
    144 Hz planner stream at ~0.3 m/s is tracked to ~0.4 mm at the tool (0.9 mm at gain 0.2, 0.8 mm at 0.8).
    ``force_scale`` multiplies each joint's URDF effort limit, the force the motor may use.

    There is no velocity feed-forward: a command's dq held after the stream stops leaves a steady offset of
    velocity_gain * dq * dt / position_gain (0.8 mm seen at the tool), and tracking was no better with it.
    """

    position_gain: float = 0.3
    velocity_gain: float = 1.0
    force_scale: float = 1.0


@dataclass(frozen=True, eq=False)
class ArmBinding:
    name: str
    body: int
    joints: tuple[int, ...]  # pybullet joint indices, in the cell's joint order
    joint_names: tuple[str, ...]
    forces: np.ndarray  # N or Nm, the URDF effort limit times Gains.force_scale
    max_velocity: np.ndarray  # rad/s or m/s, the URDF velocity limit
    tool_link: int  # pybullet link index of the tool parent
    tool_offset: pin.SE3
    n_base: int = 0  # the arm's first n_base joints (cell order) are its mobile base's x, y, yaw
    base: int = -1  # its robot's base, an index into World.bases (-1: a fixed base)


@dataclass(frozen=True, eq=False)
class BaseBinding:
    """A robot's mobile base, moved by the world: its body, kind, velocity bounds and mount, its x, y, yaw in q."""

    robot: str
    body: int
    kind: str
    velocity: np.ndarray  # (3,) m/s, m/s, rad/s
    mount: pin.SE3  # the robot on its base: height, roll, pitch
    q_idx: np.ndarray  # (3,) in the cell's q
    inertial: pin.SE3  # the root link's inertial frame in it: pybullet places a base by that frame


class World:
    """``with World(cell) as world: world.command(arm, q); world.step(); world.joint_state(arm)``."""

    def __init__(
        self,
        cell: CellModel,
        *,
        gui: bool = False,
        time_step: float = 1e-3,
        gravity: bool = True,
        q0: np.ndarray | None = None,
        gains: Gains = Gains(),
    ):
        if not time_step > 0:
            raise WorldError(f"time_step must be positive, got {time_step}")
        self.cell = cell
        self.time_step = time_step
        self.gains = gains
        self.steps = 0
        self._lost_s = 0.0  # real time the stepping loop dropped, which the mobile bases still drive (``lost``)
        self.gui = gui
        self._tmp = tempfile.TemporaryDirectory(prefix="simulator-urdf-")
        self.client = pybullet.connect(pybullet.GUI if gui else pybullet.DIRECT)
        if self.client < 0:
            self._tmp.cleanup()
            raise WorldError("pybullet could not open its " + ("GUI (is there a display?)" if gui else "DIRECT client"))
        try:
            self._build(cell, gravity)
            if gui:
                pybullet.resetDebugVisualizerCamera(
                    cameraDistance=2.0,
                    cameraYaw=40.0,
                    cameraPitch=-30.0,
                    cameraTargetPosition=cell.home.translation.tolist(),
                    physicsClientId=self.client,
                )
            self.reset(cell.rest_q if q0 is None else q0)
        except BaseException:
            self.close()
            raise

    def __enter__(self) -> World:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def close(self) -> None:
        if self.client is not None and self.client >= 0 and pybullet.isConnected(self.client):
            pybullet.disconnect(self.client)
        self.client = None
        self._tmp.cleanup()

    # --- building -----------------------------------------------------------------------------------------
    def _build(self, cell: CellModel, gravity: bool) -> None:
        c = self.client
        pybullet.setTimeStep(self.time_step, physicsClientId=c)
        pybullet.setGravity(0.0, 0.0, -9.81 if gravity else 0.0, physicsClientId=c)
        bodies: dict[str, int] = {}
        for robot in cell.config.robots:
            base = placement_se3(robot.base)
            bodies[robot.name] = self._load(urdf_path(robot.kind), base)
        self.bases = [
            BaseBinding(
                b.robot,
                bodies[b.robot],
                b.config.kind,
                cell.arms[b.arms[0]].velocity[:3].copy(),
                self._mount(next(r for r in cell.config.robots if r.name == b.robot).base),
                b.q_idx.copy(),
                se3_from_xyz_quat(*pybullet.getDynamicsInfo(bodies[b.robot], -1, physicsClientId=c)[3:5]),
            )
            for b in cell.bases
        ]
        base_of = {b.robot: k for k, b in enumerate(self.bases)}
        self.arms: list[ArmBinding] = [self._bind(a, bodies[a.robot], base_of.get(a.robot, -1)) for a in cell.arms]
        self._by_name = {a.name: i for i, a in enumerate(self.arms)}
        payload = cell.config.payload
        visual = pybullet.createVisualShape(
            pybullet.GEOM_SPHERE, radius=payload.diameter / 2, rgbaColor=(0.9, 0.55, 0.1, 0.6), physicsClientId=c
        )
        # No collision shape and no mass: the sphere shows the target, it never pushes an arm.
        self.payload_body = pybullet.createMultiBody(
            baseMass=0.0,
            baseCollisionShapeIndex=-1,
            baseVisualShapeIndex=visual,
            basePosition=cell.home.translation.tolist(),
            baseOrientation=matrix_to_quat_floats(cell.home.rotation),
            physicsClientId=c,
        )

    def _load(self, path: Path, base: pin.SE3) -> int:
        """loadURDF places the URDF root link frame (not its inertial frame) at ``base``, as Pinocchio does."""
        kwargs = dict(
            basePosition=base.translation.tolist(),
            baseOrientation=matrix_to_quat_floats(base.rotation),
            useFixedBase=True,
            physicsClientId=self.client,
            # Without a window nothing draws the visual meshes, and parsing them was 0.3 s of the 0.33 s each UR5
            # took (a restart's start-up); the collision shapes, inertias and so the dynamics are the same.
            flags=0 if self.gui else pybullet.URDF_IGNORE_VISUAL_SHAPES,
        )
        try:
            return pybullet.loadURDF(str(path), **kwargs)
        except pybullet.error:
            # Meshes that cannot be resolved fail the whole load; without shapes the kinematics and inertias
            # are the same, only the picture and contacts are lost.
            text = re.sub(r"<(visual|collision)\b.*?</\1>", "", path.read_text(), flags=re.S)
            bare = Path(self._tmp.name) / path.name
            bare.write_text(text)
            return pybullet.loadURDF(str(bare), **kwargs)

    @staticmethod
    def _mount(p) -> pin.SE3:
        roll, pitch, _ = np.deg2rad(p.rpy_deg)
        return pin.SE3(pin.rpy.rpyToMatrix(roll, pitch, 0.0), np.array([0.0, 0.0, p.xyz[2]]))

    def _bind(self, arm, body: int, base: int) -> ArmBinding:
        c = self.client
        joints: dict[str, tuple[int, float]] = {}
        links: dict[str, int] = {pybullet.getBodyInfo(body, physicsClientId=c)[0].decode(): -1}
        for i in range(pybullet.getNumJoints(body, physicsClientId=c)):
            info = pybullet.getJointInfo(body, i, physicsClientId=c)
            joints[info[1].decode()] = (i, float(info[10]))
            links[info[12].decode()] = i
        names = arm.joint_names[arm.n_base :]  # a mobile base's joints are the world's to move, not pybullet's
        missing = [n for n in names if n not in joints]
        if missing:
            raise WorldError(f"arm {arm.name!r}: joints {missing} are not in the {arm.kind} URDF pybullet loaded")
        if arm.tool_parent not in links:
            raise WorldError(
                f"arm {arm.name!r}: tool parent {arm.tool_parent!r} is not a link of the {arm.kind} "
                f"URDF (pybullet sees links, not extra frames)"
            )
        idx = tuple(joints[n][0] for n in names)
        forces = np.array([joints[n][1] for n in names]) * self.gains.force_scale
        if np.any(forces <= 0):
            raise WorldError(f"arm {arm.name!r}: a joint has no effort limit in the URDF, so no motor force")
        tool_offset = placement_se3(arm.tool_offset)
        return ArmBinding(
            arm.name,
            body,
            idx,
            tuple(names),
            forces,
            arm.velocity[arm.n_base :].copy(),
            links[arm.tool_parent],
            tool_offset,
            arm.n_base,
            base,
        )

    # --- state --------------------------------------------------------------------------------------------
    def reset(self, q: np.ndarray) -> None:
        """Teleport every joint to the cell configuration ``q`` at rest and hold it there."""
        q = np.asarray(q, dtype=float)
        if q.shape != (self.cell.nq,):
            raise WorldError(f"a cell configuration has {self.cell.nq} joints, got shape {q.shape}")
        for binding, arm in zip(self.arms, self.cell.arms):
            for j, v in zip(binding.joints, q[arm.q_idx][arm.n_base :]):
                pybullet.resetJointState(binding.body, j, float(v), 0.0, physicsClientId=self.client)
        self._target_q = [q[a.q_idx].copy() for a in self.cell.arms]
        self._base_q = [q[b.q_idx].copy() for b in self.bases]
        self._base_dq = [np.zeros(3) for _ in self.bases]
        self._base_goal = [q[b.q_idx].copy() for b in self.bases]
        for k in range(len(self.bases)):
            self._place_base(k)
        for i in range(len(self.arms)):
            self._drive(i)

    def arm_index(self, name: str) -> int:
        try:
            return self._by_name[name]
        except KeyError:
            raise WorldError(f"no arm {name!r} in the world; arms: {', '.join(self._by_name)}") from None

    def command(self, arm: str, q) -> None:
        """Drive ``arm`` towards ``q`` (cell joint order) from the next step on."""
        i = self.arm_index(arm)
        n = len(self.arms[i].joints) + self.arms[i].n_base
        q = np.asarray(q, dtype=float)
        if q.shape != (n,):
            raise WorldError(f"arm {arm!r} has {n} joints, got q of shape {q.shape}")
        if not np.all(np.isfinite(q)):
            raise WorldError(f"arm {arm!r}: command is not finite")
        self._target_q[i] = q
        if self.arms[i].base >= 0:
            self._base_goal[self.arms[i].base] = q[: self.arms[i].n_base].copy()
        self._drive(i)

    def _drive(self, i: int) -> None:
        # One call per joint: only setJointMotorControl2 takes maxVelocity. Without that cap a large command
        # step asks the motor for hundreds of rad/s and the force-limited arm rings for a second; with it the
        # joint slews at its URDF velocity limit, as a real controller would.
        b, g, c = self.arms[i], self.gains, self.client
        for j, q, f, v in zip(b.joints, self._target_q[i][b.n_base :], b.forces, b.max_velocity):
            pybullet.setJointMotorControl2(
                b.body,
                j,
                pybullet.POSITION_CONTROL,
                targetPosition=float(q),
                targetVelocity=0.0,
                force=float(f),
                maxVelocity=float(v),
                positionGain=g.position_gain,
                velocityGain=g.velocity_gain,
                physicsClientId=c,
            )

    def _place_base(self, k: int) -> None:
        b = self.bases[k]
        x, y, yaw = self._base_q[k]
        # resetBasePositionAndOrientation takes the root's inertial frame (loadURDF the link frame): a YuMi's is
        # at (-0.02, 0, 0.114) m in its link frame, a UR5's at it
        pose = pin.SE3(pin.rpy.rpyToMatrix(0.0, 0.0, yaw), np.array([x, y, 0.0])) * b.mount * b.inertial
        pybullet.resetBasePositionAndOrientation(
            b.body, pose.translation.tolist(), matrix_to_quat_floats(pose.rotation), physicsClientId=self.client
        )

    def lost(self, seconds: float) -> None:
        """The stepping loop dropped ``seconds`` of real time (an overrun: it fell too far behind). A robot's base
        does not stand still while its simulator stalls, and at the bounds its commands ask for (the planner
        drives them at 0.95 of them) it could never make up that time: live, at load 10-16, a simulated base
        fell up to 1.1 m behind its commands for seconds. So the bases drive it on top of the next physics steps,
        up to ``LOST_TIME_SHARE`` more a step (their bounds in real time, not in simulated time), until it is
        made up or not needed (a base at its command lets it go); at most ``MAX_LOST_S`` is kept."""
        if np.isfinite(seconds) and seconds > 0:
            self._lost_s = min(self._lost_s + float(seconds), MAX_LOST_S)

    def _move_bases(self) -> None:
        """One physics step of every mobile base towards its command (see the module's docstring)."""
        extra = min(self._lost_s, LOST_TIME_SHARE * self.time_step)
        self._lost_s -= extra
        dt = self.time_step + extra
        for k, b in enumerate(self.bases):
            cur, goal = self._base_q[k], self._base_goal[k]
            delta = goal - cur
            if not np.any(delta):
                self._base_dq[k] = np.zeros(3)
                continue
            if b.kind == "diff_drive":
                step = drive_towards(cur, goal, min(b.velocity[0], b.velocity[1]) * dt, b.velocity[2] * dt) - cur
            else:
                f = min(1.0, float(np.min(b.velocity * dt / np.maximum(np.abs(delta), 1e-300))))
                step = f * delta
            self._base_q[k] = cur + step
            self._base_dq[k] = step / self.time_step
            self._place_base(k)

    def step(self, n: int = 1) -> None:
        for _ in range(n):
            self._move_bases()
            pybullet.stepSimulation(physicsClientId=self.client)
        self.steps += n

    @property
    def time(self) -> float:
        """Simulated seconds since the world was built."""
        return self.steps * self.time_step

    def joint_state(self, arm: str) -> tuple[np.ndarray, np.ndarray]:
        """(q, dq) of ``arm`` in the cell's joint order."""
        i = self.arm_index(arm)
        b = self.arms[i]
        states = pybullet.getJointStates(b.body, list(b.joints), physicsClientId=self.client)
        q, dq = np.array([s[0] for s in states]), np.array([s[1] for s in states])
        if b.base >= 0:
            q, dq = np.concatenate([self._base_q[b.base], q]), np.concatenate([self._base_dq[b.base], dq])
        return q, dq

    def q(self) -> np.ndarray:
        """The cell configuration (Pinocchio's joint layout) as pybullet has it now."""
        q = np.zeros(self.cell.nq)
        for b, arm in zip(self.arms, self.cell.arms):
            q[arm.q_idx] = self.joint_state(b.name)[0]
        return q

    def tool_pose(self, arm: str) -> pin.SE3:
        """The arm's tool frame in the cell frame, from pybullet's own forward kinematics."""
        b = self.arms[self.arm_index(arm)]
        if b.tool_link == -1:
            pos, quat = pybullet.getBasePositionAndOrientation(b.body, physicsClientId=self.client)
            inertial = pybullet.getDynamicsInfo(b.body, -1, physicsClientId=self.client)[3:5]
            link = se3_from_xyz_quat(pos, quat) * se3_from_xyz_quat(*inertial).inverse()
        else:
            s = pybullet.getLinkState(b.body, b.tool_link, computeForwardKinematics=True, physicsClientId=self.client)
            # The centre-of-mass pose (double precision) times the inverse inertial offset is the link frame;
            # s[4]/s[5] would give it too, but in single precision.
            link = se3_from_xyz_quat(s[0], s[1]) * se3_from_xyz_quat(s[2], s[3]).inverse()
        return link * b.tool_offset

    def set_payload(self, position, quat_xyzw) -> None:
        pybullet.resetBasePositionAndOrientation(
            self.payload_body, list(position), list(quat_xyzw), physicsClientId=self.client
        )

    def payload_pose(self) -> pin.SE3:
        return se3_from_xyz_quat(
            *pybullet.getBasePositionAndOrientation(self.payload_body, physicsClientId=self.client)
        )
