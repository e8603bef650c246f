"""Reproduce the paper's experiments: every cell x trajectory x scenario for each regularization, replayed
offline into logs, then the report over all of them.

    python -m analysis.reproduce --out out/reproduce [--regularizations rest,previous] [--jobs 2]

Default plan: the paper's runs with each cell's default formulation, then the ablation: the other
regularizations, and scenario C with theta_m = 0 (any gain kept). Formulations that can only differ from another
in scenario C (``anchor`` equals ``rest`` for A and B; a theta_m override changes nothing without the step) run C
only and show the other formulation's A and B runs, marked as reused. Beyond the paper (``--paper-only`` leaves
it out): scenario D, the default formulation's A, B, C and D again with the acceleration- and jerk-limiter
(formulation ``..., limited``), and pink with its ManipulabilityTask (``analysis/pink_peer.py``, scenario
``pink``). Every formulation runs on the paper's three trajectories and on ``teleop_heldout`` (D's held-out
check).

Writes ``<out>/logs/<cell>_<trajectory>_<scenario>_<regularization>.mcap``, ``<out>/report.md``,
``<out>/report.json`` and ``<out>/plots/``. Each worker replays a run and measures its log right away (the
same ``analyze_path`` that ``teleop-report`` uses), so the logs are read once, in parallel.
"""

from __future__ import annotations

import argparse
import multiprocessing
import sys
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass, replace
from pathlib import Path

from schemas.cell import CellFileError, load_cell_file
from schemas.options import REGULARIZATIONS, RUN_SCENARIOS
from schemas.ranges import Workers
from services.runtime.argtypes import ranged

from . import landscape, markdown, paper_values, selection
from .report import analyze_path, write_outputs
from .selection import Selection

# The brief's default ablation; any formulation the planner knows can be asked for.
DEFAULT_REGULARIZATIONS = ("rest", "previous", "anchor")
# Relative cost of a run, for starting the longest first so two workers finish together.
FRAMES = {"circle": 4484, "square": 5401, "teleop": 12900, "teleop_heldout": 12844}
# ... and per scenario, relative to A's (pink's ManipulabilityTask is computed in Python: ~100x a frame of ours)
SCENARIO_COST = {"C": 2, "D": 3, "pink": 100}
TRAJECTORIES = (*paper_values.TRAJECTORIES, "teleop_heldout")
EXTENSION_SCENARIOS = ("D", "pink")
ARMS = {"ur5_trio": 3, "yumi_pair": 4}


@dataclass(frozen=True)
class Formulation:
    regularization: str
    theta_m: float | None = None  # None: the cell's (the paper's)
    scenarios: tuple[str, ...] = paper_values.SCENARIOS
    ab_from: str | None = None  # regularization whose A and B runs are this one's too (identical by construction)
    limited: bool = False  # commands through the acceleration- and jerk-limiter


# Which formulation's A and B runs stand for another's.
SAME_AB = {"anchor": "rest"}
THETA_ABLATION = 0.0


def default_plan(regs: list[str], extensions: bool = True) -> list[Formulation]:
    plan = []
    for r in regs:
        base = SAME_AB.get(r)
        plan.append(Formulation(r, scenarios=("C",), ab_from=base) if base in regs else Formulation(r))
    for r in regs:
        if r != "rest":  # with rest, Newton undoes any step: C equals B whatever theta_m
            plan.append(Formulation(r, THETA_ABLATION, ("C",), SAME_AB.get(r, r)))
    if extensions:
        plan.append(Formulation(regs[0], scenarios=EXTENSION_SCENARIOS))
        plan.append(Formulation(regs[0], scenarios=("A", "B", "C", "D"), limited=True))
    return plan


@dataclass(frozen=True)
class Job:
    cell: str
    trajectory: str
    scenario: str
    regularization: str
    theta_m: float | None = None
    limited: bool = False

    @property
    def name(self) -> str:
        theta = "" if self.theta_m is None else f"_theta{self.theta_m:g}"
        limited = "_limited" if self.limited else ""
        return f"{self.cell}_{self.trajectory}_{self.scenario}_{self.regularization}{theta}{limited}"

    @property
    def cost(self) -> int:
        return FRAMES.get(self.trajectory, 5000) * ARMS.get(self.cell, 3) * SCENARIO_COST.get(self.scenario, 1)


