"""pink's ``OmniwheelTask`` as the peer of our planner on an omnidirectional mobile cell (``ur5_trio_omni``).

pink's task constrains a wheel: the velocity of the wheel's point at the floor contact is zero along the x axis of
a floor frame (the rollers let it slide along y), and the hub stays one wheel radius above the floor's xy-plane
(``pink/tasks/omniwheel_task.py``). Our bases are planar x, y, yaw joints without wheels, so the peer has a model
of its own (``WheeledCell``): our cell's Pinocchio model, copied, plus per base three omniwheels at 120 degrees (a
kiwi drive), each a revolute joint about its radial axle on the base's yaw joint with its hub frame, and per wheel a
floor frame on the yaw joint at floor height whose x axis is the wheel's rolling direction (it turns with the base;
a fixed floor frame would say the rolling direction of a base that had never turned). The wheels are appended
after every joint of our model, so the wheeled q is our q followed by the wheel angles, and the tool frames are
ours: same cell file, same UR5s, same targets.

The peer's costs are the fixed cells' pink peer's scenario-A set-up (``analysis/pink_peer.py``): one FrameTask per
tool (position and orientation cost 1), a PostureTask with cost sqrt(w_reg / w_err) towards the rest pose for the
arm joints, configuration limits. The base joints' posture cost is sqrt(w_reg * weight / w_err) towards the base's
pose of the last frame, as our IK regularises them (``docs/mobile_bases.md``); the wheels have none (they spin
freely). The base's velocity bounds are the cell's (``mobile_base.velocity``, per axis) as a pink VelocityLimit;
the wheels have no velocity bound of their own. Each wheel's OmniwheelTask is a hard equality of pink's QP
(``solve_ik(constraints=...)``, as pink's own rolling example does). One QP solve a frame, pink's intended use.

A three-omniwheel base is holonomic: every planar twist of the base has exactly one triple of wheel speeds, so
with no wheel speed bound the constraint fixes the wheels' spin and leaves the base and the arms free.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
import pink
import pinocchio as pin
from pink.limits import ConfigurationLimit, VelocityLimit
from pink.tasks import FrameTask, OmniwheelTask, PostureTask

from kinematics.cell_model import CellModel
from services.planner.core.planner import Planner, StepOutput

from .pink_peer import FRAME_S, SETTLE_STEPS, SOLVER, peer_output

# The wheels: assumed values for a platform carrying a UR5 (from no product's datasheet). They set how fast the
# wheels spin for a base motion, never the base's or the arms' motion (the base is holonomic, the wheels unbounded).
WHEELS_PER_BASE = 3
WHEEL_RADIUS_M = 0.1
HUB_DISTANCE_M = 0.3  # from the base's yaw axis to each wheel's hub


@dataclass(frozen=True)
class Wheel:
    base: str  # the robot whose base it is under
    joint: str
    hub_frame: str
    floor_frame: str
    v_idx: int  # its speed in the wheeled model's tangent space


class WheeledCell:
    """Our cell's model with omniwheels under every omnidirectional base; q = (our q, wheel angles)."""

    def __init__(self, cell: CellModel):
        kinds = {a.mobile_base.kind for a in cell.arms if a.mobile_base is not None}
        if kinds != {"omni"}:
            raise ValueError(
                f"cell {cell.config.name!r}: pink's OmniwheelTask peer needs every mobile base omnidirectional"
                f" (bases: {sorted(kinds) or 'none'})"
            )
        self.cell = cell
        model = pin.Model(cell.model)
        wheels = []
        for arm in cell.arms:
            if arm.mobile_base is None:
                continue
            yaw = model.getJointId(f"{arm.robot}/base_yaw")
            for i in range(WHEELS_PER_BASE):
                angle = 2.0 * np.pi * i / WHEELS_PER_BASE
                radial = pin.rpy.rpyToMatrix(0.0, 0.0, angle)  # its x axis: the wheel's axle
                hub_at = np.array([HUB_DISTANCE_M * np.cos(angle), HUB_DISTANCE_M * np.sin(angle), WHEEL_RADIUS_M])
                name = f"{arm.robot}/wheel_{i}"
                inf = np.array([np.inf])
                joint = model.addJoint(yaw, pin.JointModelRX(), pin.SE3(radial, hub_at), name, inf, inf, -inf, inf)
                hub = f"{name}/hub"
                model.addFrame(pin.Frame(hub, joint, 0, pin.SE3.Identity(), pin.FrameType.OP_FRAME))
                # x along the rolling direction (the axle turned a quarter about the vertical), at the floor
                rolling = pin.rpy.rpyToMatrix(0.0, 0.0, angle + np.pi / 2)
                floor = f"{name}/floor"
                model.addFrame(pin.Frame(floor, yaw, 0, pin.SE3(rolling, np.zeros(3)), pin.FrameType.OP_FRAME))
                wheels.append(Wheel(arm.robot, name, hub, floor, model.joints[joint].idx_v))
        self.model = model
        self.wheels = wheels
        self.nq = model.nq

    def q(self, cell_q: np.ndarray, wheel_q: np.ndarray | None = None) -> np.ndarray:
        return np.concatenate([cell_q, np.zeros(len(self.wheels)) if wheel_q is None else wheel_q])

    def cell_q(self, q: np.ndarray) -> np.ndarray:
        return q[: self.cell.nq]

    def tool_poses(self, q: np.ndarray, data: pin.Data | None = None) -> list[pin.SE3]:
        data = self.model.createData() if data is None else data
        pin.framesForwardKinematics(self.model, data, q)
        return [pin.SE3(data.oMf[a.tool_frame]) for a in self.cell.arms]


