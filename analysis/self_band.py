"""Where along the free angle a UR5 arm's own links touch: the self-contact map behind scenario D's contact on
tilting payloads (issue 9).

For every frame of a trajectory and every free angle on a grid within the cells' bound, the fully constrained IK
(analysis/d_oracle.py's grid: each angle warm-started from its own solution of the frame before) gives the arm's
configuration; kinematics/self_contact.py's tables give the exact mesh distance of each pair two joints apart
there. The map shows the smallest of an arm's pairs over (time, angle), with the free angle D and B take in the
planner's own run drawn over it, and a summary per arm: how often the way from B's side (-bound) to +bound is
blocked, how often the arm at +bound is in a pocket (clear itself, the way back blocked), and how fast a
blockage comes (the frames from a clear way to one under 1 mm).

    python -m analysis.self_band [--trajectory teleop] [--step 2.5] [--out docs/results/plots/ur5_self_band.png]
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from kinematics import self_contact as sc
from services.planner.core.planner import Planner

from .d_candidates import DT, cell_with_bound, payload_poses
from .d_oracle import grid

CLEAR_M = 0.005  # a way whose smallest distance is under this is counted blocked
TOUCH_M = 0.001


def band(cell_name: str, trajectory: str, step_deg: float) -> dict:
    """The map (N, K, A) of each arm's smallest tabulated distance [m], the grid's angles [deg], and D's and B's
    free angles (N, A) [deg] in the planner's own runs."""
    cell = cell_with_bound(cell_name, None)
    pairs = sc.cell_self_pairs(cell)
    if not pairs.n_pairs:
        raise SystemExit(f"{cell_name}: its robot kinds have no self-contact tables (robots/self_contact/)")
    g = grid(cell, trajectory, step_deg=step_deg, keep_q=True)
    assert g.q is not None
    N, K, _ = g.q.shape
    A = len(cell.arms)
    dmap = np.full((N, K, A), np.inf)
    for i in range(N):
        for k in range(K):
            np.minimum.at(dmap[i, k], pairs.arm, sc.distances(pairs, g.q[i, k]))
        if i % 2000 == 0:
            print(f"self_band: {trajectory} frame {i} of {N}", flush=True)
    poses = payload_poses(cell, trajectory)
    phis = {}
    for scenario in ("D", "B"):
        planner = Planner(cell, scenario)
        planner.start()
        phis[scenario] = np.rad2deg([planner.step(p, DT).free_angle for p in poses])
    return {"map": dmap, "angles": g.angles_deg, "phi": phis, "arms": [a.name for a in cell.arms]}


def summary(b: dict) -> dict:
    """Per arm: the share of frames whose way from -bound to +bound is blocked (under CLEAR_M somewhere), the
    share in which the arm at +bound would sit in a pocket (itself clear, the way back blocked), D's frames
    within TOUCH_M by the map at D's own angle, and the median frames from a clear way to a touch."""
    dmap, angles, phi_d = b["map"], b["angles"], b["phi"]["D"]
    out = {}
    for a, name in enumerate(b["arms"]):
        way = dmap[:, :, a].min(axis=1)
        top = dmap[:, -1, a]
        at_d = dmap[np.arange(len(dmap)), np.abs(angles[None, :] - phi_d[:, a : a + 1]).argmin(axis=1), a]
        onsets = []
        clear_since = None
        for i, w in enumerate(way):
            if w >= CLEAR_M:
                clear_since = i
            elif w < TOUCH_M and clear_since is not None:
                onsets.append(i - clear_since)
                clear_since = None
        out[name] = {
            "way_blocked_share": float(np.mean(way < CLEAR_M)),
            "pocket_share": float(np.mean((top >= CLEAR_M) & (way < CLEAR_M))),
            "d_frames_touching": int(np.sum(at_d < TOUCH_M)),
            "d_frames_positive_half": int(np.sum(phi_d[:, a] > 0)),
            "onset_frames_median": float(np.median(onsets)) if onsets else None,
            "onsets": len(onsets),
        }
    return out


def plot(b: dict, trajectory: str, out: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    dmap, angles = b["map"], b["angles"]
    t = np.arange(len(dmap)) * DT
    fig, axes = plt.subplots(len(b["arms"]), 1, figsize=(11, 2.4 * len(b["arms"])), sharex=True)
    for a, ax in enumerate(np.atleast_1d(axes)):
        im = ax.pcolormesh(
            t, angles, 1e3 * dmap[:, :, a].T, cmap="magma", vmin=0, vmax=15, shading="nearest", rasterized=True
        )
        ax.plot(t, b["phi"]["D"][:, a], color="cyan", lw=0.8, label="D's free angle")
        ax.plot(t, b["phi"]["B"][:, a], color="lime", lw=0.8, ls="--", label="B's")
        ax.set_ylabel(f"{b['arms'][a]}\nfree angle [deg]")
        fig.colorbar(im, ax=ax, label="own links [mm]", pad=0.01)
    np.atleast_1d(axes)[0].legend(loc="upper right", fontsize=8)
    np.atleast_1d(axes)[-1].set_xlabel(f"{trajectory}: time [s]")
    fig.suptitle(
        "UR5 forearm/wrist_2 and the other pairs two joints apart: exact mesh distance along the free angle "
        "(black: contact)",
        fontsize=10,
    )
    fig.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m analysis.self_band", description=__doc__.splitlines()[0])
    ap.add_argument("--cell", default="ur5_trio")
    ap.add_argument("--trajectory", default="teleop")
    ap.add_argument("--step", type=float, default=2.5, help="grid step of the free angle [deg]")
    ap.add_argument("--out", type=Path, default=Path("docs/results/plots/ur5_self_band.png"))
    args = ap.parse_args(argv)
    if not (np.isfinite(args.step) and 0.5 <= args.step <= 15.0):
        ap.error(f"--step must be in [0.5, 15] degrees, got {args.step}")
    b = band(args.cell, args.trajectory, args.step)
    plot(b, args.trajectory, args.out)
    print(json.dumps({"trajectory": args.trajectory, "plot": str(args.out), "arms": summary(b)}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
