"""The report as markdown: the paper's tables with our value beside the paper's, the claims check, the
regularization ablation, frame times, figures and the list of logs behind every number."""

from __future__ import annotations

import math
import os
from pathlib import Path

from . import claims, d_report, paper_values, selection
from .runs import RunResult
from .selection import Selection

CELL_LABEL = {"ur5_trio": "UR5", "yumi_pair": "YuMi"}
COLUMNS = [
    ("pos_err_mm", "Pos. [mm]"),
    ("vel", "Vel. [rad/s]"),
    ("acc", "Acc. [rad/s^2]"),
    ("jerk", "Jerk [10^-3 rad/s^3]"),
    ("manipulability", "m(q)"),
]
PlotLinks = dict[tuple[str, str, str, str], Path]  # (kind: a key of FIGURE_KINDS, cell, trajectory, formulation)


REGULARIZATION_TEXT = {
    "rest": "the regulariser pulls towards the cell's fixed rest pose (the paper's Eq. 1 as written).",
    "previous": "the regulariser pulls towards the frame's initial guess: the previous solution or, in C, "
    "the manipulability step's q'.",
    "anchor": "Eq. 4's q_0 read as moving: towards the rest pose until an arm's manipulability step is "
    "accepted, then towards that arm's last accepted q' (A and B as with `rest`).",
}


def fmt(x: float | None) -> str:
    """Three significant digits, without exponents between 1e-4 and 1e4."""
    if x is None or not math.isfinite(x):
        return "n/a"
    a = abs(x)
    if a == 0:
        return "0"
    if a >= 1000:
        return f"{x:.0f}"
    if a < 1e-4:
        return f"{x:.2e}"
    return f"{x:.3g}"


def _ours(run: RunResult, metric: str) -> tuple[float, float]:
    scale = paper_values.UNITS[metric][1]
    s = run.metrics[metric]
    return s["mean"] * scale, s["std"] * scale


def _cell_label(cell: str) -> str:
    return CELL_LABEL.get(cell, cell)


def table(header: list[str], rows: list[list[str]]) -> list[str]:
    return ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)] + ["| " + " | ".join(r) + " |" for r in rows]


def _link(path: Path, md_dir: Path) -> str:
    return Path(os.path.relpath(path, md_dir)).as_posix()


