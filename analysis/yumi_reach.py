"""How far a YuMi's arms take the payload's turn while its differential-drive base holds its heading (issue 12).

On ``carry`` the payload turns +90 degrees about the vertical while it moves along x; a base that can only drive
along x (its heading, the carry's direction) and turns no further leaves its YuMi (no pan joint) to take the whole
turn in its arms. Measured on yumi_pair_diffdrive's yumi_a (yumi_b is the same robot half a turn round), its base
held at bearing 0 from the payload's centre (on its rest line: neither turned nor moved sideways) at distance r,
the payload at home turned by phi:

- **pose by pose** (``grid``): the two arms' worst position error at each (r, phi), the best of the IK started at
  the rest pose, the planner's start and the neighbouring grid points' solutions (two sweeps; whatever branch
  reaches it: an upper bound on what some arm configuration achieves there);
- **continued** (``continued``): phi from 0 in 0.5 degree steps with r = 0.6 m - approach sin^2(phi), each solve
  started at the last one's solution, the first at the planner's settled start (the arms as a replay moves them,
  on the branch they start on): the relative
  yaw at which an arm first leaves its handle by more than 1 mm, and the joints then within the IK's limit margin;
- **continued beside** (``beside``): the same, with the base (heading still held) moved to the side of its handles
  as well: the payload's centre at ``along = R_REST - r_h (1 - cos phi) - approach sin^2 phi`` ahead of it and
  ``gain r_h sin phi`` to its side, ``r_h`` the centre's distance to the mean of the robot's two handles at home.
  ``gain`` 1 and ``approach`` 0 is where the heading planner's reference (the handles' mean minus its rest offset)
  puts a base that has not turned; larger gains put it further to its handles' side.
- **continued corner** (``corner``, ``--corner``): what square2m's corners ask, the payload keeping its
  orientation while the base turns: the base's heading psi from its start from 0 towards +-115 degrees by 0.5,
  each solve from the last, the payload's centre at bearing -psi from the base (on its rest line turned with it)
  at ``R_REST - d sin^2 psi``: ``d`` > 0 the base nearer its handles (a base whose arc drove it towards them),
  < 0 further; and with the payload ``lag sin^2 psi`` further along its motion (the way the base turns: a base
  behind it). Where an arm first leaves its handle by more than 1 mm, and the error at 90-110 degrees.

    python -m analysis.yumi_reach --out docs/results/mobile/reach [--scenarios A,B] [--corner]

Writes ``<out>/yumi_reach.json`` and ``<out>/yumi_reach.png`` (with ``--corner``: ``<out>/yumi_corner.json`` only).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import cast

import numpy as np
import pinocchio as pin

from analysis.figures import save_figure
from kinematics.cell_model import CellModel
from schemas.options import Scenario
from services.planner.core.ik import CellIK
from services.planner.core.planner import Planner

CELL = "yumi_pair_diffdrive"
R_REST = 0.6  # m: the base's start to the payload's centre
ROBOT = "yumi_a"
R_GRID = np.round(np.arange(0.30, 0.701, 0.02), 3)
PHI_GRID_DEG = np.arange(-90.0, 90.1, 5.0)
APPROACHES = (0.0, 0.1, 0.18, 0.25)  # m nearer at a quarter turn
GAINS = (1.0, 1.5, 2.0, 2.5, 3.0)  # beside: the base's offset to its handles' side over the handles' own swing
BESIDE_APPROACHES = (0.0, 0.1, 0.2)  # m nearer at a quarter turn, beside the handles' swing
LOST_MM = 1.0
CORNER_D = (-0.1, -0.05, -0.04, -0.03, -0.02, -0.01, 0.0, 0.01, 0.02, 0.03, 0.04, 0.05, 0.1)  # m nearer at 90 deg
CORNER_LAG = ((0.0, 0.1), (0.0, 0.15), (0.0, 0.2), (0.03, 0.25), (0.09, 0.1))  # (d, lag) [m] at 90 deg
CORNER_TOP_DEG = 115.0


class Reach:
    """yumi_a's two arms with its base held at distance r on its rest line to the payload turned by phi."""

    def __init__(self, scenario: Scenario):
        self.cell = CellModel.load(CELL)
        self.ik = CellIK(self.cell)
        self.free = scenario != "A"
        self.rest = self.cell.rest_q.copy()
        self.base = next(b for b in self.cell.bases if b.robot == ROBOT)
        self.row = [tuple(r) for r in self.ik.diff_q.tolist()].index(tuple(self.base.q_idx.tolist()))
        self.hold = self.rest[self.ik.diff_q].copy()
        self.arm_q = np.concatenate([self.cell.arms[i].q_idx[3:] for i in self.base.arms])
        # where a replay's arms start: the planner's settled start at home (its multi-start IK, then the scenario's)
        self.start = Planner(self.cell, scenario).start()
        # the payload's centre to the mean of the robot's handles at home [m]
        targets = self.cell.handle_targets(self.cell.home)
        mean = np.mean([targets[i].translation[:2] for i in self.base.arms], axis=0)
        self.r_h = float(np.linalg.norm(mean - self.cell.home.translation[:2]))

    def solve(
        self, r: float, phi: float, seeds: list[np.ndarray], iterations: int = 100, side: float = 0.0
    ) -> tuple[float, np.ndarray]:
        """The worst of the two arms' position errors [m] and the solution, the best over ``seeds``; the payload's
        centre ``r`` ahead of the base and ``side`` to its left."""
        home = self.cell.home.translation
        payload = pin.SE3(pin.rpy.rpyToMatrix(0.0, 0.0, phi), home.copy())
        targets = self.cell.handle_targets(payload)
        hold = self.hold.copy()
        hold[self.row] = (home[0] - r, home[1] - side, 0.0)
        self.ik.hold = hold
        best = (np.inf, self.rest)
        for s in seeds:
            res = self.ik.solve(targets, s, self.rest, self.free, max_iterations=iterations)
            e = float(max(res.pos_err[i] for i in self.base.arms))
            if e < best[0]:
                best = (e, res.q.copy())
        return best

    def at_limits(self, q: np.ndarray) -> list[str]:
        names = [n for i in self.base.arms for n in self.cell.arms[i].joint_names[3:]]
        margin = self.ik.params.limit_margin
        lo, hi = self.cell.lower[self.arm_q] + margin, self.cell.upper[self.arm_q] - margin
        x = q[self.arm_q]
        return [n for n, v, a, b in zip(names, x, lo, hi) if v <= a + 1e-3 or v >= b - 1e-3]