def run_job(job: Job, log: Path, reuse: bool = False):
    """In a worker: replay (unless ``reuse`` and the log is there), then measure the log. Returns (run, replay
    seconds, measuring seconds)."""
    from services.planner.replay import replay  # the planner's import cost is paid in the worker only

    t0 = time.perf_counter()
    if reuse and log.is_file():
        run = analyze_path(log)
        return run, 0.0, time.perf_counter() - t0
    peer = None
    if job.scenario == "pink":
        from .omni_peer import pink_planner  # the ManipulabilityTask peer on a fixed cell, OmniwheelTask's on a mobile

        peer = pink_planner
    replay(
        job.trajectory,
        job.cell,
        job.scenario,
        log,
        job.regularization,
        progress=False,
        theta_m=job.theta_m,
        limit_commands=job.limited,
        planner_factory=peer,
        force=True,  # the logs are this reproduction's own work files, remade on every run
    )
    t1 = time.perf_counter()
    run = analyze_path(log)
    return run, t1 - t0, time.perf_counter() - t1


def _describe(f: Formulation) -> str:
    theta = "" if f.theta_m is None else f" theta_m={f.theta_m:g}"
    reuse = f" (A, B from {f.ab_from})" if f.ab_from and f.scenarios == ("C",) else ""
    limited = ", limited" if f.limited else ""
    return f"{f.regularization}{theta}{limited} {','.join(f.scenarios)}{reuse}"


def reused_runs(plan: list[Formulation], results: dict) -> list:
    """A and B runs standing for formulations that ran C only: the same logs, relabelled, with a note."""
    out = []
    for f in plan:
        if not f.ab_from or "A" in f.scenarios:
            continue
        for job, run in results.items():
            if (
                job.regularization == f.ab_from
                and job.theta_m is None
                and not job.limited
                and job.scenario in ("A", "B")
            ):
                note = (
                    f"scenario {job.scenario} of formulation {f.regularization}"
                    f"{'' if f.theta_m is None else f', theta_m={f.theta_m:g}'} is identical by construction "
                    f"to {f.ab_from}'s: this is that run's log"
                )
                out.append(
                    replace(
                        run,
                        regularization=f.regularization,
                        theta_m=run.theta_m if f.theta_m is None else f.theta_m,
                        notes=run.notes + [note],
                    )
                )
    return out


def append_landscape(md: Path, plots: Path, cells: list[str]) -> None:
    """The measurement behind the C-vs-B results: m along the free rotation at home, per arm."""
    from kinematics.cell_model import CellModel

    results = [landscape.sweep(CellModel.load(c)) for c in cells]
    landscape.plot(results, plots / "landscape.png")
    lines = [
        "",
        "## Why the manipulability step acts or not: m along the free rotation",
        "",
        "Each arm's fully constrained IK at the home payload pose with its handle target turned about the bar "
        "by φ (`analysis/landscape.py`). One step of Δt gains about |dm/dφ|·Δt; the paper keeps it "
        "only if that exceeds θ_m.",
        "",
        "| cell | arm | m at φ=0 | best m within the bound (φ) | gain of one step at φ=0 | "
        "largest gain of one step within the bound | θ_m |",
        "|---|---|---|---|---|---|---|",
    ]
    for r in results:
        for a in r["arms"]:
            lines.append(
                f"| {r['cell']} | {a['arm']} | {a['m_nominal']:.4f} | {a['m_best_within_bound']:.4f} "
                f"({a['phi_best_deg']:+.0f}°) | {a['step_gain_at_nominal']:.1e} | "
                f"{a['step_gain_max_within_bound']:.1e} | {r['theta_m']:g} |"
            )
    lines += ["", f"![m along the free rotation]({(plots / 'landscape.png').relative_to(md.parent)})", ""]
    with md.open("a") as f:
        f.write("\n".join(lines))


def default_regularizations(cells: list[str]) -> list[str]:
    """Both formulations, the cells' configured default first (the main tables show the default)."""
    defaults = [load_cell_file(c).ik.regularization for c in cells]
    return list(dict.fromkeys(defaults + list(DEFAULT_REGULARIZATIONS)))