def method_section() -> list[str]:
    return [
        "## Method",
        "",
        "Every number below is computed by `teleop-report` from the logs themselves; nothing is taken from the "
        "planner's own summaries except the frame times.",
        "",
        "- **Frames.** A frame is one planner step that has, for every arm, a `JointCommand` and a "
        "`HandleTarget`, and one `PlannerDiagnostics`; messages are matched by their `step` field. N frames, "
        "A arms per run.",
        "- **Kinematics.** The cell is rebuilt in Pinocchio from the log's own `cell` metadata and URDF "
        "attachments (`CellModel.from_meta`), so each log is measured against the cell it ran on.",
        "- **Position error [mm]** per frame k and arm a: `1000 * || p_a(q_k) - p*_{k,a} ||`, where `p_a(q_k)` "
        "is the origin of the arm's tool frame by forward kinematics of the *commanded* q (not the solver's "
        "residual) and `p*_{k,a}` the position of the `HandleTarget`. Position only; orientation is not part "
        "of this metric.",
        "- **Velocity, acceleration, jerk** per frame and arm: **backward** difference quotients of the "
        "commanded q over the commands' own time stamps (`header.stamp_ns`), applied repeatedly: "
        "`v_k = (q_k - q_{k-1}) / (t_k - t_{k-1})`, `a_k = (v_k - v_{k-1}) / (t_k - t_{k-1})`, "
        "`j_k = (a_k - a_{k-1}) / (t_k - t_{k-1})`; then the Euclidean norm of the arm's joint-derivative "
        "vector (6 joints on a UR5, 7 on a YuMi arm). Frames 0, 0-1 and 0-2 have no velocity, acceleration "
        "and jerk respectively and are left out of those statistics; the step from the settled start pose "
        "(not logged) to frame 0 is not counted. Backward differences lag the true derivative by half a frame "
        "per order and amplify noise: at 144 Hz a jerk sample is "
        "`(q_k - 3 q_{k-1} + 3 q_{k-2} - q_{k-3}) * 144^3`, so a deviation e of a single sample from a smooth "
        "path adds up to `3 e * 144^3`, about `9e6 e` rad/s^3 (e = 1e-7 rad gives about 0.9 rad/s^3). "
        "Jerk is printed in 10^-3 rad/s^3 (the paper's "
        "unit); the JSON holds rad/s, rad/s^2 and rad/s^3.",
        "- **m(q)** per frame and arm: `sqrt(det(J J^T))` with J the 6 x n Jacobian of the tool frame "
        "(Pinocchio, LOCAL; m does not depend on the frame) restricted to the arm's own joints, at the "
        "commanded q. It is checked against the m the planner logged (the largest difference is listed per "
        "log below). On a mobile cell the tables' m is that too, the arm's own joints (comparable with a fixed "
        "cell's); the planner's steps maximise m over the arm and its base, which the JSON holds as "
        "`manipulability_with_base`, with each base's path, speeds and sideways speed under `bases`.",
        "- **Aggregates.** Mean and population standard deviation (ddof 0) over all (frame, arm) samples of a "
        "run, arms pooled; for m also the minimum.",
        "- **Frame time [ms].** `PlannerDiagnostics.frame_time_us`, the planner's wall time for one step of "
        "all arms (IK, and for C the manipulability step), measured in-process: mean, median (p50) and 99th "
        "percentile (linear interpolation). Replay steps frames as fast as it can, so this excludes the bus "
        "and any waiting; on a shared machine it is noisy.",
        "- **Paper values** are Tables I-III as printed. The paper does not say how it differentiated, over "
        "which joints it took norms or whether its std pools arms, so absolute values of Vel/Acc/Jerk may "
        "not be defined alike; rankings between scenarios are the comparable part.",
        "",
    ]


LIVE_CAVEAT = (
    "**Live logs: their velocity, acceleration and jerk are not comparable with the paper's.** A live log's "
    "command stamps carry the scheduler's jitter, and each difference quotient divides by those intervals "
    "(the jerk by their cube), while the paper's figures, like our offline runs, step exactly 1/144 s. "
    "Compare a live run's derivatives with an offline replay of its own log (`teleop-replay LOG.mcap`), not with "
    "the paper's columns."
)


def results_section(sel: Selection, runs: list[RunResult]) -> list[str]:
    out = ["## Results", ""]
    for traj in selection.trajectories(runs):
        numeral = paper_values.TABLE_OF_TRAJECTORY.get(traj)
        title = f"### {traj} trajectory" + (f" (paper Table {numeral})" if numeral else " (no table in the paper)")
        regs = {c: sel.main_formulation(c, traj) for c in selection.cells(runs)}
        rows, live = [], False
        for cell in selection.cells(runs):
            for sc in selection.scenarios(runs):
                run = sel.main(cell, traj, sc)
                if run is None:
                    continue
                row = [f"{_cell_label(cell)} Scenario {sc}" + (" (live log)" if run.source == "live" else "")]
                live = live or run.source == "live"
                for metric, _ in COLUMNS:
                    mean, std = _ours(run, metric)
                    pv = paper_values.paper_value(cell, traj, sc, metric)
                    row.append(f"{fmt(mean)} ± {fmt(std)}" + (f" (paper {pv.text})" if pv else ""))
                rows.append(row)
        if not rows:
            continue
        out += [title, ""]
        shown = ", ".join(
            f"{_cell_label(c)}: `{r}`" + ("" if _is_default(runs, c, r) else " (not the cell's default)")
            for c, r in regs.items()
            if r
        )
        out += [f"Formulation shown: {shown}.", ""]
        out += table([""] + [h for _, h in COLUMNS], rows) + [""]
        if live:
            out += [LIVE_CAVEAT, ""]
    return out


