"""One log in, one run's time series and metrics out.

The log is read as the planner wrote it; the kinematics are rebuilt from the log's own cell metadata and URDFs
(not the repository's), so a log made with an older cell file is still measured against the cell it ran on.
Position error and m(q) come from forward kinematics of the *commanded* q, not from the solver's residuals;
the diagnostics' own m is kept only to cross-check.
"""

from __future__ import annotations

import bisect
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from kinematics.batch_fk import MissingJoints, batch_fk, cell_configurations, joint_order
from kinematics.cell_model import CellModel

from . import metrics


class RunAnalysisError(ValueError):
    """A readable log the report cannot use; the message names the file and what is missing."""


@dataclass
class RunSeries:
    """Per frame (N) and arm (A), aligned by planner step."""

    steps: np.ndarray  # (N,)
    t: np.ndarray  # (N, A) command stamps [s] from the first command of the run
    q_arms: list[np.ndarray]  # per arm (N, n_a) commanded q
    target_xyz: np.ndarray  # (N, A, 3) handle target positions [m]
    tool_xyz: np.ndarray  # (N, A, 3) FK of the commanded q [m]
    m: np.ndarray  # (N, A) m(q) at the commanded q
    m_logged: np.ndarray  # (N, A) the planner's own m
    manip_fired: np.ndarray  # (N, A) bool: scenario C's step was kept
    frame_time_us: np.ndarray  # (N,)

    @property
    def pos_err_mm(self) -> np.ndarray:
        return metrics.position_error_mm(self.tool_xyz, self.target_xyz)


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

    @property
    def frames(self) -> int:
        return len(self.series.steps)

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
        s = self.series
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
        per_arm_m = [metrics.mean_std_min(s.m[:, i]) for i in range(len(self.arms))]
        out["per_arm"] = {
            a: {
                "pos_err_mm": metrics.mean_std(s.pos_err_mm[:, i]),
                "manipulability": per_arm_m[i],
                "manip_steps_kept": int(s.manip_fired[:, i].sum()),
            }
            for i, a in enumerate(self.arms)
        }
        out["checks"] = {
            "max_abs_m_vs_logged": float(np.max(np.abs(s.m - s.m_logged))) if self.frames else None,
            "median_command_dt_s": _median_dt(s.t),
            "rate_hz": self.rate_hz,
        }
        out["notes"] = list(self.notes)
        return out


def _median_dt(t: np.ndarray) -> float | None:
    return float(np.median(np.diff(t[:, 0]))) if len(t) > 1 else None


def analyze(log_data, path: str | Path) -> RunResult:
    """Measure one log (as returned by ``services.runtime.mcap_log.read_log``)."""
    path = str(path)
    meta = log_data.run_meta or {}
    cell_meta = log_data.cell_meta
    if not cell_meta or "config" not in cell_meta:
        raise RunAnalysisError(f"{path}: no cell metadata; the report needs it to rebuild the kinematics")
    try:
        cell = CellModel.from_meta(cell_meta, log_data.urdf_texts or None)
    except Exception as e:  # pydantic, Pinocchio and URDF parsing each raise their own types
        raise RunAnalysisError(f"{path}: cannot rebuild the cell from the log's metadata: {e}") from e
    names = [a.name for a in cell.arms]
    frames = _collect(log_data, names, path)
    steps = np.array(sorted(frames["complete"]), dtype=int)
    if len(steps) == 0:
        raise RunAnalysisError(
            f"{path}: no planner step with a command and handle target for every arm and diagnostics"
        )
    notes = []
    if len(frames["planner_starts"]) > 1:
        notes.append(
            f"the planner started {len(frames['planner_starts'])} times (restarted); each restart's steps are "
            f"numbered on from the last step before it"
        )
    if frames["incomplete"]:
        notes.append(
            f"{frames['incomplete']} step(s) without a command, target or diagnostics for every arm were left out"
        )

    cmd, tgt, diag = frames["command"], frames["handle_target"], frames["diagnostics"]
    stamps = np.array([[cmd[(s, a)].header.stamp_ns for a in names] for s in steps], dtype=np.int64)
    t = (stamps - stamps[0].min()).astype(float) * 1e-9
    q_arms = []
    for _i, arm in enumerate(cell.arms):
        order = _joint_order(cmd[(steps[0], arm.name)].names, arm, path)
        q_arms.append(np.array([np.asarray(cmd[(s, arm.name)].q)[order] for s in steps], dtype=float))
    target_xyz = np.array([[tgt[(s, a)].pose.position.as_list() for a in names] for s in steps], dtype=float)
    tool_xyz, m, m_with_base = _kinematics(cell, q_arms)
    by_arm = [{d.arm: d for d in diag[s].arms} for s in steps]
    m_logged = np.array([[ba[a].manipulability if a in ba else np.nan for a in names] for ba in by_arm])
    fired = np.array([[a in ba and ba[a].manip_step != "none" for a in names] for ba in by_arm], dtype=bool)
    frame_time_us = np.array([diag[s].frame_time_us for s in steps], dtype=float)
    series = RunSeries(steps, t, q_arms, target_xyz, tool_xyz, m, m_logged, fired, frame_time_us)

    scenario = meta.get("scenario") or cmd[(steps[0], names[0])].scenario
    logged_scenarios = {cmd[(s, a)].scenario for s in steps for a in names}
    if logged_scenarios != {scenario}:
        notes.append(f"run metadata says scenario {scenario}, commands say {sorted(logged_scenarios)}")
    default_reg = cell.config.ik.regularization
    rate = _float_or_none(meta.get("rate_hz"))
    dt = _median_dt(t)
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
    # each derivative needs order + 1 frames; with fewer its statistics stay NaN, which the report prints as n/a
    result_metrics = metrics.run_metrics(t, q_arms, tool_xyz, target_xyz, m, frame_time_us)
    result_metrics["payload_drift_mm"] = metrics.distribution(metrics.payload_drift_mm(tool_xyz, target_xyz))
    if cell.mobile:
        result_metrics["manipulability_with_base"] = metrics.mean_std_min(m_with_base)
        result_metrics["bases"] = metrics.base_motion(t, cell.arms, q_arms)
    if cell.has_limits:
        limits = [(a.velocity, a.acceleration, a.jerk) for a in cell.arms]
        result_metrics["limit_use"] = metrics.limit_use(q_arms, t, limits)  # type: ignore[arg-type]
    return RunResult(
        path,
        cell.config.name,
        _trajectory_name(meta.get("trajectory")),
        scenario,
        meta.get("regularization") or default_reg,
        default_reg,
        _float_or_none(meta.get("theta_m")),
        cell.config.manipulability.theta_m,
        names,
        rate,
        meta.get("source", ""),
        result_metrics,
        series,
        notes,
        limited=meta.get("limiter") == "on",
    )


