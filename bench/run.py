"""``python -m bench.run``: planner step time per cell and scenario, pink on the same targets, ratios, targets;
then the 8-arm cell's step beside the 3-arm cell's (``bench/cell_scale.py``, the ``cell_scale`` key), teleop-replay's
speed against real time (``bench/replay_speed.py``, ``replay_speed``), the report's time and memory on generated
logs of two lengths (``bench/report_scale.py``, ``report_scale``);
then the live pipeline's end-to-end latency (``bench/latency.py``, the ``latency_ms`` key), the WebXR page's
load-to-motion time and drawn state rate (``bench/browser.py``, the ``browser`` key) and how fast each service
killed with SIGKILL is back under the launcher (``bench/restart.py``, the ``restart_s`` key), and the mobile
cells' step time against their fixed cell's (``bench/mobile.py``, the ``mobile_step_ms`` key), and the
arm-against-arm check's time per command (``bench/arm_contact.py``, the ``arm_contact_us`` key).

Writes only its own top-level keys of the output JSON, keeping any others. A quick run (``--frames N``) leaves the
latency, the browser and the restarts out, and so keeps their existing keys, unless ``--latency`` / ``--browser``
/ ``--restart`` ask for them.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from analysis.pink_peer import PinkPlanner
from kinematics.cell_model import CellModel
from schemas.options import SCENARIOS, Scenario
from schemas.ranges import Frames, Rounds, TimeoutS
from services.runtime.argtypes import ranged

from .common import payload_poses
from .latency_stats import BUS_AUTHS
from .latency_stats import ROUNDS as LATENCY_ROUNDS
from .machine import machine_facts
from .output import write_merged
from .pink_peer import run_pink
from .planner_step import run_planner, start_configuration
from .restart import ROUNDS as RESTART_ROUNDS

CELLS = ("ur5_trio", "yumi_pair")
PAPER_FRAME_MS = 3.58  # paper: ~3 ms IK + 0.58 ms manipulability step per frame
TARGETS = {
    "ur5_trio_C_p50_ms": 0.25,
    "ur5_trio_C_p99_ms": 1.0,
    "yumi_pair_C_p50_ms": 0.5,
    "ratio_max": 1.0,
    # scenario D: its step p50 at most twice B's, and no slower than pink with its ManipulabilityTask
    "D_over_B_p50_max": 2.0,
    "D_over_pink_manipulability_p50_max": 1.0,
}
PRIMARY_PINK_MODE = "one_solve"
ROUNDS = 5  # a burst of the shared machine's other work moved single rounds by up to 50 % (YuMi C: 0.17-0.26 ms)
# pink's ManipulabilityTask computes its Jacobian in Python (~5 ms a task a frame): its set-up is timed on the first
# frames only, its m, error and jerk on those frames beside ours on the same ones (bench_cell's "manipulability").
PINK_M_FRAMES = 432


def _log(msg: str) -> None:
    print(msg, flush=True)


def bench_cell(
    name: str, scenarios: list[Scenario], trajectory: str, frames: int | None, rounds: int = ROUNDS
) -> tuple[dict, dict]:
    """Ours per scenario and pink per mode, in ``rounds`` alternating rounds; each solver's figures are those of
    its median round (by p50), with every round's p50 beside them. On a shared machine one sequential pass each
    lets a burst of someone else's work land on one solver only, and the ratio with it."""
    cell = CellModel.load(name)
    poses = payload_poses(cell, trajectory, frames)
    q0 = start_configuration(cell)
    ours_rounds: dict[str, list[dict]] = {sc: [] for sc in scenarios}
    peer_rounds: dict[str, list[dict]] = {}
    matched_to = "A" if "A" in scenarios else scenarios[0]
    for k in range(rounds):
        for sc in scenarios:
            t0 = time.perf_counter()
            r = run_planner(cell, sc, poses)
            ours_rounds[sc].append(r)
            _log(
                f"{name} {sc} [{k + 1}/{rounds}]: {r['frames']} frames, p50 {r['p50']:.3f} ms, "
                f"p99 {r['p99']:.3f} ms, {r['iterations_mean']:.2f} it, err {r['pos_err_mm_mean']:.3f} mm "
                f"({time.perf_counter() - t0:.1f} s)"
            )
        # pink as it is meant to be used at 144 Hz (one QP step a frame), and with as many steps a frame as our
        # scenario A's mean Newton iterations, so neither a cheap-but-loose nor a budget-mismatched peer decides.
        modes = {"one_solve": 1, "matched_iterations": max(1, round(ours_rounds[matched_to][0]["iterations_mean"]))}
        for mode, solves in modes.items():
            t0 = time.perf_counter()
            r = run_pink(cell, q0, poses, solves, mode)
            peer_rounds.setdefault(mode, []).append(r)
            _log(
                f"{name} pink {mode} ({solves} solve(s)/frame) [{k + 1}/{rounds}]: p50 {r['p50']:.3f} ms, "
                f"p99 {r['p99']:.3f} ms, err {r['pos_err_mm']['mean']:.3f} mm mean, {r['pos_err_mm']['max']:.3f} "
                f"max ({time.perf_counter() - t0:.1f} s)"
            )
        if "D" in scenarios:
            # the peer of D, on the same first frames as D's own figures in "manipulability" below
            t0 = time.perf_counter()
            short = poses[:PINK_M_FRAMES]
            r = run_pink(cell, PinkPlanner(cell, compiled=False).start(), short, 1, "manipulability", "manipulability")
            mode = "manipulability"
            peer_rounds.setdefault(mode, []).append(r)
            _log(
                f"{name} pink {mode} ({len(short)} frames) [{k + 1}/{rounds}]: p50 {r['p50']:.3f} ms, "
                f"p99 {r['p99']:.3f} ms, err {r['pos_err_mm']['mean']:.3f} mm mean, {r['pos_err_mm']['max']:.3f} "
                f"max ({time.perf_counter() - t0:.1f} s)"
            )
    ours = {sc: _median_round(rs) for sc, rs in ours_rounds.items()}
    if "D" in scenarios:
        # D on the frames pink's manipulability set-up ran, for the like-for-like m, error and jerk
        d_short = run_planner(cell, "D", poses[:PINK_M_FRAMES])
        ours["D"]["on_pink_manipulability_frames"] = {
            k: d_short[k] for k in ("p50", "p99", "m_mean", "m_min", "jerk_p99", "pos_err_mm_mean", "frames")
        }
    peer = {mode: _median_round(rs) for mode, rs in peer_rounds.items()}
    peer["matched_iterations"]["matched_to_scenario"] = matched_to
    primary = dict(peer[PRIMARY_PINK_MODE])
    primary["modes"] = {m: r for m, r in peer.items() if m != PRIMARY_PINK_MODE}
    return ours, primary