class OmniPeer:
    """One pink QP step a frame towards the handle targets, every wheel rolling by its OmniwheelTask."""

    def __init__(self, cell: CellModel, q0: np.ndarray):
        """``q0``: the cell's configuration to start from (the wheels start at 0)."""
        self.cell = cell
        self.wheeled = w = WheeledCell(cell)
        ik = cell.config.ik
        self.tool_names = [cell.model.frames[a.tool_frame].name for a in cell.arms]
        self.tasks = [FrameTask(n, position_cost=1.0, orientation_cost=1.0) for n in self.tool_names]
        cost = np.zeros(w.model.nv)  # the wheels' stays 0
        velocity = np.full(w.model.nv, np.inf)  # pink's VelocityLimit leaves unbounded joints out
        self._base_idx = np.concatenate([a.base_idx for a in cell.arms]).astype(int)
        for a in cell.arms:
            cost[a.q_idx] = np.sqrt(ik.w_reg / ik.w_err)
            if a.mobile_base is not None:
                cost[a.base_idx] = np.sqrt(ik.w_reg * a.mobile_base.weight / ik.w_err)
                velocity[a.base_idx] = a.velocity[: a.n_base]
        self.posture = PostureTask(cost=cost)
        self._posture_target = w.q(cell.rest_q)
        self.limits = [ConfigurationLimit(w.model), VelocityLimit(w.model, velocity)]
        self.rolling = [OmniwheelTask(wh.hub_frame, wh.floor_frame, WHEEL_RADIUS_M, cost=1.0) for wh in w.wheels]
        self.configuration = pink.Configuration(w.model, w.model.createData(), w.q(q0))
        self.velocity = np.zeros(w.model.nv)  # the last solve's, and where it was solved
        self.q_solved = self.configuration.q.copy()
        self.failures = 0

    def step(self, payload: pin.SE3, dt: float = FRAME_S) -> None:
        for task, target in zip(self.tasks, self.cell.handle_targets(payload)):
            task.set_target(target)
        self._posture_target[self._base_idx] = self.configuration.q[self._base_idx]  # towards the last pose
        self.posture.set_target(self._posture_target)
        self.q_solved = self.configuration.q.copy()
        try:
            v = pink.solve_ik(
                self.configuration,
                [*self.tasks, self.posture],
                dt,
                solver=SOLVER,
                limits=self.limits,
                constraints=self.rolling,
            )
        except (pink.exceptions.NoSolutionFound, pink.exceptions.NotWithinConfigurationLimits):
            self.failures += 1
            self.velocity = np.zeros(self.wheeled.model.nv)
            return
        self.velocity = v
        self.configuration.integrate_inplace(v, dt)

    def errors(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Per arm position (m) and rotation (rad) error against the targets last set, and the rotation about
        the handle bar (the free angle our B-D may use; pink's A set-up holds it at 0 like our A)."""
        data = self.configuration.data
        pos, rot, free = [], [], []
        for a, task in zip(self.cell.arms, self.tasks):
            M, T = data.oMf[a.tool_frame], task.transform_target_to_world
            r = pin.log3(T.rotation.T @ M.rotation)
            pos.append(np.linalg.norm(M.translation - T.translation))
            rot.append(np.linalg.norm(r))
            free.append(r[0])
        return np.array(pos), np.array(rot), np.array(free)

    def rolling_residual(self) -> float:
        """The largest |J v| of the OmniwheelTasks' rows at the last solve's configuration and velocity [m/s]:
        each wheel's contact point along its rolling direction, and its hub's height rate."""
        if not self.rolling:
            return 0.0
        cfg = pink.Configuration(self.wheeled.model, self.wheeled.model.createData(), self.q_solved)
        return float(max(np.max(np.abs(t.compute_jacobian(cfg) @ self.velocity)) for t in self.rolling))


class PinkOmniPlanner:
    """The OmniwheelTask peer behind our planner's interface, for the offline replay (``replay(...,
    planner_factory=PinkOmniPlanner)``) and the mobile report: its log is measured exactly as ours."""

    scenario = "pink"
    warm_start = "pink"

    def __init__(self, cell: CellModel):
        self.cell = cell
        self.regularization = cell.config.ik.regularization
        WheeledCell(cell)  # refuses a cell it cannot wheel before the replay starts
        self._our = Planner(cell, "A")  # its start, its m's Jacobians
        self.manip = self._our.manip
        self.peer: OmniPeer | None = None

    def start(self) -> np.ndarray:
        """From where our scenario A settles at home, then settled by pink's own steps at home (as the fixed
        cells' pink peer, and as our start settles ours)."""
        self.peer = OmniPeer(self.cell, self._our.start())
        for _ in range(SETTLE_STEPS):
            q_was = self.peer.configuration.q.copy()
            self.peer.step(self.cell.home)
            if np.max(np.abs(self.peer.configuration.q - q_was)) < 1e-6:
                break
        return self.peer.wheeled.cell_q(self.peer.configuration.q).copy()

    def step(self, payload: pin.SE3, dt_s: float | None = None) -> StepOutput:
        if self.peer is None:
            raise RuntimeError("call start() before step()")
        t0 = time.perf_counter()
        self.peer.step(payload, FRAME_S if dt_s is None else dt_s)
        elapsed = time.perf_counter() - t0
        q = self.peer.wheeled.cell_q(self.peer.configuration.q).copy()
        pos_err, rot_err, free = self.peer.errors()
        return peer_output(self.cell, self._our, q, payload, pos_err, rot_err, free, elapsed)


def pink_planner(cell: CellModel):
    """The report's pink peer for ``cell``: the OmniwheelTask peer on a mobile cell, the ManipulabilityTask one
    (``analysis/pink_peer.py``) on a fixed cell."""
    if cell.mobile:
        return PinkOmniPlanner(cell)
    from .pink_peer import PinkPlanner

    return PinkPlanner(cell)
