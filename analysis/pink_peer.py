"""pink (pin-pink, daqp) as the peer of our planner, on the same cell model and the same per-frame handle targets.

Two set-ups:
- ``A``: scenario A's costs. One FrameTask per tool with equal position and orientation costs, a PostureTask to the
  rest pose with cost sqrt(w_reg / w_err) (pink squares task costs), configuration limits only; what ``make
  bench`` has always timed against our A, B and C.
- ``manipulability``: the peer of scenario D. The FrameTasks leave the rotation about each handle bar free (their
  orientation cost is per axis of the tool frame: 0 about x, the bar, as our B and D), a ManipulabilityTask per
  tool frame asks m to grow, and a LowAccelerationTask keeps each frame's velocity close to the last one (pink's
  own answer to smoothness), with configuration and velocity limits. Our free-angle bound (+-45 degrees of the
  nominal grasp, ``ik.free_angle_bound_deg``) is a pink barrier, ``FreeAngleBarrier`` (a constraint of its QP).
  Without it pink turns the grasp as far as m rises, which B, C and D may not. The costs (``PEER_COSTS``) are the same
  for both cells; pink settles at the home pose before frame 1, as D does.

``PinkPlanner`` steps like our ``Planner`` (``start``, ``step`` returning a ``StepOutput``), so the offline replay
writes its runs into logs the report measures exactly as ours (``replay(..., planner=PinkPlanner(...))``).
"""

from __future__ import annotations

import time

import numpy as np
import pink
import pinocchio as pin
from pink.barriers import Barrier
from pink.limits import ConfigurationLimit, VelocityLimit
from pink.tasks import FrameTask, LowAccelerationTask, ManipulabilityTask, PostureTask

from kinematics.cell_model import CellModel
from kinematics.manipulability import manipulability
from kinematics.tool_frames import ToolFrames
from services.planner.core import manip_gradient
from services.planner.core.planner import Planner, StepOutput

SOLVER = "daqp"
FRAME_S = 1.0 / 144.0  # pink integrates its velocity over one frame
# manipulability set-up: task costs (pink squares them) and ManipulabilityTask's asked rate of m [1/s]
PEER_COSTS = {
    "frame": 1.0,
    "manipulability": 0.05,
    "manipulability_rate": 0.05,
    "low_acceleration": 1e-3,
}
SETTLE_STEPS = 600  # at most, at the home pose before frame 1; it stops once no joint moves 1e-6 rad a frame


class CompiledManipulabilityTask(ManipulabilityTask):
    """pink's ManipulabilityTask with its Jacobian, dm/dq, from our compiled analytic gradient (m times the
    gradient of log m, ``manip_gradient``) instead of pink's Python loop over joints (~5 ms a task a frame here):
    the same numbers (tests/test_pink_peer.py holds them equal), so the same peer, in a fraction of the time. The
    bench times pink's own task; the reproduction's runs use this one."""

    def __init__(self, frame: str, model: pin.Model, tools: ToolFrames, arm: int, **kwargs):
        super().__init__(frame, model, **kwargs)
        self._tools, self._arm = tools, arm
        self._start = tools.arm_start[arm : arm + 1]
        self._stop = tools.arm_stop[arm : arm + 1]

    def compute_jacobian(self, configuration) -> np.ndarray:
        jac = self._tools.compute(configuration.q)[2][self._arm : self._arm + 1]
        logm, grad = manip_gradient.log_manipulability(jac, self._start, self._stop)
        return (np.exp(logm[0]) * grad)[None, :]


class FreeAngleBarrier(Barrier):
    """Our free-angle bound as a pink barrier (a constraint of its QP): h = [b - phi, b + phi] >= 0 with phi the
    tool's rotation about its handle bar away from the target, dh/dq the frame's LOCAL angular x row."""

    def __init__(self, frame: str, bound: float, gain: float = 1.0):
        super().__init__(2, gain=gain)
        self.frame, self.bound = frame, bound
        self.target: pin.SE3 | None = None

    def set_target(self, target: pin.SE3) -> None:
        self.target = target
        self._Barrier__q_cache = None  # the base class caches by q alone; the target moved

    def phi(self, configuration) -> float:
        if self.target is None:
            raise RuntimeError("set_target() before solving")
        R = configuration.get_transform_frame_to_world(self.frame).rotation
        return float(pin.log3(self.target.rotation.T @ R)[0])

    def compute_barrier(self, configuration) -> np.ndarray:
        phi = self.phi(configuration)
        return np.array([self.bound - phi, self.bound + phi])

    def compute_jacobian(self, configuration) -> np.ndarray:
        row = configuration.get_frame_jacobian(self.frame)[3:4]
        return np.vstack([-row, row])

    def __repr__(self) -> str:
        return f"FreeAngleBarrier(frame={self.frame}, bound={self.bound:g})"