def _median_round(results: list[dict]) -> dict:
    ranked = sorted(results, key=lambda r: r["p50"])
    chosen = dict(ranked[(len(ranked) - 1) // 2])
    chosen["p50_rounds"] = [r["p50"] for r in results]
    return chosen


def _ratios(ours: dict, pink_p50: float) -> dict:
    return {sc: ours[sc]["p50"] / pink_p50 for sc in ("A", "C", "D") if sc in ours}


def _d_ratios(ours: dict, peer: dict) -> dict:
    """D's step p50 over B's and over pink's manipulability set-up (on the frames that one ran)."""
    out = {}
    if "D" in ours and "B" in ours:
        out["D_over_B_p50"] = ours["D"]["p50"] / ours["B"]["p50"]
    pm = peer.get("modes", {}).get("manipulability")
    if "D" in ours and pm:
        out["D_over_pink_manipulability_p50"] = ours["D"]["on_pink_manipulability_frames"]["p50"] / pm["p50"]
    return out


def _meets(planner_ms: dict, ratios: dict, d_ratios: dict | None = None) -> dict:
    def p(cell, key):
        return planner_ms.get(cell, {}).get("C", {}).get(key)

    def below(value, limit):
        return None if value is None else bool(value <= limit)

    # the planner's first targets: A and C against pink's scenario-A set-up (D has its own, against pink's
    # ManipulabilityTask set-up, below)
    all_ratios = [r for per_cell in ratios.values() for sc, r in per_cell.items() if sc in ("A", "C")]
    return {
        "ur5_trio_C_p50_ms": below(p("ur5_trio", "p50"), TARGETS["ur5_trio_C_p50_ms"]),
        "ur5_trio_C_p99_ms": below(p("ur5_trio", "p99"), TARGETS["ur5_trio_C_p99_ms"]),
        "yumi_pair_C_p50_ms": below(p("yumi_pair", "p50"), TARGETS["yumi_pair_C_p50_ms"]),
        "ratio_max": below(max(all_ratios), TARGETS["ratio_max"]) if all_ratios else None,
        "D_over_B_p50_max": _all_below(d_ratios, "D_over_B_p50", TARGETS["D_over_B_p50_max"]),
        "D_over_pink_manipulability_p50_max": _all_below(
            d_ratios, "D_over_pink_manipulability_p50", TARGETS["D_over_pink_manipulability_p50_max"]
        ),
    }


def _all_below(d_ratios: dict | None, key: str, limit: float) -> bool | None:
    values = [r[key] for r in (d_ratios or {}).values() if key in r]
    return bool(max(values) <= limit) if values else None


def run(cells: list[str], scenarios: list[Scenario], trajectory: str, frames: int | None, rounds: int = ROUNDS) -> dict:
    machine = machine_facts()
    planner_ms, pink, ratios, ratios_matched, d_ratios = {}, {}, {}, {}, {}
    for name in cells:
        ours, peer = bench_cell(name, scenarios, trajectory, frames, rounds)
        planner_ms[name], pink[name] = ours, peer
        ratios[name] = _ratios(ours, peer["p50"])
        ratios_matched[name] = _ratios(ours, peer["modes"]["matched_iterations"]["p50"])
        d_ratios[name] = _d_ratios(ours, peer)
    return {
        "machine": machine,
        "config": {
            "trajectory": trajectory,
            "frames": frames,
            "warmup_passes": 1,
            "rounds": rounds,
            "round_choice": "per solver, the round with the median p50 (ours and pink alternate)",
            "cells": cells,
            "scenarios": scenarios,
            "timer": "StepOutput.frame_time_s (p50/p99/mean); wall_ms around step()",
            "pink_primary_mode": PRIMARY_PINK_MODE,
            "pink_manipulability_frames": PINK_M_FRAMES,
        },
        "planner_step_ms": planner_ms,
        "pink": pink,
        "ratio_ours_over_pink": ratios,
        "ratio_ours_over_pink_matched_iterations": ratios_matched,
        "paper_frame_ms": PAPER_FRAME_MS,
        "ratio_ours_over_paper": {
            c: {sc: r["p50"] / PAPER_FRAME_MS for sc, r in o.items()} for c, o in planner_ms.items()
        },
        "ratio_d": d_ratios,
        "targets": TARGETS,
        "meets_targets": _meets(planner_ms, ratios, d_ratios),
    }


def table(results: dict) -> str:
    rows = [
        f"{'cell':<10} {'solver':<23} {'p50 ms':>8} {'p99 ms':>8} {'mean ms':>8} {'iters':>6} "
        f"{'err mm':>8} {'ours/pink':>9}"
    ]
    for cell, per_sc in results["planner_step_ms"].items():
        ratios = results["ratio_ours_over_pink"][cell]
        for sc, r in per_sc.items():
            ratio = f"{ratios[sc]:.2f}" if sc in ratios else ""
            rows.append(
                f"{cell:<10} {'ours ' + sc:<23} {r['p50']:>8.3f} {r['p99']:>8.3f} {r['mean']:>8.3f} "
                f"{r['iterations_mean']:>6.2f} {r['pos_err_mm_mean']:>8.3f} {ratio:>9}"
            )
        pk = results["pink"][cell]
        for mode, r in [(pk["mode"], pk), *pk["modes"].items()]:
            rows.append(
                f"{cell:<10} {'pink ' + mode:<23} {r['p50']:>8.3f} {r['p99']:>8.3f} "
                f"{r['mean']:>8.3f} {r['solves_per_frame']:>6d} {r['pos_err_mm']['mean']:>8.3f}"
            )
    rows.append(f"paper: {PAPER_FRAME_MS} ms a frame; targets {results['targets']}")
    rows.append(f"meets targets: {results['meets_targets']}")
    return "\n".join(rows)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m bench.run", description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=Path("out/bench/bench.json"))
    ap.add_argument("--cells", nargs="+", default=list(CELLS), metavar="CELL")
    ap.add_argument("--scenarios", nargs="+", default=list(SCENARIOS), choices=SCENARIOS, metavar="S")
    ap.add_argument("--trajectory", default="circle", help="bundled name or CSV path (default: circle)")
    ap.add_argument("--frames", type=ranged(Frames), default=None, help="only the first N frames, for a quick run")
    ap.add_argument(
        "--rounds", type=ranged(Rounds), default=ROUNDS, help="alternating rounds of ours and pink (median kept)"
    )
    ap.add_argument(
        "--latency",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="also measure the live pipeline's latency (default: yes, except with --frames)",
    )
    ap.add_argument(
        "--latency-seconds", type=ranged(TimeoutS), default=4.0, help="seconds of headset motion per packet rate"
    )
    ap.add_argument(
        "--latency-bus-auth",
        nargs="+",
        choices=BUS_AUTHS,
        default=list(BUS_AUTHS),
        help="the buses the latency is measured on (default: all: the open one, logins, logins over mTLS)",
    )
    ap.add_argument(
        "--latency-rounds",
        type=ranged(Rounds),
        default=LATENCY_ROUNDS,
        help="rounds over the buses (samples pooled per bus)",
    )
    ap.add_argument(
        "--replay",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="also time teleop-replay per cell and scenario (bench/replay_speed.py; default: not with --frames)",
    )
    ap.add_argument(
        "--report-minutes",
        type=float,
        nargs=2,
        metavar=("SHORT", "LONG"),
        help="the two generated log lengths the report is timed on (bench/report_scale.py; default 6 60: the "
        "real hour; 3 12 for a quick look, the hour extrapolated)",
    )
    ap.add_argument(
        "--cell-scale",
        action="store_true",
        help="with --frames: also time the 8-arm cell beside the 3-arm one (bench/cell_scale.py; always without)",
    )
    ap.add_argument(
        "--browser",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="also time the WebXR page in headless chromium (default: yes, except with --frames)",
    )
    ap.add_argument(
        "--restart",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="also time each service's restart after a SIGKILL (default: yes, except with --frames)",
    )
    ap.add_argument(
        "--mobile",
        action=argparse.BooleanOptionalAction,
        default=True,
        help="also time the mobile cells' planner step against their fixed cell's (mobile_step_ms)",
    )
    ap.add_argument(
        "--arm-contact",
        action=argparse.BooleanOptionalAction,
        default=True,
        help="also time the arm-against-arm and own-links checks per command, consumer's and planner's "
        "(arm_contact_us)",
    )
    ap.add_argument(
        "--restart-rounds", type=ranged(Rounds), default=RESTART_ROUNDS, help="kills of each service (median kept)"
    )
    args = ap.parse_args(argv)
    if args.frames is not None and args.frames < 1:
        ap.error("--frames must be at least 1")
    if args.rounds < 1:
        ap.error("--rounds must be at least 1")
    if args.latency_seconds <= 0:
        ap.error("--latency-seconds must be > 0")
    if not 1 <= args.latency_rounds <= 20:
        ap.error(f"--latency-rounds must be in [1, 20], got {args.latency_rounds}")
    results = run(args.cells, args.scenarios, args.trajectory, args.frames, args.rounds)
    if args.mobile:
        from .mobile import run as run_mobile

        results["mobile_step_ms"] = run_mobile(args.rounds, args.frames, _log)
        _log(f"mobile cells' step p50 over ur5_trio's: {results['mobile_step_ms']['ratio_p50']}")
        over_pink = results["mobile_step_ms"]["ours_over_pink_omni_p50"]
        _log(f"omni cell's step p50 over pink's OmniwheelTask peer: {over_pink}")
    if args.arm_contact:
        from .arm_contact import FRAMES as CONTACT_FRAMES
        from .arm_contact import run as run_arm_contact

        results["arm_contact_us"] = run_arm_contact(
            frames=args.frames or CONTACT_FRAMES, rounds=min(args.rounds, 3), log=_log
        )
    with_latency = args.latency if args.latency is not None else args.frames is None
    rc = 0
    if args.replay if args.replay is not None else args.frames is None:
        from .replay_speed import run as run_replay

        results["replay_speed"] = run_replay(list(CELLS), list(SCENARIOS), log=_log)
    if args.frames is None or args.report_minutes:
        from .report_scale import MINUTES
        from .report_scale import run as run_report_scale

        results["report_scale"] = run_report_scale(tuple(args.report_minutes or MINUTES), log=_log)
    if args.frames is None or args.cell_scale:
        from .cell_scale import run as run_cell_scale

        results["cell_scale"] = run_cell_scale(list(args.scenarios), args.trajectory, args.frames, log=_log)
    if with_latency:
        # After the planner bench, so its timings never share the cores with the pipeline's processes.
        from .latency import run as run_latency
        from .latency import table as latency_table

        _log("latency: starting the live pipeline")
        try:
            results["latency_ms"] = run_latency(
                seconds=args.latency_seconds,
                bus_auths=tuple(dict.fromkeys(args.latency_bus_auth)),
                rounds=args.latency_rounds,
            )
        except Exception as e:  # the planner figures above are still worth writing
            _log(f"latency: failed ({type(e).__name__}: {e}); latency_ms left as it was")
            rc = 1
    with_browser = args.browser if args.browser is not None else args.frames is None
    if with_browser:
        from .browser import run as run_browser

        _log("browser: starting the pipeline and headless chromium")
        try:
            results["browser"] = run_browser(log=_log)
        except Exception as e:
            _log(f"browser: failed ({type(e).__name__}: {e}); browser left as it was")
            rc = 1
    with_restart = args.restart if args.restart is not None else args.frames is None
    if with_restart:
        from .restart import run as run_restart

        _log("restart: killing each service in turn under the launcher")
        try:
            results["restart_s"] = run_restart(rounds=args.restart_rounds)
        except Exception as e:
            _log(f"restart: failed ({type(e).__name__}: {e}); restart_s left as it was")
            rc = 1
    write_merged(args.out, results)
    print(table(results))
    if "cell_scale" in results:
        cs = results["cell_scale"]
        for sc, r in cs["scenarios"].items():
            print(
                f"8 arms {sc}: p50 {r['ur5_ring8']['p50_ms']:.3f} ms, per arm x{r['per_arm_ratio']:.2f} of ur5_trio's"
            )
    if "report_scale" in results:
        h = results["report_scale"]["hour"]
        print(
            f"report: one hour {'measured' if h['measured'] else 'extrapolated'} {h['report_s']:.0f} s "
            f"({h['report_cpu_s']:.0f} s CPU), {h['peak_rss_mb']:.0f} MB peak; from the shorter log to the longer "
            f"peak RSS x{results['report_scale']['rss_long_over_short']:.2f}, CPU a minute "
            f"x{results['report_scale']['cpu_per_min_long_over_short']:.2f}"
        )
    if "replay_speed" in results:
        rs = results["replay_speed"]
        print(f"replay: min {rs['min_real_time_factor']:.1f}x, median {rs['median_real_time_factor']:.1f}x real time")
    if "latency_ms" in results:
        print(latency_table(results["latency_ms"]))
    if "browser" in results:
        from .browser import table as browser_table

        print(browser_table(results["browser"]))
    if "restart_s" in results:
        from .restart import table as restart_table

        print(restart_table(results["restart_s"]))
    print(f"wrote {args.out}")
    return rc


if __name__ == "__main__":
    sys.exit(main())
