"""m(q) along the free rotation: the measurement that explains when the manipulability step can act.

For each arm, the fully constrained IK is solved with the handle target turned about its bar by φ, and m is
recorded. The gain one step of size Δt can make is about |dm/dφ|·Δt; the paper keeps a step only if that gain
exceeds θ_m. Where the nominal grasp sits near a minimum of m(φ) the gain is second order and the rule never
fires; where the free angle is pinned at its bound, the better side is out of reach.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pinocchio as pin

from analysis.figures import save_figure
from kinematics.cell_model import CellModel
from kinematics.manipulability import manipulability
from services.planner.core.ik import CellIK


def sweep(
    cell: CellModel, payload: pin.SE3 | None = None, step_deg: float = 2.5, bound_deg: float | None = None
) -> dict:
    """``bound_deg``: the bound to measure against (default the cell's ik.free_angle_bound_deg); the sweep
    runs 15 degrees past it."""
    payload = cell.home if payload is None else payload
    bound = cell.config.ik.free_angle_bound_deg if bound_deg is None else bound_deg
    ik = CellIK(cell)
    targets = cell.handle_targets(payload)
    q0 = ik.solve(targets, cell.rest_q, cell.rest_q, free=False, max_iterations=300).q
    span = bound + 15.0
    angles = np.arange(0.0, span + 1e-9, step_deg)
    m_by_angle: dict[float, np.ndarray] = {}
    for sign in (1.0, -1.0):
        q = q0
        for a in angles:
            turn = pin.SE3(pin.rpy.rpyToMatrix(np.deg2rad(sign * a), 0, 0), np.zeros(3))
            r = ik.solve([t * turn for t in targets], q, cell.rest_q, free=False, max_iterations=100)
            q = r.q
            m_by_angle[round(sign * a, 6)] = manipulability(r.evaluation.jac_local)
    phis = np.array(sorted(m_by_angle))
    m = np.array([m_by_angle[p] for p in phis])  # (P, A)
    dt = cell.config.manipulability.dt
    theta = cell.config.manipulability.theta_m
    slope = np.gradient(m, np.deg2rad(phis), axis=0)
    inside = np.abs(phis) <= bound + 1e-9
    arms = []
    for i, arm in enumerate(cell.arms):
        mi, si = m[inside, i], slope[inside, i]
        k0 = int(np.argmin(np.abs(phis[inside])))
        arms.append(
            {
                "arm": arm.name,
                "m_nominal": float(mi[k0]),
                "m_best_within_bound": float(mi.max()),
                "phi_best_deg": float(phis[inside][int(np.argmax(mi))]),
                "step_gain_at_nominal": float(abs(si[k0]) * dt),
                "step_gain_max_within_bound": float(np.abs(si).max() * dt),
            }
        )
    return {
        "cell": cell.config.name,
        "dt": dt,
        "theta_m": theta,
        "bound_deg": bound,
        "phi_deg": phis.tolist(),
        "m": m.T.tolist(),
        "arms": arms,
    }


def plot(results: list[dict], path: Path) -> None:
    from matplotlib.figure import Figure

    fig = Figure(figsize=(6 * len(results), 4))
    axes = fig.subplots(1, len(results), squeeze=False)
    for ax, res in zip(axes[0], results):
        for arm, m in zip(res["arms"], res["m"]):
            ax.plot(res["phi_deg"], m, label=arm["arm"])
        for b in (-res["bound_deg"], res["bound_deg"]):
            ax.axvline(b, color="grey", ls="--", lw=0.8)
        ax.set_title(f"{res['cell']}: m along the free rotation at home\n(Δt={res['dt']}, θ_m={res['theta_m']})")
        ax.set_xlabel("rotation about the handle bar φ [deg]")
        ax.set_ylabel("m(q)")
        ax.legend(fontsize=7)
        ax.grid(alpha=0.3)
    save_figure(fig, path, dpi=110, tight=True)


def main(argv: list[str] | None = None) -> int:
    import argparse

    parser = argparse.ArgumentParser(description="m(q) along the free rotation about each handle, at home")
    parser.add_argument("--cells", default="ur5_trio,yumi_pair")
    parser.add_argument("--out", default="out/landscape", help="directory for landscape.json and landscape.png")
    parser.add_argument(
        "--bound",
        type=float,
        default=None,
        help="the bound [deg] (default: each cell's); swept 15 past it",
    )
    args = parser.parse_args(argv)
    if args.bound is not None and not (np.isfinite(args.bound) and 0.0 < args.bound <= 165.0):
        parser.error("--bound must be in (0, 165] degrees (the sweep goes 15 past it, log3 is singular at 180)")
    results = [sweep(CellModel.load(c), bound_deg=args.bound) for c in args.cells.split(",")]
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "landscape.json").write_text(json.dumps(results, indent=1))
    plot(results, out / "landscape.png")
    for r in results:
        for a in r["arms"]:
            print(
                f"{r['cell']:10s} {a['arm']:13s} m(0)={a['m_nominal']:.4f} best {a['m_best_within_bound']:.4f} at "
                f"{a['phi_best_deg']:+.1f} deg; step gain at 0 {a['step_gain_at_nominal']:.1e}, max "
                f"{a['step_gain_max_within_bound']:.1e} vs theta_m {r['theta_m']:.0e}"
            )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
