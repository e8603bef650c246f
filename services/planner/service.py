"""The planner service: payload targets in, one planner step each, limited and guarded joint commands out.

    python -m services.planner.service --cell ur5_trio [--scenario D] [--no-limit-commands]

Under teleop/<cell>/ it reads ``arm/*/state`` (only until it has started, and once after the simulator's health
token went and came back: a restarted simulator, whose arms the commands go on from), ``payload/target`` (latest
wins: each target is stepped on the subscriber's own thread as it arrives, the newest one after a step, so no
hand-over between threads delays it; the serving loop sends the catch-up commands while no target comes) and
``planner/control`` (JSON ``{"scenario": "B"}``, switches the scenario while running); it writes per arm
``arm/<arm>/command`` and ``arm/<arm>/handle_target``, ``planner/diagnostics`` (these two 1 ms after the step's
commands, from a thread of their own: after_commands.py), and ``planner/status`` when its
phase changes (``walking`` after its start or a driver's restart, ``following`` once the arms are where it wants
them), and holds the liveliness token ``health/planner``.

Start: it waits for every arm's measured state, settles the planner at the payload home (or ``--start-payload``,
where a restarted planner's payload was: the launcher passes the last target) seeded from it, and walks the arms
from the measured configuration to the settled one under the limiter and the velocity guard, its first step no
longer than a frame's. The walk is over at the first command the limiter and the guard let reach the planner's
solution: ``planner/status`` then says ``following`` (the launcher's "up" waits for it). Once the arms are where
the planner wants them and no target comes, it publishes nothing (the simulator holds the last command).

Commands: each planner solution goes through the acceleration- and jerk-limiter (``core/limiter.py``, the cell's
per-joint limits; on by default, ``--no-limit-commands`` turns it off), then through the velocity guard, then
through the arm-against-arm check (kinematics/arm_contact.py), the last: a command that would bring two arms'
watched capsules under the cell's ``arm_contact.min_distance_m`` and closer than they are holds every arm at the
last command (they hold one payload: they stop together), counted (``contact_holds_total``) and its pair logged
once; the next step starts from the held command, as after a limited one. With it, an arm against its own links
(kinematics/self_contact.py): a command that would bring a tabulated pair of one arm (a UR5's forearm and wrist_2,
two links two joints apart, exact mesh distances) under ``arm_contact.self_min_distance_m`` and closer is steered
off the pair in its two joints (the pair slides along the minimum or apart; that arm's tool leaves its grasp by
what the two joints give up), or where that does not pass, every arm holds the last command; counted
(``self_contact_holds_total``) and logged once per pair.

What it receives is checked (besides the bus's own size bound and the schemas' finite floats): a joint state
whose names do not match its arm, or with a joint past its limit, is refused and counted (the planner waits for
a usable one; it reads no state after the start); a payload target outside the cell's workspace box is clamped
into it, one without a unit quaternion refused; an arm left off its grasp by an unreachable target is reseeded
(core/planner.py). The counts go out in ``planner/diagnostics``.
"""

from __future__ import annotations

import argparse
import logging
import shlex
import sys
import threading
import time

import numpy as np
import pinocchio as pin
import zenoh
from pydantic import BaseModel, ConfigDict, Field

from kinematics.cell_model import Arm, CellModel
from schemas.cell import CellFileError
from schemas.geometry import Pose
from schemas.messages import (
    HandleTarget,
    Header,
    JointCommand,
    JointState,
    PayloadTarget,
    PlannerControl,
    PlannerDiagnostics,
    PlannerStatus,
)
from schemas.options import (
    GUARD_MODES,
    REGULARIZATIONS,
    SCENARIOS,
    WARM_STARTS,
    GuardMode,
    PlannerPhase,
    Regularization,
    Scenario,
    WalkCause,
    WarmStart,
)
from schemas.ranges import RateHz, Threshold, TimeoutS
from schemas.topics import topic
from services.runtime.bus import (
    BusConfig,
    DecodeStats,
    LatestSubscriber,
    TypedPublisher,
    add_bus_arguments,
    bus_config_from_args,
    declare_health,
    decode_payload,
    health_key,
    open_session,
)
from services.runtime.lifecycle import Lifecycle, add_run_arguments, config_from_args, freeze_heap, setup_logging

from .after_commands import AfterCommands
from .catch_up import catch_up_in
from .command_path import CommandPath, LimitsMissing
from .core.limiter import JointLimiter, LimiterError
from .core.planner import NOMINAL_FRAME_S, RESEED_AFTER, SEED_TOLERANCE, Planner, PlannerStepError, StepOutput
from .core.targets import TargetCheck, TargetRefused
from .pose_conversions import arm_diagnostics, pose_of
from .step_rate import StepRate
from .velocity_guard import GuardStep, VelocityGuard, VelocityLimitExceeded

