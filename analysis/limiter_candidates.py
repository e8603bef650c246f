"""The command limiter's candidates against each other, on scenario D's teleoperation runs: the lag behind the
operator (tool against the operator's handle target), the payload drift and deformation, jerk p99 and limit use.

    python -m analysis.limiter_candidates [--cells ur5_trio,yumi_pair] [--trajectory teleop] [--out FILE.md]

Joint-stage candidates run on the planner's own solutions (one planner run per cell: the limiter does not feed
back into the planner); the payload-stage candidates (``services/planner/core/payload_limiter.py``: the payload
target limited before the IK, the joint limiter after it) plan again per candidate. Slow: ~1 min a joint
candidate, ~4 a payload one on this 2-core machine.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

import numpy as np

from kinematics.cell_model import CellModel, se3_from_xyz_quat
from services.planner.core.limiter import JointLimiter
from services.planner.core.payload_limiter import PayloadLimiter
from services.planner.replay import _prepare

from . import metrics

BEFORE: dict[str, Any] = {"window": 3, "catch_up_s": 0.1, "over_limit": "rest", "rest_tol": 0.0}
JOINT_CANDIDATES: dict[str, dict[str, Any]] = {
    "before: 3-point fit, at rest beyond the limits, 0.1 s loop": BEFORE,
    "+ rest test (held targets reached)": {**BEFORE, "rest_tol": 1e-9},
    "7-point fit, 0.1 s loop": {**BEFORE, "window": 7},
    "clip beyond the limits, 0.1 s loop": {**BEFORE, "over_limit": "clip"},
    "0.5 s loop, 3-point fit, at rest beyond the limits": {**BEFORE, "rest_tol": 1e-9, "catch_up_s": 0.5},
    "0.5 s loop, 3-point fit, clip": {"window": 3, "catch_up_s": 0.5, "over_limit": "clip"},
    "0.25 s loop, 7-point fit, clip": {"window": 7, "catch_up_s": 0.25, "over_limit": "clip"},
    "0.5 s loop, 7-point fit, clip (chosen)": {},
    "1.0 s loop, 7-point fit, clip": {"catch_up_s": 1.0},
}
PAYLOAD_CANDIDATES = {
    "payload stage 0.6 m/s, 2 m/s², 20 m/s³; 1.5 rad/s, 6 rad/s², 60 rad/s³": ((0.6, 2.0, 20.0), (1.5, 6.0, 60.0)),
    "payload stage 0.8 m/s, 3 m/s², 60 m/s³; 2 rad/s, 10 rad/s², 200 rad/s³": ((0.8, 3.0, 60.0), (2.0, 10.0, 200.0)),
}


def evaluate(cell: CellModel, q: np.ndarray, handle_xyz: np.ndarray, dt: float) -> dict:
    t = np.arange(len(q)) * dt
    q_arms = [q[:, a.q_idx] for a in cell.arms]
    tool = np.array([[m.translation for m in cell.tool_poses(qk)] for qk in q])
    lag = metrics.position_error_mm(tool, handle_xyz)
    v, acc, jerk = cell.joint_limits()
    limits: list[tuple[np.ndarray, ...]] = [(v[a.q_idx], acc[a.q_idx], jerk[a.q_idx]) for a in cell.arms]
    use = metrics.limit_use(q_arms, t, limits, [(a.lower, a.upper) for a in cell.arms])
    return {
        "lag_mm": metrics.distribution(lag),
        "drift_mm": metrics.distribution(metrics.payload_drift_mm(tool, handle_xyz)),
        "deformation_mm": metrics.distribution(metrics.payload_deformation_mm(tool, handle_xyz)),
        "jerk": metrics.distribution(metrics.derivative_norms(q_arms, t, 3)),
        "limit_use": use,
    }


def _plan(cell_name: str, trajectory: str, payload: PayloadLimiter | None, joint_kw: dict | None):
    frames, cell, planner = _prepare(trajectory, cell_name, "D", None, None)
    q0 = planner.start().copy()
    dt = 1.0 / frames.rate_hz
    joints = None if joint_kw is None else JointLimiter(*cell.joint_limits(), lower=cell.lower, upper=cell.upper)
    if joints is not None:
        joints.reset(q0)
    if payload is not None:
        payload.reset(cell.home)
    q, handles = np.empty((len(frames), cell.nq)), np.empty((len(frames), len(cell.arms), 3))
    for k in range(len(frames)):
        goal = se3_from_xyz_quat(frames.position[k], frames.quat_xyzw[k])
        handles[k] = [h.translation for h in cell.handle_targets(goal)]
        out = planner.step(goal if payload is None else payload(goal, dt), dt)
        q[k] = out.q if joints is None else joints(out.q, dt).q
    return cell, q0, q, handles, dt


def run(cells: list[str], trajectory: str) -> list[dict]:
    rows = []
    for cell_name in cells:
        cell, q0, solutions, handles, dt = _plan(cell_name, trajectory, None, None)
        rows.append({"cell": cell_name, "candidate": "no limiter", **evaluate(cell, solutions, handles, dt)})
        for name, kw in JOINT_CANDIDATES.items():
            v, a, j = cell.joint_limits()
            lim = JointLimiter(v, a, j, lower=cell.lower, upper=cell.upper, **kw)
            lim.reset(q0)
            q = np.array([lim(s, dt).q for s in solutions])
            rows.append({"cell": cell_name, "candidate": name, **evaluate(cell, q, handles, dt)})
            print(json.dumps(rows[-1]["lag_mm"] | {"candidate": name}), file=sys.stderr, flush=True)
        for name, (linear, angular) in PAYLOAD_CANDIDATES.items():
            _, _, q, _, _ = _plan(cell_name, trajectory, PayloadLimiter(linear, angular), {})
            rows.append({"cell": cell_name, "candidate": name, **evaluate(cell, q, handles, dt)})
    return rows


def markdown(rows: list[dict], trajectory: str) -> str:
    out = [
        f"Scenario D, `{trajectory}`: lag = tool against the operator's handle target, drift = the tools' "
        "arrangement against the targets' (centroids removed), deformation = against the best rigid copy of it "
        "(what would strain a rigid payload); limit use v / a / j / position past.",
        "",
        "| cell | candidate | lag mean / p99 [mm] | drift p99 [mm] | deformation mean / p99 / max [mm] | "
        "jerk p99 [rad/s^3] | limit use |",
        "|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        u = r["limit_use"]
        out.append(
            f"| {r['cell']} | {r['candidate']} | {r['lag_mm']['mean']:.2f} / {r['lag_mm']['p99']:.1f} | "
            f"{r['drift_mm']['p99']:.1f} | {r['deformation_mm']['mean']:.2f} / {r['deformation_mm']['p99']:.1f} / "
            f"{r['deformation_mm']['max']:.1f} | {r['jerk']['p99']:.3g} | "
            f"{u['vel']:.3f} / {u['acc']:.3f} / {u['jerk']:.3f} / {u['position']:.3g} |"
        )
    return "\n".join(out) + "\n"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m analysis.limiter_candidates", description=__doc__.split("\n\n")[0])
    parser.add_argument("--cells", default="ur5_trio,yumi_pair")
    parser.add_argument("--trajectory", default="teleop", choices=("circle", "square", "teleop", "teleop_heldout"))
    parser.add_argument("--out", type=Path, help="markdown file (a .json beside it)")
    args = parser.parse_args(argv)
    cells = [c.strip() for c in args.cells.split(",") if c.strip()]
    bad = [c for c in cells if c not in ("ur5_trio", "yumi_pair")]
    if bad or not cells:
        parser.error(f"--cells: choose from ur5_trio, yumi_pair, got {args.cells!r}")
    rows = run(cells, args.trajectory)
    md = markdown(rows, args.trajectory)
    print(md)
    if args.out is not None:
        args.out.write_text(md)
        args.out.with_suffix(".json").write_text(json.dumps(rows, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
