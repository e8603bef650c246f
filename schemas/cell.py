"""The cell description: robots, their placement, arms, payload and solver parameters, kept as data.

Cell files live in ``cells/*.yaml`` and are validated by :func:`load_cell_file`, which names the file, the
field and the reason when something is wrong.
"""

from __future__ import annotations

import math
from functools import cache
from pathlib import Path
from typing import Literal, get_args

import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from .options import Regularization, WarmStart
from .ranges import CoordinateM
from .validation import error_lines

RobotKind = Literal["ur5", "yumi"]
TurnTie = Literal["start_heading", "towards_handles"]


class Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class Placement(Strict):
    """A pose given as xyz [m] and roll-pitch-yaw [deg] (URDF convention R = Rz(yaw) Ry(pitch) Rx(roll))."""

    xyz: tuple[float, float, float] = (0.0, 0.0, 0.0)
    rpy_deg: tuple[float, float, float] = (0.0, 0.0, 0.0)


class JointLimitsConfig(Strict):
    """Per-joint bounds for the command limiter (services/planner/core/limiter.py), by joint name; the velocity
    bound is the URDF's. The cell files say where each number comes from."""

    acceleration: dict[str, float] = Field(description="rad/s^2 per joint")
    jerk: dict[str, float] = Field(description="rad/s^3 per joint")

    @model_validator(mode="after")
    def _positive(self) -> JointLimitsConfig:
        for kind, values in (("acceleration", self.acceleration), ("jerk", self.jerk)):
            bad = {k: v for k, v in values.items() if not (math.isfinite(v) and v > 0)}
            if bad:
                raise ValueError(f"{kind} limits must be positive and finite, got {bad}")
        return self


class ArmConfig(Strict):
    name: str = Field(pattern=r"^[A-Za-z0-9_]+$", description="unique in the cell; used in topic keys")
    tool_parent: str = Field(description="URDF link or frame the tool point is fixed to")
    tool_offset: Placement = Placement()
    handle_azimuth_deg: float = Field(description="handle position on the payload equator, in the payload frame")
    rest_q: dict[str, float] = Field(description="rest pose per joint name, rad (regulariser target and IK seed)")
    limits: JointLimitsConfig | None = Field(
        default=None, description="acceleration and jerk bounds of the command limiter (needed to use it)"
    )


BaseKind = Literal["omni", "diff_drive"]
# The limiter's jerk bound where a base gives none: its acceleration bound reached from zero in this long (the
# rule the arms' cell files use for theirs).
BASE_JERK_RISE_S = 0.05


class FollowTurn(Strict):
    """diff_drive, heading planner: where the base stands while the payload turns relative to its start. The
    base's reference is its handles' mean minus its rest offset (the handles' swing about the payload's centre
    followed as it is); with this, ``gain`` times that swing's sideways part and ``approach`` sin^2(yaw) nearer
    the payload's centre, the offset moving no more than tan(``slope_deg``) times the handles' planar travel a frame
    (the reference's own heading swing), and while the payload is turned the base's heading within ``window_deg`` of
    the payload's yaw relative to its start (``standing_window_deg`` of its start heading while the payload is
    not turned; services/planner/core/heading.py; measured: docs/mobile_bases.md)."""

    gain: float = Field(ge=1, le=5, description="the sideways part of the handles' swing is followed this many times")
    approach: float = Field(ge=0, le=0.5, description="m nearer the payload's centre at a quarter turn")
    slope_deg: float = Field(gt=0, le=45, description="the offset's change over the handles' travel, at most [deg]")
    window_deg: float = Field(gt=0, le=180, description="the payload's yaw relative to the base, at most [deg]")
    standing_window_deg: float | None = Field(
        default=None, gt=0, le=180, description="the same while the payload is not turned (default: unbounded)"
    )
    band_m: float | None = Field(
        default=None,
        gt=0,
        le=0.5,
        description="the base's gap to its reference along its offset (towards its handles) kept within this [m] "
        "(default: unbounded)",
    )
    band_side: Literal["both", "left", "right"] = Field(
        default="both", description="band_m holds while the base's handles are on this side of its heading"
    )


