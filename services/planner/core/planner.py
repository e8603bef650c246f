"""One planner step: a payload pose in, per-arm joint configurations and diagnostics out.

Scenarios (paper, Sec. IV-B): A constrains the full pose of every end effector; B leaves the rotation about
each handle bar free (within a bound); C is B plus the local manipulability step, whose result becomes the
next frame's initial guess. D (ours, beyond the paper) steers the free angle up log m (``free_angle.py``): as a
per-arm state along a jerk-limited profile, held by a spring (the UR5), or as a -log m term of the objective
(the YuMi); its IK regularises proximally (towards the frame's initial guess), so no term pulls what the
steering moved back. D starts at the free angle with the best m within the bound at the start pose, found by a
sweep.

Regularisation (the ablation the paper's text leaves open):
- ``rest`` pulls towards the cell's fixed rest pose (the paper's Eq. 1 as written). An exact Newton solve then
  returns the free rotation to the regulariser's optimum every frame, undoing the manipulability step.
- ``previous`` pulls towards the frame's initial guess: the previous solution, or the step's q'.
- ``anchor`` reads Eq. 4 (q'± = q_0 ± J⁺MΔt, q_0 being Eq. 1's rest-pose symbol) as moving q_0: it pulls
  towards the rest pose until an arm's step is accepted, then towards that arm's last accepted q'. A and B
  are the same as with ``rest``.

Warm start: each frame's solve starts at the initial guess plus the last frame's joint motion (``extrapolate``,
the cells' default), or at the guess itself (``previous``, the paper's). Only the starting point differs, never
the objective, the regularisation target included: on a smooth trajectory the solve then starts within the
frame-to-frame change of the velocity of the solution rather than its velocity, which cut the YuMi's Newton
iterations by two thirds. An arm that moved more than ``MAX_PREDICTED_STEP`` in the last frame (a jump across a
branch) is not extrapolated.

Recovery (``reseed_after``, off unless asked for: the live service asks, the offline reproduction of the paper
does not): a target out of reach, or a step in it the warm-started Newton cannot follow, can leave an arm in a
local minimum far from its grasp, and it stays there when the targets are reachable again (seen: 1e6 m away,
then home for 12 s, two UR5 tools still 0.1-0.6 m off). An arm whose residual has stayed over ``RESEED_POS_M`` /
``RESEED_ROT_RAD`` for ``reseed_after`` frames is solved again from the seeds the start uses (the settled start
solution, then the rest pose); a seed that puts the arm back on its grasp replaces its solution, and the
velocity guard downstream walks the arm there. While the target stays out of reach no seed reaches it, so the
arm keeps its solution (no jumping between branches) and waits twice as long before the next try, up to
``RESEED_MAX_WAIT`` frames: a teleoperator working at the edge of the reach costs a bounded share of frames.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from kinematics.cell_model import CellModel
from schemas.options import REGULARIZATIONS, SCENARIOS, WARM_STARTS, Regularization, Scenario, WarmStart

from . import ik_loop, kernels, manip_gradient, steer_kernels
from .free_angle import FreeAngleController, FreeAngleParams, free_angle_slope
from .heading import HeadingPlanner
from .ik import CellIK, FreeAngleTerms, IKParams, IKResult
from .manipulability import ManipulabilityStep

SETTLED_RATE = 1e-3  # rad/s: D's steering below this counts as at rest (start, diagnostics)
SETTLED_STEP = 1e-6  # rad: D's settling at the start ends once no joint moves more than this a frame
NOMINAL_FRAME_S = 1.0 / 144.0  # a step's duration when the caller does not say (the paper's frame rate)
MAX_PREDICTED_STEP = 0.05  # rad a frame: above the robots' velocity limits at 144 Hz, so only a jump exceeds it
# An arm on its grasp solves to ~1e-5 m; these are far beyond tracking and Newton's own slack.
RESEED_POS_M = 0.01
RESEED_ROT_RAD = 0.1
RESEED_AFTER = 14  # frames, ~0.1 s at 144 Hz: the live service's setting
RESEED_MAX_WAIT = 288  # frames, 2 s at 144 Hz: the longest wait between tries while a target stays out of reach
RESEED_ITERATIONS = 50  # from the start's seeds a reachable target near home converged in 0-13
# A seed's solution counts as back on the grasp within this fraction of the thresholds.
RESEED_ACCEPT = 0.1
# A measured joint may sit this far past its limit (a simulator's or a controller's overshoot); further is a
# state no robot of the cell can be in.
SEED_TOLERANCE = 0.01


class PlannerStepError(ValueError):
    """A step whose solve came out non-finite; the planner's state is left as it was before the step."""


@dataclass
class StepOutput:
    q: np.ndarray  # (nq,) cell configuration to command
    targets: list[pin.SE3]  # per arm handle target
    manipulability: np.ndarray  # (A,)
    pos_err: np.ndarray  # (A,) m, solver residual
    rot_err: np.ndarray  # (A,) rad
    free_angle: np.ndarray  # (A,) rad
    iterations: np.ndarray  # (A,)
    manip_choice: np.ndarray  # (A,) -1, 0, +1
    frame_time_s: float
    solve_time_s: float
    reseeded: np.ndarray | None = None  # (A,) bool: the arm's solution came from a reseed this frame
    # (A,) m of the arm's own joints; ``manipulability`` is over all of the arm's block, its mobile base's
    # joints included (the m the steps maximise). The same array on a fixed base.
    manipulability_arm: np.ndarray | None = None