log = logging.getLogger("planner")

SERVICE_NAME = "planner"
# The service that drives the arms: when its health token goes and comes back (it restarted), the arms stood
# still meanwhile and its commands' baseline is where they are, so the commands go on from the measured state.
DRIVER = "simulator"
# Lifecycle and control are looked at least this often while no target comes.
IDLE_POLL_S = 0.05
STATUS_REPEAT_S = 1.0  # planner/status again, for late joiners (a live replay waiting for following)
GUARD_REPORT_PERIOD_S = 1.0


def control_key(cell: str) -> str:
    return topic("planner_control").key(cell)


# At 1 kHz input the planner stepped 500-1000 times a second, each step seven messages for the simulator, the
# recorder and whoever listens, on a 2-core machine the pipeline then saturated; stepped at most this often on
# the newest target, the command that follows a target is as fresh (the newest is at most one input period old
# when the step starts) for half the work. A 144 Hz stream (6.9 ms apart) never waits.
MAX_STEP_RATE_HZ = 250.0
# A step's handle targets and diagnostics go out this long after its commands, from a thread of their own
# (after_commands.py): with the recorder's 0.5 ms linger, the 144 Hz packet -> command p50 fell by 0.25 ms (paired
# median of 12 alternating rounds, 9 lower; docs/results.md, "sixteenth session"), nothing lost or reordered.
# Short against a frame (6.9 ms at 144 Hz), so a step's other messages trail its commands by about a wake-up.
AFTER_COMMANDS_DELAY_S = 0.001


class PlannerServiceConfig(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)

    cell: str = Field(description="cell name (cells/<name>.yaml) or path to a cell file")
    scenario: Scenario = "D"
    regularization: Regularization | None = Field(None, description="default: the cell's")
    theta_m: Threshold | None = Field(None, description="the manipulability step's threshold; default: the cell's")
    warm_start: WarmStart | None = Field(None, description="previous or extrapolate; default: the cell's")
    state_timeout_s: TimeoutS = Field(10.0, description="how long to wait for every arm's joint state")
    velocity_factor: float = Field(1.0, gt=0, le=1, description="fraction of the URDF velocity limits allowed")
    guard_mode: GuardMode = Field("limit", description="a too-fast step: scale it down (limit) or stop (raise)")
    guard_max_dt_s: float = Field(
        0.05, gt=0, le=1, description="elapsed time the guard (and the limiter) credits at most per command"
    )
    limit_commands: bool = Field(True, description="acceleration- and jerk-limit every command (the cell's limits)")
    catch_up_rate_hz: RateHz = Field(
        144.0, description="command rate while the arms lag the planner and no target comes"
    )
    max_step_rate_hz: RateHz | None = Field(
        MAX_STEP_RATE_HZ,
        description="at most this many steps a second on average, two at once (step_rate.py): a target that comes "
        "when none is allowed waits, and the newest one then is stepped; None: step every target taken",
    )
    start_payload: Pose | None = Field(
        None, description="the payload pose to settle at (a restart: the last target); None: the cell's home"
    )
    reseed_after_frames: int = Field(
        RESEED_AFTER,
        ge=0,
        le=10_000,
        description="an arm off its grasp this many frames is reseeded (core/planner.py); 0: never",
    )
    after_commands_delay_s: float = Field(
        AFTER_COMMANDS_DELAY_S,
        ge=0,
        le=0.05,
        description="a step's handle targets and diagnostics go out this long after its commands, from a thread "
        "of their own (after_commands.py); 0: at once, on the step's thread",
    )
    bus: BusConfig = BusConfig()


class PlannerServiceError(RuntimeError):
    """The service cannot run as configured (no joint states, unusable states); the message says what to check."""


def arm_configuration(arm: Arm, s: JointState) -> np.ndarray:
    """The arm's q from its JointState, reordered by joint name; a PlannerServiceError if the names do not match
    the arm's joints, or a value is not finite or further past a joint limit than a robot gets
    (``SEED_TOLERANCE``): such a state is refused, never a seed."""
    if len(set(s.names)) != len(s.names) or set(s.names) != set(arm.joint_names) or len(s.q) != len(s.names):
        raise PlannerServiceError(
            f"arm {arm.name!r}: the joint state names {s.names} with {len(s.q)} "
            f"values; expected the joints {list(arm.joint_names)}"
        )
    q = np.array([s.q[s.names.index(n)] for n in arm.joint_names], dtype=float)
    outside = ~np.isfinite(q) | (q < arm.lower - SEED_TOLERANCE) | (q > arm.upper + SEED_TOLERANCE)
    if outside.any():
        i = int(np.argmax(outside))
        raise PlannerServiceError(
            f"arm {arm.name!r}: joint {arm.joint_names[i]} at {q[i]:.6g} rad, outside its limits "
            f"[{arm.lower[i]:.6g}, {arm.upper[i]:.6g}]"
        )
    return q