class MobileBaseConfig(Strict):
    """A planar mobile base under a robot: its x, y [m] and yaw [rad] in the cell frame are three joints of the
    cell's q (kinematics/cell_model.py), starting at the robot's ``base`` placement. ``omni`` moves in any planar
    direction; ``diff_drive`` has no sideways velocity (a heading planner drives it, services/planner/core/
    heading.py)."""

    kind: BaseKind
    velocity: tuple[float, float] = Field(description="bound per axis: x and y [m/s], yaw [rad/s]")
    acceleration: tuple[float, float] = Field(description="the limiter's: x and y [m/s^2], yaw [rad/s^2]")
    jerk: tuple[float, float] | None = Field(
        default=None, description="the limiter's: x and y [m/s^3], yaw [rad/s^3]; default acceleration / 0.05 s"
    )
    weight: float = Field(
        gt=0,
        description="how much the base should move relative to the arm: its joints' regularisation weight over "
        "the arm's (towards the base's last pose); larger moves the base less and the arm more",
    )
    travel: CoordinateM = Field(default=10.0, gt=0, description="x and y stay within this of the start [m]")
    turns: float = Field(default=2.0, gt=0, le=100, description="yaw stays within this many turns of the start")
    turn_tie: TurnTie = Field(
        default="start_heading",
        description="diff_drive: of two turns near a quarter turn either way, the one back towards the start "
        "heading (an arm with a pan joint keeps its pan near rest) or the one whose arc drives towards the base's "
        "handles while it turns (a robot facing its handles with no pan, a YuMi)",
    )
    wind_deg: float | None = Field(
        default=None,
        gt=90,
        le=180,
        description="diff_drive: the farthest the heading planner turns the base from its start heading [deg]; past "
        "it the base turns the other way round and drives backwards (default: the planner's, 135)",
    )
    follow_turn: FollowTurn | None = Field(
        default=None, description="diff_drive: where the base stands while the payload turns (default: its handles)"
    )

    @model_validator(mode="after")
    def _positive(self) -> MobileBaseConfig:
        for name in ("velocity", "acceleration", "jerk"):
            values = getattr(self, name)
            if values is not None and not all(math.isfinite(v) and v > 0 for v in values):
                raise ValueError(f"{name} must be finite and positive, got {list(values)}")
        if self.kind != "diff_drive" and self.turn_tie != "start_heading":
            raise ValueError("turn_tie is the heading planner's: diff_drive bases only")
        if self.kind != "diff_drive" and self.wind_deg is not None:
            raise ValueError("wind_deg is the heading planner's: diff_drive bases only")
        if self.kind != "diff_drive" and self.follow_turn is not None:
            raise ValueError("follow_turn is the heading planner's: diff_drive bases only")
        return self

    @property
    def jerk_bounds(self) -> tuple[float, float]:
        if self.jerk is not None:
            return self.jerk
        return (self.acceleration[0] / BASE_JERK_RISE_S, self.acceleration[1] / BASE_JERK_RISE_S)


class RobotConfig(Strict):
    name: str = Field(pattern=r"^[A-Za-z0-9_]+$")
    kind: RobotKind
    base: Placement
    arms: list[ArmConfig] = Field(min_length=1)
    mobile_base: MobileBaseConfig | None = Field(
        default=None,
        description="on a mobile base: base x, y, yaw join the robot's arms' joints in q (all its arms share them)",
    )


class PayloadConfig(Strict):
    diameter: float = Field(gt=0, description="sphere diameter [m]")
    handle_offset: float = Field(ge=0, description="handle bar distance from the sphere surface [m]")
    home: Placement = Field(description="payload centre at the start of every trajectory, in the cell frame")

    @property
    def handle_radius(self) -> float:
        """Distance of every handle bar from the payload centre [m]."""
        return self.diameter / 2 + self.handle_offset


class IKConfig(Strict):
    w_err: float = Field(gt=0)
    w_reg: float = Field(ge=0)
    w_lim: float = Field(ge=0)
    max_iterations: int = Field(ge=1)
    residual: float = Field(gt=0, description="stop when the gradient norm of an arm's objective falls below this")
    limit_margin: float = Field(default=0.05, ge=0, description="barrier starts this far inside a joint limit [rad]")
    free_angle_bound_deg: float = Field(
        default=45.0, gt=0, lt=180, description="scenarios B/C: bound on the free rotation about the handle axis"
    )
    regularization: Regularization = Field(
        default="rest",
        description="regulariser target: the fixed rest pose, the previous solution, or the rest "
        "pose moved by accepted manipulability steps (see planner.py)",
    )
    warm_start: WarmStart = Field(
        default="extrapolate",
        description="where each frame's Newton solve starts: the initial guess (previous "
        "solution or the step's q'), or that plus the last frame's joint motion; "
        "only the start moves, never the objective (see planner.py)",
    )


