"""The mobile cells against their fixed cell on the long payload paths: every cell of ``CELLS`` on ``carry`` and
``square2m`` in scenarios A-D (rest regularization, no limiter), replayed offline and measured as every other run
(``analysis.report.analyze_path``), into a report of its own so the paper's tables stay as they are.

    python -m analysis.mobile --out out/reproduce/mobile [--jobs 2]

Writes ``<out>/logs/*.mcap``, ``<out>/mobile.md``, ``<out>/mobile.json`` and ``<out>/plots/base_paths_*.png``
(each base's path in the plane beside the handle targets', scenario B). m in the table is each arm's own joints'
(as in the main report); m over arm + base is the JSON's ``manipulability_with_base``. The targets (issue 12):
a mobile cell tracks every handle at mean <= 1 mm and p99 <= 5 mm (each handle's own: the worst handle column;
the JSON's ``per_handle_pos_err_mm``) where the fixed cell's p99 (pooled) is > 100 mm; a
differential-drive base never moves sideways (<= 1e-6 m/s) and keeps its velocity and acceleration bounds (the
heading planner drives it, services/planner/core/heading.py; accelerations: second differences of the commands over
their own times). Scenario ``pink`` on
``ur5_trio_omni`` is the peer: pink with an OmniwheelTask per wheel of a wheeled copy of the cell's model, the fixed
cells' scenario-A costs and the bases' velocity bounds, one QP solve a frame (``analysis/omni_peer.py``). Jerk: the
p99 of each arm's joint jerk norm (its base's joints included); frame time: the planner's (or pink's) step, measured
while the reproduction's other workers ran beside it (``make bench`` times them alone).
"""

from __future__ import annotations

import argparse
import json
import multiprocessing
import sys
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

from kinematics.cell_model import CellModel
from schemas.ranges import Workers
from services.runtime.argtypes import ranged

from .figures import save_figure
from .reproduce import Job, run_job
from .runs import RunResult

CELLS = ("ur5_trio", "ur5_trio_omni", "ur5_trio_diffdrive", "yumi_pair", "yumi_pair_omni", "yumi_pair_diffdrive")
FIXED = ("ur5_trio", "yumi_pair")  # the cells the mobile ones are compared with
TRAJECTORIES = ("carry", "square2m")
SCENARIOS = ("A", "B", "C", "D")
PEER_CELLS = ("ur5_trio_omni",)  # pink's OmniwheelTask peer (scenario "pink") runs on these
MEAN_MM, P99_MM, FIXED_P99_MM, SIDEWAYS_M_S = 1.0, 5.0, 100.0, 1e-6


def jobs() -> list[Job]:
    peers = [Job(c, t, "pink", "rest") for c in PEER_CELLS for t in TRAJECTORIES]
    return [Job(c, t, s, "rest") for c in CELLS for t in TRAJECTORIES for s in SCENARIOS] + peers


def base_checks(run: RunResult) -> dict:
    """Per base (by robot): the largest |dx/dt|, |dy/dt| and |dyaw/dt| over its velocity bounds (<= 1 is within
    them)."""
    cell = CellModel.load(run.cell)
    t = run.series.full().t[:, 0]
    dt = np.diff(t)
    out = {}
    for b in cell.bases:
        arm, q = cell.arms[b.arms[0]], run.series.full().q_arms[b.arms[0]]
        rate = np.abs(np.diff(q[:, :3], axis=0))[dt > 0] / dt[dt > 0, None]
        out[b.robot] = float(np.max(rate / arm.velocity[:3]))
    return out


def base_accel_checks(run: RunResult) -> dict:
    """Per base: the largest |d2x/dt2|, |d2y/dt2| and |d2yaw/dt2| (second differences of the commands over their
    own times) over its acceleration bounds (<= 1 is within them)."""
    cell = CellModel.load(run.cell)
    t = run.series.full().t[:, 0]
    out = {}
    for arm, q in zip(cell.arms, run.series.full().q_arms):
        if not arm.n_base or arm.acceleration is None or len(q) < 3:
            continue
        dt = np.diff(t)
        ok = dt > 0
        rate = np.diff(q[:, :3], axis=0)[ok] / dt[ok, None]
        mid = 0.5 * (t[1:] + t[:-1])[ok]
        acc = np.abs(np.diff(rate, axis=0)) / np.diff(mid)[:, None]
        out[arm.name] = float(np.max(acc / arm.acceleration[:3]))
    return out


def per_handle(run: RunResult) -> dict:
    """Per arm (its handle): the position error's mean and p99 [mm] over the run."""
    e = run.series.full().pos_err_mm
    names = [a.name for a in CellModel.load(run.cell).arms]
    return {n: {"mean": float(e[:, i].mean()), "p99": float(np.percentile(e[:, i], 99))} for i, n in enumerate(names)}


def worst_handle(run: RunResult) -> tuple[float, float]:
    """The largest per-handle mean and the largest per-handle p99 [mm] (not necessarily one handle's)."""
    h = per_handle(run).values()
    return max(v["mean"] for v in h), max(v["p99"] for v in h)


