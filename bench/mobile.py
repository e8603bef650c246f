"""Planner step time on the mobile cells against their fixed cell (``make bench``'s ``mobile_step_ms`` key): each
mobile cell and ``ur5_trio`` on the same trajectories, scenarios A-D, in alternating rounds, each solver's median
round by p50 kept. On ``circle`` (within the fixed arms' reach) both solve the same task with 3 more joints an arm
on the mobile cell; on ``carry`` the fixed cell cannot follow (its step then runs to max_iterations), so the ratio
there is given but the circle's is the one the target reads.

pink's OmniwheelTask peer (``bench/pink_peer.py``'s ``run_pink_omni``) runs on the omni cell in the same rounds, on
the same targets: its step time, error, m (arm alone and with its base), jerk, the bases' velocity use and the
wheels' speeds under ``pink_omni``, our omni cell's step p50 over its under ``ours_over_pink_omni_p50``."""

from __future__ import annotations

from kinematics.cell_model import CellModel
from schemas.options import Scenario

from .common import payload_poses
from .pink_peer import run_pink_omni
from .planner_step import run_planner

PAIRS = {
    "ur5_trio_omni": "ur5_trio",
    "ur5_trio_diffdrive": "ur5_trio",
    # each YuMi on its base: one IK block of 3 + 7 + 7 joints with both arms' residuals
    "yumi_pair_omni": "yumi_pair",
    "yumi_pair_diffdrive": "yumi_pair",
}
TRAJECTORIES = ("circle", "carry")
SCENARIOS: tuple[Scenario, ...] = ("A", "B", "C", "D")
TARGET_RATIO = 1.5  # a mobile cell's step p50 over its fixed cell's, on circle
PINK_OMNI = "ur5_trio_omni"  # the cell pink's OmniwheelTask peer runs on


def _median(rounds: list[dict]) -> dict:
    r = sorted(rounds, key=lambda x: x["p50"])[len(rounds) // 2]
    keep = (
        "p50",
        "p99",
        "mean",
        "iterations_mean",
        "pos_err_mm_mean",
        "pos_err_mm_max",
        "m_mean",
        "jerk_p99",
        "frames",
    )
    return {k: r[k] for k in keep} | {"round_p50": [x["p50"] for x in rounds]}


def run(rounds: int, frames: int | None = None, log=print) -> dict:
    cells = {name: CellModel.load(name) for name in {*PAIRS, *PAIRS.values()}}
    out: dict = {"pairs": PAIRS, "target_ratio_circle_p50_max": TARGET_RATIO, "ms": {}, "ratio_p50": {}}
    out["pink_omni"], out["ours_over_pink_omni_p50"] = {}, {}
    for traj in TRAJECTORIES:
        per: dict = {name: {sc: [] for sc in SCENARIOS} for name in cells}
        peer: list[dict] = []
        for k in range(rounds):
            for sc in SCENARIOS:
                for name, cell in cells.items():
                    r = run_planner(cell, sc, payload_poses(cell, traj, frames))
                    per[name][sc].append(r)
                    log(f"mobile bench {traj} {name} {sc} [{k + 1}/{rounds}]: p50 {r['p50']:.3f} ms")
            peer.append(run_pink_omni(cells[PINK_OMNI], payload_poses(cells[PINK_OMNI], traj, frames)))
            log(
                f"mobile bench {traj} {PINK_OMNI} pink OmniwheelTask [{k + 1}/{rounds}]: p50 {peer[-1]['p50']:.3f} ms,"
                f" err {peer[-1]['pos_err_mm']['mean']:.3f} mm mean, {peer[-1]['pos_err_mm']['max']:.3f} max"
            )
        out["ms"][traj] = {name: {sc: _median(rs) for sc, rs in v.items()} for name, v in per.items()}
        chosen = sorted(peer, key=lambda x: x["p50"])[len(peer) // 2]
        out["pink_omni"][traj] = chosen | {"round_p50": [x["p50"] for x in peer]}
        out["ours_over_pink_omni_p50"][traj] = {
            sc: out["ms"][traj][PINK_OMNI][sc]["p50"] / chosen["p50"] for sc in SCENARIOS
        }
        out["ratio_p50"][traj] = {
            m: {sc: out["ms"][traj][m][sc]["p50"] / out["ms"][traj][f][sc]["p50"] for sc in SCENARIOS}
            for m, f in PAIRS.items()
        }
    out["meets_target"] = {m: all(r <= TARGET_RATIO for r in out["ratio_p50"]["circle"][m].values()) for m in PAIRS}
    return out
