"""``python -m bench.replay_speed``: how fast ``teleop-replay`` runs, per cell and scenario, against real time.

Each run replays the bundled ``teleop`` trajectory (12900 frames at 144 Hz) into a real log with the Foxglove
channels, as ``make reproduce`` does. Figures per run: frames a second over the frame loop (``loop_frames_per_s``:
planner, messages, log, until the last frame is in the log; the target), over the whole call (``frames_per_s``:
with the planner's settling, the Foxglove scene and the file's close), the real-time factor (loop rate / 144 Hz),
the planner steps' share of the loop and the log writer's (a process of its own beside the loop,
services/planner/replay_writer.py: whichever share is near 1 bounds the rate). Rounds alternate over the runs;
each run's figures are those of its median round. Writes the ``replay_speed`` key of bench.json (other keys are
kept).
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import tempfile
from pathlib import Path

from schemas.options import SCENARIOS
from schemas.ranges import Rounds
from services.planner.replay import replay
from services.runtime.argtypes import ranged

from .output import write_merged

CELLS = ("ur5_trio", "yumi_pair")
RATE_HZ = 144.0
TARGET_REAL_TIME = 20.0  # issue 10: >= 20x real time, i.e. >= 2880 frames/s at 144 Hz
TRAJECTORY = "teleop"


def _one(cell: str, scenario: str, limited: bool, out: Path) -> dict:
    s = replay(TRAJECTORY, cell, scenario, out, progress=False, force=True, limit_commands=limited)
    out.unlink(missing_ok=True)
    return {
        "frames": s["frames"],
        "loop_frames_per_s": s["loop_frames_per_s"],
        "frames_per_s": s["frames_per_s"],
        "real_time_factor": s["loop_frames_per_s"] / RATE_HZ,
        "planner_share": s["planner_s"] / s["loop_s"],
        # the writer process's busy time over the loop's wall time: whichever share is near 1 bounds the rate
        "writer_share": s["writer_s"] / s["loop_s"],
        "wall_s": s["wall_s"],
        "messages": s["messages"],
    }


def run(cells: list[str], scenarios: list[str], rounds: int = 1, log=print) -> dict:
    runs = [(c, sc, False) for c in cells for sc in scenarios]
    runs += [(c, "D", True) for c in cells if "D" in scenarios]  # the live default: D with the limiter
    by_run: dict[tuple[str, str, bool], list[dict]] = {r: [] for r in runs}
    load_before = os.getloadavg()
    with tempfile.TemporaryDirectory(prefix="bench_replay_") as tmp:
        for k in range(rounds):
            for cell, sc, limited in runs:
                r = _one(cell, sc, limited, Path(tmp) / "run.mcap")
                by_run[(cell, sc, limited)].append(r)
                log(
                    f"replay {cell} {sc}{' limited' if limited else ''} [{k + 1}/{rounds}]: "
                    f"{r['loop_frames_per_s']:.0f} frames/s in the loop ({r['real_time_factor']:.1f}x real time, "
                    f"planner {r['planner_share']:.0%}, writer {r['writer_share']:.0%}), "
                    f"{r['frames_per_s']:.0f} over the call"
                )
    results: dict[str, dict] = {}
    for (cell, sc, limited), rs in by_run.items():
        ranked = sorted(rs, key=lambda r: r["loop_frames_per_s"])
        chosen = dict(ranked[(len(ranked) - 1) // 2])
        chosen["loop_frames_per_s_rounds"] = [r["loop_frames_per_s"] for r in rs]
        results.setdefault(cell, {})[sc + ("_limited" if limited else "")] = chosen
    worst = min(r["real_time_factor"] for per in results.values() for r in per.values())
    return {
        "config": {"trajectory": TRAJECTORY, "rate_hz": RATE_HZ, "rounds": rounds, "foxglove": True},
        "load_avg_before": list(load_before),
        "load_avg_after": list(os.getloadavg()),
        "runs": results,
        "target_real_time_factor": TARGET_REAL_TIME,
        "min_real_time_factor": worst,
        "meets_target": bool(worst >= TARGET_REAL_TIME),
        # the median over every run: on a shared machine the median says more than the worst run
        "median_real_time_factor": statistics.median(
            r["real_time_factor"] for per in results.values() for r in per.values()
        ),
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m bench.replay_speed", description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=Path("out/bench/bench.json"))
    ap.add_argument("--cells", nargs="+", default=list(CELLS), metavar="CELL")
    ap.add_argument("--scenarios", nargs="+", default=list(SCENARIOS), choices=SCENARIOS, metavar="S")
    ap.add_argument("--rounds", type=ranged(Rounds), default=1)
    args = ap.parse_args(argv)
    results = run(args.cells, args.scenarios, args.rounds)
    write_merged(args.out, {"replay_speed": results})
    print(
        f"replay: min {results['min_real_time_factor']:.1f}x, median {results['median_real_time_factor']:.1f}x "
        f"real time (target {TARGET_REAL_TIME:g}x); wrote {args.out}"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
