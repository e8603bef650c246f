"""One run's metrics accumulated a block of frames at a time, in memory bounded by the cell, not the log.

Each block's frames go through forward kinematics and every per-frame quantity the report takes (position
error, m(q), joint derivatives over the frames before it, payload drift and deformation, limit use, the bases'
motion); what is kept of them is a :class:`~analysis.quantiles.Samples` per metric (every sample up to its cap,
then streaming statistics), running maxima, the last frames the derivatives need, and the plots' series (every
frame up to ``series_cap``, then a min/max envelope of a fixed number of buckets).
"""

from __future__ import annotations

import numpy as np

from kinematics.cell_model import CellModel

from . import metrics
from .decimate import MinMaxDecimator
from .frame_stream import FrameBlock
from .quantiles import REL_ERR, SAMPLE_CAP, Samples
from .runs import RunSeries, _joint_order, kinematics_of

SERIES_CAP = 1 << 14  # frames kept whole for the plots (and analysis.mobile; the paper's runs are <= 12.9 k);
# past it the plots get a min/max envelope of at most as many points
ORDERS = metrics.DERIVATIVE_ORDERS


def _nanmax(a: float, b: float) -> float:
    """max that propagates NaN, as np.max over the values of both would."""
    return float(np.maximum(a, b))


class RunAccumulator:
    def __init__(self, cell: CellModel, path: str, sample_cap: int = SAMPLE_CAP, series_cap: int = SERIES_CAP):
        self.cell, self.path = cell, path
        arms = cell.arms
        self.n = 0

        def samples() -> Samples:
            return Samples(sample_cap)

        self.stats = {k: samples() for k in ("pos_err_mm", *ORDERS, "manipulability", "frame_time_ms")}
        self.stats |= {k: samples() for k in ("payload_drift_mm", "payload_deformation_mm", "m_with_base", "dt0")}
        self.arm_err = [samples() for _ in arms]
        self.arm_m = [samples() for _ in arms]
        self.kept = np.zeros(len(arms), dtype=np.int64)
        self.m_vs_logged = -np.inf
        self.limit: dict[str, list[float | None]] = {
            k: [None] * len(arms) for k in ORDERS
        }  # per order, per arm: the largest ratio so far
        self.past = [0.0] * len(arms)
        self.bases: dict[str, tuple[int, Samples, list[float]]] = {}  # robot -> (arm, path, [speed, yaw, side])
        for i, a in enumerate(arms):
            if a.n_base and a.robot not in self.bases:
                self.bases[a.robot] = (i, samples(), [0.0, 0.0, 0.0])
        self.order: list[np.ndarray] | None = None
        self.t0: int | None = None
        self.carry_t = np.zeros((0, len(arms)))
        self.carry_q = [np.zeros((0, len(a.q_idx))) for a in arms]
        self.first_scenario: str | None = None
        self.scenarios: set[str] = set()
        self.series_cap = series_cap
        self._series: list[dict] | None = []
        self._envelope = MinMaxDecimator(2 * len(arms), buckets=max(1, series_cap // 4))  # <= series_cap points

    def add(self, b: FrameBlock) -> None:
        cell, arms = self.cell, self.cell.arms
        if self.order is None:
            self.order = [_joint_order(list(names), arm, self.path) for names, arm in zip(b.names, arms)]
            self.t0 = int(b.stamp_ns[0].min())
            self.first_scenario = b.first_scenario
        self.scenarios |= b.scenarios
        t = (b.stamp_ns - self.t0).astype(float) * 1e-9
        q_arms = [np.ascontiguousarray(q[:, o], dtype=float) for q, o in zip(b.q, self.order)]
        tool_xyz, m, m_with_base = kinematics_of(cell, q_arms)
        err = metrics.position_error_mm(tool_xyz, b.target_xyz)
        s = self.stats
        s["pos_err_mm"].add(err)
        s["manipulability"].add(m)
        s["m_with_base"].add(m_with_base)
        s["frame_time_ms"].add(b.frame_time_us)
        s["payload_drift_mm"].add(metrics.payload_drift_mm(tool_xyz, b.target_xyz))
        s["payload_deformation_mm"].add(metrics.payload_deformation_mm(tool_xyz, b.target_xyz))
        for i in range(len(arms)):
            self.arm_err[i].add(err[:, i])
            self.arm_m[i].add(m[:, i])
        self.kept += b.fired.sum(axis=0)
        self.m_vs_logged = _nanmax(self.m_vs_logged, float(np.max(np.abs(m - b.m_logged))))
        self._derivatives(t, q_arms)
        self.n += len(t)
        self._keep_series(b, t, q_arms, tool_xyz, m, err)

    def _derivatives(self, t: np.ndarray, q_arms: list[np.ndarray]) -> None:
        """Every derivative over the block's frames and those before it that it needs (the carry)."""
        arms = self.cell.arms
        tw = np.concatenate([self.carry_t, t])
        qw = [np.concatenate([c, q]) for c, q in zip(self.carry_q, q_arms)]
        n_new = len(t)
        for key, order in ORDERS.items():
            w = min(len(self.carry_t), order) + n_new
            if w <= order:
                continue
            tk, qk = tw[-w:], [q[-w:] for q in qw]
            self.stats[key].add(metrics.derivative_norms(qk, tk, order))
            if self.cell.has_limits:
                for i, (a, q) in enumerate(zip(arms, qk)):
                    lim = (a.velocity, a.acceleration, a.jerk)[order - 1]
                    r = float(np.max(np.abs(metrics.backward_derivative(q, tk[:, i], order)) / lim))
                    prev = self.limit[key][i]
                    self.limit[key][i] = r if prev is None else _nanmax(prev, r)
        if self.cell.has_limits:
            for i, (a, q) in enumerate(zip(arms, q_arms)):
                self.past[i] = _nanmax(self.past[i], float(np.max(np.maximum(a.lower - q, q - a.upper), initial=0.0)))
        w = min(len(self.carry_t), 1) + n_new
        stamps = tw[-w:, 0]
        dt = np.diff(stamps)
        self.stats["dt0"].add(dt)
        for i, path, worst in self.bases.values():
            q = qw[i][-w:]
            x, y, yaw = q[:, 0], q[:, 1], q[:, 2]
            dx, dy, dyaw = np.diff(x), np.diff(y), np.diff(yaw)
            mid = 0.5 * (yaw[1:] + yaw[:-1])
            sideways = np.cos(mid) * dy - np.sin(mid) * dx
            ok = dt > 0
            step = np.hypot(dx, dy)
            path.add(step)
            for j, v in enumerate((step, np.abs(dyaw), np.abs(sideways))):
                worst[j] = _nanmax(worst[j], float(np.max(v[ok] / dt[ok], initial=0.0)))
        self.carry_t = tw[-3:]
        self.carry_q = [q[-3:] for q in qw]

    def _keep_series(self, b: FrameBlock, t, q_arms, tool_xyz, m, err) -> None:
        if self._series is not None:
            self._series.append(
                {
                    "steps": b.steps,
                    "t": t,
                    "q_arms": q_arms,
                    "target_xyz": b.target_xyz,
                    "tool_xyz": tool_xyz,
                    "m": m,
                    "m_logged": b.m_logged,
                    "manip_fired": b.fired,
                    "frame_time_us": b.frame_time_us,
                    "pos_err_mm": err,
                }
            )
            if self.n <= self.series_cap:
                return
            for part in self._series:  # past the cap: what was kept goes into the envelope, no frame is kept
                self._envelope.add(part["steps"], np.concatenate([part["m"], part["pos_err_mm"]], axis=1))
            self._series = None
            return
        self._envelope.add(b.steps, np.concatenate([m, err], axis=1))

    def max_kept_bytes(self) -> int:
        """An upper bound of what this run's accumulators hold at any length of log: every Samples full to its cap
        (twice, for the one folding), the whole series up to its cap, the envelope at its largest. The report's
        memory past the caps is this, the window's messages and the reader's own: none grows with the log."""
        every = [*self.stats.values(), *self.arm_err, *self.arm_m, *(p for _, p, _ in self.bases.values())]
        samples = (len(every) + 1) * every[0].cap * 8
        n_arms, widths = len(self.cell.arms), sum(len(a.q_idx) for a in self.cell.arms)
        per_frame = 8 * (2 + 7 * n_arms + 3 * 3 * n_arms + widths)  # steps, frame time, t, m's, error, xyz, q
        envelope = 2 * 2 * self._envelope.buckets * (2 + self._envelope.columns * 2) * 8
        return samples + self.series_cap * per_frame + envelope

    # --- results ---------------------------------------------------------------------------------------------

    def series(self):
        n_arms = len(self.cell.arms)
        if self._series is not None:
            parts = self._series
            cat = {k: np.concatenate([p[k] for p in parts]) for k in parts[0] if k != "q_arms"}
            q_arms = [np.concatenate([p["q_arms"][i] for p in parts]) for i in range(n_arms)]
            return RunSeries(
                steps=cat["steps"],
                m=cat["m"],
                pos_err_mm=cat["pos_err_mm"],
                t=cat["t"],
                q_arms=q_arms,
                target_xyz=cat["target_xyz"],
                tool_xyz=cat["tool_xyz"],
                m_logged=cat["m_logged"],
                manip_fired=cat["manip_fired"],
                frame_time_us=cat["frame_time_us"],
            )
        steps, values = self._envelope.result()
        return RunSeries(steps=steps, m=values[:, :n_arms], pos_err_mm=values[:, n_arms:], decimated=True)

    def metrics(self) -> dict:
        s, cell, arms = self.stats, self.cell, self.cell.arms
        out: dict = {"pos_err_mm": s["pos_err_mm"].distribution()}
        for key in ORDERS:
            out[key] = s[key].distribution()
        out["manipulability"] = s["manipulability"].mean_std_min() | {"p50": s["manipulability"].median()}
        out["frame_time_ms"] = s["frame_time_ms"].frame_time_ms()
        out["payload_drift_mm"] = s["payload_drift_mm"].distribution()
        out["payload_deformation_mm"] = s["payload_deformation_mm"].distribution()
        if cell.mobile:
            out["manipulability_with_base"] = s["m_with_base"].mean_std_min()
            bases = {}
            for robot, (i, path, fastest) in self.bases.items():
                base = arms[i].mobile_base
                if self.n < 2 or base is None:
                    continue
                bases[robot] = {
                    "kind": base.kind,
                    "path_m": path.total(),
                    "max_speed_m_s": fastest[0],
                    "max_yaw_rate_rad_s": fastest[1],
                    "max_sideways_m_s": fastest[2],
                }
            out["bases"] = bases
        if cell.has_limits:
            use: dict[str, float] = {}
            for key in ORDERS:
                worst = float("nan")
                for ratio in self.limit[key]:
                    if ratio is not None:
                        worst = ratio if not worst >= ratio else worst  # as metrics.limit_use combines arms
                use[key] = worst
            use["position"] = float(max(self.past, default=float("nan")))
            out["limit_use"] = use
        return out

    def per_arm(self) -> dict:
        return {
            a.name: {
                "pos_err_mm": self.arm_err[i].mean_std(),
                "manipulability": self.arm_m[i].mean_std_min(),
                "manip_steps_kept": int(self.kept[i]),
            }
            for i, a in enumerate(self.cell.arms)
        }

    def median_dt(self) -> float | None:
        return self.stats["dt0"].median() if self.n > 1 else None

    def max_abs_m_vs_logged(self) -> float | None:
        return float(self.m_vs_logged) if self.n else None

    def approximate(self) -> dict | None:
        """Which statistics with percentiles or a median are past their sample cap (those from the histogram), or
        None. (per_arm's and manipulability_with_base are means, std and minima: streamed exactly past the cap.)"""
        label = {"dt0": "median_command_dt_s"}
        names = [label.get(k, k) for k, v in self.stats.items() if not v.exact and k != "m_with_base"]
        if not names:
            return None
        return {"statistics": names, "sample_cap": self.stats["pos_err_mm"].cap, "percentile_rel_err": REL_ERR}