class PinkPeer:
    """One QP step a frame (``solves`` of them if asked) towards the handle targets."""

    def __init__(self, cell: CellModel, q0: np.ndarray, mode: str = "A", compiled: bool = False):
        if mode not in ("A", "manipulability"):
            raise ValueError(f"unknown pink set-up {mode!r}; choose A or manipulability")
        self.cell, self.mode = cell, mode
        ik = cell.config.ik
        names = [cell.model.frames[a.tool_frame].name for a in cell.arms]
        posture_cost = float(np.sqrt(ik.w_reg / ik.w_err))
        if mode == "A":
            self.tasks = [FrameTask(n, position_cost=1.0, orientation_cost=1.0) for n in names]
            self.extra: list = []
            self.limits: list = [ConfigurationLimit(cell.model)]
        else:
            c = PEER_COSTS
            self.tasks = [
                FrameTask(n, position_cost=c["frame"], orientation_cost=[0.0, c["frame"], c["frame"]]) for n in names
            ]
            kw = {"cost": c["manipulability"], "manipulability_rate": c["manipulability_rate"]}
            self.m_tasks: list[ManipulabilityTask] = []
            if compiled:
                starts = np.array([a.q_idx[0] for a in cell.arms])
                stops = np.array([a.q_idx[-1] + 1 for a in cell.arms])
                tools = ToolFrames(cell.model, [a.tool_frame for a in cell.arms], starts, stops)
                self.m_tasks = [CompiledManipulabilityTask(n, cell.model, tools, i, **kw) for i, n in enumerate(names)]
            else:
                self.m_tasks = [ManipulabilityTask(n, cell.model, **kw) for n in names]
            self.low_acc = LowAccelerationTask(cost=c["low_acceleration"])
            bound = float(np.deg2rad(ik.free_angle_bound_deg))
            self.bounds = [FreeAngleBarrier(n, bound) for n in names]
            self.extra = [*self.m_tasks, self.low_acc]
            self.limits = [ConfigurationLimit(cell.model), VelocityLimit(cell.model)]
        self.posture = PostureTask(cost=posture_cost)
        self.posture.set_target(cell.rest_q)
        self.configuration = pink.Configuration(cell.model, cell.model.createData(), q0)
        self.failures = 0
        if mode == "A":
            self.bounds = []

    def step(self, payload: pin.SE3, solves: int = 1, dt: float = FRAME_S) -> None:
        targets = self.cell.handle_targets(payload)
        for task, target in zip(self.tasks, targets):
            task.set_target(target)
        if self.mode == "manipulability":
            for barrier, target in zip(self.bounds, targets):
                barrier.set_target(target)
        for _ in range(solves):
            try:
                v = pink.solve_ik(
                    self.configuration,
                    [*self.tasks, *self.extra, self.posture],
                    dt,
                    solver=SOLVER,
                    limits=self.limits,
                    barriers=self.bounds or None,
                )
            except (pink.exceptions.NoSolutionFound, pink.exceptions.NotWithinConfigurationLimits):
                self.failures += 1
                return
            self.configuration.integrate_inplace(v, dt)
            if self.mode == "manipulability":
                self.low_acc.set_last_integration(v, dt)

    def errors(self) -> tuple[np.ndarray, np.ndarray]:
        """Per arm position (m) and rotation (rad) error against the targets last set (all three axes)."""
        data = self.configuration.data
        pos, rot = [], []
        for a, task in zip(self.cell.arms, self.tasks):
            M, T = data.oMf[a.tool_frame], task.transform_target_to_world
            pos.append(np.linalg.norm(M.translation - T.translation))
            rot.append(np.linalg.norm(pin.log3(T.rotation.T @ M.rotation)))
        return np.array(pos), np.array(rot)


def peer_output(
    cell: CellModel,
    ours: Planner,
    q: np.ndarray,
    payload: pin.SE3,
    pos_err: np.ndarray,
    rot_err: np.ndarray,
    free: np.ndarray,
    elapsed: float,
) -> StepOutput:
    """A peer's step as our planner reports one, its m measured with our tool Jacobians (``ours``): over each
    arm's block, and on a mobile cell also over the arm's own joints. One solve, no reseeds."""
    jac = ours.ik.tools.compute(q)[2]
    arms = cell.arms
    m = np.array([manipulability(jac[i][:, a.q_idx]) for i, a in enumerate(arms)])
    m_arm = (
        np.array([manipulability(jac[i][:, a.q_idx[a.n_base :]]) for i, a in enumerate(arms)]) if cell.mobile else None
    )
    n = len(arms)
    return StepOutput(
        q,
        cell.handle_targets(payload),
        m,
        pos_err,
        rot_err,
        free,
        np.ones(n, dtype=int),
        np.zeros(n, dtype=int),
        elapsed,
        elapsed,
        manipulability_arm=m_arm,
    )


class PinkPlanner:
    """pink's manipulability set-up behind our planner's interface, for the offline replay and the report."""

    scenario = "pink"
    warm_start = "pink"

    def __init__(self, cell: CellModel, compiled: bool = True):
        self.cell, self.compiled = cell, compiled
        self.regularization = cell.config.ik.regularization  # shown beside our runs of the cell's formulation
        self._our = Planner(cell, "A")  # its start, its m, its tool frames
        self.manip = self._our.manip
        self.peer: PinkPeer | None = None
        self.q: np.ndarray | None = None

    def start(self) -> np.ndarray:
        """From where our scenario A settles at home, like the bench's pink runs."""
        q0 = self._our.start()
        self.peer = PinkPeer(self.cell, q0, "manipulability", self.compiled)
        for _ in range(SETTLE_STEPS):
            q_was = self.peer.configuration.q.copy()
            self.peer.step(self.cell.home)
            if np.max(np.abs(self.peer.configuration.q - q_was)) < 1e-6:
                break
        self.peer.low_acc.set_last_integration(np.zeros(self.cell.model.nv), FRAME_S)  # frame 1 starts at rest
        self.q = self.peer.configuration.q.copy()
        return self.q

    def step(self, payload: pin.SE3, dt_s: float | None = None) -> StepOutput:
        if self.peer is None:
            raise RuntimeError("call start() before step()")
        t0 = time.perf_counter()
        self.peer.step(payload, 1, FRAME_S if dt_s is None else dt_s)
        elapsed = time.perf_counter() - t0
        q = self.peer.configuration.q.copy()
        self.q = q
        pos_err, rot_err = self.peer.errors()
        free = np.array([b.phi(self.peer.configuration) for b in self.peer.bounds])
        return peer_output(self.cell, self._our, q, payload, pos_err, rot_err, free, elapsed)
