"""``python -m bench.restart``: how fast a service killed with SIGKILL is back, under the launcher's supervision.

    python -m bench.restart [--out out/bench/bench.json] [--rounds 3] [--cell ur5_trio]

The pipeline runs as ``make run`` runs it (the router with logins, the recorder, simulator, planner, input bridge,
the simulated headset playing ``teleop``); in each round every service is killed in turn (SIGKILL, the order of
tests/test_supervision.py) and the launcher's supervisor starts it again. ``back_after_death_s`` is the time from
the kill (as the supervisor saw the exit) to its health token on the bus again, ``back_after_start_s`` from the
restarted process's start; the restart delay (``--restart-delay``, 0.1 s) is the difference. Also per kill: the
first joint command after it (``first_command_after_kill_s``: the pipeline moving again; for the planner that is
its resumed start walk). Medians over the rounds per service, with the load average before and after: the
machine is shared. Timing is never pass/fail (tests/test_supervision.py checks the behaviour); the issue's
target is "back within 2 s".

Writes the top-level key ``restart_s`` of the output JSON and keeps every other key.
"""

from __future__ import annotations

import argparse
import os
import signal
import socket
import statistics
import sys
import tempfile
import time
from pathlib import Path

from schemas.ranges import Rounds
from services.launch import LaunchConfig, LaunchError, Pipeline, isolated_bridge_args
from services.launch.argv import HEADSET
from services.launch.pipeline import stop_announcer
from services.runtime.argtypes import ranged
from services.runtime.bus import BusConfig
from services.runtime.lifecycle import Lifecycle

from .common import free_port
from .output import write_merged

CELL = "ur5_trio"
KILL_ORDER = ("planner", "simulator", "input_bridge", "recorder")
ROUNDS = 3
TARGET_BACK_S = 2.0
SETTLE_S = 2.0  # the pipeline runs this long with the restarted service before the next kill
BACK_TIMEOUT_S = 120.0
MODES = ("cold", "standby")
RESTART_DELAY_S = LaunchConfig.model_fields["restart_delay_s"].default


def _log(text: str) -> None:
    print(f"restart: {text}", flush=True)


def _load() -> list[float]:
    return [round(x, 2) for x in os.getloadavg()]


def _median(values: list[float]) -> float | None:
    return statistics.median(values) if values else None


def _poll(pipeline: Pipeline) -> None:
    fatal = [c for c in pipeline.supervisor.poll() if c.name != HEADSET]  # the headset's end: run() replays it
    if fatal:
        raise LaunchError(f"{', '.join(c.name for c in fatal)} died for good")


def _wait_for_standby(pipeline: Pipeline, life: Lifecycle) -> bool:
    """Until every standby process has warmed up (the one started after the last restart too: a kill comes while
    the pipeline runs steadily); False if they do not within the timeout."""
    deadline = time.monotonic() + BACK_TIMEOUT_S
    while life.running and time.monotonic() < deadline:
        _poll(pipeline)
        if pipeline.supervisor.standby_ready():
            return True
        time.sleep(0.05)
    return False


def _kill_and_wait(pipeline: Pipeline, name: str, life: Lifecycle) -> dict:
    sup = pipeline.supervisor
    standby = pipeline.cfg.standby and _wait_for_standby(pipeline, life)
    child = pipeline.children[name]
    assert child.proc is not None
    before = len(sup.restarts_of(name))
    t_kill = time.monotonic()
    os.kill(child.proc.pid, signal.SIGKILL)
    deadline = t_kill + BACK_TIMEOUT_S
    restart = None
    while life.running:
        _poll(pipeline)
        done = sup.restarts_of(name)
        if len(done) > before and done[-1].back_at is not None:
            restart = done[-1]
            break
        if time.monotonic() > deadline:
            raise LaunchError(f"{name} not back within {BACK_TIMEOUT_S:g} s of its kill")
        time.sleep(0.01)
    if restart is None:
        raise LaunchError("stopped")
    # a restarted planner's first command (its token comes before its start: the measured state, the settling)
    first_command = None
    wait_until = time.monotonic() + (BACK_TIMEOUT_S if name == "planner" else SETTLE_S)
    while life.running and time.monotonic() < wait_until:
        _poll(pipeline)
        # (commands still in flight from the killed one arrive before the restart has even started)
        if name == "planner" and first_command is None and (restart.started_at or 0.0) < sup.last_command:
            first_command = sup.last_command - t_kill  # polled every 10 ms: within ~10 ms of the first
            wait_until = time.monotonic() + SETTLE_S
        time.sleep(0.01)
    return {
        "back_after_death_s": round(restart.back_after_death_s or 0.0, 3),
        "back_after_start_s": round(restart.back_after_start_s or 0.0, 3),
        "first_command_after_kill_s": None if first_command is None else round(first_command, 3),
        "from_standby": standby,
        "load_avg_1": round(os.getloadavg()[0], 2),
    }