class Planner:
    def __init__(
        self,
        cell: CellModel,
        scenario: Scenario,
        regularization: Regularization | None = None,
        ik_params: IKParams | None = None,
        dt: float | None = None,
        theta_m: float | None = None,
        warm_start: WarmStart | None = None,
        reseed_after: int | None = None,
        base_velocity_factor: float = 1.0,
        compiled_steer: bool = True,
    ):
        """``base_velocity_factor``: the share of their velocity bounds the heading planner drives differential-
        drive bases at most (the live service's velocity factor: nothing after it bounds them again)."""
        if scenario not in SCENARIOS:
            raise ValueError(f"unknown scenario {scenario!r}; choose one of {', '.join(SCENARIOS)}")
        self.cell = cell
        self.scenario = scenario
        self.regularization = regularization or cell.config.ik.regularization
        if self.regularization not in REGULARIZATIONS:
            raise ValueError(
                f"unknown regularization {self.regularization!r}; choose one of {', '.join(REGULARIZATIONS)}"
            )
        self.warm_start = warm_start or cell.config.ik.warm_start
        if self.warm_start not in WARM_STARTS:
            raise ValueError(f"unknown warm start {self.warm_start!r}; choose one of {', '.join(WARM_STARTS)}")
        self.ik = CellIK(cell, ik_params, held_curvature=scenario != "D")
        mp = cell.config.manipulability
        self.blocks = self.ik.blocks
        self.manip = ManipulabilityStep(
            cell.model,
            self.ik.frames,
            self.blocks,
            mp.dt if dt is None else dt,
            mp.theta_m if theta_m is None else theta_m,
            mp.damping,
            cell.lower,
            cell.upper,
            tools=self.ik.tools,
            own_start=self.ik.arm_start + np.array([a.n_base for a in cell.arms], dtype=np.int64),
        )
        self.free = scenario in ("B", "C", "D")
        # D's free angles: the bound's +-free_bound, or the cell's range_deg; the controller steers phi - centre
        # within +-(its half width), so a range off the middle is the same controller shifted
        span = cell.config.free_angle.range_deg
        lo, hi = (-self.ik.params.free_bound, self.ik.params.free_bound) if span is None else np.deg2rad(span)
        self._phi_c = float(0.5 * (lo + hi))
        self.fa = FreeAngleParams.from_config(
            cell.config.free_angle, float(0.5 * (hi - lo)), self.ik.params.w_reg, mp.damping
        )
        self.steer = FreeAngleController(self.fa, len(cell.arms))
        self.phi_ref = np.zeros(len(cell.arms))
        self.free_angle = np.zeros(len(cell.arms))  # the last step's, rad from the nominal grasp
        self._no_choice = np.zeros(len(cell.arms), dtype=int)
        self._no_slope = np.zeros(len(cell.arms))
        # D's state formulation on blocks of one arm: its steering arithmetic in one compiled call a frame (the
        # Python path, ``compiled_steer=False``, is the reference the tests hold it equal to)
        self._compiled_steer = compiled_steer and self.fa.formulation == "state" and not self.blocks.coupled
        bl, fa = self.blocks, self.fa
        self._steer_cell = (bl.arm_start, bl.arm_stop, bl.arm_ptr, bl.arms, bl.start, fa.damping)
        self._steer_params = (fa.gain, fa.max_rate, fa.max_accel, fa.max_jerk, fa.taper, fa.bound)
        self._steer_buffers = (
            np.empty(len(cell.arms)),
            np.empty(bl.n),
            np.empty(len(cell.arms)),
        )  # log m, slope, rates
        self._probe_every = fa.probe_every
        # the compiled twin (``_twin_weighed``): its solve's constant inputs and the buffers it writes
        self._twin_compiled = self._compiled_steer and self.ik.compiled
        A, nq = len(cell.arms), cell.nq
        self._twin_w_phi = np.full(A, fa.w_phi)
        self._twin_angle = np.zeros(A)  # the twin's spring reference, written by the kernel
        self._twin_buffers = (np.empty(A), np.empty(A), np.empty(A))  # its free angles, log m, the far angles
        self._twin_scratch = (
            np.empty((A, 3, 3)),
            np.empty((A, 3)),
            np.empty((A, 6, nq)),
            np.empty((A, 6)),
            np.empty((6 * A, nq)),
            np.empty(self.blocks.n),
            np.empty(self.blocks.n, dtype=np.int64),
            np.empty(self.blocks.n, dtype=np.bool_),
        )
        self._hold_idx = self.ik.diff_q.ravel().astype(np.int64)
        # D's state formulation turns each tool about its bar by the joints the IK moves: a base the heading planner
        # holds is left out of that motion (the compiled step skips its Jacobian columns), or the slope is taken
        # along a motion the arm cannot make (on ur5_trio_diffdrive held to B's side, D climbed away from it: m 1.3 %
        # under B's on circle; docs/mobile_bases.md). Only the direction: log m and its gradient stay over the block
        self._held_cols: np.ndarray | None = None
        if len(self._hold_idx):
            self._held_cols = np.zeros(nq, dtype=np.bool_)
            self._held_cols[self._hold_idx] = True
        self._no_hold_idx, self._no_hold = np.zeros(0, dtype=np.int64), np.zeros(0)
        self.q_probe: list[np.ndarray] | None = None  # D: each arm's twins (free_angle.py, _probe)
        self.m_probe: list[np.ndarray] = []
        self._probe_tangent: list = []
        self._probe_clock = -1
        self._probe_dt = 0.0  # s since the controller last weighed the twins
        self._tangent: tuple[np.ndarray, np.ndarray] | None = None  # D: (q, grad log m) of the last solution
        self.q_guess: np.ndarray | None = None
        self.q: np.ndarray | None = None
        self.q_before: np.ndarray | None = None  # the solution of the frame before self.q's
        self.q_anchor = cell.rest_q.copy()
        self.q_start: np.ndarray | None = None  # the settled start solution, a reseed's first seed
        # consecutive frames off the grasp, per block (per arm where no arms share a base)
        self.off_frames = np.zeros(self.blocks.n, dtype=int)
        if reseed_after is not None and reseed_after < 1:
            raise ValueError(f"reseed_after must be at least one frame (or None: never), got {reseed_after}")
        self.reseed_after = reseed_after  # None: never reseed
        self.reseed_wait = np.full(self.blocks.n, reseed_after or 0)  # frames before a block's next try
        self.reseeds = 0  # blocks (arms) put back on their grasp by a reseed, so far
        self.reseed_tries = 0  # frames that tried one
        self.mobile = cell.mobile
        self._arm_start = self.ik.arm_start + np.array([a.n_base for a in cell.arms])
        # Differential-drive bases: driven by the heading planner, the IK solves their arms with them held there
        self.base_velocity_factor = base_velocity_factor
        self.heading = (
            HeadingPlanner.for_cell(cell, velocity_factor=base_velocity_factor) if len(self.ik.diff_q) else None
        )
        self._starting = False  # start() settles with the bases held where they are
        self._q_before2: np.ndarray | None = None  # the solution of the frame before self.q_before's
        # (nq,) the joints of a block whose base the heading planner drives (see _start_point)
        held = np.zeros(self.blocks.n, dtype=bool)
        held[self.ik.block_of[self.ik.diff_q.ravel()]] = True
        self._held_block = held[self.ik.block_of]
        self._any_held_block, self._all_held_block = bool(self._held_block.any()), bool(self._held_block.all())
        # the last step's solve (targets, regularisation target, D's free-angle terms), for advance_bases
        self._objective: tuple[list[pin.SE3], np.ndarray, FreeAngleTerms | None] | None = None

    # --- start -----------------------------------------------------------------------------------------
    def start(
        self,
        payload: pin.SE3 | None = None,
        q_seed: np.ndarray | None = None,
        seeds: int = 8,
        settle_steps: int = 400,
        rng_seed: int = 0,
    ) -> np.ndarray:
        """Settle at ``payload`` (default: home) before frame 1: multi-start full-pose IK near the rest pose
        (or from ``q_seed``, e.g. the robot's measured state), then this scenario's own solve, and for C the
        manipulability steps until they stop firing. A seed that is not a finite configuration within the joint
        limits (to ``SEED_TOLERANCE``) is refused with a ValueError."""
        self._starting = True
        try:
            return self._start(payload, q_seed, seeds, settle_steps, rng_seed)
        finally:
            self._starting = False

    def _start(
        self, payload: pin.SE3 | None, q_seed: np.ndarray | None, seeds: int, settle_steps: int, rng_seed: int
    ) -> np.ndarray:
        payload = self.cell.home if payload is None else payload
        if q_seed is not None:
            q_seed = self.checked_seed(q_seed)
        targets = self.cell.handle_targets(payload)
        rest = self.cell.rest_q
        self.ik.base_ref = None  # the start places the bases (towards their rest pose) before anything moves
        if self.heading is not None:  # differential-drive bases start where they are
            held = (rest if q_seed is None else q_seed)[self.ik.diff_q]
            self.heading.reset(held)
            self.ik.hold = held
        rng = np.random.default_rng(rng_seed)
        candidates = [rest if q_seed is None else q_seed]
        candidates += [
            np.clip(candidates[0] + rng.normal(0, 0.3, rest.shape), self.cell.lower, self.cell.upper)
            for _ in range(seeds - 1)
        ]
        first, *others = candidates
        first_arm = self.blocks.first
        r = self.ik.solve(targets, first, rest, free=False, max_iterations=300)
        best_q, best_cost = r.q.copy(), r.cost + 1e6 * ~r.converged[first_arm]
        for c in others:
            r = self.ik.solve(targets, c, rest, free=False, max_iterations=300)
            cost = r.cost + 1e6 * ~r.converged[first_arm]
            better = (cost < best_cost)[self.ik.block_of]
            best_q = np.where(better, r.q, best_q)
            best_cost = np.minimum(cost, best_cost)
        q = best_q
        self.q_anchor = rest.copy()
        if self.free:
            ref = q if self.regularization == "previous" or self.scenario == "D" else rest
            q = self.ik.solve(targets, q, ref, free=True, max_iterations=300).q
        self.q = q
        self.q_guess = q.copy()
        self.q_before = self._q_before2 = None  # a planner started again must not carry on the last run's motion
        if self.scenario == "C":
            for _ in range(settle_steps):
                out = self.step(payload)
                if not out.manip_choice.any():
                    break
        if self.scenario == "D":
            self._start_d(targets, payload, settle_steps)
        elif self.mobile:
            # The solves above place the bases towards their start; a step holds them towards their last pose
            # instead, and the bases would slide there over the first frames (a YuMi's turned at 3.2 rad/s in
            # the first frame, over its 2 rad/s bound). Settled here, at the step's own objective, as D's start
            # does in its own loop.
            for _ in range(settle_steps):
                q_was = self.q
                self.step(payload)
                if np.max(np.abs(self.q - q_was)) < SETTLED_STEP:
                    break
        self.q_before = self._q_before2 = None  # frame 1 starts at rest: no settling motion to carry on
        self.q_start = self.q.copy()
        self.off_frames[:] = 0
        return self.q

    def checked_seed(self, q: np.ndarray) -> np.ndarray:
        """``q`` as a start seed: finite, the cell's shape, within the limits by ``SEED_TOLERANCE`` (and then
        clipped to them), else a ValueError saying which joint."""
        q = np.asarray(q, dtype=float)
        if q.shape != (self.cell.nq,):
            raise ValueError(f"a seed has {self.cell.nq} joints, got shape {q.shape}")
        bad = ~np.isfinite(q) | (q < self.cell.lower - SEED_TOLERANCE) | (q > self.cell.upper + SEED_TOLERANCE)
        if bad.any():
            i = int(np.argmax(bad))
            raise ValueError(
                f"joint {i} of the seed is {q[i]:.6g}, outside its limits "
                f"[{self.cell.lower[i]:.6g}, {self.cell.upper[i]:.6g}] (or not finite)"
            )
        return self.ik.clip(q)

    def _start_d(self, targets: list[pin.SE3], payload: pin.SE3, settle_steps: int) -> None:
        """Sweep the free angle over the bound from where the free solve left it, keep per arm the angle with
        the best m, then steer there until the controller comes to rest."""
        ik, b, c = self.ik, self.steer.p.bound, self._phi_c
        step = np.deg2rad(self.cell.config.free_angle.sweep_step_deg)
        if self.q is None:
            raise RuntimeError("D's start needs the free solve's solution")
        q0 = self.q.copy()
        phi0 = ik.solve(targets, q0, q0, True, max_iterations=1).free_angle
        bl = self.blocks
        best_m = bl.sum(self.manip.m_at(q0))  # per block: a base's arms are swept together
        best_q, best_phi = q0.copy(), phi0.copy()
        for sign in (1.0, -1.0):
            q = q0
            for k in range(1, int(np.ceil(2 * b / step)) + 1):
                phi = np.clip(phi0 + sign * k * step, c - b, c + b)
                r = ik.solve(targets, q, q, True, max_iterations=100, terms=self._terms(phi, self._stiff()))
                q = r.q
                m = bl.sum(self.manip.m_of(r.evaluation.jac_local))
                better = m > best_m
                best_m = np.where(better, m, best_m)
                best_phi = np.where(better[bl.arm_block], r.free_angle, best_phi)
                best_q = np.where(better[ik.block_of], q, best_q)
                if np.all(np.abs(phi - c) >= b):
                    break
        self.q, self.q_guess = best_q, best_q.copy()
        self.phi_ref = np.clip(best_phi, c - b, c + b)
        self.steer.reset()
        self.q_probe, self._tangent, self._probe_clock = None, None, -1
        for _ in range(settle_steps):
            q_was = self.q
            self.step(payload)
            if np.max(np.abs(self.steer.omega)) < SETTLED_RATE and np.max(np.abs(self.q - q_was)) < SETTLED_STEP:
                break
        self.steer.reset()
        self.q_probe, self._tangent, self._probe_clock = None, None, -1

    def continue_as(self, scenario: Scenario) -> Planner:
        """A planner for ``scenario`` going on from this one's current solution, without settling again
        (``start`` runs a multi-start IK that may land on another branch: a jump). The warm start and the
        anchor carry over; the warm start as the last solution itself, since only C has a step of its own."""
        nxt = Planner(
            self.cell,
            scenario,
            self.regularization,
            ik_params=self.ik.params,
            dt=self.manip.dt,
            theta_m=self.manip.theta_m,
            warm_start=self.warm_start,
            reseed_after=self.reseed_after,
            base_velocity_factor=self.base_velocity_factor,
        )
        if self.q is not None:  # else not started yet: neither is the next one
            nxt.q = self.q.copy()
            nxt.q_guess = self.q.copy()
        nxt.q_before = None if self.q_before is None else self.q_before.copy()
        nxt._q_before2 = None if self._q_before2 is None else self._q_before2.copy()
        nxt.q_anchor = self.q_anchor.copy()
        nxt.q_start = None if self.q_start is None else self.q_start.copy()
        nxt.off_frames = self.off_frames.copy()
        nxt.reseeds = self.reseeds
        nxt.reseed_wait = self.reseed_wait.copy()
        if self.heading is not None:  # the bases drive on as they were
            nxt.heading = self.heading.copy()
            nxt.ik.hold = None if self.ik.hold is None else self.ik.hold.copy()
        b, c = nxt.steer.p.bound, nxt._phi_c
        nxt.phi_ref = np.clip(self.free_angle, c - b, c + b)  # D's steering starts where the free angle is
        return nxt

    # --- step ------------------------------------------------------------------------------------------
    def step(self, payload: pin.SE3, dt_s: float | None = None, base_dt_s: float | None = None) -> StepOutput:
        """One frame towards ``payload``; ``dt_s`` is the time since the last frame (D's steering uses it;
        default ``NOMINAL_FRAME_S``), ``base_dt_s`` the time the differential-drive bases drive this frame
        (default ``dt_s``; live: since the last command, which ``advance_bases`` may have moved them in)."""
        q_guess = self.q_guess
        if q_guess is None:
            raise RuntimeError("call start() before step()")
        t0 = time.perf_counter()
        targets = self.cell.handle_targets(payload)
        dt = NOMINAL_FRAME_S if dt_s is None else dt_s
        arrays = None  # the targets as the IK takes them, built once where the heading planner needs them too
        if self.heading is not None and not self._starting:
            arrays = self.ik.target_arrays(targets)
            self.ik.hold = self.heading.step_arrays(arrays[1], arrays[0], dt if base_dt_s is None else base_dt_s)
        if self.scenario == "D":
            return self._step_d(targets, dt, t0, arrays)
        q_ref = {"rest": self.cell.rest_q, "previous": q_guess, "anchor": self.q_anchor}[self.regularization]
        if self.mobile:
            self.ik.base_ref = self.q
        r: IKResult = self.ik.solve(targets, self._start_point(), q_ref, self.free, arrays=arrays)
        if not np.all(np.isfinite(r.q)):
            raise PlannerStepError("the solve for this target is not finite; the step is dropped")
        r, reseeded = self._recover(r, targets, q_ref)
        self._objective = (targets, q_ref, None)
        jac_local = r.evaluation.jac_local
        if self.scenario == "C":
            s = self.manip(r.q, jac_local)
            m, choice, self.q_guess, m_arm = s.m, s.choice, s.q_next, s.m_own
            if self.regularization == "anchor" and choice.any():
                moved = self.blocks.any(choice != 0)[self.ik.block_of]
                self.q_anchor = np.where(moved, s.q_next, self.q_anchor)
        else:
            (m, m_arm), choice, self.q_guess = self.manip.m_and_own(jac_local), np.zeros(len(targets), dtype=int), r.q
        return self._finish(r, targets, m, choice, t0, reseeded, jac_local, m_arm)

    def _finish(
        self, r, targets, m, choice, t0: float, reseeded, jac_local: np.ndarray, m_arm: np.ndarray | None = None
    ) -> StepOutput:
        """The step's solution becomes the planner's state; its output, as both step paths report it. ``m_arm``:
        the arms' own m where the caller has it (a mobile cell's; on a fixed one it is ``m``)."""
        self._q_before2, self.q_before, self.q = self.q_before, self.q, r.q
        self.free_angle = r.free_angle
        return StepOutput(
            r.q,
            targets,
            m,
            r.pos_err,
            r.rot_err,
            r.free_angle,
            r.iterations,
            choice,
            time.perf_counter() - t0,
            r.solve_time_s,
            reseeded,
            m_arm if m_arm is not None and self.mobile else self._m_arm(jac_local, m),
        )

    def _m_arm(self, jac_local: np.ndarray, m: np.ndarray) -> np.ndarray:
        if not self.mobile:
            return m
        out = np.empty(len(self.cell.arms))
        kernels.manipulability(jac_local, self._arm_start, self.ik.arm_stop, out)
        return out

    def advance_bases(self, dt_s: float) -> None:
        """The differential-drive bases driven on by ``dt_s`` towards the last frame's handles, and the arms solved
        again for the last frame's targets with the bases held there (the live service between targets, so that
        the bases move with the commands' time, smoothly and within what the velocity guard credits, rather than
        in one step at the next target). The re-solve minimises the last step's own objective (its targets,
        regularisation and free-angle terms) from its solution, and changes nothing else of the planner's state:
        no new reference for the heading planner, no manipulability step or steering, no warm start, no reseed
        count. Without it the arms' solution stayed where the bases had been at the last target, and the tools
        went where the bases took them (live, 0.3 m off their handles once the targets stopped, with the bases
        still driving; docs/mobile_bases.md)."""
        if self.heading is None or self.q is None or self._starting:
            return
        pose = self.heading.advance(dt_s)
        if pose is None:
            return
        q = self.q.copy()
        q[self.ik.diff_q] = pose
        self.ik.hold = pose
        if self._objective is not None and np.any(pose != self.q[self.ik.diff_q]):
            targets, q_ref, terms = self._objective
            r = self.ik.solve(targets, q, q_ref, self.free, terms=terms)
            if np.all(np.isfinite(r.q)):
                q = r.q
        self.q = q

    def turned(self, shift: np.ndarray) -> None:
        """The solution (and the motion it is extrapolated from) turned by ``shift`` over the cell's q, whole turns
        of joints whose range allows them: the same poses, the commands' way to them another (the command path's
        way round an arm's own links, command_path.py). Non-finite, other than whole turns or past a joint's limits:
        refused."""
        shift = np.asarray(shift, dtype=float)
        turns = shift / (2 * np.pi)
        whole = shift.shape == (self.cell.nq,) and np.all(np.isfinite(shift))
        if not whole or np.abs(turns - np.round(turns)).max() > 1e-9:
            raise ValueError("a turn of the solution must be whole turns of its joints")
        if self.q is not None:
            to = self.q + shift
            if np.any(to < self.cell.lower) or np.any(to > self.cell.upper):
                raise ValueError("a turn of the solution must keep its joints within their limits")
        for name in ("q", "q_guess", "q_before", "_q_before2", "q_anchor"):
            x = getattr(self, name)
            if x is not None:
                setattr(self, name, x + shift)

    def bases_at(self, q: np.ndarray) -> None:
        """The differential-drive bases stand at ``q``'s base entries (a restarted driver's measured state), not
        where the planner drove them: the heading planner goes on from there at rest, and so does the solution
        (its arms are solved for that at the next step)."""
        if self.heading is None:
            return
        d = self.ik.diff_q
        held = np.asarray(q, dtype=float)[d]
        self.heading.reset(held)
        self.ik.hold = held
        for name in ("q", "q_guess", "q_before", "_q_before2"):
            x = getattr(self, name)
            if x is not None:
                x = x.copy()
                x[d] = held
                setattr(self, name, x)

    def _recover(self, r: IKResult, targets: list[pin.SE3], q_ref: np.ndarray) -> tuple[IKResult, np.ndarray]:
        """``r``, with the arms that have been off their grasp for their wait solved again from the start's seeds
        where one of those puts them back on it (see the module's docstring)."""
        bl = self.blocks
        reseeded = np.zeros(bl.n, dtype=bool)
        if self.reseed_after is None:
            return r, reseeded[bl.arm_block]
        off = bl.any((r.pos_err > RESEED_POS_M) | (r.rot_err > RESEED_ROT_RAD))
        self.off_frames = np.where(off, self.off_frames + 1, 0)
        self.reseed_wait[~off] = self.reseed_after
        due = self.off_frames >= self.reseed_wait
        if not due.any():
            return r, reseeded[bl.arm_block]
        t0 = time.perf_counter()
        self.reseed_tries += 1
        best_cost = np.full(bl.n, np.inf)
        q = r.q.copy()
        iterations = r.iterations.copy()
        seeds = [self.cell.rest_q] if self.q_start is None else [self.q_start, self.cell.rest_q]
        if len(self.ik.base_q):  # the arms are seeded again, never the bases: those stay where they are
            seeds = [np.where(np.isin(np.arange(self.cell.nq), self.ik.base_q), r.q, seed) for seed in seeds]
        for seed in seeds:
            c = self.ik.solve(targets, seed, q_ref, self.free, max_iterations=RESEED_ITERATIONS)
            iterations += np.where(due[bl.arm_block], c.iterations, 0)
            good = bl.all((c.pos_err <= RESEED_ACCEPT * RESEED_POS_M) & (c.rot_err <= RESEED_ACCEPT * RESEED_ROT_RAD))
            take = due & good & (c.cost < best_cost)
            if take.any():
                q = np.where(take[self.ik.block_of], c.q, q)
                best_cost = np.where(take, c.cost, best_cost)
                reseeded |= take
            if reseeded[due].all():
                break
        failed = due & ~reseeded
        self.off_frames[due] = 0
        self.reseed_wait[failed] = np.minimum(2 * self.reseed_wait[failed], RESEED_MAX_WAIT)
        self.reseed_wait[reseeded] = self.reseed_after
        if not reseeded.any():
            return r, reseeded[bl.arm_block]
        self.reseeds += int(reseeded.sum())
        # The kept arms as they were, the reseeded ones at their new solution: evaluated once more as a whole
        # (no iteration), so errors and Jacobians describe the configuration that is commanded.
        merged = self.ik.solve(targets, q, q_ref, self.free, max_iterations=0)
        merged.iterations = iterations
        merged.solve_time_s = r.solve_time_s + (time.perf_counter() - t0)
        return merged, reseeded[bl.arm_block]

    def _stiff(self) -> np.ndarray:
        return np.full(len(self.cell.arms), self.fa.w_phi)

    def _terms(
        self, phi_ref: np.ndarray, w_phi: np.ndarray, tangent: tuple[np.ndarray, np.ndarray] | None = None
    ) -> FreeAngleTerms:
        w_m = self.fa.w_m if self.fa.formulation == "objective" else 0.0
        return FreeAngleTerms(w_phi, phi_ref, w_m, tangent=tangent if self.fa.linearize else None)

    def _log_m(self, r: IKResult) -> tuple[np.ndarray, np.ndarray]:
        return manip_gradient.log_manipulability(r.evaluation.jac_local, self.ik.arm_start, self.ik.arm_stop)

    def _step_d(
        self, targets: list[pin.SE3], dt: float, t0: float, arrays: tuple[np.ndarray, np.ndarray] | None = None
    ) -> StepOutput:
        q_guess = self.q_guess
        if q_guess is None:
            raise RuntimeError("call start() before step()")
        start = self._start_point()
        if self.mobile:
            self.ik.base_ref = self.q
        if self._tangent is None:
            self._tangent = (q_guess, self._log_m(self.ik.solve(targets, q_guess, q_guess, True, 0))[1])
        tangent, scale = self._tangent, self.steer.m_scale()
        if scale is not None:  # a switching arm's log m term fades out as its spring fades in (over its block)
            per_block = np.ones(self.blocks.n)
            np.minimum.at(per_block, self.blocks.arm_block, scale)
            tangent = (tangent[0], tangent[1] * per_block[self.ik.block_of])
        terms = self._terms(self.phi_ref, self.steer.w_phi(), tangent)
        if arrays is None:  # the twin's solve takes them too
            arrays = self.ik.target_arrays(targets)
        r = self.ik.solve(targets, start, q_guess, True, terms=terms, arrays=arrays)
        if not np.all(np.isfinite(r.q)):
            raise PlannerStepError("the solve for this target is not finite; the step is dropped")
        r, reseeded = self._recover(r, targets, q_guess)
        self._objective = (targets, q_guess, terms)
        rates, m_arm = None, None
        phi = r.free_angle - self._phi_c if self._phi_c else r.free_angle  # as the controller steers it
        if self._compiled_steer:
            logm, grad, slope, rates = self._state_frame(r, phi)
        else:
            if self.mobile:  # the arms' own m with it (``_finish`` reports it), in one call
                logm, grad, m_arm = manip_gradient.log_manipulability_and_own(
                    r.evaluation.jac_local, self.ik.arm_start, self.ik.arm_stop, self._arm_start
                )
            else:
                logm, grad = self._log_m(r)
            slope = self._slope(r, grad) if self.fa.formulation == "state" else self._no_slope
        self._tangent = (r.q, grad)
        m = np.exp(logm)
        if self.fa.switching:
            # changes no rate: the controller's rates stay as the frame found them
            self._probe(targets, r, m, dt, arrays)
        self.phi_ref = self.steer.update(phi, slope, dt, rates)
        if self._phi_c:
            self.phi_ref = self.phi_ref + self._phi_c
        self.q_guess = r.q
        omega = self.steer.omega
        if self._compiled_steer:  # the state formulation is always busy
            choice = steer_kernels.steering_choice(omega, SETTLED_RATE)
        elif self.steer.busy:
            choice = np.where(np.abs(omega) > SETTLED_RATE, np.sign(omega), 0).astype(int)
        else:
            choice = self._no_choice  # the objective alone moves the free angle: no steering to report
        return self._finish(r, targets, m, choice, t0, reseeded, r.evaluation.jac_local, m_arm)

    def _state_frame(
        self, r: IKResult, phi: np.ndarray | None = None
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(log m, its gradient, the slope, the controller's wanted rates): ``_log_m``, ``_slope`` and
        ``steer.wanted_rates`` in one compiled call (steer_kernels.py), the same doubles. All but the gradient
        are the planner's buffers, written again at the next frame. ``phi``: the free angle as the controller
        steers it (less the range's centre; default from ``r``)."""
        if phi is None:
            phi = r.free_angle - self._phi_c
        logm, slope, rates = self._steer_buffers
        grad = np.zeros(self.cell.nq)  # a new array each frame: the tangent keeps it
        steer_kernels.state_frame(
            r.evaluation.jac_local,
            self._turning(),
            *self._steer_cell,
            phi,
            self.steer.omega,
            *self._steer_params,
            logm,
            grad,
            slope,
            rates,
        )
        return logm, grad, slope, rates

    def _slope(self, r: IKResult, grad: np.ndarray) -> np.ndarray:
        """d log m / d phi per arm: the gradient (of the block's summed log m) along the joint motion J+ e_x
        turning each tool about its bar (holding the block's other tools)."""
        return free_angle_slope(r.evaluation.jac_local, self.blocks, self.fa.damping, grad, self._turning())[1]

    def _turning(self) -> np.ndarray | None:
        """The Jacobian columns the free rotation's joint motion leaves out (nq, bool): the bases the IK holds
        this frame; None: none."""
        return None if self.ik.hold is None else self._held_cols

    def _probe(
        self,
        targets: list[pin.SE3],
        r: IKResult,
        m: np.ndarray,
        dt: float,
        arrays: tuple[np.ndarray, np.ndarray] | None = None,
    ) -> None:
        """Track each arm's twins, one held at its opposite bound and one halfway (the valley a switch crosses),
        solving one of the two every ``probe_every`` frames in turn, and let the controller decide on a switch
        then. A twin starts as the arm's own solution and walks out to its angle; an arm that starts a switch
        hands its current solution (the side it leaves) to its far twin."""
        if self.q_probe is None:
            self.q_probe = [r.q.copy(), r.q.copy()]
            self.m_probe = [np.full(len(m), -np.inf), np.full(len(m), -np.inf)]
            self._probe_tangent = [self._tangent, self._tangent]
        every = self._probe_every
        self._probe_clock = (self._probe_clock + 1) % (2 * every)
        self._probe_dt += dt
        if self._probe_clock % every != 0:
            return  # the twins and the decision wait for the next twin's solve
        k = self._probe_clock // every
        if self._twin_compiled:
            started = self._twin_weighed(k, self.ik.target_arrays(targets) if arrays is None else arrays, r, m)
        else:
            started = self._twin_python(k, targets, r, m)
        self._probe_dt = 0.0
        if started.any() and self._tangent is not None:
            handed = self.blocks.any(started)[self.ik.block_of]
            self.q_probe[0] = np.where(handed, r.q, self.q_probe[0])
            self._probe_tangent[0] = (self.q_probe[0], np.where(handed, self._tangent[1], self._probe_tangent[0][1]))
            self.m_probe[0][started] = -np.inf
            self.m_probe[1][started] = -np.inf

    def _twin_weighed(self, k: int, arrays: tuple[np.ndarray, np.ndarray], r: IKResult, m: np.ndarray) -> np.ndarray:
        """``_twin_python`` (the state formulation, the compiled solve) in two compiled calls: twin ``k``'s angles,
        solve and log m (steer_kernels.twin_solve), then its weighing and the switch decision. The same doubles,
        without the solve's Python (its result's errors and evaluation, which no twin reads); ``arrays``: the
        frame's targets (``CellIK.target_arrays``). Returns the arms that start a switch."""
        ik, nq = self.ik, self.cell.nq
        assert self.q_probe is not None
        q_twin = self.q_probe[k]
        rot_T, pos_t = arrays
        ns = ik.loop_constants(ik.regularization_target(q_twin), self._twin_w_phi, self._twin_angle)
        hold = self._no_hold if ik.hold is None else ik.hold.ravel()
        q, grad = np.empty(nq), np.zeros(nq)
        free, logm, far = self._twin_buffers
        steer_kernels.twin_solve(
            k,
            r.free_angle,
            self.steer.switching,
            self.steer.target,
            self.fa.bound,
            q_twin,
            self._hold_idx if ik.hold is not None else self._no_hold_idx,
            hold,
            rot_T,
            pos_t,
            ik._tool_args,
            ns,
            ik.block_of,
            ik.lo,
            ik.hi,
            float(ik.params.residual),
            int(self.fa.probe_iterations),
            ik.arm_start,
            ik.arm_stop,
            self._twin_scratch,
            q,
            grad,
            free,
            logm,
            far,
        )
        self.q_probe[k] = q
        self._probe_tangent[k] = (q, grad)
        m_far, m_mid = self.m_probe
        return self.steer.consider_weighed(
            free, self._twin_angle, np.exp(logm), self.m_probe[k], m, m_far, m_mid, far, self._probe_dt
        )

    def _twin_python(self, k: int, targets: list[pin.SE3], r: IKResult, m: np.ndarray) -> np.ndarray:
        """Twin ``k``'s solve at its angle, weighed, and the controller's decision on a switch: the arms that
        start one."""
        if self._compiled_steer:
            angles = steer_kernels.twin_angles(r.free_angle, self.steer.switching, self.steer.target, self.fa.bound)
            far = angles[0]
        else:
            far = self.steer.probe_angle(r.free_angle)
            angles = (far, 0.5 * (far + r.free_angle))
        assert self.q_probe is not None
        p = self.ik.solve(
            targets,
            self.q_probe[k],
            self.q_probe[k],
            True,
            max_iterations=self.fa.probe_iterations,
            terms=self._terms(angles[k], self._stiff(), self._probe_tangent[k]),
        )
        self.q_probe[k] = p.q
        logm, grad = self._log_m(p)
        self._probe_tangent[k] = (p.q, grad)
        if self._compiled_steer:
            m_far, m_mid = self.m_probe
            started = self.steer.consider_weighed(
                p.free_angle, angles[k], np.exp(logm), self.m_probe[k], m, m_far, m_mid, far, self._probe_dt
            )
        else:
            settled = np.abs(p.free_angle - angles[k]) < self.fa.taper
            self.m_probe[k] = np.where(settled, np.exp(logm), -np.inf)
            started = self.steer.consider(m, self.m_probe[0], self.m_probe[1], far, self._probe_dt)
        return started

    def _start_point(self) -> np.ndarray:
        q_guess = self.q_guess
        if q_guess is None:
            raise RuntimeError("call start() before step()")
        if self.warm_start != "extrapolate" or self.q is None or self.q_before is None:
            return q_guess
        # an arm on a base the heading planner drives answers the base's motion, which accelerates and turns
        # (jerk-bounded): its last motion's change is carried on as well (ur5_trio_diffdrive's Newton
        # iterations on circle 1.41 -> 0.98 a frame, ur5_trio's 0.93; errors as before to 1e-4 mm). A YuMi's
        # coupled block too: on circle its base turns at its rate bound (1.9 rad/s) 11 % of the frames, its
        # arms answering at up to 1.3 rad/s, and the linear guess missed their solution by their second
        # difference, 4e-4 rad a frame (the omni YuMi's, solved with its base: 2e-6), two Newton iterations
        # to close at the cell's 1e-7 residual. Carried on, yumi_pair_diffdrive's iterations a frame
        # on circle A-D 2.31 / 2.99 / 3.00 / 1.97 -> 1.36 / 1.97 / 1.98 / 1.15, carry and square2m's every
        # handle's mean and p99 as before to 1e-3 mm (docs/mobile_bases.md). Left out while its arms lost the
        # payload (before its right wrists' rest moved), where it took carry C's p99 from 140 to 537 mm.
        out = np.empty(self.cell.nq)
        ik = self.ik
        carried = self._q_before2 is not None and self._any_held_block
        ik_loop.extrapolate(
            q_guess, self.q, self.q_before, self.q_before if self._q_before2 is None else self._q_before2, carried,
            self._held_block, self._all_held_block, ik.block_start, ik.block_of, MAX_PREDICTED_STEP, ik.lo, ik.hi,
            out,
        )  # fmt: skip
        return out
