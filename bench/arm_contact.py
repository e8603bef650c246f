"""``python -m bench.arm_contact``: what the arm-against-arm check (kinematics/arm_contact.py) costs per command, on
the planner's own solutions along a trajectory (circle, scenario D): the consumer's (one arm's command against the
others' last applied: that arm's pairs; the whole contract of kinematics/command_check.py beside it) and the
planner's last check (every arm's next command together: every pair). The same for an arm against its own links
(kinematics/self_contact.py: its tables and its capsule pairs, the ``self_*`` keys; none on a YuMi cell, which has
neither), and the whole contract
without it, command by command in turn with the one with it. Per cell, the median round of ``rounds`` alternating
ones; microseconds, perf_counter around each call. Writes the ``arm_contact_us`` key of bench.json.
"""

from __future__ import annotations

import argparse
import itertools
import os
import sys
import time
from pathlib import Path

import numpy as np

from kinematics.arm_contact import ArmContact
from kinematics.cell_model import CellModel
from kinematics.command_check import CommandCheck
from kinematics.self_contact import SelfContact
from schemas.ranges import Frames, Rounds
from services.planner.core.planner import Planner
from services.runtime.argtypes import ranged

from .common import payload_poses
from .output import write_merged

CELLS = ("ur5_trio", "yumi_pair", "ur5_ring8")
FRAMES = 720  # five seconds of circle at 144 Hz, the first half second at home
ROUNDS = 3


def _solutions(cell: CellModel, frames: int) -> list[np.ndarray]:
    planner = Planner(cell, "D")
    start = planner.start()
    return [start.copy(), *(planner.step(p, 1 / 144).q.copy() for p in payload_poses(cell, "circle", frames))]


def _round(cell: CellModel, contact: ArmContact, own: SelfContact, qs: list[np.ndarray]) -> dict[str, list[float]]:
    check = CommandCheck(cell, qs[0])
    without = CommandCheck(cell, qs[0], self_contact=False)
    t: dict[str, list[float]] = {
        k: [] for k in ("consumer", "contract", "contract_no_self", "planner", "self_consumer", "self_planner")
    }
    for prev, q in itertools.pairwise(qs):
        t0 = time.perf_counter()
        contact.too_close(prev, q)
        t["planner"].append(time.perf_counter() - t0)
        if own.watched:
            t0 = time.perf_counter()
            own.too_close(prev, q)
            t["self_planner"].append(time.perf_counter() - t0)
        for a in cell.arms:
            nxt = prev.copy()
            nxt[a.q_idx] = q[a.q_idx]
            t0 = time.perf_counter()
            contact.too_close(prev, nxt, a.name)
            t["consumer"].append(time.perf_counter() - t0)
            if own.watched:
                t0 = time.perf_counter()
                own.too_close(prev, nxt, a.name)
                t["self_consumer"].append(time.perf_counter() - t0)
            t0 = time.perf_counter()
            check(a.name, a.joint_names, q[a.q_idx])
            t["contract"].append(time.perf_counter() - t0)
            t0 = time.perf_counter()
            without(a.name, a.joint_names, q[a.q_idx])
            t["contract_no_self"].append(time.perf_counter() - t0)
    return {k: v for k, v in t.items() if v}


def run(cells: tuple[str, ...] = CELLS, frames: int = FRAMES, rounds: int = ROUNDS, log=print) -> dict:
    load_before = os.getloadavg()
    setup = {}
    for name in cells:
        cell = CellModel.load(name)
        setup[name] = (cell, ArmContact(cell), SelfContact(cell), _solutions(cell, frames))
    by: dict[str, list[dict]] = {name: [] for name in cells}
    for k in range(rounds):
        for name, (cell, contact, own, qs) in setup.items():
            r = {kind: float(np.median(t) * 1e6) for kind, t in _round(cell, contact, own, qs).items()}
            by[name].append(r)
            mine = (
                f", own links consumer {r['self_consumer']:.1f} planner {r['self_planner']:.1f}" if own.watched else ""
            )
            log(
                f"arm contact {name} [{k + 1}/{rounds}]: consumer p50 {r['consumer']:.1f} us (whole contract "
                f"{r['contract']:.1f}, {r['contract_no_self']:.1f} without own links), planner {r['planner']:.1f} us"
                + mine
            )
    out = {}
    for name, (cell, contact, own, _) in setup.items():
        rs = by[name]
        mid = {kind: sorted(r[kind] for r in rs)[(len(rs) - 1) // 2] for kind in rs[0]}
        out[name] = {
            "arms": len(cell.arms),
            "pairs": contact.n_pairs,
            "pairs_per_arm_max": max(len(contact.pairs_of(a.name)) for a in cell.arms),
            "consumer_p50_us": mid["consumer"],
            "consumer_contract_p50_us": mid["contract"],
            "consumer_contract_without_self_p50_us": mid["contract_no_self"],
            "planner_p50_us": mid["planner"],
            "self_pairs": own.n_pairs,
            "self_capsule_pairs": 0 if own.capsules is None else own.capsules.n_pairs,
            "self_consumer_p50_us": mid.get("self_consumer"),
            "self_planner_p50_us": mid.get("self_planner"),
            "rounds": rs,
        }
    return {
        "config": {"trajectory": "circle", "scenario": "D", "frames": frames, "rounds": rounds, "cells": list(cells),
                   "timer": "perf_counter around each call; the median over the commands, the median round"},
        "load_avg_before": list(load_before),
        "load_avg_after": list(os.getloadavg()),
        "cells": out,
    }  # fmt: skip


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m bench.arm_contact", description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=Path("out/bench/bench.json"))
    ap.add_argument("--cells", nargs="+", default=list(CELLS), metavar="CELL")
    ap.add_argument("--frames", type=ranged(Frames), default=FRAMES)
    ap.add_argument("--rounds", type=ranged(Rounds), default=ROUNDS)
    args = ap.parse_args(argv)
    results = run(tuple(args.cells), args.frames, args.rounds)
    write_merged(args.out, {"arm_contact_us": results})
    print(f"load {results['load_avg_before'][0]:.1f} -> {results['load_avg_after'][0]:.1f}; wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