def grid(reach: Reach) -> np.ndarray:
    """(R, PHI) worst position error [mm], pose by pose; phi outwards from 0, each point seeded by the rest pose
    and its solved neighbours."""
    err = np.full((len(R_GRID), len(PHI_GRID_DEG)), np.nan)
    sol: dict[tuple[int, int], np.ndarray] = {}
    k0 = int(np.argmin(np.abs(PHI_GRID_DEG)))
    order = [k0] + [k for d in range(1, len(PHI_GRID_DEG)) for k in (k0 + d, k0 - d) if 0 <= k < len(PHI_GRID_DEG)]
    for k in order:
        for i, r in enumerate(R_GRID):
            seeds = [reach.rest, reach.start] + [sol[n] for n in ((i - 1, k), (i, k - 1), (i, k + 1)) if n in sol]
            e, q = reach.solve(float(r), np.deg2rad(PHI_GRID_DEG[k]), seeds)
            err[i, k], sol[(i, k)] = 1e3 * e, q
    # a second sweep from all four neighbours: a point the first sweep's seeds left on a poor branch
    for k in order:
        for i, r in enumerate(R_GRID):
            around = [(i - 1, k), (i + 1, k), (i, k - 1), (i, k + 1)]
            seeds = [sol[n] for n in around if n in sol and err[n] < err[i, k]]
            if seeds:
                e, q = reach.solve(float(r), np.deg2rad(PHI_GRID_DEG[k]), seeds)
                if 1e3 * e < err[i, k]:
                    err[i, k], sol[(i, k)] = 1e3 * e, q
    return err