def tails_section(sel: Selection, runs: list[RunResult]) -> list[str]:
    """Median, p99 and max beside the tables' means: one frame of a branch jump can carry a run's mean."""
    rows = []
    for traj in selection.trajectories(runs):
        for cell in selection.cells(runs):
            for sc in selection.scenarios(runs):
                run = sel.main(cell, traj, sc)
                if run is None:
                    continue
                row = [traj, f"{_cell_label(cell)} Scenario {sc}"]
                for metric in ("pos_err_mm", "vel", "acc", "jerk"):
                    scale = paper_values.UNITS[metric][1]
                    d = run.metrics[metric]
                    row.append(" / ".join(fmt(d[k] * scale) for k in ("p50", "p99", "max")))
                rows.append(row)
    if not rows:
        return []
    return (
        [
            "### Medians and tails",
            "",
            "The same runs as the tables above, as median / 99th percentile / max over (frame, arm) samples.",
            "",
        ]
        + table(["trajectory", "", "Pos. [mm]", "Vel. [rad/s]", "Acc. [rad/s^2]", "Jerk [10^-3 rad/s^3]"], rows)
        + [""]
    )


def _is_default(runs: list[RunResult], cell: str, reg: str) -> bool:
    return any(r.cell == cell and r.default_formulation == reg for r in runs)


def _claim_cells(result: dict[str, claims.Claim] | None) -> list[str]:
    if result is None:
        return ["—", "—", "—"]
    return [result[k].text for k in ("m_C>B>A", "pos_B<A", "pos_C<A")]


def claims_rows(
    sel: Selection, runs: list[RunResult], reg: str | None, with_d: bool = False
) -> list[tuple[str, str, str, list[str]]]:
    """(cell, trajectory, formulation, table row) per (cell, trajectory); ``reg`` None means the main
    tables' formulation; ``with_d`` adds the column of scenario D's ranking D > C > B > A."""
    rows = []
    for cell in selection.cells(runs):
        for traj in selection.trajectories(runs):
            r = reg or sel.main_formulation(cell, traj)
            if r is None:
                continue
            by_sc = {s: sel.get(cell, traj, s, r) for s in "ABCD"}
            if not any(by_sc[s] for s in "ABC"):
                continue
            result = claims.check(by_sc)
            extra = [result["m_D>C>B>A"].text] if with_d and "m_D>C>B>A" in result else ["—"] if with_d else []
            rows.append((cell, traj, r, [_cell_label(cell), traj, f"`{r}`"] + _claim_cells(result) + extra))
    return rows


CLAIMS_HEADER = [
    "cell",
    "trajectory",
    "formulation",
    "mean m: C > B > A",
    "mean pos. error: B < A",
    "mean pos. error: C < A",
]


D_RANK_HEADER = "mean m: D > C > B > A (✗ marks each pair that fails)"


def claims_table(sel: Selection, runs: list[RunResult], reg: str | None) -> list[str]:
    with_d = any(r.scenario == "D" for r in runs)
    header = CLAIMS_HEADER + ([D_RANK_HEADER] if with_d else [])
    return table(header, [row for *_, row in claims_rows(sel, runs, reg, with_d)])


def claims_section(sel: Selection, runs: list[RunResult]) -> list[str]:
    header = CLAIMS_HEADER
    out = [
        "## Claims check",
        "",
        "The paper's claims on the main tables' runs: manipulability ranks C > B > A, and B and C track "
        "the handle positions better than A. Strict comparisons of the means (4 significant digits shown; "
        "a tie fails).",
        "",
    ]
    out += claims_table(sel, runs, None) + [""]
    paper_rows = []
    for cell in selection.cells(runs):
        for traj in selection.trajectories(runs):
            result = claims.check_paper(cell, traj)
            if result is not None and any(sel.main(cell, traj, s) for s in "ABC"):
                paper_rows.append([_cell_label(cell), traj] + _claim_cells(result))
    if paper_rows:
        out += ["The same checks on the paper's own tables:", ""]
        out += table(header[:2] + header[3:], paper_rows) + [""]
    return out


