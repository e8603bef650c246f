"""Scenario D in the report: its targets against B, the best C and pink per (cell, trajectory), and what the
acceleration- and jerk-limiter does to every scenario (with and without it), all from the runs' own metrics.

The targets (the issue that asked for D): mean m of D at least the best C formulation's and at least 1.05 x B's
(UR5) or 1.3 x B's (YuMi); minimum m at least B's; mean position error at most B's + 0.01 mm; jerk p99 at most
B's; no command beyond the velocity, acceleration and jerk limits (D with the limiter); against pink with its
ManipulabilityTask, a higher mean m at an equal or lower mean position error. B and C are the cells' default
formulation's unless a row says otherwise; "limited" rows compare D and B both with the limiter.
"""

from __future__ import annotations

import math

from . import selection
from .runs import RunResult
from .selection import Selection

M_FACTOR = {"ur5_trio": 1.05, "yumi_pair": 1.3}
ERR_SLACK_MM = 0.01
POSITION_SLACK_RAD = 1e-9  # a command on a joint limit, to rounding, is within it
LIMITED = ", limited"


def _fmt(x: float | None, digits: int = 4) -> str:
    if x is None or not math.isfinite(x):
        return "n/a"
    return f"{x:.{digits}g}"


def _mark(ok: bool | None) -> str:
    return "—" if ok is None else ("✓" if ok else "✗")


def _metric(run: RunResult | None, metric: str, key: str) -> float | None:
    if run is None:
        return None
    v = run.metrics.get(metric, {}).get(key)
    return None if v is None or not math.isfinite(v) else float(v)


def best_c(runs: list[RunResult], cell: str, traj: str) -> RunResult | None:
    """The C run with the highest mean m over every formulation without the limiter."""
    cs = [r for r in runs if r.cell == cell and r.trajectory == traj and r.scenario == "C" and not r.limited]
    return max(cs, key=lambda r: r.metrics["manipulability"]["mean"], default=None)


def _target_row(cell: str, traj: str, d: RunResult, b: RunResult, c: RunResult | None, pink, d_lim) -> dict:
    m_d, m_b = _metric(d, "manipulability", "mean"), _metric(b, "manipulability", "mean")
    m_c = _metric(c, "manipulability", "mean")
    factor = M_FACTOR.get(cell, 1.0)
    err_d, err_b = _metric(d, "pos_err_mm", "mean"), _metric(b, "pos_err_mm", "mean")
    row: dict = {
        "cell": cell,
        "trajectory": traj,
        "formulation": d.formulation,
        "m_D": m_d,
        "m_B": m_b,
        "m_best_C": m_c,
        "best_C_formulation": c.formulation if c else None,
        "m_D_over_B": m_d / m_b if m_d is not None and m_b else None,
        "m_factor_target": factor,
        "min_m_D": _metric(d, "manipulability", "min"),
        "min_m_B": _metric(b, "manipulability", "min"),
        "pos_err_mm_D": err_d,
        "pos_err_mm_B": err_b,
        "jerk_p99_D": _metric(d, "jerk", "p99"),
        "jerk_p99_B": _metric(b, "jerk", "p99"),
    }

    def ge(a, b, k=1.0):
        return None if a is None or b is None else bool(a >= k * b)

    row["passed"] = {
        "m_D>=best_C": ge(m_d, m_c),
        "m_D>=factor*B": ge(m_d, m_b, factor),
        "min_m_D>=B": ge(row["min_m_D"], row["min_m_B"]),
        "pos_err_D<=B+0.01mm": None if err_d is None or err_b is None else bool(err_d <= err_b + ERR_SLACK_MM),
        "jerk_p99_D<=B": ge(row["jerk_p99_B"], row["jerk_p99_D"]),
    }
    if d_lim is not None:
        use = d_lim.metrics.get("limit_use") or {}
        row["limit_use_D_limited"] = use
        vals: list[float] = [
            v for v in (use.get(k) for k in ("vel", "acc", "jerk")) if v is not None and math.isfinite(v)
        ]
        past = use.get("position")
        row["passed"]["within_limits_D_limited"] = (
            bool(vals) and max(vals) <= 1.0 + 1e-6 and (past is None or past <= POSITION_SLACK_RAD)
        )
    if pink is not None:
        m_p, err_p = _metric(pink, "manipulability", "mean"), _metric(pink, "pos_err_mm", "mean")
        row.update(
            {
                "m_pink": m_p,
                "pos_err_mm_pink": err_p,
                "jerk_p99_pink": _metric(pink, "jerk", "p99"),
                "frame_ms_p50_pink": _metric(pink, "frame_time_ms", "p50"),
                "frame_ms_p50_D": _metric(d, "frame_time_ms", "p50"),
            }
        )
        row["passed"]["m_D>pink"] = None if m_d is None or m_p is None else bool(m_d > m_p)
        row["passed"]["pos_err_D<=pink"] = None if err_d is None or err_p is None else bool(err_d <= err_p)
    return row