class ManipulabilityConfig(Strict):
    dt: float = Field(gt=0, description="step along the free rotation [rad]")
    theta_m: float = Field(ge=0, description="minimum gain in m(q) for a step to be kept")
    damping: float = Field(default=1e-4, ge=0, description="damping of the right pseudo-inverse J^T (J J^T + l^2 I)^-1")


class FreeAngleConfig(Strict):
    """Scenario D: the free angle steered up log m (services/planner/core/free_angle.py says how). ur5_trio and
    yumi_pair differ from each other in the formulation, switching and range only (their cell files say why)."""

    formulation: Literal["objective", "state"] = Field(
        default="objective",
        description="-w_m log m in the Newton objective (proximal regularisation), or the free angle as an "
        "explicit per-arm state held by a spring",
    )
    objective_gain: float = Field(
        default=0.01, gt=0, description="objective: joint motion a frame per unit gradient of log m [rad^2]"
    )
    state_gain: float = Field(
        default=1.0, gt=0, description="state: rate [rad/s] asked per unit slope of log m along the free angle"
    )
    w_phi: float = Field(default=10.0, gt=0, description="spring holding the free angle at the reference")
    max_rate_deg_s: float = Field(default=60.0, gt=0, description="bound on the steered free angle's rate")
    max_accel_deg_s2: float = Field(default=120.0, gt=0, description="bound on its acceleration")
    max_jerk_deg_s3: float = Field(default=600.0, gt=0, description="bound on its jerk")
    taper_deg: float = Field(default=5.0, gt=0, description="the rate fades to 0 over this much before a bound")
    bound_margin_deg: float = Field(
        default=0.5, ge=0, description="state: the reference stays this far inside ik.free_angle_bound_deg"
    )
    sweep_step_deg: float = Field(
        default=2.5, gt=0, description="start: m is compared over the bound in steps of this; the best is taken"
    )
    switching: bool = Field(default=True, description="probe the opposite bound and move there when it is better")
    switch_margin: float = Field(default=0.1, ge=0, description="the probe's m must beat the arm's by this fraction")
    switch_valley: float = Field(
        default=0.15, ge=0, description="... and halfway there m may be at most this fraction below the arm's"
    )
    switch_dwell_s: float = Field(default=0.1, ge=0, description="... for this long before the arm moves")
    ramp_s: float = Field(default=0.25, gt=0, description="objective: the spring ramps on and off over this")
    probe_iterations: int = Field(default=2, ge=1, description="Newton iterations of a twin's solve")
    probe_every: int = Field(default=3, ge=1, description="a twin is solved every this many frames, in turn")
    linearize: bool = Field(
        default=True,
        description="objective: log m linearised about the last solution (one gradient a frame) rather than "
        "evaluated at every Newton trial point",
    )
    range_deg: tuple[float, float] | None = Field(
        default=None,
        description="the free angles D may steer to [deg], low and high, within ik.free_angle_bound_deg (none: "
        "the whole bound); a side of the grasp that is not safe stays out of it (ur5_trio: the UR5's own links "
        "and the payload, docs/results.md). Needs formulation: state and switching: false",
    )

    def over_whole_bound(self) -> FreeAngleConfig:
        """This section with its range removed and switching on (D over the whole bound), or itself if it sets
        no range: the D the UR5 cells hold off (docs/results.md, "Where a UR5's own links meet")."""
        if self.range_deg is None:
            return self
        return self.model_copy(update={"range_deg": None, "switching": True})

    @model_validator(mode="after")
    def _range(self) -> FreeAngleConfig:
        if self.range_deg is not None:
            lo, hi = self.range_deg
            if not (math.isfinite(lo) and math.isfinite(hi) and lo < hi):
                raise ValueError(f"range_deg must be two finite angles, low before high, got {list(self.range_deg)}")
            if self.switching:
                raise ValueError("range_deg needs switching: false (a switch goes to the bound's other end)")
            if self.formulation != "state":
                raise ValueError("range_deg needs formulation: state (the objective moves the angle itself)")
        return self