def ablation_section(sel: Selection, runs: list[RunResult]) -> list[str]:
    regs = selection.formulations(runs)
    if len(regs) < 2:
        return []
    present = {r.regularization for r in runs}
    out = [
        "## Ablation: regularization formulation",
        "",
        "The runs differ only in the formulation (see `services/planner/core/planner.py`):",
        "",
    ]
    out += [f"- `{name}`: {text}" for name, text in REGULARIZATION_TEXT.items() if name in present]
    if any(r.formulation != r.regularization for r in runs):
        out += [
            "- `..., theta_m=x`: the same, with the manipulability step's threshold theta_m overridden "
            "(the paper: 1e-4 UR5, 1e-3 YuMi)."
        ]
    out += [""]
    metrics_shown = [("manipulability", "m(q)"), ("pos_err_mm", "Pos. [mm]"), ("jerk", "Jerk [10^-3 rad/s^3]")]
    for traj in selection.trajectories(runs):
        rows = []
        for cell in selection.cells(runs):
            for sc in selection.scenarios(runs):
                found = [sel.get(cell, traj, sc, r) for r in regs]
                if not any(found):
                    continue
                row = [f"{_cell_label(cell)} Scenario {sc}"]
                for metric, _ in metrics_shown:
                    for run in found:
                        row.append("—" if run is None else "{} ± {}".format(*map(fmt, _ours(run, metric))))
                rows.append(row)
        if rows:
            header = [""] + [f"{h} `{r}`" for _, h in metrics_shown for r in regs]
            out += [f"### {traj}", ""] + table(header, rows) + [""]
    out += ["### Claims check per formulation", ""]
    header = CLAIMS_HEADER + ["C vs B: mean m", "C vs B: mean jerk"]
    rows = []
    for reg in regs:
        for cell, traj, _, row in claims_rows(sel, runs, reg):
            b, c = sel.get(cell, traj, "B", reg), sel.get(cell, traj, "C", reg)
            rows.append(row + [_change(b, c, "manipulability"), _change(b, c, "jerk")])
    out += table(header, rows) + [""]
    return out


def _change(b: RunResult | None, c: RunResult | None, metric: str) -> str:
    if b is None or c is None:
        return "n/a"
    vb, vc = b.metrics[metric]["mean"], c.metrics[metric]["mean"]
    if vb == 0 or not (math.isfinite(vb) and math.isfinite(vc)):
        return "n/a"
    return f"{100 * (vc - vb) / vb:+.3g} %"


def frame_time_section(sel: Selection, runs: list[RunResult]) -> list[str]:
    out = [
        "## Frame times",
        "",
        f"Planner wall time per frame, in-process (see Method). The paper reports about "
        f"{paper_values.FRAME_TIME_MS['base_about']:g} ms a frame, C adding "
        f"{paper_values.FRAME_TIME_MS['added_by_C_mean']:g} ± {paper_values.FRAME_TIME_MS['added_by_C_std']:g} ms "
        "(Windows, i7-9750H). Ours were measured on the machine that made the logs, which may have been busy "
        "with other work (`reproduce` runs two replays at a time), so means and tails include that; the "
        "medians are the steadier comparison.",
        "",
    ]
    rows = []
    for cell in selection.cells(runs):
        for traj in selection.trajectories(runs):
            for reg in selection.formulations(runs):
                for sc in selection.scenarios(runs):
                    run = sel.get(cell, traj, sc, reg)
                    if run is None:
                        continue
                    ft = run.metrics["frame_time_ms"]
                    b = sel.get(cell, traj, "B", reg)
                    added = [
                        fmt(ft[k] - b.metrics["frame_time_ms"][k]) if sc == "C" and b else "" for k in ("mean", "p50")
                    ]
                    rows.append(
                        [
                            _cell_label(cell),
                            traj,
                            f"`{reg}`",
                            sc,
                            str(run.frames),
                            fmt(ft["mean"]),
                            fmt(ft["p50"]),
                            fmt(ft["p99"]),
                        ]
                        + added
                    )
    out += table(
        [
            "cell",
            "trajectory",
            "formulation",
            "scenario",
            "frames",
            "mean [ms]",
            "p50 [ms]",
            "p99 [ms]",
            "C - B mean [ms]",
            "C - B p50 [ms]",
        ],
        rows,
    ) + [""]
    return out