def targets(run: RunResult) -> dict:
    e = run.metrics["pos_err_mm"]
    if run.cell in FIXED:
        return {"fixed_p99_over_100mm": e["p99"] > FIXED_P99_MM}
    # every handle (issue 12): pooled over the arms, one arm's lost handle hides under the others' (square2m
    # on yumi_pair_diffdrive: pooled p99 0.18 mm, yumi_a_right's 14.8 mm)
    mean, p99 = worst_handle(run)
    out = {"mean_le_1mm": mean <= MEAN_MM, "p99_le_5mm": p99 <= P99_MM}
    bases = run.metrics.get("bases", {})
    if any(b["kind"] == "diff_drive" for b in bases.values()):
        out["never_sideways"] = all(b["max_sideways_m_s"] <= SIDEWAYS_M_S for b in bases.values())
        out["within_velocity_bounds"] = all(v <= 1.0 + 1e-9 for v in base_checks(run).values())
        out["within_acceleration_bounds"] = all(v <= 1.0 + 1e-9 for v in base_accel_checks(run).values())
    return out


def table(runs: list[RunResult]) -> list[str]:
    rows = [
        "| cell | trajectory | scenario | pos. error mean / p99 / max [mm] | worst handle mean / p99 [mm] | "
        "m arm (arm + base) | "
        "base speed max [m/s] | yaw rate max [rad/s] | sideways max [m/s] | velocity / acceleration use | jerk p99 | "
        "frame time p50 [ms] | targets |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in runs:
        e, bases = r.metrics["pos_err_mm"], r.metrics.get("bases", {})
        m, mb = r.metrics["manipulability"]["mean"], r.metrics.get("manipulability_with_base", {}).get("mean")
        use, acc = base_checks(r), base_accel_checks(r)
        hm, hp = worst_handle(r)
        met = targets(r)
        rows.append(
            f"| {r.cell} | {r.trajectory} | {r.scenario} | {e['mean']:.3g} / {e['p99']:.3g} / {e['max']:.3g} | "
            f"{hm:.3g} / {hp:.3g} | {m:.4f}"
            + (f" ({mb:.4f})" if mb is not None else "")
            + " | "
            + (f"{max(b['max_speed_m_s'] for b in bases.values()):.3g}" if bases else "-")
            + " | "
            + (f"{max(b['max_yaw_rate_rad_s'] for b in bases.values()):.3g}" if bases else "-")
            + " | "
            + (f"{max(b['max_sideways_m_s'] for b in bases.values()):.2g}" if bases else "-")
            + " | "
            + (f"{max(use.values()):.2f} / {max(acc.values()):.2f}" if use and acc else "-")
            + f" | {r.metrics['jerk']['p99']:.3g} | {r.metrics['frame_time_ms']['p50']:.3g} | "
            + ", ".join(f"{k} {'✓' if v else '✗'}" for k, v in met.items())
            + " |"
        )
    return rows


def plot_base_paths(run: RunResult, path: Path) -> None:
    from matplotlib.figure import Figure

    cell = CellModel.load(run.cell)
    fig = Figure(figsize=(7, 6))
    ax = fig.subplots()
    for b in cell.bases:
        q = run.series.full().q_arms[b.arms[0]]
        (line,) = ax.plot(q[:, 0], q[:, 1], lw=1.2, label=f"base {b.robot}")
        ax.plot(q[0, 0], q[0, 1], "o", color=line.get_color())
        for i in b.arms:
            xy = run.series.full().target_xyz[:, i, :2]
            ax.plot(xy[:, 0], xy[:, 1], ":", color=line.get_color(), lw=0.8)
        step = max(1, len(q) // 25)
        ax.quiver(
            q[::step, 0],
            q[::step, 1],
            np.cos(q[::step, 2]),
            np.sin(q[::step, 2]),
            color=line.get_color(),
            scale=30,
            width=0.003,
        )
    ax.set(
        title=f"{run.cell} {run.trajectory} {run.scenario}: bases (solid, arrows: heading), handles (dotted)",
        xlabel="x [m]",
        ylabel="y [m]",
        aspect="equal",
    )
    ax.legend(fontsize=8)
    save_figure(fig, path, dpi=90, tight=True)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m analysis.mobile", description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", type=Path, required=True, help="output directory")
    ap.add_argument("--jobs", type=ranged(Workers), default=2, help="worker processes (default 2)")
    ap.add_argument("--reuse-logs", action="store_true", help="measure the logs already in <out>/logs")
    args = ap.parse_args(argv)
    logs = args.out / "logs"
    logs.mkdir(parents=True, exist_ok=True)
    plan = jobs()
    with ProcessPoolExecutor(max_workers=args.jobs, mp_context=multiprocessing.get_context("spawn")) as pool:
        futures = [pool.submit(run_job, j, logs / f"{j.name}.mcap", args.reuse_logs) for j in plan]
        runs = [f.result()[0] for f in futures]
    for r in runs:
        if r.scenario == "B" and r.cell not in FIXED:
            plot_base_paths(r, args.out / "plots" / f"base_paths_{r.cell}_{r.trajectory}.png")
    write_report(runs, args.out)
    print("\n".join(table(runs)))
    return 0


def write_report(runs: list[RunResult], out: Path) -> None:
    """``<out>/mobile.json`` (every run's metrics, targets and base velocity and acceleration use) and
    ``<out>/mobile.md``."""
    summary = [
        r.to_json()
        | {
            "targets": targets(r),
            "per_handle_pos_err_mm": per_handle(r),
            "base_velocity_use": base_checks(r),
            "base_acceleration_use": base_accel_checks(r),
        }
        for r in runs
    ]
    (out / "mobile.json").write_text(json.dumps({"runs": summary}, indent=1) + "\n")
    lines = [
        "# Mobile bases: the long payload paths",
        "",
        (__doc__ or "").split("\n\n", 2)[2].strip(),
        "",
        *table(runs),
    ]
    (out / "mobile.md").write_text("\n".join(lines) + "\n")


if __name__ == "__main__":
    sys.exit(main())
