"""What each process of the latency bench's pipeline spends per packet: CPU time, time spent runnable but waiting
for a core, and wake-ups, from the kernel's per-thread counters (Linux ``/proc/<pid>/task/<tid>/schedstat``:
nanoseconds on a CPU and waiting on a run queue; ``status``: voluntary context switches, one per time a thread
blocked and was woken again).

CPU time per packet is the load-robust figure (wall-clock latency on a shared 2-core machine mostly says what else
ran); the run-queue wait says who waited for a core, and the wake-ups how many times a process was scheduled for
the work. Each phase's counters are read just before the sender's first packet and just after its last, and an
idle window of the same pipeline before the phases (the simulator stepping, its states recorded) gives each
process's rate without packets, which ``*_over_idle`` subtracts.

Threads that end between two reads take their counts with them; the services' threads live as long as they do.
Where ``/proc`` has no schedstat (not Linux, or a kernel without it) every figure is None.
"""

from __future__ import annotations

import os
import time
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

PROC = Path("/proc")


@dataclass(frozen=True)
class Counters:
    """One process's totals over its live threads at one moment."""

    cpu_ns: int
    wait_ns: int
    wakeups: int

    def __sub__(self, other: Counters) -> Counters:
        return Counters(self.cpu_ns - other.cpu_ns, self.wait_ns - other.wait_ns, self.wakeups - other.wakeups)


def read_counters(pid: int) -> Counters | None:
    """``pid``'s counters summed over its threads; None if it is gone or the kernel does not say."""
    cpu = wait = wakeups = 0
    try:
        tasks = list((PROC / str(pid) / "task").iterdir())
    except OSError:
        return None
    seen = 0
    for task in tasks:
        try:
            run_ns, queue_ns, _ = (task / "schedstat").read_text().split()
            status = (task / "status").read_text()
        except (OSError, ValueError):  # a thread that ended meanwhile
            continue
        cpu += int(run_ns)
        wait += int(queue_ns)
        for line in status.splitlines():
            if line.startswith("voluntary_ctxt_switches:"):
                wakeups += int(line.split()[1])
                break
        seen += 1
    return Counters(cpu, wait, wakeups) if seen else None


def snapshot(pids: Mapping[str, int]) -> tuple[float, dict[str, Counters]]:
    """(monotonic time, each named process's counters) now; processes that are gone are left out."""
    out = {name: c for name, pid in pids.items() if (c := read_counters(pid)) is not None}
    return time.monotonic(), out


def window(before: tuple[float, dict[str, Counters]], after: tuple[float, dict[str, Counters]]) -> dict:
    """Each process's counters over the window between two snapshots, and its length [s]."""
    (t0, c0), (t1, c1) = before, after
    return {"seconds": t1 - t0, "by_process": {n: c1[n] - c0[n] for n in c1 if n in c0}}


def phase_figures(phase: dict, idle: dict | None, packets: int) -> dict:
    """Per process over one phase: CPU, run-queue wait and wake-ups per packet [us, us, count], raw and with the
    idle window's rate over the phase's length taken off (``*_over_idle``; None without an idle window); and the
    pipeline's total (every process but this bench's own and the sender's)."""
    seconds = phase["seconds"]
    idle_s = idle["seconds"] if idle else 0.0
    out: dict[str, dict] = {}
    for name, c in phase["by_process"].items():
        base = idle["by_process"].get(name) if idle and idle_s > 0 else None
        fig = _per_packet(c, packets, "")
        if base is not None:
            scale = seconds / idle_s
            fig |= _per_packet(
                Counters(
                    round(c.cpu_ns - base.cpu_ns * scale),
                    round(c.wait_ns - base.wait_ns * scale),
                    round(c.wakeups - base.wakeups * scale),
                ),
                packets,
                "_over_idle",
            )
        fig["cpu_share"] = c.cpu_ns / 1e9 / seconds if seconds > 0 else None  # of one core
        out[name] = fig
    pipeline = [n for n in out if n not in OUTSIDE]
    total: dict = {}
    for key in ("cpu_us", "cpu_us_over_idle", "wait_us", "wakeups", "wakeups_over_idle"):
        values = [out[n].get(key) for n in pipeline]
        total[key] = None if not values or None in values else sum(values)
    return {"seconds": seconds, "packets": packets, "by_process": out, "pipeline": total}


# Counted beside the pipeline, never in its total: the bench's own process (the observer) and the headset.
BENCH, SENDER = "bench", "sender"
OUTSIDE = (BENCH, SENDER)


def _per_packet(c: Counters, packets: int, suffix: str) -> dict:
    if packets <= 0:
        return {f"cpu_us{suffix}": None, f"wait_us{suffix}": None, f"wakeups{suffix}": None}
    return {
        f"cpu_us{suffix}": c.cpu_ns / 1e3 / packets,
        f"wait_us{suffix}": c.wait_ns / 1e3 / packets,
        f"wakeups{suffix}": c.wakeups / packets,
    }


def pooled(rounds: list[dict]) -> dict:
    """Each process's per-packet figures over rounds of one rate and bus: the median of the rounds, and each."""
    import statistics

    names = sorted({n for r in rounds for n in r["by_process"]})
    out: dict[str, dict] = {}
    for name in [*names, "pipeline"]:
        figs = [r["pipeline"] if name == "pipeline" else r["by_process"].get(name) for r in rounds]
        figs = [f for f in figs if f]
        keys = sorted({k for f in figs for k in f})
        out[name] = {}
        for k in keys:
            values = [f[k] for f in figs if f.get(k) is not None]
            out[name][k] = statistics.median(values) if values else None
    return {"median_of_rounds": out, "rounds": len(rounds)}


def own_pid() -> int:
    return os.getpid()
