"""``teleop-report``: measure logs and write the paper's tables beside ours, the claims check, the
regularization ablation, frame times and the figures.

    teleop-report LOG.mcap... --md OUT.md --json OUT.json [--plots DIR]
"""

from __future__ import annotations

import argparse
import json
import math
import re
import sys
import time
from collections.abc import Callable
from functools import partial
from pathlib import Path

from tqdm import tqdm

from services.runtime.mcap_log import LogReadError

from . import claims, d_report, markdown, paper_values, selection
from .run_streamed import analyze_streamed
from .runs import RunAnalysisError, RunResult
from .segments import runs_of
from .selection import Selection

PROG = "teleop-report"


class ReportError(Exception):
    """Input the report cannot use; main() prints it as one line and exits 2."""


def analyze_path(path: str | Path) -> RunResult:
    """Read and measure one log (with its later segments, if the recorder restarted); every failure becomes a
    ReportError naming the file."""
    try:
        # streamed: the messages become frames and the frames statistics as they are read, none is kept
        run, data, notes = analyze_streamed(path)
        run.notes.extend(notes)
    except (LogReadError, RunAnalysisError) as e:
        raise ReportError(str(e)) from None
    except OSError as e:
        raise ReportError(f"{path}: cannot read: {e.strerror or e}") from None
    except Exception as e:  # anything else in a damaged log must still end as one line naming the file
        first = (str(e).splitlines() or [""])[0]
        raise ReportError(f"{path}: cannot measure this log: {type(e).__name__}: {first}") from None
    if data.truncated:
        note = f"log is cut short: {data.truncation_reason}; measured what it holds"
        run.notes.append(note)
        print(f"{PROG}: warning: {path}: {note}", file=sys.stderr)
    if data.decode_errors:
        run.notes.append(f"{data.decode_errors} message(s) did not decode and were skipped")
    return run


def load_runs(paths: list[str], progress: bool = True) -> list[RunResult]:
    paths = [str(p) for p in runs_of(paths)]
    runs = []
    interactive = sys.stderr.isatty()
    bar = tqdm(
        paths,
        desc="reading logs",
        unit="log",
        file=sys.stderr,
        disable=not (progress and interactive),
        dynamic_ncols=True,
    )
    for i, p in enumerate(bar):
        t0 = time.perf_counter()
        runs.append(analyze_path(p))
        if progress and not interactive:
            # a line per log where a redrawn bar would leave control characters in the output
            print(
                f"{PROG}: [{i + 1}/{len(paths)}] {p}: {runs[-1].frames} frames, {time.perf_counter() - t0:.1f} s",
                file=sys.stderr,
            )
    return runs


def plot_plan(runs: list[RunResult], out_dir: Path) -> list[tuple[tuple[str, str, str, str], Path, Callable]]:
    """Every figure the runs give, as (link key, file, draw): B against C (D and pink beside them) where both ran,
    A's error and m(q). Runs that give none of these (a lone B, C, D or pink log) get their own m(q) figure, so
    --plots never writes nothing."""
    from . import plots  # matplotlib: a third of the report's start-up, for --plots only

    sel = Selection(runs)
    plan: list[tuple[tuple[str, str, str, str], Path, Callable]] = []
    lone: list[tuple[tuple[str, str, str, str], Path, Callable]] = []
    for cell in selection.cells(runs):
        for traj in selection.trajectories(runs):
            for reg in selection.formulations(runs):
                a, b, c, d, pink = (sel.get(cell, traj, s, reg) for s in ("A", "B", "C", "D", "pink"))
                stem = f"{cell}_{traj}_" + re.sub(r"[^A-Za-z0-9.]+", "_", reg).strip("_")
                if b and c:
                    draw = partial(plots.manipulability_b_vs_c, b, c, others=(d, pink))
                    plan.append((("bc", cell, traj, reg), out_dir / f"m_BC_{stem}.png", draw))
                for kind, run in (("b", b), ("c", c), ("d", d), ("pink", pink)):
                    if run and not (b and c):
                        draw = partial(plots.manipulability_one, run)
                        lone.append(((kind, cell, traj, reg), out_dir / f"m_{kind.upper()}_{stem}.png", draw))
                if a:
                    draw = partial(plots.scenario_a_error_and_m, a)
                    plan.append((("a", cell, traj, reg), out_dir / f"A_err_m_{stem}.png", draw))
    return plan or lone