def targets(sel: Selection, runs: list[RunResult]) -> list[dict]:
    """One row per (cell, trajectory, D formulation) with D's figures, its references' and pass/fail per target."""
    rows = []
    for cell in selection.cells(runs):
        for traj in selection.trajectories(runs):
            for form in selection.formulations(runs):
                d = sel.get(cell, traj, "D", form)
                b = sel.get(cell, traj, "B", form)
                if d is None or b is None:
                    continue
                base = form.removesuffix(LIMITED)
                pink = sel.get(cell, traj, "pink", base)
                d_lim = d if d.limited else sel.get(cell, traj, "D", base + LIMITED)
                rows.append(_target_row(cell, traj, d, b, best_c(runs, cell, traj), pink, d_lim))
    return rows


def limiter_rows(sel: Selection, runs: list[RunResult]) -> list[dict]:
    """Per (cell, trajectory, scenario) with and without the limiter: jerk p99, mean position error, payload
    drift and how much of each limit the commands used."""
    out = []
    for cell in selection.cells(runs):
        for traj in selection.trajectories(runs):
            for form in selection.formulations(runs):
                if not form.endswith(LIMITED):
                    continue
                base = form.removesuffix(LIMITED)
                for sc in ("A", "B", "C", "D"):
                    on, off = sel.get(cell, traj, sc, form), sel.get(cell, traj, sc, base)
                    if on is None or off is None:
                        continue
                    out.append(
                        {
                            "cell": cell,
                            "trajectory": traj,
                            "scenario": sc,
                            "formulation": base,
                            "jerk_p99_off": _metric(off, "jerk", "p99"),
                            "jerk_p99_on": _metric(on, "jerk", "p99"),
                            "acc_p99_off": _metric(off, "acc", "p99"),
                            "acc_p99_on": _metric(on, "acc", "p99"),
                            "pos_err_mm_off": _metric(off, "pos_err_mm", "mean"),
                            "pos_err_mm_on": _metric(on, "pos_err_mm", "mean"),
                            "pos_err_mm_p99_on": _metric(on, "pos_err_mm", "p99"),
                            "drift_mm_p99_off": _metric(off, "payload_drift_mm", "p99"),
                            "drift_mm_p99_on": _metric(on, "payload_drift_mm", "p99"),
                            "drift_mm_max_on": _metric(on, "payload_drift_mm", "max"),
                            "deformation_mm_p99_off": _metric(off, "payload_deformation_mm", "p99"),
                            "deformation_mm_p99_on": _metric(on, "payload_deformation_mm", "p99"),
                            "deformation_mm_max_on": _metric(on, "payload_deformation_mm", "max"),
                            "limit_use_off": off.metrics.get("limit_use"),
                            "limit_use_on": on.metrics.get("limit_use"),
                        }
                    )
    return out


TARGET_COLUMNS = [
    ("m_D>=best_C", "mean m D ≥ best C"),
    ("m_D>=factor*B", "mean m D ≥ k·B"),
    ("min_m_D>=B", "min m D ≥ B"),
    ("pos_err_D<=B+0.01mm", "pos. error D ≤ B + 0.01 mm"),
    ("jerk_p99_D<=B", "jerk p99 D ≤ B"),
    ("within_limits_D_limited", "D, limited: within v/a/j and position limits"),
    ("m_D>pink", "mean m D > pink"),
    ("pos_err_D<=pink", "pos. error D ≤ pink"),
]


def _use(u: dict | None) -> str:
    if not u:
        return "n/a"
    return " / ".join(_fmt(u.get(k), 3) for k in ("vel", "acc", "jerk")) + f" / {_fmt(u.get('position'), 3)}"