def _one_pipeline(standby: bool, cell: str, run_dir: Path) -> dict[str, dict]:
    """One pipeline, each service killed once in turn: the kills' figures by service."""
    run_dir.mkdir(parents=True, exist_ok=True)
    cfg = LaunchConfig(
        cell=cell,
        udp_port=free_port(socket.SOCK_DGRAM),
        bus=BusConfig(rendezvous=f"tcp/127.0.0.1:{free_port(socket.SOCK_STREAM)}"),
        credentials=run_dir / "bus-credentials",
        bridge_args=tuple(isolated_bridge_args(run_dir / "bridge_state")),
        restarts=len(KILL_ORDER),
        standby=standby,
    )
    out = {}
    t0 = time.monotonic()
    with (
        Lifecycle(on_signal=stop_announcer(_log)) as life,
        Pipeline(
            cfg, run_dir, mcap=run_dir / "restart.mcap", run_meta={"bench": "restart"}, life=life, say=_log
        ) as pipeline,
    ):
        _log(f"pipeline up in {time.monotonic() - t0:.1f} s; load average {_load()}")
        pipeline.start(HEADSET)
        time.sleep(SETTLE_S)
        for name in KILL_ORDER:
            if pipeline.children[HEADSET].returncode is not None:  # the trajectory is over: play it again
                pipeline.start(HEADSET)
            s = out[name] = _kill_and_wait(pipeline, name, life)
            _log(
                f"{'standby' if standby else 'cold'} {name}: back {s['back_after_death_s']:.2f} s after the kill "
                f"({s['back_after_start_s']:.2f} s after its restart{', its standby' if s['from_standby'] else ''})"
                + (f", first command {s['first_command_after_kill_s']} s after it" if name == "planner" else "")
                + f"; load {s['load_avg_1']}"
            )
    return out


def _summary(samples: dict[str, list[dict]]) -> dict:
    return {
        name: {
            "back_after_death_s": _median([s["back_after_death_s"] for s in ss]),
            "back_after_start_s": _median([s["back_after_start_s"] for s in ss]),
            **(
                {"first_command_after_kill_s": _median([s["first_command_after_kill_s"] for s in ss])}
                if name == "planner"
                else {}
            ),
            "kills": ss,
        }
        for name, ss in samples.items()
    }


def run(rounds: int = ROUNDS, cell: str = CELL, keep_dir: Path | None = None) -> dict:
    """``rounds`` pipelines restarting from standby processes (the default) and as many restarting cold,
    alternating."""
    load_before = _load()
    samples: dict[str, dict[str, list[dict]]] = {m: {n: [] for n in KILL_ORDER} for m in MODES}
    with tempfile.TemporaryDirectory(prefix="restart_") as tmp:
        for k in range(rounds):
            for mode in MODES:
                _log(f"round {k + 1}/{rounds}: {mode}")
                one = _one_pipeline(mode == "standby", cell, Path(keep_dir or tmp) / f"{mode}_{k + 1}")
                for name, s in one.items():
                    samples[mode][name].append(s)
    by_mode = {m: _summary(ss) for m, ss in samples.items()}
    per_service = {
        name: {
            "back_after_death_s": v["back_after_death_s"],
            "cold_back_after_death_s": by_mode["cold"][name]["back_after_death_s"],
            "ratio_standby_over_cold": v["back_after_death_s"] / by_mode["cold"][name]["back_after_death_s"],
        }
        for name, v in by_mode["standby"].items()
    }
    planner = by_mode["standby"]["planner"]["first_command_after_kill_s"]
    planner_cold = by_mode["cold"]["planner"]["first_command_after_kill_s"]
    per_service["planner"]["first_command_after_kill_s"] = planner
    per_service["planner"]["cold_first_command_after_kill_s"] = planner_cold
    worst = max(max(v["back_after_death_s"] for v in per_service.values()), planner or 0.0)
    return {
        "config": {
            "cell": cell,
            "rounds": rounds,
            "kill_order": list(KILL_ORDER),
            "restart_delay_s": RESTART_DELAY_S,
            "bus_auth": "usrpwd",
            "load_avg_before": load_before,
            "load_avg_after": _load(),
            "cores": os.cpu_count(),
        },
        "per_service": per_service,
        "by_mode": by_mode,
        "target_back_s": TARGET_BACK_S,
        "meets_target": worst <= TARGET_BACK_S,
    }


def table(result: dict) -> str:
    def f(v):
        return "n/a" if v is None else f"{v:.2f}"

    rows = [f"{'service':<14} {'back after kill s':>18} {'cold s':>8} {'ratio':>6}"]
    for name, v in result["per_service"].items():
        rows.append(
            f"{name:<14} {f(v['back_after_death_s']):>18} {f(v['cold_back_after_death_s']):>8} "
            f"{v['ratio_standby_over_cold']:>6.2f}"
        )
    p = result["per_service"]["planner"]
    rows.append(
        f"planner's first command after its kill: {f(p['first_command_after_kill_s'])} s "
        f"(cold {f(p['cold_first_command_after_kill_s'])} s)"
    )
    c = result["config"]
    rows.append(
        f"medians of {c['rounds']} kills each; target {result['target_back_s']:g} s, met: {result['meets_target']}; "
        f"load average before/after {c['load_avg_before']} / {c['load_avg_after']}"
    )
    return "\n".join(rows)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m bench.restart", description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=Path("out/bench/bench.json"))
    ap.add_argument("--rounds", type=ranged(Rounds), default=ROUNDS, help="kills of each service (median kept)")
    ap.add_argument("--cell", default=CELL)
    ap.add_argument("--keep", type=Path, metavar="DIR", help="keep the run's logs and process outputs in DIR")
    args = ap.parse_args(argv)
    try:
        result = run(args.rounds, args.cell, args.keep)
    except LaunchError as e:
        print(f"restart: error: {e}", file=sys.stderr)
        return 1
    write_merged(args.out, {"restart_s": result})
    print(table(result))
    print(f"wrote restart_s into {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
