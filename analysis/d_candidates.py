"""Scenario D's candidate formulations against each other, on the paper's three trajectories of both cells (never
on ``teleop_heldout``): mean and minimum m, mean position error, jerk p99 and step time p50 per candidate, from the
planner's own solutions (no limiter). The figures behind the choice in docs/results.md.

    python -m analysis.d_candidates --out docs/results/d_candidates.md [--json docs/results/d_candidates.json]

Each candidate is the cells' ``free_angle`` section over the whole bound (a cell's ``range_deg`` removed, its
switching on: the UR5's D before it was held to B's side) with a few fields changed (``CANDIDATES``), except
``held``, the cell files as they are; B is the reference.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pinocchio as pin

from kinematics.cell_model import CellModel
from kinematics.trajectory import load_trajectory
from schemas.cell import load_cell_file
from schemas.options import Scenario
from services.planner.core.planner import Planner

DT = 1.0 / 144.0
CELLS = ("ur5_trio", "yumi_pair")
TRAJECTORIES = ("circle", "square", "teleop")
# name -> (what it is, changes to the cell's free_angle section)
CANDIDATES: dict[str, tuple[str, dict]] = {
    "held": (
        "the cell files as they are: the UR5's explicit state held to [-45, -44] deg (its own links, "
        "docs/results.md), the YuMi's objective over the whole bound",
        {},
    ),
    "cells": (
        "the cells' formulations over the whole bound: UR5 the explicit state with side switches, YuMi the "
        "objective without",
        {},
    ),
    "objective": (
        "-w_m log m in the Newton objective, proximal regulariser; the UR5 switching sides, the YuMi not",
        {"formulation": "objective"},
    ),
    "objective, no switch": (
        "the same, neither cell switching sides",
        {"formulation": "objective", "switching": False},
    ),
    "objective, switch": ("the same, both cells switching sides", {"formulation": "objective", "switching": True}),
    "state": (
        "the free angle an explicit per-arm state on both cells, spring w_phi, jerk-limited profile",
        {"formulation": "state"},
    ),
    "jerk 600": ("the cells' choice with the free angle's jerk bound at 600 deg/s^3", {"max_jerk_deg_s3": 600.0}),
    "jerk 150": ("the cells' choice with the free angle's jerk bound at 150 deg/s^3", {"max_jerk_deg_s3": 150.0}),
}


def payload_poses(cell: CellModel, trajectory: str) -> list[pin.SE3]:
    traj = load_trajectory(trajectory)
    positions, quats = traj.in_cell_frame(cell.home.translation, pin.Quaternion(cell.home.rotation).coeffs())
    return [pin.XYZQUATToSE3(np.r_[p, q]) for p, q in zip(positions, quats)]


def cell_with_bound(name: str, bound_deg: float | None) -> CellModel:
    """The cell with ik.free_angle_bound_deg set to ``bound_deg`` (None: the cell file's), which every scenario
    with a free angle (B, C, D) shares."""
    cfg = load_cell_file(name)
    if bound_deg is not None:
        cfg = cfg.model_copy(update={"ik": cfg.ik.model_copy(update={"free_angle_bound_deg": bound_deg})})
    return CellModel(cfg)


@dataclass
class Solved:
    """The planner core's solutions over a run, frame by frame (no limiter): joints, m (the block the planner
    climbs: arm + base on a mobile cell), m of the arm's own joints, position error, step time; its side
    switches."""

    q: np.ndarray  # (frames, nq)
    m: np.ndarray  # (frames, arms)
    m_arm: np.ndarray  # (frames, arms): m on a fixed cell
    pos_err: np.ndarray  # (frames, arms) m
    frame_time_s: np.ndarray  # (frames,)
    switches: int

    def figures(self, cell: CellModel, m: np.ndarray) -> dict:
        """Mean and minimum of ``m`` (the run's ``m`` or ``m_arm``), mean position error, jerk p99 (every arm's
        joints, pooled), step p50 and the side switches."""
        q = self.q
        jerk = np.concatenate([np.linalg.norm(np.diff(q[:, a.q_idx], 3, axis=0) / DT**3, axis=1) for a in cell.arms])
        return {
            "m_mean": float(m.mean()),
            "m_min": float(m.min()),
            "pos_err_mm": float(np.mean(self.pos_err) * 1e3),
            "jerk_p99": float(np.percentile(jerk, 99)),
            "step_ms_p50": float(np.median(self.frame_time_s) * 1e3),
            "switches": self.switches,
        }


def solve(cell: CellModel, scenario: Scenario, poses: list[pin.SE3]) -> Solved:
    """The planner core started at home and stepped through ``poses`` at 144 Hz."""
    planner = Planner(cell, scenario)
    planner.start()
    q, m, m_arm, err, ft = [], [], [], [], []
    for pose in poses:
        out = planner.step(pose, DT)
        q.append(out.q)
        m.append(out.manipulability)
        m_arm.append(out.manipulability if out.manipulability_arm is None else out.manipulability_arm)
        err.append(out.pos_err)
        ft.append(out.frame_time_s)
    switches = int(getattr(getattr(planner, "steer", None), "switches", 0)) if scenario == "D" else 0
    return Solved(np.array(q), np.array(m), np.array(m_arm), np.array(err), np.array(ft), switches)


def cell_with_free_angle(name: str, changes: dict, *, whole_bound: bool = False) -> CellModel:
    """The cell with fields of its free_angle section changed (over the whole bound first, if ``whole_bound``),
    the section validated again as the cell file's would be."""
    cfg = load_cell_file(name)
    fa = cfg.free_angle.over_whole_bound() if whole_bound else cfg.free_angle
    fa = type(fa).model_validate(fa.model_copy(update=changes).model_dump())
    return CellModel(cfg.model_copy(update={"free_angle": fa}))