class WorkspaceBox(Strict):
    """Payload targets outside this box (cell frame) are clamped to it."""

    min: tuple[CoordinateM, CoordinateM, CoordinateM]
    max: tuple[CoordinateM, CoordinateM, CoordinateM]

    @model_validator(mode="after")
    def _ordered(self) -> WorkspaceBox:
        if any(lo >= hi for lo, hi in zip(self.min, self.max)):
            raise ValueError("every min must be below its max")
        return self


CAPSULES_DIR = Path(__file__).resolve().parent.parent / "robots" / "capsules"
# The smallest capsule gap between two arms a command may bring closer [m] (kinematics/arm_contact.py), per robot
# kind; a cell takes the largest of its kinds'. The capsules hold every mesh vertex, so 0 is already clear of the
# meshes; the margin is for what the check does not see: the simulator's convex hulls of a UR5's links reach up to
# 19 mm past its capsules (pybullet's closest points against the capsules', sampled), so 30 mm; a YuMi's hulls lie
# inside its capsules, and its two grippers' capsules (41 mm fatter than their meshes, p90) are 22.4 mm apart at
# rest, 20.8 mm along the start walk, so 10 mm. In scenario D the arms keep 33 mm (YuMi cells) and 38 mm (the UR5
# ring; 134 mm on the trios) or more: docs/results.md ("Arm against arm").
DEFAULT_MIN_DISTANCE_M: dict[str, float] = {"ur5": 0.03, "yumi": 0.01}
# The smallest mesh distance between two of an arm's own tabulated links (kinematics/self_contact.py: pairs two
# joints apart, exact mesh distances from a table) a command may bring closer [m], per robot kind. The table is
# within 1.4 mm of coal's mesh distance (shoulder-forearm; 0.22 mm on forearm-wrist_2, tests/test_self_contact.py),
# so the UR5's 3 mm keeps its meshes 1.6 mm apart or more; its pairs are 13-15 mm apart at rest and at the home
# grasp (tests/test_self_contact_check.py). A YuMi has no table: its own links are not checked (the value is unused).
DEFAULT_SELF_MIN_DISTANCE_M: dict[str, float] = {"ur5": 0.003, "yumi": 0.003}
# The robot kinds whose own links three or more joints apart (and against their own base) are watched as capsules
# (kinematics/arm_contact.py, ``own_link_capsules``), under the same minimum: the capsules hold every mesh vertex,
# so a capsule gap of it keeps the meshes as far apart. A UR5's such pairs are 11 mm or more apart along every
# scenario's runs of the paper's trajectories (forearm and wrist_3; 39 mm at rest). Not a YuMi's: its body's and its
# links' capsules, fitted to big meshes, overlap by up to 133 mm where the arms work in every scenario.
OWN_CAPSULE_KINDS: frozenset[str] = frozenset({"ur5"})


@cache
def capsule_table(kind: str) -> tuple[dict, ...]:
    """The capsules fitted for a robot kind (robots/capsules/<kind>.yaml, scripts/fit_capsules.py)."""
    path = CAPSULES_DIR / f"{kind}.yaml"
    if not path.is_file():
        raise FileNotFoundError(f"no capsules for robot kind {kind!r} at {path} (scripts/fit_capsules.py)")
    return tuple(yaml.safe_load(path.read_text())["capsules"])


@cache
def capsule_links(kind: str) -> frozenset[str]:
    """The links a robot kind has capsules for (none if it has no capsule file)."""
    path = CAPSULES_DIR / f"{kind}.yaml"
    return frozenset(c["link"] for c in capsule_table(kind)) if path.is_file() else frozenset()