def continued(reach: Reach, approach: float, sign: float) -> dict:
    """phi from 0 towards ``sign`` * 90 degrees, r = R_REST - approach sin^2 phi, each solve from the last: where an
    arm first leaves its handle by more than LOST_MM, the joints then at their limits, and the error at 90."""
    q, lost, joints, e = reach.start, None, [], 0.0
    for deg in np.arange(0.0, 90.01, 0.5):
        phi = np.deg2rad(sign * deg)
        e, q = reach.solve(R_REST - approach * np.sin(phi) ** 2, phi, [q])
        if lost is None and 1e3 * e > LOST_MM:
            lost, joints = sign * deg, reach.at_limits(q)
    return {
        "approach_m": approach,
        "direction": sign,
        "lost_at_deg": lost,
        "joints_at_limits": joints,
        "err_at_90_mm": 1e3 * e,
    }


def beside(reach: Reach, gain: float, approach: float, sign: float, step_deg: float = 0.5) -> dict:
    """phi from 0 towards ``sign`` * 90 degrees in ``step_deg`` steps, each solve from the last, the base (not
    turned) with the payload's centre ``R_REST - r_h (1 - cos phi) - approach sin^2 phi`` ahead of it and
    ``gain r_h sin phi`` to its left (its handles' side): where an arm first leaves its handle by more than
    LOST_MM, how many degrees of the way are over it, the worst error on the way and the error at 90."""
    q, lost, worst, e, over = reach.start, None, 0.0, 0.0, 0
    for deg in np.arange(0.0, 90.0 + 1e-9, step_deg):
        phi = np.deg2rad(sign * deg)
        along = R_REST - reach.r_h * (1.0 - np.cos(phi)) - approach * np.sin(phi) ** 2
        e, q = reach.solve(along, phi, [q], side=gain * reach.r_h * np.sin(phi))
        e *= 1e3
        worst = max(worst, e)
        over += e > LOST_MM
        if lost is None and e > LOST_MM:
            lost = sign * deg
    return {
        "gain": gain,
        "approach_m": approach,
        "direction": sign,
        "lost_at_deg": lost,
        "over_deg": over * step_deg,
        "worst_mm": worst,
        "err_at_90_mm": e,
    }


def corner(reach: Reach, d: float, sign: float, lag: float = 0.0, step_deg: float = 0.5) -> dict:
    """The base's heading psi from 0 towards ``sign`` * CORNER_TOP_DEG in ``step_deg`` steps, each solve from the
    last, the payload (its orientation kept: relative yaw -psi) with its centre at bearing -psi from the base at
    ``R_REST - d sin^2 psi``, and ``lag sin^2 psi`` further along the payload's motion (the base's start left,
    ``sign`` +, or right): where an arm first leaves its handle by more than LOST_MM, the joints then at their
    limits, and the error at 90 to 110 degrees."""
    q, lost, joints, errs = reach.start, None, [], {}
    for deg in np.arange(0.0, CORNER_TOP_DEG + 1e-9, step_deg):
        psi = np.deg2rad(sign * deg)
        w = np.sin(psi) ** 2
        rho = R_REST - d * w
        # the payload's motion, (0, sign) where the base started, in the turned base's frame
        mx, my = sign * np.sin(psi), sign * np.cos(psi)
        x, y = rho * np.cos(psi) + lag * w * mx, -rho * np.sin(psi) + lag * w * my
        e, q = reach.solve(x, -psi, [q], side=y)
        errs[float(deg)] = 1e3 * e
        if lost is None and 1e3 * e > LOST_MM:
            lost, joints = sign * deg, reach.at_limits(q)
    return {
        "d_m": d,
        "lag_m": lag,
        "direction": sign,
        "lost_at_deg": lost,
        "joints_at_limits": joints,
        "err_mm": {str(int(a)): round(errs[float(a)], 4) for a in (90, 95, 100, 105, 110)},
    }