def measured_configuration(cell: CellModel, states: dict[str, JointState]) -> np.ndarray:
    """The cell configuration from one JointState per arm (see arm_configuration)."""
    q = cell.rest_q.copy()
    for arm in cell.arms:
        q[arm.q_idx] = arm_configuration(arm, states[arm.name])
    return q


def _header(pub: TypedPublisher, stamp_ns: int) -> Header:
    """The publisher's next sequence number with the step's one stamp, shared by all of the step's messages."""
    return pub.next_header(stamp_ns)


class PlannerService:
    """``with PlannerService(config) as svc: svc.serve(lifecycle)``. Pass ``session`` to share an open one."""

    def __init__(
        self, config: PlannerServiceConfig, session: zenoh.Session | None = None, cell: CellModel | None = None
    ):
        self.config = config
        self.cell = cell or CellModel.load(config.cell)
        self.name = self.cell.config.name
        self.session = session
        self._own_session = session is None
        try:
            self.planner = Planner(
                self.cell,
                config.scenario,
                config.regularization,
                theta_m=config.theta_m,
                warm_start=config.warm_start,
                reseed_after=config.reseed_after_frames or None,
                base_velocity_factor=config.velocity_factor,
            )
        except ValueError as exc:  # the core's message names the valid options
            raise PlannerServiceError(str(exc)) from None
        try:
            self.commands = CommandPath(
                self.cell,
                velocity_factor=config.velocity_factor,
                guard_mode=config.guard_mode,
                guard_max_dt_s=config.guard_max_dt_s,
                frame_s=min(1.0 / config.catch_up_rate_hz, config.guard_max_dt_s),
                limit_commands=config.limit_commands,
            )
        except LimitsMissing as exc:
            raise PlannerServiceError(f"{exc}; or run with --no-limit-commands") from None
        self._target_last_ns: int | None = None  # when the last target was stepped
        self.step_index = 0  # 0: the start solution; then one per payload target
        self.started = threading.Event()
        self._driver_gone = False  # the driver's health token went
        self.driver_back = threading.Event()  # ... and came back: resync() before the next command
        self.driver_resyncs = 0
        self.switches: list[tuple[int, str, str]] = []  # (step, from, to)
        self.control_errors = 0
        self.check_target = TargetCheck(self.cell.config.workspace)
        self.targets_clamped = 0
        self.targets_refused: dict[str, int] = {}
        self.states_refused = 0
        self.last_refusal: str | None = None
        self.control_stats = DecodeStats()
        self.target_seq: int | None = None  # of the payload target being followed, for latency tracing
        self.origin_stamp_ns: int | None = None
        self._reported_limited = 0
        self._next_guard_report = 0.0
        # Targets are stepped on the target subscriber's own thread, where they arrive (no hand-over to the
        # serving loop); the loop keeps the rest (catch-up commands, control, a driver's restart). One at a time:
        self._step_lock = threading.Lock()
        self._stepping = False  # the serving loop runs and no resync is under way: a target is stepped at once
        self._pending: PayloadTarget | None = None  # the newest target that came while not stepping
        self._failure: BaseException | None = None  # what a step raised, for the serving loop to raise
        self._after: AfterCommands | None = None  # sends a step's other messages after its commands (__enter__)
        self._stepped = threading.Event()
        self.targets_taken = 0
        self._step_rate = StepRate(config.max_step_rate_hz)  # when a target may be stepped (step_rate.py)
        # the walk going on (its cause, distance, start time and the guard's command count then); None: following
        self._walk: tuple[WalkCause, float, float, int] | None = None
        self._status: tuple[PlannerStatus, float] | None = None  # the last status sent, and when (monotonic)
        self.walks: list[PlannerStatus] = []  # the "following" status of every walk that ended

    # the command path's state (command_path.py), as the service's
    @property
    def guard(self) -> VelocityGuard:
        return self.commands.guard

    @property
    def limiter(self) -> JointLimiter | None:
        return self.commands.limiter

    @property
    def q_command(self) -> np.ndarray | None:
        """The last command."""
        return self.commands.q

    @property
    def behind(self) -> bool:
        """The arms still lag the planner's solution (the last command was limited or held)."""
        return self.commands.behind

    @property
    def contact_holds(self) -> int:
        return self.commands.contact_holds

    @property
    def self_contact_holds(self) -> int:
        return self.commands.self_contact_holds

    # --- setup --------------------------------------------------------------------------------------------
    def __enter__(self) -> PlannerService:
        try:
            s = self.session = self.session if self.session is not None else open_session(self.config.bus)
            n = self.name
            self.pub_command: dict[str, TypedPublisher[JointCommand]] = {
                a.name: TypedPublisher(s, "command", n, a.name) for a in self.cell.arms
            }
            self.pub_handle: dict[str, TypedPublisher[HandleTarget]] = {
                a.name: TypedPublisher(s, "handle_target", n, a.name) for a in self.cell.arms
            }
            self.pub_diagnostics: TypedPublisher[PlannerDiagnostics] = TypedPublisher(s, "planner_diagnostics", n)
            self.pub_status: TypedPublisher[PlannerStatus] = TypedPublisher(s, "planner_status", n)
            self._after = AfterCommands(self.config.after_commands_delay_s)
            self.sub_target: LatestSubscriber[PayloadTarget] = LatestSubscriber(
                s, "payload_target", n, on_message=self._on_target_message
            )
            self.sub_control = s.declare_subscriber(control_key(n), zenoh.handlers.RingChannel(1))
            self.token = declare_health(s, n, SERVICE_NAME)
            self.sub_driver = s.liveliness().declare_subscriber(health_key(n, DRIVER), self._on_driver_token)
        except BaseException:
            self._close()
            raise
        log.info(
            "cell %s, scenario %s (%s regularization, theta_m %g, %s warm start), velocity guard %s at %g x "
            "URDF limits",
            self.name,
            self.planner.scenario,
            self.planner.regularization,
            self.planner.manip.theta_m,
            self.planner.warm_start,
            self.config.guard_mode,
            self.config.velocity_factor,
        )
        return self

    def __exit__(self, *exc) -> None:
        try:
            if self.session is not None and not self.session.is_closed():
                self.token.undeclare()
                self.sub_target.undeclare()
                self.sub_control.undeclare()
                self.sub_driver.undeclare()
                with self._step_lock:  # a step under way when the target subscriber went has ended
                    self._close_after()
        finally:
            self._close()
        g = self.guard
        log.info(
            "stopped at step %d: %d commands, %d limited by the velocity guard (smallest scale %.3g), "
            "%d held for arms too close, %d for an arm's own links too close, %d scenario switches",
            self.step_index,
            g.steps,
            g.limited_steps,
            g.min_scale,
            self.contact_holds,
            self.self_contact_holds,
            len(self.switches),
        )

    def _close_after(self) -> None:
        """Send the steps' messages still waiting (before the session closes), then stop their thread."""
        after, self._after = self._after, None
        if after is not None:
            after.close()
            if after.failure is not None and self._failure is None:
                log.error("sending a step's handle targets and diagnostics failed: %s", after.failure)

    def _close(self) -> None:
        if self._own_session and self.session is not None:
            self.session.close()

    def _bus(self) -> zenoh.Session:
        if self.session is None:
            raise RuntimeError("the planner service runs inside its with block")
        return self.session

    def wait_for_states(self, life: Lifecycle | None = None) -> np.ndarray | None:
        """The measured cell configuration, once every arm has reported; None if ``life`` stops first; raises
        after ``state_timeout_s``."""
        states: dict[str, JointState] = {}
        arms = {a.name: a for a in self.cell.arms}

        def keep(arm: Arm, msg: JointState) -> None:
            try:
                arm_configuration(arm, msg)
            except PlannerServiceError as exc:  # the latest good state of the arm stays
                self.states_refused += 1
                if self.states_refused == 1:
                    log.warning("refused a joint state (%s); further ones are only counted", exc)
                self.last_refusal = str(exc)
                return
            states[arm.name] = msg

        # Latest wins per arm, read at this loop's pace: the states published meanwhile are dropped unread.
        subs: dict[str, LatestSubscriber[JointState]] = {
            a.name: LatestSubscriber(self._bus(), "state", self.name, a.name, wake=False) for a in self.cell.arms
        }
        try:
            deadline = time.monotonic() + self.config.state_timeout_s
            while True:
                for name, sub in subs.items():
                    msg = sub.take()
                    if msg is not None:
                        keep(arms[name], msg)
                if arms.keys() <= states.keys():
                    break
                if life is not None and not life.running:
                    return None
                if time.monotonic() >= deadline:
                    missing = sorted(arms.keys() - states.keys())
                    refused = (
                        f" ({self.states_refused} refused, the last: {self.last_refusal})"
                        if self.states_refused
                        else ""
                    )
                    raise PlannerServiceError(
                        f"no usable joint state from arm(s) {', '.join(missing)} on "
                        f"{topic('state').wildcard(self.name)} within "
                        f"{self.config.state_timeout_s:g} s{refused}: is the simulator (or the robots' driver) "
                        f"running for cell {self.name!r} and on the same bus? e.g. "
                        f"{shlex.quote(sys.executable)} -m services.simulator.service --cell {self.name}"
                    )
                time.sleep(0.01)
        finally:
            # The planner only needs them to start, so no state read after the start can steer it.
            for sub in subs.values():
                sub.undeclare()
        return measured_configuration(self.cell, dict(states))

    def start(self, life: Lifecycle | None = None) -> np.ndarray | None:
        """Settle at home (or the configured start payload) from the measured state; None if ``life`` stopped
        while waiting for it."""
        measured = self.wait_for_states(life)
        if measured is None:
            return None
        t0 = time.perf_counter()
        payload = self.cell.home
        if self.config.start_payload is not None:  # a target too, and checked as one
            start = self.config.start_payload
            try:
                payload = self.check_target(start.position.as_list(), start.orientation.as_list()).pose
            except TargetRefused as exc:
                raise PlannerServiceError(f"the start payload: {exc}") from None
        settled = self.settle(measured, payload)
        log.info(
            "started from the measured state in %.2f s; the arms are %.3g rad (largest joint) from the "
            "settled solution and catch up under the %s",
            time.perf_counter() - t0,
            float(np.max(np.abs(settled - measured))),
            "limiter and the velocity guard" if self.limiter else "velocity guard",
        )
        self._begin_walk("start", measured)
        self.started.set()
        return measured

    def settle(self, measured: np.ndarray, payload: pin.SE3 | None = None, stamp_ns: int | None = None) -> np.ndarray:
        """The planner settled at ``payload`` (default: home) seeded from the ``measured`` configuration, and the
        commands set to go on from ``measured`` (the guard's and the limiter's state). Returns the settled q."""
        settled = self.planner.start(payload=payload, q_seed=measured)
        self.commands.reset(measured, time.time_ns() if stamp_ns is None else stamp_ns)
        self._target_last_ns = None
        return settled

    # --- running ------------------------------------------------------------------------------------------
    def _on_driver_token(self, sample: zenoh.Sample) -> None:
        # zenoh's thread: only flags, the serving loop does the rest
        if sample.kind == zenoh.SampleKind.DELETE:
            self._driver_gone = True
        elif self._driver_gone:
            self._driver_gone = False
            self.driver_back.set()

    def resync(self, life: Lifecycle | None = None) -> np.ndarray | None:
        """The driver is back after a restart: the commands go on from the arms' measured state as after a start
        (the guard's and the limiter's credit one frame, the arms walked to the planner's current solution at
        their pace), instead of from the last command, which the arms did not follow while it was away and which
        the restarted driver would refuse as too far from where they are. None if ``life`` stopped first."""
        measured = self.wait_for_states(life)
        if measured is None:
            return None
        last = self.q_command
        self.planner.bases_at(measured)  # the differential-drive bases drive on from where they stand
        self.commands.reset(measured, time.time_ns())
        self.driver_resyncs += 1
        self._begin_walk("driver_restart", measured)
        log.warning(
            "the %s is back (restarted): commands go on from the measured state, %.3g rad (largest joint) from "
            "the last command",
            DRIVER,
            float(np.max(np.abs(measured - last))) if last is not None else 0.0,
        )
        return measured

    def _begin_walk(self, cause: WalkCause, measured: np.ndarray) -> None:
        """The arms walk from ``measured`` to the planner's solution: say so on ``planner/status``."""
        solution = self.planner.q
        walk_rad = float(np.max(np.abs(solution - measured))) if solution is not None else 0.0
        self._walk = (cause, walk_rad, time.monotonic(), self.guard.steps)
        self._put_status("walking", cause, walk_rad, time.time_ns())

    def _end_walk(self, stamp_ns: int) -> None:
        """(after a command that reached the solution) the walk is over: ``following`` on ``planner/status``."""
        if self._walk is None:
            return
        cause, walk_rad, t0, steps = self._walk
        self._walk = None
        status = self._put_status(
            "following", cause, walk_rad, stamp_ns, time.monotonic() - t0, self.guard.steps - steps
        )
        self.walks.append(status)
        log.info(
            "following: the %s walk of %.3g rad (largest joint) took %.2f s, %d commands",
            cause.replace("_", " "),
            walk_rad,
            status.walk_s,
            status.walk_commands,
        )

    def _put_status(
        self,
        phase: PlannerPhase,
        cause: WalkCause,
        walk_rad: float,
        stamp_ns: int,
        walk_s: float | None = None,
        commands: int = 0,
    ) -> PlannerStatus:
        status = PlannerStatus(
            header=_header(self.pub_status, stamp_ns),
            phase=phase,
            cause=cause,
            step=self.step_index,
            walk_rad=walk_rad,
            walk_s=walk_s,
            walk_commands=commands,
        )
        self.pub_status.put(status)
        self._status = (status, time.monotonic())
        return status

    def _repeat_status(self) -> None:
        """The last status again, marked a repeat, once ``STATUS_REPEAT_S`` has passed since it was last sent."""
        if self._status is None or time.monotonic() - self._status[1] < STATUS_REPEAT_S:
            return
        last = self._status[0]
        again = last.model_copy(update={"header": _header(self.pub_status, time.time_ns()), "repeat": True})
        self.pub_status.put(again)
        self._status = (last, time.monotonic())

    @property
    def walking(self) -> bool:
        """The arms are on their way from a measured state to the planner's solution (a start, a resync)."""
        return self._walk is not None

    def serve(self, life: Lifecycle) -> None:
        if not self.started.is_set() and self.start(life) is None:
            return
        catch_up_period = 1.0 / self.config.catch_up_rate_hz
        try:
            self._go_on()
            while life.running:
                if self.driver_back.is_set():
                    self.driver_back.clear()
                    with self._step_lock:
                        self._stepping = False  # targets wait (the newest kept) until the arms are measured
                    if self.resync(life) is None:
                        return
                    self._go_on()
                wait = IDLE_POLL_S
                if self.behind:
                    wait = min(max(self._catch_up_in(catch_up_period), 0.0), IDLE_POLL_S)
                self._stepped.wait(wait)
                self._stepped.clear()
                with self._step_lock:
                    self._raise_failure()
                    self.poll_control()
                    if self.behind and not self.driver_back.is_set() and self._catch_up_in(catch_up_period) <= 0:
                        # no target for a while: catch up (the diff-drive bases drive on meanwhile)
                        stamp = time.time_ns()
                        self.planner.advance_bases(self._base_dt(stamp))
                        self.publish_commands(stamp)
                    self._report_guard()
                    self._repeat_status()
        finally:
            with self._step_lock:
                self._stepping = False

    def _catch_up_in(self, period_s: float) -> float:
        return catch_up_in(time.monotonic_ns(), self.commands.command_last_ns, self._target_last_ns, period_s)

    def _on_target_message(self, target: PayloadTarget) -> None:
        """The target subscriber's thread, for every target it takes (the newest; it keeps no other). Sooner than
        ``max_step_rate_hz`` allows (step_rate.py: on average, a pair at once), it waits and steps the newest target
        then (the ring keeps it meanwhile)."""
        wait_s = self._step_rate.wait_s(time.monotonic_ns())
        if wait_s > 0:
            time.sleep(wait_s)
            target = self.sub_target.newest(target)
        with self._step_lock:
            if not self._stepping or self._failure is not None or self.driver_back.is_set():
                self._pending = target  # stepped after the resync, from the arms' measured state
            else:
                self._step_rate.took(time.monotonic_ns())
                self._step(target)
        self._stepped.set()

    def _step(self, target: PayloadTarget) -> None:
        # (under the step lock) what the step raises stops the service: the serving loop raises it
        self.targets_taken += 1
        try:
            self.poll_control()
            self.on_target(target)
        except BaseException as exc:
            self._failure = exc
            self._stepping = False

    def _go_on(self) -> None:
        """Targets are stepped again as they arrive; the newest one that came meanwhile first."""
        with self._step_lock:
            self._raise_failure()
            self._stepping = True
            target, self._pending = self._pending, None
            if target is not None:
                self._step(target)
                self._raise_failure()

    def _raise_failure(self) -> None:
        if self._failure is not None:
            raise self._failure
        if self._after is not None and self._after.failure is not None:
            raise self._after.failure

    def on_target(self, target: PayloadTarget) -> StepOutput | None:
        """One planner step for ``target``, clamped into the workspace box; None for a target it refuses."""
        try:
            checked = self.check_target(target.pose.position.as_list(), target.pose.orientation.as_list())
            now = time.monotonic_ns()
            last = self._target_last_ns
            # D's steering runs on the time between targets (capped like the guard's: a pause is no leap)
            dt = NOMINAL_FRAME_S if last is None else min(max((now - last) * 1e-9, 1e-4), self.config.guard_max_dt_s)
            out = self.planner.step(checked.pose, dt, self._base_dt(time.time_ns()))
            self._target_last_ns = now
        except (TargetRefused, PlannerStepError) as exc:
            reason = exc.reason if isinstance(exc, TargetRefused) else "step_failed"
            self.targets_refused[reason] = self.targets_refused.get(reason, 0) + 1
            if self.targets_refused[reason] == 1:
                log.warning("refused a payload target (%s); further ones are only counted", exc)
            return None
        if checked.clamped:
            self.targets_clamped += 1
            if self.targets_clamped == 1:
                log.warning("clamped a payload target to the workspace box; further ones are only counted")
        if out.reseeded is not None and out.reseeded.any():
            log.warning(
                "arm(s) %s left off their grasp by an earlier target: back on it from a reseeded solve",
                ", ".join(a.name for a, r in zip(self.cell.arms, out.reseeded) if r),
            )
        self.step_index += 1
        stamp = time.time_ns()
        k, scenario = self.step_index, self.planner.scenario
        self.target_seq, self.origin_stamp_ns = target.header.seq, target.origin_stamp_ns
        g = self.publish_commands(stamp)  # first: the robots wait for these, the recorder for the rest
        # the step's figures now; the messages built and sent after the commands' hand-over (after_commands.py)
        totals = dict(
            guard_scale=g.scale,
            guard_limited_total=self.guard.limited_steps,
            contact_holds_total=self.contact_holds,
            self_contact_holds_total=self.self_contact_holds,
            targets_clamped=self.targets_clamped,
            targets_refused=sum(self.targets_refused.values()),
            reseeds=self.planner.reseeds,
            limiter_lag_rad=self.commands.lag,
        )
        if self._after is not None:
            self._after.submit(lambda: self._publish_step(stamp, k, scenario, out, totals))
        return out

    def _publish_step(self, stamp: int, k: int, scenario: Scenario, out: StepOutput, totals: dict) -> None:
        """Step ``k``'s handle targets and diagnostics (its figures taken when it ran)."""
        for i, a in enumerate(self.cell.arms):
            pub = self.pub_handle[a.name]
            pub.put(HandleTarget(header=_header(pub, stamp), arm=a.name, pose=pose_of(out.targets[i]), step=k))
        self.pub_diagnostics.put(
            PlannerDiagnostics(
                header=_header(self.pub_diagnostics, stamp),
                step=k,
                scenario=scenario,
                frame_time_us=out.frame_time_s * 1e6,
                arms=arm_diagnostics(self.cell, out),
                **totals,
            )
        )

    def _base_dt(self, stamp_ns: int) -> float:
        """The time the differential-drive bases drive before a command at ``stamp_ns``: since the last command,
        as the guard credits it (one frame after a (re)start, at most ``guard_max_dt_s``)."""
        return self.commands.dt(stamp_ns)

    def publish_commands(self, stamp_ns: int) -> GuardStep:
        """Commands towards the planner's current solution, through the limiter and then the guard."""
        q, dq, g = self.next_command(stamp_ns)
        for a in self.cell.arms:
            pub = self.pub_command[a.name]
            pub.put(
                JointCommand(
                    header=_header(pub, stamp_ns),
                    arm=a.name,
                    names=list(a.joint_names),
                    q=q[a.q_idx].tolist(),
                    dq=dq[a.q_idx].tolist(),
                    scenario=self.planner.scenario,
                    step=self.step_index,
                    target_seq=self.target_seq,
                    origin_stamp_ns=self.origin_stamp_ns,
                )
            )
        if not self.behind:
            self._end_walk(stamp_ns)
        return g

    def next_command(self, stamp_ns: int) -> tuple[np.ndarray, np.ndarray, GuardStep]:
        """The next command (q, dq over the cell's q) towards the planner's current solution, through the
        limiter and then the guard, at ``stamp_ns``; it becomes the last command (no bus)."""
        try:
            return self.commands.next(self.planner.q, stamp_ns, self.planner)
        except LimiterError as exc:
            raise PlannerServiceError(f"the command limiter failed: {exc}") from None

    def poll_control(self) -> None:
        sample = self.sub_control.try_recv()
        if sample is None or sample.kind != zenoh.SampleKind.PUT:
            return
        before = self.control_stats.decode_errors
        msg = decode_payload(topic("planner_control"), sample.key_expr, sample.payload, self.control_stats)
        if not isinstance(msg, PlannerControl):
            self.control_errors += self.control_stats.decode_errors - before
            log.warning("ignored a control message: %s", self.control_stats.last_error)
            return
        self.switch(msg.scenario)

    def switch(self, scenario: Scenario) -> None:
        old = self.planner.scenario
        if scenario == old:
            return
        self.planner = self.planner.continue_as(scenario)
        self.switches.append((self.step_index, old, scenario))
        log.info("scenario %s -> %s at step %d, continuing from the current solution", old, scenario, self.step_index)

    def _report_guard(self) -> None:
        now = time.monotonic()
        new = self.guard.limited_steps - self._reported_limited
        if new and now >= self._next_guard_report:
            log.warning(
                "velocity guard limited %d command(s) since the last report (%d of %d so far)",
                new,
                self.guard.limited_steps,
                self.guard.steps,
            )
            self._reported_limited = self.guard.limited_steps
            self._next_guard_report = now + GUARD_REPORT_PERIOD_S


