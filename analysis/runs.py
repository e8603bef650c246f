"""One log in, one run's time series and metrics out.

The log is read as the planner wrote it; the kinematics are rebuilt from the log's own cell metadata and URDFs
(not the repository's), so a log made with an older cell file is still measured against the cell it ran on.
Position error and m(q) come from forward kinematics of the *commanded* q, not from the solver's residuals;
the diagnostics' own m is kept only to cross-check.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from kinematics.batch_fk import MissingJoints, batch_fk, cell_configurations, joint_order
from kinematics.cell_model import CellModel

from . import metrics
from .run_stream import PLANNER_TOPICS, Collected, Collector

FK_BLOCK = 20_000  # frames per forward-kinematics block


class RunAnalysisError(ValueError):
    """A readable log the report cannot use; the message names the file and what is missing."""


@dataclass
class RunSeries:
    """Per frame (N) and arm (A), aligned by planner step. A long run's series is ``decimated``: the plots'
    ``steps``, ``m`` and ``pos_err_mm`` as a min/max envelope (analysis.decimate) and nothing else."""

    steps: np.ndarray  # (N,)
    m: np.ndarray  # (N, A) m(q) at the commanded q
    pos_err_mm: np.ndarray  # (N, A) FK of the commanded q against the handle target
    # every frame's data (empty in a decimated series: use full() where they are needed)
    t: np.ndarray = field(default_factory=lambda: np.zeros(0))  # (N, A) command stamps [s] from the run's first
    q_arms: list[np.ndarray] = field(default_factory=list)  # per arm (N, n_a) commanded q
    target_xyz: np.ndarray = field(default_factory=lambda: np.zeros(0))  # (N, A, 3) handle target positions [m]
    tool_xyz: np.ndarray = field(default_factory=lambda: np.zeros(0))  # (N, A, 3) FK of the commanded q [m]
    m_logged: np.ndarray = field(default_factory=lambda: np.zeros(0))  # (N, A) the planner's own m
    manip_fired: np.ndarray = field(default_factory=lambda: np.zeros(0))  # (N, A) bool: scenario C's step kept
    frame_time_us: np.ndarray = field(default_factory=lambda: np.zeros(0))  # (N,)
    decimated: bool = False

    def full(self) -> RunSeries:
        """This series, which must hold every frame (a decimated one has only the plots' envelope)."""
        if self.decimated:
            raise ValueError(f"the run's series is decimated (more than {len(self.steps)} frames): no per-frame data")
        return self


@dataclass
class RunResult:
    log: str
    cell: str
    trajectory: str
    scenario: str
    regularization: str
    default_regularization: str
    theta_m: float | None  # the run's manipulability threshold, when the log says
    default_theta_m: float  # the cell's
    arms: list[str]
    rate_hz: float | None
    source: str
    metrics: dict
    series: RunSeries
    notes: list[str] = field(default_factory=list)
    limited: bool = False  # the commands went through the acceleration- and jerk-limiter (run metadata)
    frames: int = 0
    per_arm: dict = field(default_factory=dict)
    checks: dict = field(default_factory=dict)
    approximate: dict | None = None  # the statistics past their sample cap (analysis.quantiles), if any

    @property
    def formulation(self) -> str:
        """What the ablation varies: the regularization, theta_m where a run overrode the cell's, and whether the
        commands were limited."""
        limited = ", limited" if self.limited else ""
        if self.theta_m is None or math.isclose(self.theta_m, self.default_theta_m, rel_tol=1e-9, abs_tol=0.0):
            return self.regularization + limited
        return f"{self.regularization}, theta_m={self.theta_m:g}{limited}"

    @property
    def default_formulation(self) -> str:
        return self.default_regularization

    @property
    def is_default_formulation(self) -> bool:
        return self.formulation == self.default_formulation

    def to_json(self) -> dict:
        out: dict[str, object] = {
            "log": self.log,
            "cell": self.cell,
            "trajectory": self.trajectory,
            "scenario": self.scenario,
            "regularization": self.regularization,
            "default_regularization": self.default_regularization,
            "theta_m": self.theta_m,
            "formulation": self.formulation,
            "frames": self.frames,
            "arms": list(self.arms),
        }
        out.update(self.metrics)
        out["per_arm"] = self.per_arm
        out["checks"] = self.checks
        if self.approximate is not None:
            out["approximate"] = self.approximate
        out["notes"] = list(self.notes)
        return out


def _median_dt(t: np.ndarray) -> float | None:
    return float(np.median(np.diff(t[:, 0]))) if len(t) > 1 else None


def analyze(log_data, path: str | Path) -> RunResult:
    """Measure one log (as returned by ``services.runtime.mcap_log.read_log``)."""
    collector = Collector()
    try:
        for m in log_data.messages():
            if m.topic_name in PLANNER_TOPICS:
                collector(m)
    except Exception as e:  # a truncated or corrupt file fails inside the MCAP reader
        raise RunAnalysisError(f"{path}: cannot read messages: {e}") from e
    return analyze_collected(log_data, collector.result(), path)


def cell_of(cell_meta: dict | None, urdf_texts: dict, path: str) -> CellModel:
    """The cell a log ran on, rebuilt from its metadata; a RunAnalysisError naming the file if it cannot be."""
    if not cell_meta or "config" not in cell_meta:
        raise RunAnalysisError(f"{path}: no cell metadata; the report needs it to rebuild the kinematics")
    try:
        return CellModel.from_meta(cell_meta, urdf_texts or None)
    except Exception as e:  # pydantic, Pinocchio and URDF parsing each raise their own types
        raise RunAnalysisError(f"{path}: cannot rebuild the cell from the log's metadata: {e}") from e


def analyze_collected(log_data, collected: Collected, path: str | Path) -> RunResult:
    """Measure one log whose planner messages were gathered by a :class:`Collector`, every frame in memory: the
    reference the streamed reading (analysis.run_streamed) must equal; ``log_data`` gives the log's metadata
    (its messages are not used)."""
    path = str(path)
    cell = cell_of(log_data.cell_meta, log_data.urdf_texts, path)
    names = [a.name for a in cell.arms]
    frames = collected.frames(names)
    collected.c.drop_message_index()  # read once: what follows needs only the steps' rows
    steps = frames.steps
    c = collected.c
    check_frames(len(steps), c.ragged, path)
    cmd_rows = frames.cmd_rows
    stamps = _column(c.cmd_stamp, np.int64)[cmd_rows]
    t = (stamps - stamps[0].min()).astype(float) * 1e-9
    names_id = _column(c.names_id, np.int64)
    q_arms = []
    for i, arm in enumerate(cell.arms):
        order = _joint_order(list(c.names[names_id[cmd_rows[0, i]]]), arm, path)
        q_arms.append(np.ascontiguousarray(collected.q_rows(arm.name, cmd_rows[:, i])[:, order], dtype=float))
    target_xyz = _column(c.xyz, np.float64).reshape(-1, 3)[frames.tgt_rows]
    m_by_arm, fired_by_arm = collected.diagnostics_by_arm(names)
    m_logged, fired = m_by_arm[frames.diag_rows], fired_by_arm[frames.diag_rows]
    frame_time_us = _column(c.frame_time, np.float64)[frames.diag_rows]
    scenario_id = _column(c.scenario_id, np.int8)[cmd_rows]
    tool_xyz, m, m_with_base = kinematics_of(cell, q_arms)
    pos_err = metrics.position_error_mm(tool_xyz, target_xyz)
    series = RunSeries(
        steps,
        m,
        pos_err,
        t,
        q_arms,
        target_xyz,
        tool_xyz,
        m_logged=m_logged,
        manip_fired=fired,
        frame_time_us=frame_time_us,
    )
    # each derivative needs order + 1 frames; with fewer its statistics stay NaN, which the report prints as n/a
    result_metrics = metrics.run_metrics(t, q_arms, tool_xyz, target_xyz, m, frame_time_us)
    result_metrics["payload_drift_mm"] = metrics.distribution(_blocks(metrics.payload_drift_mm, tool_xyz, target_xyz))
    result_metrics["payload_deformation_mm"] = metrics.distribution(
        _blocks(metrics.payload_deformation_mm, tool_xyz, target_xyz)
    )
    if cell.mobile:
        result_metrics["manipulability_with_base"] = metrics.mean_std_min(m_with_base)
        result_metrics["bases"] = metrics.base_motion(t, cell.arms, q_arms)
    if cell.has_limits:
        limits = [(a.velocity, a.acceleration, a.jerk) for a in cell.arms]
        bounds = [(a.lower, a.upper) for a in cell.arms]
        result_metrics["limit_use"] = metrics.limit_use(q_arms, t, limits, bounds)  # type: ignore[arg-type]
    per_arm_m = [metrics.mean_std_min(m[:, i]) for i in range(len(names))]
    per_arm = {
        a: {
            "pos_err_mm": metrics.mean_std(pos_err[:, i]),
            "manipulability": per_arm_m[i],
            "manip_steps_kept": int(fired[:, i].sum()),
        }
        for i, a in enumerate(names)
    }
    return finish_run(
        log_data.run_meta,
        cell,
        path,
        metrics=result_metrics,
        series=series,
        frames=len(steps),
        per_arm=per_arm,
        max_abs_m_vs_logged=float(np.max(np.abs(m - m_logged))),
        median_dt=_median_dt(t),
        first_scenario=c.scenarios[scenario_id[0, 0]],
        scenarios={c.scenarios[i] for i in np.unique(scenario_id).tolist()},
        planner_starts=frames.planner_starts,
        incomplete=frames.incomplete,
    )


def check_frames(n: int, ragged: str | None, path: str) -> None:
    if n == 0:
        raise RunAnalysisError(
            f"{path}: no planner step with a command and handle target for every arm and diagnostics"
        )
    if ragged:
        raise RunAnalysisError(f"{path}: {ragged}")


def finish_run(
    meta: dict | None,
    cell: CellModel,
    path: str,
    *,
    metrics: dict,
    series: RunSeries,
    frames: int,
    per_arm: dict,
    max_abs_m_vs_logged: float | None,
    median_dt: float | None,
    first_scenario: str,
    scenarios: set[str],
    planner_starts: int,
    incomplete: int,
    approximate: dict | None = None,
    notes: list[str] | None = None,
) -> RunResult:
    """The run's result and the notes on what its log says about itself (both readings share them)."""
    meta = meta or {}
    notes = list(notes or [])
    if planner_starts > 1:
        notes.insert(
            0,
            f"the planner started {planner_starts} times (restarted); each restart's steps are "
            f"numbered on from the last step before it",
        )
    if incomplete:
        notes.append(f"{incomplete} step(s) without a command, target or diagnostics for every arm were left out")
    scenario = meta.get("scenario") or first_scenario
    if scenarios != {scenario}:
        notes.append(f"run metadata says scenario {scenario}, commands say {sorted(scenarios)}")
    default_reg = cell.config.ik.regularization
    rate = _float_or_none(meta.get("rate_hz"))
    dt = median_dt
    if rate and dt and abs(dt * rate - 1.0) > 0.1:
        notes.append(
            f"median command interval {dt * 1e3:.3g} ms does not match the run's {rate:g} Hz; "
            f"derivatives use the command stamps as logged"
        )
    if meta.get("source") == "live":
        notes.append(
            "live log: its command stamps carry the scheduler's jitter, so its velocity, acceleration and jerk are "
            "not comparable with the paper's (exact 1/144 s steps, as in an offline replay)"
        )
    if approximate is not None:
        notes.append(
            f"more than {approximate['sample_cap']} samples: the percentiles and medians of "
            f"{', '.join(approximate['statistics'])} are from a log-bucketed histogram, within "
            f"{approximate['percentile_rel_err']:.1%} of the exact values (means, std, min, max are exact)"
        )
    return RunResult(
        path,
        cell.config.name,
        _trajectory_name(meta.get("trajectory")),
        scenario,
        meta.get("regularization") or default_reg,
        default_reg,
        _float_or_none(meta.get("theta_m")),
        cell.config.manipulability.theta_m,
        [a.name for a in cell.arms],
        rate,
        meta.get("source", ""),
        metrics,
        series,
        notes,
        limited=meta.get("limiter") == "on",
        frames=frames,
        per_arm=per_arm,
        checks={
            "max_abs_m_vs_logged": max_abs_m_vs_logged,
            "median_command_dt_s": median_dt,
            "rate_hz": rate,
        },
        approximate=approximate,
    )


def _joint_order(names: list[str], arm, path: str) -> np.ndarray:
    try:
        return joint_order(names, arm)
    except MissingJoints as e:
        raise RunAnalysisError(f"{path}: commands for arm {arm.name!r} lack joints {e.missing}") from None


def kinematics_of(cell: CellModel, q_arms: list[np.ndarray]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Tool positions (N, A, 3), m (N, A) of each arm's own joints and m over its joints and its mobile base's
    (the same where the base is fixed) at the commanded configurations, a block of frames at a time (the
    Jacobians of a whole hour would take gigabytes; each frame's values are its own, so blocks change nothing)."""
    n, n_arms = len(q_arms[0]), len(cell.arms)
    xyz, m, m_with_base = np.empty((n, n_arms, 3)), np.empty((n, n_arms)), np.empty((n, n_arms))
    for lo in range(0, n, FK_BLOCK):
        hi = min(n, lo + FK_BLOCK)
        q = cell_configurations(cell, cell.arms, [qa[lo:hi] for qa in q_arms])
        fk = batch_fk(cell, q, frames=[a.tool_frame for a in cell.arms], jacobian_arms=cell.arms, rotations=False)
        xyz[lo:hi] = fk.frame_xyz
        m[lo:hi] = np.stack(
            [metrics.manipulability(j[:, :, a.n_base :]) for j, a in zip(fk.jacobians, cell.arms)], axis=1
        )
        m_with_base[lo:hi] = np.stack([metrics.manipulability(j) for j in fk.jacobians], axis=1)
    return xyz, m, m_with_base


def _blocks(per_frame, tool_xyz: np.ndarray, target_xyz: np.ndarray) -> np.ndarray:
    """``per_frame(tool_xyz, target_xyz)`` a block of frames at a time: its (n, A, 3, 3) intermediates of an hour
    were the report's largest allocation, and each frame's value is its own."""
    n = len(tool_xyz)
    if n <= FK_BLOCK:
        return per_frame(tool_xyz, target_xyz)
    return np.concatenate(
        [per_frame(tool_xyz[lo : lo + FK_BLOCK], target_xyz[lo : lo + FK_BLOCK]) for lo in range(0, n, FK_BLOCK)]
    )


def _column(values, dtype) -> np.ndarray:
    return np.frombuffer(values, dtype=dtype) if len(values) else np.zeros(0, dtype=dtype)


def _trajectory_name(value: str | None) -> str:
    """A bundled trajectory's name, or a CSV path's stem (so a cut of circle.csv named circle.csv is 'circle')."""
    if not value:
        return "unknown"
    return Path(value).stem if ("/" in value or "\\" in value or value.endswith(".csv")) else value


def _float_or_none(value) -> float | None:
    try:
        return float(value)
    except (TypeError, ValueError):
        return None