def _csv(choices: tuple[str, ...]):
    def parse(text: str) -> list[str]:
        items = [s.strip() for s in text.split(",") if s.strip()]
        bad = [s for s in items if s not in choices]
        if bad or not items:
            raise argparse.ArgumentTypeError(f"{text!r}: choose from {', '.join(choices)} (comma-separated)")
        return list(dict.fromkeys(items))

    return parse


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m analysis.reproduce", description=__doc__.split("\n\n")[0])
    parser.add_argument("--out", type=Path, required=True, help="output directory")
    parser.add_argument(
        "--regularizations",
        type=_csv(REGULARIZATIONS),
        help=f"comma-separated, of {', '.join(REGULARIZATIONS)} (default: "
        f"{','.join(DEFAULT_REGULARIZATIONS)}, the cells' default first)",
    )
    parser.add_argument("--jobs", type=ranged(Workers), default=2, help="worker processes (default 2)")
    parser.add_argument("--cells", type=_csv(paper_values.CELLS), default=list(paper_values.CELLS))
    parser.add_argument("--trajectories", type=_csv(TRAJECTORIES), default=list(TRAJECTORIES))
    parser.add_argument("--scenarios", type=_csv(RUN_SCENARIOS), default=list(RUN_SCENARIOS))
    parser.add_argument(
        "--paper-only",
        action="store_true",
        help="only the paper's formulations (no D, no limiter, no pink)",
    )
    parser.add_argument(
        "--reuse-logs",
        action="store_true",
        help="measure the logs already in <out>/logs instead of replaying them again (a report after a code "
        "change to the report only)",
    )
    args = parser.parse_args(argv)
    if args.jobs < 1:
        parser.error("--jobs must be at least 1")
    try:
        regs = args.regularizations or default_regularizations(args.cells)
    except CellFileError as e:
        print(f"reproduce: error: {e}", file=sys.stderr)
        return 2

    if args.regularizations is None:
        plan = default_plan(regs, extensions=not args.paper_only)
    else:
        plan = [Formulation(r) for r in regs]
    jobs = [
        Job(c, t, s, f.regularization, f.theta_m, f.limited)
        for f in plan
        for c in args.cells
        for t in args.trajectories
        for s in args.scenarios
        if s in f.scenarios
    ]
    logs_dir = args.out / "logs"
    logs_dir.mkdir(parents=True, exist_ok=True)
    print(
        f"reproduce: {len(jobs)} runs ({len(args.cells)} cells x {len(args.trajectories)} trajectories x "
        f"{len(args.scenarios)} scenarios; formulations: "
        f"{'; '.join(_describe(f) for f in plan)}) on {args.jobs} worker(s)",
        flush=True,
    )
    t_start = time.perf_counter()
    results, failures = {}, []
    # spawn, not fork: each worker builds its own Pinocchio models instead of inheriting half-initialised state
    with ProcessPoolExecutor(max_workers=args.jobs, mp_context=multiprocessing.get_context("spawn")) as pool:
        futures = {
            pool.submit(run_job, j, logs_dir / f"{j.name}.mcap", args.reuse_logs): j
            for j in sorted(jobs, key=lambda j: -j.cost)
        }
        for i, fut in enumerate(as_completed(futures), 1):
            job = futures[fut]
            try:
                run, replay_s, measure_s = fut.result()
            except Exception as e:  # one failed run must not hide the others' results
                failures.append((job, e))
                print(f"[{i:2d}/{len(jobs)}] {job.name}: FAILED: {type(e).__name__}: {e}", flush=True)
                continue
            results[job] = run
            print(
                f"[{i:2d}/{len(jobs)}] {job.name}: {run.frames} frames, replay {replay_s:.1f} s, "
                f"measured in {measure_s:.1f} s; mean m {run.metrics['manipulability']['mean']:.4g}, "
                f"pos. error {run.metrics['pos_err_mm']['mean']:.3g} mm",
                flush=True,
            )
    runs = [results[j] for j in jobs if j in results]  # in the canonical order, not completion order
    runs += reused_runs(plan, results)
    if runs:
        md = args.out / "report.md"
        write_outputs(runs, md, args.out / "report.json", args.out / "plots")
        append_landscape(md, args.out / "plots", args.cells)
        sel = Selection(runs)
        print("\nClaims check (main tables: each cell's default regularization):")
        print("\n".join(markdown.claims_table(sel, runs, None)))
        shown = {sel.main_formulation(c, t) for c in args.cells for t in args.trajectories}
        for form in selection.formulations(runs):
            if form not in shown:
                print(f"\nClaims check, {form} (ablation):")
                print("\n".join(markdown.claims_table(sel, runs, form)))
        print(f"\nreproduce: report in {md}, {args.out / 'report.json'}, {args.out / 'plots'}")
    print(
        f"reproduce: {len(results)} of {len(jobs)} runs in {time.perf_counter() - t_start:.0f} s"
        + (f"; {len(failures)} failed" if failures else "")
    )
    return 1 if failures else 0


if __name__ == "__main__":
    sys.exit(main())