def run(cell_name: str, trajectory: str, scenario: Scenario, changes: dict, *, whole_bound: bool = True) -> dict:
    cell = cell_with_free_angle(cell_name, changes, whole_bound=whole_bound)
    solved = solve(cell, scenario, payload_poses(cell, trajectory))
    return solved.figures(cell, solved.m)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m analysis.d_candidates", description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, required=True, help="markdown table to write")
    ap.add_argument("--json", type=Path, help="the figures as JSON")
    args = ap.parse_args(argv)
    results: dict = {}
    for cell in CELLS:
        for traj in TRAJECTORIES:
            t0 = time.perf_counter()
            results[(cell, traj, "B")] = run(cell, traj, "B", {})
            for name, (_, changes) in CANDIDATES.items():
                results[(cell, traj, name)] = run(cell, traj, "D", changes, whole_bound=name != "held")
            print(f"{cell} {traj}: {time.perf_counter() - t0:.0f} s", file=sys.stderr, flush=True)
    lines = [
        "# Scenario D: the candidate formulations",
        "",
        "Made by `python -m analysis.d_candidates` (the planner's own solutions, no limiter; the paper's three "
        "trajectories, never `teleop_heldout`). Per cell and trajectory: mean m / minimum m / mean position "
        "error [mm] / jerk p99 [rad/s^3] / step p50 [ms] (a noisy machine: compare within a row only).",
        "",
        *[f"- `{name}`: {text}" for name, (text, _) in CANDIDATES.items()],
        "",
        "| cell | trajectory | B | " + " | ".join(f"`{n}`" for n in CANDIDATES) + " |",
        "|---|---|---|" + "---|" * len(CANDIDATES),
    ]
    for cell in CELLS:
        for traj in TRAJECTORIES:
            cells = []
            for name in ("B", *CANDIDATES):
                r = results[(cell, traj, name)]
                cells.append(
                    f"{r['m_mean']:.4f} / {r['m_min']:.4f} / {r['pos_err_mm']:.3g} / {r['jerk_p99']:.3g} / "
                    f"{r['step_ms_p50']:.2f}"
                )
            lines.append(f"| {cell} | {traj} | " + " | ".join(cells) + " |")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text("\n".join(lines) + "\n")
    if args.json:
        args.json.write_text(json.dumps({"|".join(k): v for k, v in results.items()}, indent=1) + "\n")
    print(f"wrote {args.out}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