class ArmContactConfig(Strict):
    """Arm against arm (kinematics/arm_contact.py): the capsules of ``links`` of different arms (and of an arm and
    another robot's base) may come no closer than ``min_distance_m``, unless the move takes them no closer than they
    are. ``exclude``: capsule pairs in contact by design, by the capsules' names (robot/capsule, e.g.
    ``[yumi_a/gripper_l_base, yumi_a/gripper_r_base]``), none in the bundled cells (every watched pair clears the
    minimum at the home grasp, tests/test_arm_contact.py). ``self_min_distance_m``: an arm against its own links
    (kinematics/self_contact.py), the same rule on the tabulated pairs' mesh distances."""

    links: dict[RobotKind, list[str]] = Field(
        default_factory=lambda: {k: sorted(capsule_links(k)) for k in get_args(RobotKind)},
        description="per robot kind, the links whose capsules are watched (default: every link with capsules)",
    )
    min_distance_m: float | None = Field(
        default=None,
        gt=0,
        le=0.5,
        description="smallest capsule gap between arms [m]; default: the largest of the cell's robot kinds' "
        f"({DEFAULT_MIN_DISTANCE_M})",
    )
    exclude: list[tuple[str, str]] = Field(default_factory=list, description="capsule pairs in contact by design")
    self_min_distance_m: float | None = Field(
        default=None,
        gt=0,
        le=0.1,
        description="an arm against its own links (kinematics/self_contact.py): the smallest mesh distance [m] a "
        "command may bring a tabulated pair (two links two joints apart, e.g. a UR5's forearm and wrist_2) closer "
        f"under; default: the arm's robot kind's ({DEFAULT_SELF_MIN_DISTANCE_M}; the table errs by up to 1.4 mm)",
    )

    @model_validator(mode="after")
    def _known_links(self) -> ArmContactConfig:
        for kind, links in self.links.items():
            unknown = sorted(set(links) - capsule_links(kind))
            if unknown:
                raise ValueError(
                    f"links: robot kind {kind!r} has no capsules for {unknown} (known: {sorted(capsule_links(kind))})"
                )
        return self


class CellConfig(Strict):
    name: str = Field(pattern=r"^[A-Za-z0-9_]+$")
    description: str = ""
    robots: list[RobotConfig] = Field(min_length=1)
    payload: PayloadConfig
    ik: IKConfig
    manipulability: ManipulabilityConfig
    free_angle: FreeAngleConfig = FreeAngleConfig()
    workspace: WorkspaceBox
    arm_contact: ArmContactConfig = ArmContactConfig()

    @model_validator(mode="after")
    def _unique_names(self) -> CellConfig:
        arms = [a.name for r in self.robots for a in r.arms]
        dup = {a for a in arms if arms.count(a) > 1}
        if dup:
            raise ValueError(f"arm names must be unique, repeated: {sorted(dup)}")
        robots = [r.name for r in self.robots]
        if len(set(robots)) != len(robots):
            raise ValueError("robot names must be unique")
        span = self.free_angle.range_deg
        bound = self.ik.free_angle_bound_deg
        if span is not None and (span[0] < -bound or span[1] > bound):
            raise ValueError(f"free_angle.range_deg {list(span)} reaches past ik.free_angle_bound_deg ({bound})")
        return self

    @property
    def arm_contact_min_m(self) -> float:
        """The arm-against-arm minimum: the cell file's, else the largest of its robot kinds' defaults."""
        given = self.arm_contact.min_distance_m
        return given if given is not None else max(DEFAULT_MIN_DISTANCE_M[r.kind] for r in self.robots)

    def self_contact_min_m(self, kind: str) -> float:
        """An arm's own-links minimum (kinematics/self_contact.py): the cell file's, else its robot kind's."""
        given = self.arm_contact.self_min_distance_m
        return given if given is not None else DEFAULT_SELF_MIN_DISTANCE_M[kind]

    @property
    def arm_names(self) -> list[str]:
        return [a.name for r in self.robots for a in r.arms]


class CellFileError(ValueError):
    """A cell file that cannot be used; the message names the file, the field and the reason."""


CELLS_DIR = Path(__file__).resolve().parent.parent / "cells"


def cell_path(name_or_path: str | Path) -> Path:
    p = Path(name_or_path)
    if p.suffix in (".yaml", ".yml") or p.exists():
        return p
    candidate = CELLS_DIR / f"{name_or_path}.yaml"
    if not candidate.exists():
        known = sorted(f.stem for f in CELLS_DIR.glob("*.yaml"))
        raise CellFileError(f"no cell named {name_or_path!r}; known cells: {', '.join(known)} (or give a .yaml path)")
    return candidate


def load_cell_file(name_or_path: str | Path) -> CellConfig:
    path = cell_path(name_or_path)
    try:
        data = yaml.safe_load(path.read_text())
    except FileNotFoundError:
        raise CellFileError(f"{path}: file not found") from None
    except yaml.YAMLError as exc:
        raise CellFileError(f"{path}: not valid YAML: {exc}") from None
    try:
        return CellConfig.model_validate(data)
    except ValidationError as exc:
        lines = [f"{path}: invalid cell description", *(f"  {line}" for line in error_lines(exc))]
        raise CellFileError("\n".join(lines)) from None
