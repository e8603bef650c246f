"""Tabulate the exact mesh distance between an arm's links that sit two joints apart, for the self-contact model
(kinematics/self_contact.py): robots/self_contact/<kind>.npz.

Two links two joints apart (the UR5's forearm and wrist_2: the forearm hangs on the elbow, wrist_2 on wrist 2) move
against each other through those two joints only, so their distance is a function of two angles, periodic in
both. Each pair whose meshes come within REACH of each other anywhere on that torus gets a table of the distance
(coal, through Pinocchio's collision model of the URDF the simulator loads) on a STEP_DEG grid over [-180, 180)
degrees in both angles; contact reads 0 (coal gives no depth between meshes). Pairs further apart than REACH
everywhere are left out: no motion of those two joints brings them closer.

    python scripts/fit_self_contact.py [--kind ur5] [--out robots/self_contact] [--step-deg 2]
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np
import pinocchio as pin

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from kinematics.robots import urdf_path  # noqa: E402

REACH = 0.03  # m: a pair never closer than this on its torus is not tabulated
STEP_DEG = 2.0


def tables(kind: str, step_deg: float) -> dict:
    path = urdf_path(kind)
    model = pin.buildModelFromUrdf(str(path))
    geom = pin.buildGeomFromUrdf(
        model, str(path), pin.GeometryType.COLLISION, package_dirs=[str(p) for p in path.resolve().parents]
    )
    data, gdata = model.createData(), geom.createData()
    coal = pin.coal
    req = coal.DistanceRequest()
    objs = geom.geometryObjects
    grid = np.deg2rad(np.arange(-180.0, 180.0, step_deg))
    out: dict = {"pairs": [], "tables": []}
    for x in range(len(objs)):
        for y in range(x + 1, len(objs)):
            jx, jy = objs[x].parentJoint, objs[y].parentJoint
            if jy - jx != 2:
                continue
            joints = (jx + 1, jx + 2)  # Pinocchio joint ids of the two joints between the links
            t0 = time.time()
            table = np.empty((len(grid), len(grid)))
            q = pin.neutral(model)
            for i, a in enumerate(grid):
                for k, b in enumerate(grid):
                    q[model.idx_qs[joints[0]]], q[model.idx_qs[joints[1]]] = a, b
                    pin.updateGeometryPlacements(model, data, geom, gdata, q)
                    tx = coal.Transform3s(gdata.oMg[x].rotation, gdata.oMg[x].translation)
                    ty = coal.Transform3s(gdata.oMg[y].rotation, gdata.oMg[y].translation)
                    table[i, k] = coal.distance(objs[x].geometry, tx, objs[y].geometry, ty, req, coal.DistanceResult())
            name = f"{objs[x].name.rsplit('_', 1)[0]}-{objs[y].name.rsplit('_', 1)[0]}"
            print(
                f"{kind} {name}: joints {[model.names[j] for j in joints]}, min {table.min() * 1e3:.1f} mm, "
                f"{np.mean(table <= 0) * 100:.1f} % in contact ({time.time() - t0:.0f} s)",
                flush=True,
            )
            if table.min() >= REACH:
                continue
            out["pairs"].append(
                {
                    "links": name,
                    "joints": [model.idx_qs[j] for j in joints],
                    "joint_names": [model.names[j] for j in joints],
                }
            )
            out["tables"].append(table.astype(np.float32))
    out["step_deg"] = step_deg
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--kind", action="append", help="robot kind (default: ur5)")
    ap.add_argument("--out", type=Path, default=REPO / "robots" / "self_contact")
    ap.add_argument("--step-deg", type=float, default=STEP_DEG)
    args = ap.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    for kind in args.kind or ["ur5"]:
        t = tables(kind, args.step_deg)
        meta = {
            "kind": kind,
            "fitted_by": "scripts/fit_self_contact.py",
            "step_deg": t["step_deg"],
            "grid_start_deg": -180.0,
            "pairs": t["pairs"],
            "reach_m": REACH,
        }
        np.savez_compressed(args.out / f"{kind}.npz", meta=json.dumps(meta), tables=np.stack(t["tables"]))
        print(f"wrote {args.out / f'{kind}.npz'}: {len(t['pairs'])} pairs")
    return 0


if __name__ == "__main__":
    sys.exit(main())
