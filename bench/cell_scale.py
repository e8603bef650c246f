"""``python -m bench.cell_scale``: the planner step of the 8-arm cell (``ur5_ring8``) beside the 3-arm one
(``ur5_trio``), per scenario, in alternating rounds of one run; per-arm step time and its ratio.

Targets (issue 10): the 8-arm cell's step p50 <= 1 ms, and its step time per arm within 1.5x of the 3-arm
cell's. Writes the ``cell_scale`` key of bench.json (other keys are kept).
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

from kinematics.cell_model import CellModel
from schemas.options import SCENARIOS, Scenario
from schemas.ranges import Frames, Rounds
from services.runtime.argtypes import ranged

from .common import payload_poses
from .output import write_merged
from .planner_step import run_planner

BIG, SMALL = "ur5_ring8", "ur5_trio"
TARGETS = {"big_p50_ms": 1.0, "per_arm_ratio_max": 1.5}
ROUNDS = 3


def run(
    scenarios: list[Scenario], trajectory: str = "circle", frames: int | None = None, rounds: int = ROUNDS, log=print
):
    cells = {name: CellModel.load(name) for name in (SMALL, BIG)}
    poses = {name: payload_poses(c, trajectory, frames) for name, c in cells.items()}
    by: dict[tuple[str, str], list[dict]] = {(n, sc): [] for n in cells for sc in scenarios}
    load_before = os.getloadavg()
    for k in range(rounds):
        for sc in scenarios:
            for name, cell in cells.items():
                r = run_planner(cell, sc, poses[name])
                by[(name, sc)].append(r)
                log(
                    f"{name} {sc} [{k + 1}/{rounds}]: p50 {r['p50']:.3f} ms ({r['p50'] / len(cell.arms):.4f} ms/arm), "
                    f"err {r['pos_err_mm_mean']:.3f} mm mean, {r['pos_err_mm_max']:.3f} max"
                )
    out: dict[str, dict] = {}
    for sc in scenarios:
        row = {}
        for name, cell in cells.items():
            ranked = sorted(by[(name, sc)], key=lambda r: r["p50"])
            chosen = ranked[(len(ranked) - 1) // 2]
            row[name] = {
                "arms": len(cell.arms),
                "p50_ms": chosen["p50"],
                "p99_ms": chosen["p99"],
                "p50_per_arm_ms": chosen["p50"] / len(cell.arms),
                "p50_rounds": [r["p50"] for r in by[(name, sc)]],
                "pos_err_mm_mean": chosen["pos_err_mm_mean"],
                "pos_err_mm_max": chosen["pos_err_mm_max"],
                "m_min": chosen["m_min"],
            }
        row["per_arm_ratio"] = row[BIG]["p50_per_arm_ms"] / row[SMALL]["p50_per_arm_ms"]
        out[sc] = row
    return {
        "config": {"trajectory": trajectory, "frames": frames, "rounds": rounds, "cells": [SMALL, BIG]},
        "load_avg_before": list(load_before),
        "load_avg_after": list(os.getloadavg()),
        "scenarios": out,
        "targets": TARGETS,
        "meets_targets": {
            "big_p50_ms": all(r[BIG]["p50_ms"] <= TARGETS["big_p50_ms"] for r in out.values()),
            "per_arm_ratio_max": all(r["per_arm_ratio"] <= TARGETS["per_arm_ratio_max"] for r in out.values()),
        },
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m bench.cell_scale", description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=Path("out/bench/bench.json"))
    ap.add_argument("--scenarios", nargs="+", default=list(SCENARIOS), choices=SCENARIOS, metavar="S")
    ap.add_argument("--frames", type=ranged(Frames), default=None)
    ap.add_argument("--rounds", type=ranged(Rounds), default=ROUNDS)
    args = ap.parse_args(argv)
    results = run(args.scenarios, frames=args.frames, rounds=args.rounds)
    write_merged(args.out, {"cell_scale": results})
    for sc, r in results["scenarios"].items():
        print(
            f"{sc}: {BIG} p50 {r[BIG]['p50_ms']:.3f} ms, {SMALL} {r[SMALL]['p50_ms']:.3f} ms; "
            f"per arm x{r['per_arm_ratio']:.2f}"
        )
    print(f"meets targets: {results['meets_targets']}; wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