FIGURE_KINDS = {
    "bc": "m(q), B vs C (and D, pink where they ran)",
    "a": "scenario A: position error and m(q)",
    "b": "m(q), scenario B (no C run to set it against)",
    "c": "m(q), scenario C (no B run to set it against)",
    "d": "m(q), scenario D (no B and C runs to set it beside)",
    "pink": "m(q), pink's ManipulabilityTask peer (no B and C runs to set it beside)",
}


def figures_section(plots: PlotLinks, md_dir: Path, order: list[str]) -> list[str]:
    """``order``: the formulations in report order, so the default's figures come first."""
    if not plots:
        return []
    out = [
        "## Figures",
        "",
        "m(q) per arm, B (dashed) vs C (solid), as the paper's Figs. 5, 7 and 8; and scenario A's position "
        "error above its m(q), as Fig. 4. Time steps are frames (144 Hz for the bundled trajectories).",
        "",
    ]
    rank = {f: i for i, f in enumerate(order)}
    for (kind, cell, traj, reg), path in sorted(
        plots.items(), key=lambda kv: (kv[0][1], kv[0][2], rank.get(kv[0][3], 0), kv[0][0])
    ):
        what = FIGURE_KINDS[kind]
        out += [
            f"- {_cell_label(cell)}, {traj}, `{reg}`: {what}",
            "",
            f"  ![{cell} {traj} {reg} {what}]({_link(path, md_dir)})",
            "",
        ]
    return out


def runs_section(sel: Selection, runs: list[RunResult], md_dir: Path) -> list[str]:
    out = ["## Logs", ""]
    rows = []
    for r in runs:
        c = r.to_json()["checks"]
        dt = c["median_command_dt_s"]
        rows.append(
            [
                f"`{_link(Path(r.log), md_dir)}`",
                r.cell,
                r.trajectory,
                r.scenario,
                f"`{r.formulation}`",
                str(r.frames),
                str(len(r.arms)),
                fmt(dt * 1e3) if dt else "n/a",
                f"{c['max_abs_m_vs_logged']:.1e}" if c["max_abs_m_vs_logged"] is not None else "n/a",
                "; ".join(r.notes) or "",
            ]
        )
    out += table(
        [
            "log",
            "cell",
            "trajectory",
            "scenario",
            "formulation",
            "frames",
            "arms",
            "median command dt [ms]",
            "max abs(m - logged m)",
            "notes",
        ],
        rows,
    ) + [""]
    for dup, kept in sel.duplicates:
        out.append(f"- `{dup.log}` repeats the key of `{kept.log}` and is left out of the tables.")
    return out + [""] if sel.duplicates else out


def render(runs: list[RunResult], plots: PlotLinks, md_dir: Path) -> str:
    sel = Selection(runs)
    regs = selection.formulations(runs)
    lines = [
        "# Reproduction report: Manipulability optimization for multi-arm teleoperation",
        "",
        f"{len(runs)} log(s): cells {', '.join(selection.cells(runs))}; trajectories "
        f"{', '.join(selection.trajectories(runs))}; scenarios {', '.join(selection.scenarios(runs))}; "
        f"formulations {', '.join(f'`{r}`' for r in regs)}. Each cell of the tables reads "
        "`ours mean ± std (paper mean ± std)`.",
        "",
    ]
    lines += method_section()
    lines += results_section(sel, runs)
    lines += tails_section(sel, runs)
    lines += claims_section(sel, runs)
    lines += d_report.section(sel, runs)
    lines += ablation_section(sel, runs)
    lines += frame_time_section(sel, runs)
    lines += figures_section(plots, md_dir, regs)
    lines += runs_section(sel, runs, md_dir)
    return "\n".join(lines).rstrip() + "\n"
