"""Every message that crosses the bus or lands in a log. One model per topic (see topics.py)."""

from __future__ import annotations

from pydantic import ConfigDict, Field

from .bounds import MAX_ARMS, MAX_COUNTERS, MAX_DETAIL_LENGTH, MAX_JOINTS, Count, FiniteModel, Name
from .geometry import Pose
from .options import Hand, ManipStep, PlannerPhase, RunScenario, Scenario, WalkCause


class Header(FiniteModel):
    """Sequence number and source timestamp, so latency and loss can be measured from any log."""

    model_config = ConfigDict(frozen=True)
    seq: Count
    stamp_ns: Count = Field(description="source time, ns since the Unix epoch (or since run start offline)")


class ControllerState(FiniteModel):
    """One headset controller sample, already in the cell frame (z up)."""

    header: Header
    pose: Pose
    grip: float = Field(ge=0.0, le=1.0)
    trigger: float = Field(ge=0.0, le=1.0)
    tracked: bool
    hand: Hand = "right"
    sender_seq: Count = Field(description="the packet's own sequence number")
    sender_stamp_ns: Count = Field(description="the packet's own send time")
    buttons: Count = Field(default=0, description="the packet's button bits (see docs/udp_protocol.md)")


class PayloadTarget(FiniteModel):
    """Where the payload centre should be, in the cell frame."""

    header: Header
    pose: Pose
    source: Name = "trajectory"
    origin_stamp_ns: Count | None = Field(
        default=None,
        description="send time of the input sample (e.g. the "
        "headset packet) this target comes from, for end-to-end latency",
    )


class HandleTarget(FiniteModel):
    """The pose one end effector should take: the nominal grasp of its handle."""

    header: Header
    arm: Name
    pose: Pose
    step: Count


class JointCommand(FiniteModel):
    header: Header
    arm: Name
    names: list[Name] = Field(max_length=MAX_JOINTS)
    q: list[float] = Field(max_length=MAX_JOINTS)
    dq: list[float] = Field(max_length=MAX_JOINTS)
    scenario: RunScenario
    step: Count = Field(description="the planner step this command belongs to")
    target_seq: Count | None = Field(default=None, description="header.seq of the payload target of this step")
    origin_stamp_ns: Count | None = Field(default=None, description="the payload target's origin_stamp_ns")


class JointState(FiniteModel):
    header: Header
    arm: Name
    names: list[Name] = Field(max_length=MAX_JOINTS)
    q: list[float] = Field(max_length=MAX_JOINTS)
    dq: list[float] = Field(max_length=MAX_JOINTS)


class ArmDiagnostics(FiniteModel):
    arm: Name
    manipulability: float
    pos_err_m: float = Field(description="solver's own position residual (the report recomputes it from FK)")
    rot_err_rad: float = Field(description="orientation residual in the constrained directions")
    free_angle_rad: float = Field(description="rotation about the handle axis away from the nominal grasp")
    iterations: Count
    solve_time_us: float
    manip_step: ManipStep = "none"


class PlannerDiagnostics(FiniteModel):
    header: Header
    step: Count
    scenario: RunScenario
    frame_time_us: float = Field(description="wall time of the whole planner step, all arms")
    arms: list[ArmDiagnostics] = Field(max_length=MAX_ARMS)
    guard_scale: float = Field(default=1.0, description="velocity guard's scale of this step (1: untouched)")
    guard_limited_total: Count = Field(default=0, description="steps the velocity guard limited so far")
    contact_holds_total: Count = Field(
        default=0, description="commands held so far: every arm at the last, two arms' capsules too close"
    )
    self_contact_holds_total: Count = Field(
        default=0,
        description="commands steered off or held so far for two of an arm's own links too close "
        "(kinematics/self_contact.py): steered in the pair's two joints, or every arm held at the last",
    )
    targets_clamped: Count = Field(default=0, description="payload targets clamped to the workspace box so far")
    targets_refused: Count = Field(default=0, description="payload targets refused so far (see the planner's log)")
    reseeds: Count = Field(default=0, description="arms put back on their grasp by a reseeded solve so far")
    limiter_lag_rad: float | None = Field(
        default=None, ge=0, description="command limiter on: largest |command - planner solution| this step [rad]"
    )


class PlannerStatus(FiniteModel):
    """The live planner's phase, sent when it changes: ``walking`` from the arms' measured state to its solution
    (its start, a driver's restart), then ``following`` once a command reached the solution unlimited (the arms
    are where the planner wants them). Sent again about once a second with ``repeat`` set, for whoever joins
    later (a live replay waits for ``following``); the changes are the messages without it. Logs from before this
    topic simply have none of it."""

    header: Header
    phase: PlannerPhase
    cause: WalkCause = Field(description="what the walk (the one going on, or the one just over) followed")
    step: Count = Field(description="the planner step at the change")
    walk_rad: float = Field(ge=0, description="largest joint distance from the measured state to the solution")
    walk_s: float | None = Field(default=None, ge=0, description="following: how long the walk took [s]")
    walk_commands: Count = Field(default=0, description="following: the commands the walk took")
    repeat: bool = Field(default=False, description="the phase again, unchanged, for late joiners")


class BridgeDiagnostics(FiniteModel):
    """Packets the input bridge accepted and dropped, by reason, since it started."""

    header: Header
    accepted: Count = 0
    dropped: dict[Name, Count] = Field(default_factory=dict, max_length=MAX_COUNTERS)
    grabbed: bool = False
    clamped: Count = Field(default=0, description="payload targets clamped to the workspace box")
    sender_restarts: Count = Field(default=0, description="headset apps seen restarting their sequence")
    held: dict[Name, Count] = Field(
        default_factory=dict,
        max_length=MAX_COUNTERS,
        description="what clients make the bridge hold now, each bounded: streams, connections, pending hellos, cache",
    )
    counts: dict[Name, Count] = Field(
        default_factory=dict,
        max_length=MAX_COUNTERS,
        description="since start: session hellos answered, pairing attempts refused, and more",
    )


class SimulatorDiagnostics(FiniteModel):
    """Joint commands the simulator (or a robot driver) applied and refused, by reason, since it started; a refused
    command is not applied, the arm holds the last applied one (kinematics/command_check.py)."""

    header: Header
    applied: Count = 0
    refused: dict[Name, Count] = Field(default_factory=dict, max_length=MAX_COUNTERS)
    last_refusal: str | None = Field(default=None, max_length=MAX_DETAIL_LENGTH, description="arm, reason, detail")


class PlannerControl(FiniteModel):
    """Operator commands to the running planner; unknown fields are refused, not ignored."""

    model_config = ConfigDict(extra="forbid")
    header: Header | None = None
    scenario: Scenario