def _collect(log_data, arms: list[str], path: str) -> dict:
    command, handle_target, diagnostics = {}, {}, {}
    try:
        planner_messages = [
            (topic_name, arm, msg)
            for _key, topic_name, arm, _log_time, msg in log_data.messages()
            if topic_name in ("command", "handle_target", "planner_diagnostics")
        ]
    except Exception as e:  # a truncated or corrupt file fails inside the MCAP reader
        raise RunAnalysisError(f"{path}: cannot read messages: {e}") from e
    frame_of = _FrameNumbers(planner_messages)
    for topic_name, arm, msg in planner_messages:
        k = frame_of(msg)
        if topic_name == "command":
            command[(k, arm or msg.arm)] = msg
        elif topic_name == "handle_target":
            handle_target[(k, arm or msg.arm)] = msg
        else:
            diagnostics[k] = msg
    steps = {s for s, _ in command} | {s for s, _ in handle_target} | set(diagnostics)
    complete = {
        s for s in steps if s in diagnostics and all((s, a) in command and (s, a) in handle_target for a in arms)
    }
    return {
        "command": command,
        "handle_target": handle_target,
        "diagnostics": diagnostics,
        "complete": complete,
        "incomplete": len(steps - complete),
        "planner_starts": frame_of.starts,
    }


class _FrameNumbers:
    """A planner step's number in the whole run: a restarted planner counts its steps from 0 again, so each
    of its steps follows on from the last step of the planner before it. A planner's first command has header
    seq 0 (every instance numbers its messages from 0), and all of its messages are stamped after that command,
    so an instance's messages are those stamped from its first command on."""

    def __init__(self, messages: list[tuple[str, str | None, Any]]):
        self.starts = sorted({m.header.stamp_ns for t, _, m in messages if t == "command" and m.header.seq == 0})
        self._offsets = [0]
        last = [0] * max(1, len(self.starts))
        for _, _, m in messages:
            e = self._instance(m)
            last[e] = max(last[e], m.step)
        for e in range(1, len(last)):
            self._offsets.append(self._offsets[-1] + last[e - 1] + 1)

    def _instance(self, msg) -> int:
        return max(0, bisect.bisect_right(self.starts, msg.header.stamp_ns) - 1)

    def __call__(self, msg) -> int:
        return msg.step if len(self.starts) < 2 else self._offsets[self._instance(msg)] + msg.step


def _joint_order(names: list[str], arm, path: str) -> np.ndarray:
    try:
        return joint_order(names, arm)
    except MissingJoints as e:
        raise RunAnalysisError(f"{path}: commands for arm {arm.name!r} lack joints {e.missing}") from None


def _kinematics(cell: CellModel, q_arms: list[np.ndarray]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Tool positions (N, A, 3), m (N, A) of each arm's own joints and m over its joints and its mobile base's
    (the same where the base is fixed) at the commanded configurations."""
    q = cell_configurations(cell, cell.arms, q_arms)
    fk = batch_fk(cell, q, frames=[a.tool_frame for a in cell.arms], jacobian_arms=cell.arms)
    m = np.stack([metrics.manipulability(j[:, :, a.n_base :]) for j, a in zip(fk.jacobians, cell.arms)], axis=1)
    m_with_base = np.stack([metrics.manipulability(j) for j in fk.jacobians], axis=1)
    return fk.frame_xyz, m, m_with_base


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