def main(config: PlannerServiceConfig, *, duration_s: float | None = None) -> PlannerService:
    """Run the planner until SIGINT/SIGTERM or ``duration_s``."""
    with Lifecycle(duration_s) as life, PlannerService(config) as svc:
        freeze_heap()
        svc.serve(life)
    return svc


def warm_up(argv: list[str]) -> None:
    """What a standby planner (services/runtime/standby.py) loads before it is handed its run: the cell's models,
    numba's compiled kernels from their cache and the limiter (0.5-1 s of a cold start, before its first command),
    by settling a throwaway service's planner at the cell's home and stepping it and its limiter twice. No bus: the
    service's constructor opens none."""
    config, _ = _parse_args(argv)
    svc = PlannerService(config)
    cell, planner = svc.cell, svc.planner
    q = planner.start(payload=cell.home, q_seed=cell.rest_q)
    if svc.limiter is not None:
        svc.limiter.reset(q[svc.commands.limited_q])
    nudged = cell.home.copy()
    nudged.translation = nudged.translation + 1e-3
    for payload in (cell.home, nudged):
        planner.step(payload)
        if svc.limiter is not None and planner.q is not None:
            svc.limiter(planner.q[svc.commands.limited_q], svc.commands.frame_s)


def _parse_args(argv=None) -> tuple[PlannerServiceConfig, argparse.Namespace]:
    parser = argparse.ArgumentParser(
        prog="python -m services.planner.service",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("--cell", required=True, help="cell name (cells/<name>.yaml) or path to a cell file")
    parser.add_argument("--scenario", choices=SCENARIOS, default="D")
    parser.add_argument("--regularization", choices=REGULARIZATIONS, help="default: the cell's")
    parser.add_argument(
        "--theta-m",
        type=float,
        default=None,
        help="the manipulability step's threshold theta_m (default: the cell's; 0 keeps every step "
        "that raises m, see docs/results.md)",
    )
    parser.add_argument(
        "--warm-start",
        choices=WARM_STARTS,
        default=None,
        help="each frame's solve starts at the last solution (previous, the paper's) or at it plus "
        "the last frame's motion (extrapolate); default: the cell's",
    )
    parser.add_argument("--state-timeout", type=float, default=10.0, help="seconds to wait for joint states")
    parser.add_argument("--velocity-factor", type=float, default=1.0, help="fraction (<= 1) of the URDF limits")
    parser.add_argument(
        "--limit-commands",
        action=argparse.BooleanOptionalAction,
        default=True,
        help="acceleration- and jerk-limit every command with the cell's per-joint limits (default: on)",
    )
    parser.add_argument(
        "--guard",
        choices=GUARD_MODES,
        default="limit",
        help="a command over the velocity bound is scaled down (limit) or stops the planner (raise)",
    )
    parser.add_argument(
        "--start-payload",
        type=float,
        nargs=7,
        metavar=("X", "Y", "Z", "QX", "QY", "QZ", "QW"),
        help="settle at this payload pose (cell frame) instead of the cell's home: where a restarted planner's "
        "payload was",
    )
    add_run_arguments(parser)
    add_bus_arguments(parser)
    args = parser.parse_args(argv)
    start = args.start_payload
    config = config_from_args(
        parser,
        lambda: PlannerServiceConfig(
            cell=args.cell,
            scenario=args.scenario,
            regularization=args.regularization,
            theta_m=args.theta_m,
            warm_start=args.warm_start,
            state_timeout_s=args.state_timeout,
            velocity_factor=args.velocity_factor,
            guard_mode=args.guard,
            limit_commands=args.limit_commands,
            start_payload=None if start is None else Pose.from_xyz_quat(start[:3], start[3:]),
            bus=bus_config_from_args(args),
        ),
    )
    return config, args


if __name__ == "__main__":
    _config, _args = _parse_args()
    setup_logging(_args.log_level)
    try:
        main(_config, duration_s=_args.duration)
    except (PlannerServiceError, VelocityLimitExceeded, CellFileError) as exc:
        raise SystemExit(f"planner: error: {exc}") from None