def section(sel: Selection, runs: list[RunResult]) -> list[str]:
    rows = targets(sel, runs)
    if not rows:
        return []
    label = {"ur5_trio": "UR5", "yumi_pair": "YuMi"}
    out = [
        "## Scenario D: targets",
        "",
        __doc__.split("\n\n")[1].replace("\n", " "),
        "k is 1.05 for the UR5 and 1.3 for the YuMi. `teleop_heldout` was generated after D's parameters were "
        "fixed and never used to choose them.",
        "",
        "| cell | trajectory | formulation | mean m D / B / best C (formulation) | D/B | min m D / B | "
        "pos. error [mm] D / B | jerk p99 [rad/s^3] D / B | mean m, pos. error pink |"
        + "".join(f" {h} |" for _, h in TARGET_COLUMNS),
        "|" + "---|" * (9 + len(TARGET_COLUMNS)),
    ]
    for r in rows:
        p = r["passed"]
        pink = f"{_fmt(r.get('m_pink'))}, {_fmt(r.get('pos_err_mm_pink'), 3)}" if "m_pink" in r else "n/a"
        out.append(
            f"| {label.get(r['cell'], r['cell'])} | {r['trajectory']} | `{r['formulation']}` | "
            f"{_fmt(r['m_D'])} / {_fmt(r['m_B'])} / {_fmt(r['m_best_C'])} (`{r['best_C_formulation']}`) | "
            f"{_fmt(r['m_D_over_B'], 3)} | {_fmt(r['min_m_D'], 3)} / {_fmt(r['min_m_B'], 3)} | "
            f"{_fmt(r['pos_err_mm_D'], 3)} / {_fmt(r['pos_err_mm_B'], 3)} | "
            f"{_fmt(r['jerk_p99_D'], 3)} / {_fmt(r['jerk_p99_B'], 3)} | {pink} |"
            + "".join(f" {_mark(p.get(k))} |" for k, _ in TARGET_COLUMNS)
        )
    out += [""]
    lim = limiter_rows(sel, runs)
    if lim:
        out += [
            "## The acceleration- and jerk-limiter, per scenario",
            "",
            "The same runs without and with the limiter (`services/planner/core/limiter.py`; the cells' per-joint "
            "limits). Payload drift: per frame, the largest departure of a tool from the others' arrangement "
            "against the targets' (each tool relative to the tools' centroid, against the same for the targets); "
            "a lag common to all arms is not drift. Payload deformation: the same against the best rigid copy of "
            "the targets' arrangement (the payload lagging as a whole, turned as well as shifted, is not "
            "deformation; what is left would crush or stretch a rigid payload). Limit use: the largest "
            "|velocity|, |acceleration| and |jerk| of any joint over its limit (backward differences of the "
            "commands, as the tables), above 1 a command broke a limit; then the largest excursion of any joint "
            "past its position limits [rad], 0 when every command is within them.",
            "",
            "| cell | trajectory | scenario | jerk p99 off → on [rad/s^3] | acc p99 off → on [rad/s^2] | "
            "mean pos. error off → on [mm] (p99 on) | payload drift p99 off → on (max on) [mm] | "
            "payload deformation p99 off → on (max on) [mm] | limit use v / a / j / position past, off | on |",
            "|---|---|---|---|---|---|---|---|---|---|",
        ]
        for r in lim:
            out.append(
                f"| {label.get(r['cell'], r['cell'])} | {r['trajectory']} | {r['scenario']} | "
                f"{_fmt(r['jerk_p99_off'], 3)} → {_fmt(r['jerk_p99_on'], 3)} | "
                f"{_fmt(r['acc_p99_off'], 3)} → {_fmt(r['acc_p99_on'], 3)} | "
                f"{_fmt(r['pos_err_mm_off'], 3)} → {_fmt(r['pos_err_mm_on'], 3)} "
                f"({_fmt(r['pos_err_mm_p99_on'], 3)}) | "
                f"{_fmt(r['drift_mm_p99_off'], 3)} → {_fmt(r['drift_mm_p99_on'], 3)} "
                f"({_fmt(r['drift_mm_max_on'], 3)}) | "
                f"{_fmt(r['deformation_mm_p99_off'], 3)} → {_fmt(r['deformation_mm_p99_on'], 3)} "
                f"({_fmt(r['deformation_mm_max_on'], 3)}) | "
                f"{_use(r['limit_use_off'])} | {_use(r['limit_use_on'])} |"
            )
        out += [""]
    return out
