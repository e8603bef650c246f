"""``python -m bench.report_scale``: ``teleop-report``'s time and peak memory on generated session logs of two
lengths (``bench/long_log.py``: the teleop trajectory back and forth with joint states at 250 Hz), by default
6 min and the real hour.

Each log is generated, reported by its own process (``python -m analysis.report LOG --json --md``), timed by the
wall clock and by the process's CPU time, measured by its peak resident set (its VmHWM), and deleted; the figures
are those of the median of ``rounds`` runs per length, with a progress line per step. The hour's figures are the
60-min log's own; with a longer length below an hour (``--minutes 3 12``, a quick look) they are extrapolated
from it (and say so): the time along the line through both lengths, the peak RSS as the longer log's plus all the
report's caps allow. CPU time per logged minute at both lengths says whether the time grows linearly (on a shared
machine the wall clock carries the other work's load as much as the report's).
Targets (issue 10): the 1-hour report <= 60 s and <= 1 GB peak RSS, its time linear in the log's length (the
longer log's CPU time per minute within ``LINEAR_BOUND`` times the shorter's) and its memory bounded by the
cell, not the log: the longer log's peak RSS within ``RSS_BOUND`` times the shorter's (the report keeps at most a
fixed number of samples per metric and of frames for the plots, analysis/quantiles.py and
analysis/run_accumulator.py). Writes the ``report_scale`` key of bench.json.
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from .long_log import write_long_log
from .output import write_merged

MINUTES = (6.0, 60.0)  # the real hour and a tenth of it for the line (about 2 minutes of make bench)
RSS_BOUND = 1.1
LINEAR_BOUND = 1.2  # start-up makes the shorter log's time per minute the larger: a report slowing down with
# the log's length (a structure growing with it) shows as the longer's above it
TARGETS = {
    "hour_s": 60.0,
    "hour_peak_rss_mb": 1024.0,
    "rss_long_over_short": RSS_BOUND,
    "cpu_per_min_long_over_short": LINEAR_BOUND,
}
PROGRESS_EVERY_MIN = 10  # the generator's progress lines, in logged minutes


# The report's main, then its own peak RSS: VmHWM of the process's memory after exec. (wait4's ru_maxrss would
# carry the parent's RSS at the fork, which Linux records into the child's maximum at exec.)
_CHILD = (
    "import sys\n"
    "from analysis.report import main\n"
    "rc = main(sys.argv[1:])\n"
    "hwm = [line.split()[1] for line in open('/proc/self/status') if line.startswith('VmHWM:')]\n"
    "print('VmHWM_kB', hwm[0] if hwm else -1, file=sys.stderr)\n"
    "import os\n"
    "t = os.times()\n"
    "print('cpu_s', t.user + t.system, file=sys.stderr)\n"
    "sys.exit(rc)\n"
)


def _extrapolate(long_s: float, long_min: float, fixed_s: float, per_min: float) -> float:
    """An hour's time from the line through two lengths; where the line does not rise, the longer log's time in
    proportion to its length. Never below what the longer log took."""
    line = fixed_s + 60.0 * per_min if per_min > 0 else long_s * 60.0 / long_min
    return max(line, long_s)


def _report(log: Path, tmp: Path) -> tuple[float, float, float]:
    """(wall seconds, peak RSS in MB, CPU seconds) of one teleop-report process. CPU time is what to compare
    across runs on a shared machine: the wall clock carries the other work's load."""
    args = [str(log), "--json", str(tmp / "r.json"), "--md", str(tmp / "r.md"), "--force"]
    t0 = time.perf_counter()
    proc = subprocess.run([sys.executable, "-c", _CHILD, *args], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    wall = time.perf_counter() - t0
    err = proc.stderr.decode(errors="replace").strip().splitlines()
    if proc.returncode != 0:
        raise RuntimeError(f"teleop-report exited {proc.returncode}: {err[-1:]}")
    hwm = [float(line.split()[1]) for line in err if line.startswith("VmHWM_kB")]
    cpu = [float(line.split()[1]) for line in err if line.startswith("cpu_s")]
    return wall, (hwm[-1] / 1024.0 if hwm else float("nan")), (cpu[-1] if cpu else float("nan"))


def _cap_room_mb() -> float:
    """What the report's accumulators hold at most on the bench's cell, whatever the log's length [MB]."""
    from analysis.run_accumulator import RunAccumulator
    from kinematics.cell_model import CellModel

    return RunAccumulator(CellModel.load("ur5_trio"), "").max_kept_bytes() / 2**20


def run(minutes: tuple[float, ...] = MINUTES, rounds: int = 1, log=print) -> dict:
    out: dict[str, dict] = {}
    load_before = os.getloadavg()
    with tempfile.TemporaryDirectory(prefix="bench_report_") as tmp_name:
        tmp = Path(tmp_name)
        for m in minutes:
            path = tmp / f"long_{m:g}min.mcap"
            log(f"report_scale: generating a {m:g} min log")
            cpu0 = time.process_time()
            made = write_long_log(path, m, log=log, progress_every_min=PROGRESS_EVERY_MIN)
            gen_cpu = time.process_time() - cpu0  # the first length's includes the one teleop replay
            log(
                f"report_scale: {made['messages'] / 1e6:.2f} M messages, {made['bytes'] / 1e6:.0f} MB in "
                f"{made['write_s']:.0f} s ({gen_cpu:.0f} s CPU); reporting it ({rounds} run(s), load "
                f"{os.getloadavg()[0]:.1f})"
            )
            runs = [_report(path, tmp) for _ in range(rounds)]
            wall = statistics.median(w for w, _, _ in runs)
            rss = statistics.median(r for _, r, _ in runs)
            cpu = statistics.median(c for _, _, c in runs)
            out[f"{m:g}min"] = {
                "minutes": m,
                "messages": made["messages"],
                "bytes": made["bytes"],
                "generate_s": made["write_s"],
                "generate_cpu_s": gen_cpu,
                "report_s": wall,
                "report_s_per_min": wall / m,
                "report_cpu_s": cpu,
                "report_cpu_s_per_min": cpu / m,
                "peak_rss_mb": rss,
                "report_s_rounds": [w for w, _, _ in runs],
            }
            path.unlink()
            log(
                f"report of a {m:g} min log ({made['messages'] / 1e6:.2f} M messages, {made['bytes'] / 1e6:.0f} MB): "
                f"{wall:.1f} s ({cpu:.1f} s CPU, {cpu / m:.2f} s a minute), peak RSS {rss:.0f} MB, "
                f"load {os.getloadavg()[0]:.1f}"
            )
    short, long_ = (out[f"{m:g}min"] for m in (min(minutes), max(minutes)))
    # linear model through the two lengths: fixed start-up cost plus a cost per minute
    per_min = (long_["report_s"] - short["report_s"]) / (long_["minutes"] - short["minutes"])
    fixed = short["report_s"] - per_min * short["minutes"]
    rss_per_min = (long_["peak_rss_mb"] - short["peak_rss_mb"]) / (long_["minutes"] - short["minutes"])
    rss_ratio = long_["peak_rss_mb"] / short["peak_rss_mb"]
    linear_ratio = long_["report_cpu_s_per_min"] / short["report_cpu_s_per_min"]
    measured_hour = max(minutes) >= 60.0
    # a time that did not grow between the lengths (the load changed between them) says nothing about the hour:
    # then the longer log's time scaled in proportion, never less than it (a negative slope met the target before)
    hour_s = long_["report_s"] if measured_hour else _extrapolate(long_["report_s"], long_["minutes"], fixed, per_min)
    # CPU time, along the same line: on a shared machine the wall clock is the other work's load as much as ours
    cpu_per_min = (long_["report_cpu_s"] - short["report_cpu_s"]) / (long_["minutes"] - short["minutes"])
    cpu_fixed = short["report_cpu_s"] - cpu_per_min * short["minutes"]
    hour_cpu = (
        long_["report_cpu_s"]
        if measured_hour
        else _extrapolate(long_["report_cpu_s"], long_["minutes"], cpu_fixed, cpu_per_min)
    )
    # the report's memory does not grow with the log past its caps: the hour's peak is at most the longer log's
    # plus everything the caps allow (an upper bound: what the longer log already holds is counted twice)
    cap_room = _cap_room_mb()
    hour_rss = long_["peak_rss_mb"] if measured_hour else long_["peak_rss_mb"] + cap_room
    return {
        "config": {"minutes": list(minutes), "rounds": rounds, "cell": "ur5_trio", "joint_state_hz": 250.0},
        "load_avg_before": list(load_before),
        "load_avg_after": list(os.getloadavg()),
        "logs": out,
        "fit": {
            "fixed_s": fixed,
            "s_per_min": per_min,
            "cpu_fixed_s": cpu_fixed,
            "cpu_s_per_min": cpu_per_min,
            "rss_mb_per_min": rss_per_min,
        },
        "cap_room_mb": cap_room,
        "rss_long_over_short": rss_ratio,
        "cpu_per_min_long_over_short": linear_ratio,
        "hour": {"report_s": hour_s, "report_cpu_s": hour_cpu, "peak_rss_mb": hour_rss, "measured": measured_hour},
        "targets": TARGETS,
        "meets_targets": {
            "hour_s": bool(hour_s <= TARGETS["hour_s"]),
            "hour_peak_rss_mb": bool(hour_rss <= TARGETS["hour_peak_rss_mb"]),
            "rss_bounded": bool(rss_ratio <= RSS_BOUND),
            "linear": bool(linear_ratio <= LINEAR_BOUND),
        },
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m bench.report_scale", description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=Path("out/bench/bench.json"))
    ap.add_argument("--minutes", type=float, nargs=2, default=list(MINUTES), metavar=("SHORT", "LONG"))
    ap.add_argument("--rounds", type=int, default=1)
    args = ap.parse_args(argv)
    if not all(0.5 <= m <= 240 for m in args.minutes) or args.minutes[0] >= args.minutes[1]:
        ap.error("--minutes: two lengths in [0.5, 240], the shorter first")
    if not 1 <= args.rounds <= 5:
        ap.error("--rounds must be in [1, 5]")
    r = run(tuple(args.minutes), args.rounds, log=lambda s: print(s, flush=True))
    write_merged(args.out, {"report_scale": r})
    h = r["hour"]
    print(
        f"report: {r['fit']['s_per_min']:.2f} s a logged minute + {r['fit']['fixed_s']:.1f} s; one hour "
        f"{'measured' if h['measured'] else 'extrapolated'}: {h['report_s']:.0f} s ({h['report_cpu_s']:.0f} s CPU), "
        f"{h['peak_rss_mb']:.0f} MB peak; "
        f"peak RSS {r['rss_long_over_short']:.2f}x and CPU a minute {r['cpu_per_min_long_over_short']:.2f}x "
        f"from {args.minutes[0]:g} to {args.minutes[1]:g} min; "
        f"meets targets: {r['meets_targets']}; wrote {args.out}"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
