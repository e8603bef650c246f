"""The paper's figures from our runs: m(q) per arm over time for B vs C (Figs. 5, 7, 8) and scenario A's
position error with m(q) (Fig. 4). PNG through the Agg canvas directly, so no global pyplot state or display
is involved (the report may run in worker processes or headless CI)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from matplotlib.figure import Figure

from .figures import save_figure
from .runs import RunResult

ARM_COLOURS = ("tab:blue", "tab:orange", "tab:green", "tab:red", "tab:purple", "tab:brown")


def _label(run: RunResult) -> str:
    return f"{run.cell}, {run.trajectory}, {run.formulation}"


def manipulability_b_vs_c(
    run_b: RunResult, run_c: RunResult, path: Path, others: tuple[RunResult | None, ...] = ()
) -> Path:
    """One panel per arm: m(q) over planner steps, B dashed, C solid (the paper plots against the time step);
    ``others`` (scenario D, pink) as thin lines of their own colour."""
    arms = run_b.arms
    fig = Figure(figsize=(9, 1.9 * len(arms) + 0.8), layout="constrained")
    axes = fig.subplots(len(arms), 1, sharex=True, squeeze=False)[:, 0]
    for i, (ax, arm) in enumerate(zip(axes, arms)):
        colour = ARM_COLOURS[i % len(ARM_COLOURS)]
        j = run_c.arms.index(arm)
        # C wide underneath, B thin and dashed on top: where the two coincide both stay visible
        ax.plot(run_c.series.steps, run_c.series.m[:, j], "-", color=colour, lw=2.2, alpha=0.8, label="C")
        ax.plot(run_b.series.steps, run_b.series.m[:, i], "--", color="black", lw=0.9, label="B")
        for run, style in zip(others, (("-", "crimson"), (":", "darkviolet"))):
            if run is not None and arm in run.arms:
                k = run.arms.index(arm)
                ax.plot(run.series.steps, run.series.m[:, k], style[0], color=style[1], lw=1.0, label=run.scenario)
        ax.set_ylabel(f"m(q)\n{arm}", fontsize=8)
        ax.grid(alpha=0.3)
        ax.legend(loc="upper right", fontsize=7, ncols=4)
    axes[-1].set_xlabel("time step (frame)")
    shown = ["B", "C"] + [r.scenario for r in others if r is not None]
    fig.suptitle(f"Manipulability, scenarios {' vs '.join(shown)}: {_label(run_b)}", fontsize=10)
    return save_figure(fig, path)


def manipulability_one(run: RunResult, path: Path) -> Path:
    """One panel per arm: m(q) over planner steps of a run that has no B and C pair to be drawn beside."""
    fig = Figure(figsize=(9, 1.9 * len(run.arms) + 0.8), layout="constrained")
    axes = fig.subplots(len(run.arms), 1, sharex=True, squeeze=False)[:, 0]
    for i, (ax, arm) in enumerate(zip(axes, run.arms)):
        ax.plot(run.series.steps, run.series.m[:, i], "-", color=ARM_COLOURS[i % len(ARM_COLOURS)], lw=1.2)
        ax.set_ylabel(f"m(q)\n{arm}", fontsize=8)
        ax.grid(alpha=0.3)
    axes[-1].set_xlabel("time step (frame)")
    fig.suptitle(f"Manipulability, scenario {run.scenario}: {_label(run)}", fontsize=10)
    return save_figure(fig, path)


def scenario_a_error_and_m(run_a: RunResult, path: Path) -> Path:
    """Position error (FK of the commanded q vs the handle target) above m(q), every arm, one shared step axis."""
    fig = Figure(figsize=(9, 5.2), layout="constrained")
    ax_err, ax_m = fig.subplots(2, 1, sharex=True)
    err = run_a.series.pos_err_mm
    for i, arm in enumerate(run_a.arms):
        colour = ARM_COLOURS[i % len(ARM_COLOURS)]
        ax_err.plot(run_a.series.steps, err[:, i], color=colour, lw=1.0, label=arm)
        ax_m.plot(run_a.series.steps, run_a.series.m[:, i], color=colour, lw=1.0, label=arm)
    ax_err.set_ylabel("position error [mm]")
    if np.nanmax(err, initial=0.0) > 100 * max(np.nanmedian(err), 1e-9):
        ax_err.set_yscale("log")  # spikes would otherwise flatten the rest of the run to a line at zero
    ax_m.set_ylabel("m(q)")
    ax_m.set_xlabel("time step (frame)")
    for ax in (ax_err, ax_m):
        ax.grid(alpha=0.3)
    fig.suptitle(f"Scenario A, position error and manipulability: {_label(run_a)}", fontsize=10)
    fig.legend(*ax_m.get_legend_handles_labels(), loc="outside lower center", fontsize=8, ncols=min(len(run_a.arms), 6))
    return save_figure(fig, path)