def make_plots(runs: list[RunResult], out_dir: Path, force: bool = True) -> markdown.PlotLinks:
    plan = plot_plan(runs, out_dir)
    if not plan:
        raise ReportError(f"--plots {out_dir}: these logs give no figure (no run was measured)")
    existing = [p for _, p, _ in plan if p.exists()]
    if existing and not force:
        raise ReportError(
            f"--plots {out_dir}: {len(existing)} figure(s) exist ({existing[0].name}...); give --force to replace them"
        )
    return {key: draw(path) for key, path, draw in plan}


def _finite(x):
    """JSON has no NaN: a metric without samples (a run shorter than the derivative's order) becomes null."""
    if isinstance(x, float) and not math.isfinite(x):
        return None
    if isinstance(x, dict):
        return {k: _finite(v) for k, v in x.items()}
    if isinstance(x, list):
        return [_finite(v) for v in x]
    return x


def report_json(runs: list[RunResult]) -> dict:
    sel = Selection(runs)
    claim_rows = []
    for cell in selection.cells(runs):
        for traj in selection.trajectories(runs):
            for reg in selection.formulations(runs):
                by_sc = {s: sel.get(cell, traj, s, reg) for s in "ABCD"}
                if any(by_sc[s] for s in "ABC"):
                    claim_rows.append(
                        {
                            "cell": cell,
                            "trajectory": traj,
                            "formulation": reg,
                            "main": reg == sel.main_formulation(cell, traj),
                            **{k: v.to_json() for k, v in claims.check(by_sc).items()},
                        }
                    )
    units = {k: u for k, (u, _) in paper_values.UNITS.items()} | {"jerk": "rad/s^3", "frame_time_ms": "ms"}
    out = {"runs": [r.to_json() for r in runs], "claims": claim_rows, "units": units}
    targets = d_report.targets(sel, runs)
    if targets:
        out["d_targets"] = targets
        out["limiter"] = d_report.limiter_rows(sel, runs)
    return _finite(out)


def write_outputs(
    runs: list[RunResult], md: Path | None, json_path: Path | None, plots_dir: Path | None, force: bool = True
) -> None:
    links = make_plots(runs, plots_dir, force) if plots_dir else {}
    if json_path:
        json_path.parent.mkdir(parents=True, exist_ok=True)
        json_path.write_text(json.dumps(report_json(runs), indent=1) + "\n")
    if md:
        md.parent.mkdir(parents=True, exist_ok=True)
        md.write_text(markdown.render(runs, links, md.parent.resolve()))


class _Parser(argparse.ArgumentParser):
    def error(self, message: str):  # one line, not the usage block
        self.exit(2, f"{self.prog}: error: {message} (see --help)\n")


def main(argv: list[str] | None = None) -> int:
    parser = _Parser(
        prog=PROG,
        description="Measure planner logs (position error from FK of the commanded q, "
        "joint velocity/acceleration/jerk, m(q), frame times) and write the "
        "paper's tables beside ours.",
    )
    parser.add_argument("logs", nargs="+", metavar="LOG.mcap", help="logs written by teleop-replay or the recorder")
    parser.add_argument("--md", type=Path, help="markdown report to write")
    parser.add_argument("--json", type=Path, help="JSON summary to write")
    parser.add_argument("--plots", type=Path, metavar="DIR", help="directory for the PNG figures")
    parser.add_argument("--force", action="store_true", help="replace --md, --json and figures that exist")
    parser.add_argument("--no-progress", action="store_true", help="no progress output")
    args = parser.parse_args(argv)
    if not (args.md or args.json or args.plots):
        parser.error("nothing to write: give --md, --json and/or --plots")
    for out in (args.md, args.json):
        if out is not None and out.is_dir():
            parser.error(f"{out} is a directory; --md and --json take file names")
        if out is not None and out.exists() and not args.force:
            parser.error(f"{out} exists; give --force to replace it")
    if args.plots is not None and args.plots.exists() and not args.plots.is_dir():
        parser.error(f"--plots {args.plots} exists and is not a directory")
    try:
        runs = load_runs(args.logs, progress=not args.no_progress)
        write_outputs(runs, args.md, args.json, args.plots, args.force)
    except ReportError as e:
        print(f"{PROG}: error: {e}", file=sys.stderr)
        return 2
    except OSError as e:
        print(f"{PROG}: error: cannot write {e.filename}: {e.strerror}", file=sys.stderr)
        return 2
    written = ", ".join(str(p) for p in (args.md, args.json, args.plots) if p)
    print(f"{PROG}: {len(runs)} log(s) -> {written}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