def plot(results: dict, path: Path) -> None:
    from matplotlib.figure import Figure

    scen = list(results)
    fig = Figure(figsize=(6 * len(scen), 4.6))
    axes = fig.subplots(1, len(scen), squeeze=False)
    for ax, s in zip(axes[0], scen):
        err = np.array(results[s]["grid_mm"])
        im = ax.pcolormesh(PHI_GRID_DEG, R_GRID, np.log10(np.maximum(err, 1e-3)), vmin=-2, vmax=2.5, shading="nearest")
        ax.contour(PHI_GRID_DEG, R_GRID, err, levels=[1.0, 5.0], colors=["w", "k"], linewidths=1)
        for c in results[s]["continued"]:
            if c["lost_at_deg"] is not None:
                ax.axvline(c["lost_at_deg"], color="r", lw=0.8, ls="--")
        ax.set(
            title=f"{s}: pose by pose (contours 1, 5 mm); red: lost, continued from the start",
            xlabel="payload yaw relative to the base [deg]",
            ylabel="base to payload centre [m]",
        )
        fig.colorbar(im, ax=ax, label="log10 worst position error [mm]")
    save_figure(fig, path, dpi=90, tight=True)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m analysis.yumi_reach", description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", type=Path, required=True, help="output directory")
    ap.add_argument("--scenarios", default="A,B", help="comma-separated of A, B (B: free rotation about the bar)")
    ap.add_argument("--corner", action="store_true", help="the continued corner paths only (yumi_corner.json)")
    args = ap.parse_args(argv)
    scenarios = [s.strip() for s in args.scenarios.split(",") if s.strip()]
    if not scenarios or any(s not in ("A", "B") for s in scenarios):
        ap.error(f"--scenarios: A and/or B, got {args.scenarios!r}")
    if args.corner:
        out = {}
        for s in scenarios:
            reach = Reach(cast(Scenario, s))
            paths = [(d, 0.0) for d in CORNER_D] + list(CORNER_LAG)
            out[s] = [corner(reach, d, sign, lag) for sign in (1.0, -1.0) for d, lag in paths]
            for c in out[s]:
                print(s, c, flush=True)
        args.out.mkdir(parents=True, exist_ok=True)
        meta = {"cell": CELL, "robot": ROBOT, "r_rest_m": R_REST, "top_deg": CORNER_TOP_DEG, "lost_mm": LOST_MM}
        (args.out / "yumi_corner.json").write_text(json.dumps(meta | {"scenarios": out}, indent=1) + "\n")
        return 0
    results = {}
    for s in scenarios:
        reach = Reach(cast(Scenario, s))
        err = grid(reach)
        cont = [continued(reach, a, sign) for sign in (1.0, -1.0) for a in APPROACHES]
        side = [beside(reach, g, a, sign) for sign in (1.0, -1.0) for g in GAINS for a in BESIDE_APPROACHES]
        best = np.nanmin(err, axis=0)
        results[s] = {
            "grid_mm": err.round(4).tolist(),
            "best_over_r_mm": dict(zip(PHI_GRID_DEG.tolist(), best.round(4).tolist())),
            "continued": cont,
            "beside": side,
        }
        for c in cont + side:
            print(s, c)
        print(s, "pose by pose, best over r [mm]:", {int(p): round(float(b), 3) for p, b in zip(PHI_GRID_DEG, best)})
    args.out.mkdir(parents=True, exist_ok=True)
    meta = {"cell": CELL, "robot": ROBOT, "r_m": R_GRID.tolist(), "phi_deg": PHI_GRID_DEG.tolist(), "r_h_m": reach.r_h}
    (args.out / "yumi_reach.json").write_text(json.dumps(meta | {"scenarios": results}, indent=1) + "\n")
    plot(results, args.out / "yumi_reach.png")
    return 0


if __name__ == "__main__":
    sys.exit(main())
