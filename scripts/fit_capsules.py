"""Fit capsules (a segment and a radius) around each robot kind's collision geometry, conservatively, for the
capsule clearance model (kinematics/capsules.py): robots/capsules/<kind>.yaml.

Each collision object of the URDF (Pinocchio's collision model: a mesh's triangles; a cylinder or a box as a
polyhedron around it) is covered by one or more capsules, each holding every vertex of a cluster of the
triangles (bisected to 15 mm first), so each triangle lies in one capsule (a capsule is convex) and the surface is
inside their union, never outside. A capsule's axis is searched (Nelder-Mead over its direction and offset from
the principal axis) for the smallest volume; its radius is the points' largest distance from the axis and its
segment the shortest whose end hemispheres hold every point past it. The clusters start as k-means of the
triangles' centroids and are reassigned, Lloyd-like, to the capsule whose segment is nearest to a triangle's
farthest vertex. A mesh takes up to MAX_PIECES capsules while each more one cuts the fit's excess (how far the
capsules' surface lies outside the mesh's, its 90th percentile) below SPLIT_GAIN of the last; PIECES overrides
that where the guard's measurement chose (the UR5's wrist_2). The file records each link's excess (p90 and max)
and its capsules' volume over its points' convex hull (scipy, no mesh library).

    python scripts/fit_capsules.py [--kind ur5 --kind yumi] [--out robots/capsules]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
import pinocchio as pin
import yaml
from scipy.cluster.vq import kmeans2
from scipy.optimize import minimize
from scipy.spatial import ConvexHull, cKDTree

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from kinematics.robots import urdf_path  # noqa: E402

SPLIT_GAIN = 0.85  # more capsules are kept where they leave less than this share of the excess (p90)
MAX_PIECES = 4
# Pieces chosen by what the guard needs rather than by the excess: the UR5's wrist_2 in two capsules resolves its
# gap to the forearm (14 mm as meshes at the nominal grasp, contact at the bound on teleop): over every 15th frame
# of D's teleop run, its capsule distance against coal's follows it with correlation 0.97 (one capsule: 0.51,
# the capsules overlapping at the nominal grasp), contact at -6.6 mm, the capsules 2.3-10.7 mm inside the meshes.
PIECES = {("ur5", "wrist_2_link_0"): 2}
EDGE = 0.015  # m: the longest triangle edge the clusters see
SAFETY = 1e-4  # m added to every radius: the polygonised rims of primitives, rounding
RIM_POINTS = 128


def object_surface(obj: pin.GeometryObject) -> tuple[np.ndarray, np.ndarray]:
    """(points (n, 3), triangles (t, 3)): the object's surface in its parent joint's frame (a primitive's as a
    polyhedron around it)."""
    g = obj.geometry
    kind = type(g).__name__
    n = RIM_POINTS
    if kind.startswith("BVHModel"):
        local = np.array(g.vertices()) * np.asarray(obj.meshScale)
        tris = np.array([[g.tri_indices(i)[k] for k in range(3)] for i in range(g.num_tris)], dtype=np.int64)
    elif kind == "Cylinder":
        # a polygon's edges cut inside the circle by r (1 - cos(pi / n)): its vertices on a circle that much wider
        r, h = g.radius / np.cos(np.pi / n), g.halfLength
        a = np.linspace(0, 2 * np.pi, n, endpoint=False)
        rim = np.c_[r * np.cos(a), r * np.sin(a)]
        local = np.r_[np.c_[rim, np.full(n, -h)], np.c_[rim, np.full(n, h)], [[0, 0, -h], [0, 0, h]]]
        i, j = np.arange(n), (np.arange(n) + 1) % n
        tris = np.r_[np.c_[i, j, n + i], np.c_[j, n + j, n + i], np.c_[i, j, np.full(n, 2 * n)],
                     np.c_[n + i, n + j, np.full(n, 2 * n + 1)]]  # fmt: skip
    elif kind == "Box":
        s = np.asarray(g.halfSide)
        local = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], dtype=float) * s
        quads = [(0, 1, 3, 2), (4, 5, 7, 6), (0, 1, 5, 4), (2, 3, 7, 6), (0, 2, 6, 4), (1, 3, 7, 5)]
        tris = np.array([t for a, b, c, d in quads for t in ((a, b, c), (a, c, d))], dtype=np.int64)
    else:
        raise ValueError(f"{obj.name}: no capsule fit for geometry {kind}")
    M = obj.placement
    return local @ M.rotation.T + M.translation, tris


def capsule_around(points: np.ndarray, axis: np.ndarray, centre: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
    """The smallest capsule about the line (centre, axis) holding every point: (a, b, radius)."""
    u = axis / np.linalg.norm(axis)
    rel = points - centre
    z = rel @ u
    r2 = np.maximum(np.einsum("ij,ij->i", rel, rel) - z * z, 0.0)
    R = float(np.sqrt(r2.max()))
    slack = np.sqrt(np.maximum(R * R - r2, 0.0))
    top, bottom = float(np.max(z - slack)), float(np.min(z + slack))
    if top < bottom:  # every point within one sphere: a segment of length 0 at its middle
        top = bottom = 0.5 * (top + bottom)
    return centre + bottom * u, centre + top * u, R


def volume(a: np.ndarray, b: np.ndarray, r: float) -> float:
    return float(np.pi * r * r * np.linalg.norm(b - a) + 4.0 / 3.0 * np.pi * r**3)


def fit_one(points: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
    """The smallest-volume capsule holding ``points`` (a local search from the principal axis)."""
    c0 = points.mean(axis=0)
    if len(points) < 3:
        return c0, c0, float(np.linalg.norm(points - c0, axis=1).max())
    _, _, vt = np.linalg.svd(points - c0, full_matrices=False)
    e0, e1, e2 = vt

    def unpack(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        axis = e0 + x[0] * e1 + x[1] * e2
        return axis, c0 + x[2] * e1 + x[3] * e2

    def cost(x: np.ndarray) -> float:
        return volume(*capsule_around(points, *unpack(x)))

    best = min(
        (minimize(cost, x0, method="Nelder-Mead", options={"xatol": 1e-6, "fatol": 1e-10, "maxiter": 4000})
         for x0 in (np.zeros(4), np.array([0.1, 0, 0, 0]))),
        key=lambda res: res.fun,
    )  # fmt: skip
    return capsule_around(points, *unpack(best.x))


def subdivided(points: np.ndarray, tris: np.ndarray, edge: float) -> tuple[np.ndarray, np.ndarray]:
    """The triangles bisected at their longest edge until no edge is longer than ``edge`` [m]: the same surface
    (every new vertex on it), in pieces a cluster can hold without spanning the link (a tube's long slivers)."""
    pts = [p for p in points]
    out = []
    todo = [tuple(t) for t in tris]
    while todo:
        a, b, c = todo.pop()
        ab, bc, ca = (np.linalg.norm(pts[x] - pts[y]) for x, y in ((a, b), (b, c), (c, a)))
        longest = max(ab, bc, ca)
        if longest <= edge:
            out.append((a, b, c))
            continue
        if longest == ab:
            a, b, c = a, b, c
        elif longest == bc:
            a, b, c = b, c, a
        else:
            a, b, c = c, a, b
        pts.append(0.5 * (pts[a] + pts[b]))
        m = len(pts) - 1
        todo += [(a, m, c), (m, b, c)]
    return np.array(pts), np.array(out, dtype=np.int64)


def _seg_dist(points: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    d = b - a
    dd = float(d @ d)
    t = np.zeros(len(points)) if dd < 1e-18 else np.clip((points - a) @ d / dd, 0.0, 1.0)
    return np.linalg.norm(points - (a + t[:, None] * d), axis=1)


def fit_clusters(points: np.ndarray, tris: np.ndarray, pieces: int, seed: int = 0, rounds: int = 8) -> list:
    """``pieces`` capsules over the (subdivided) triangles: clusters of them, each capsule around every vertex of
    its cluster's triangles (so each triangle lies in one capsule and the union holds the whole surface). The
    clusters start as k-means of the centroids and are then reassigned, Lloyd-like, each triangle to the capsule
    whose segment is nearest to its farthest vertex, and the capsules fitted again, while the volumes' sum falls:
    a tube's triangles then gather about the tube's axis and a housing's about its own."""
    if pieces == 1:
        return [fit_one(points)]
    points, tris = subdivided(points, tris, EDGE)
    cent = points[tris].mean(axis=1)
    best, best_v = None, np.inf
    for s in range(2):
        _, label = kmeans2(cent, pieces, seed=seed + s, minit="++")
        for _ in range(rounds):
            groups = [np.unique(tris[label == k]) for k in range(pieces)]
            if any(len(g) < 3 for g in groups):
                break
            caps = [fit_one(points[g]) for g in groups]
            v = sum(volume(*c) for c in caps)
            if v < best_v - 1e-9:
                best, best_v = caps, v
            else:
                break
            # a triangle's cost in capsule k: its farthest vertex's distance from k's segment
            far = np.stack([_seg_dist(points, a, b)[tris].max(axis=1) for a, b, _ in caps], axis=1)
            label = far.argmin(axis=1)
    return best if best is not None else [fit_one(points)]


def capsule_surface(a: np.ndarray, b: np.ndarray, r: float, n: int = 24) -> np.ndarray:
    """Points on a capsule's surface, about ``n`` around."""
    d = b - a
    L = float(np.linalg.norm(d))
    u = d / L if L > 1e-12 else np.array([0.0, 0.0, 1.0])
    e1 = np.cross(u, [1.0, 0.0, 0.0] if abs(u[0]) < 0.9 else [0.0, 1.0, 0.0])
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(u, e1)
    ang = np.linspace(0, 2 * np.pi, n, endpoint=False)
    ring = np.cos(ang)[:, None] * e1 + np.sin(ang)[:, None] * e2
    out = [a + z * d + r * ring for z in np.linspace(0, 1, max(2, int(L / 0.005)))]
    for lat in np.linspace(0, np.pi / 2, 7)[1:]:  # the hemispheres, pole included
        for end, sign in ((a, -1.0), (b, 1.0)):
            out.append(end + r * (np.cos(lat) * ring + sign * np.sin(lat) * u))
    return np.concatenate(out)


def excess(caps: list, points: np.ndarray, tris: np.ndarray) -> tuple[float, float]:
    """(p90, max) [m] over the capsules' union's surface of the distance to the object's surface (to the nearest
    vertex of its triangles bisected to 4 mm: at most 2 mm more): how far the capsules reach outside it."""
    fine, _ = subdivided(points, tris, 0.004)
    tree = cKDTree(fine)
    samples = []
    for k, (a, b, r) in enumerate(caps):
        pts = capsule_surface(a, b, r)
        inside = np.zeros(len(pts), dtype=bool)
        for m, (a2, b2, r2) in enumerate(caps):
            if m != k:
                inside |= _seg_dist(pts, a2, b2) < r2 - 1e-9
        samples.append(pts[~inside])
    d = tree.query(np.concatenate(samples))[0]
    return float(np.quantile(d, 0.9)), float(d.max())


def hull_volume(points: np.ndarray) -> float:
    try:
        return float(ConvexHull(points).volume)
    except Exception:  # flat (a box of zero side) or too few points
        return 0.0


def fit_kind(kind: str) -> dict:
    path = urdf_path(kind)
    model = pin.buildModelFromUrdf(str(path))
    geom = pin.buildGeomFromUrdf(
        model, str(path), pin.GeometryType.COLLISION, package_dirs=[str(p) for p in path.resolve().parents]
    )
    capsules = []
    for obj in geom.geometryObjects:
        pts, tris = object_surface(obj)
        fits = {1: fit_clusters(pts, tris, 1)}
        err = {1: excess(fits[1], pts, tris)}
        k = 1
        if (kind, obj.name) in PIECES:
            k = PIECES[kind, obj.name]
            fits[k] = fit_clusters(pts, tris, k)
            err[k] = excess(fits[k], pts, tris)
        elif type(obj.geometry).__name__.startswith("BVHModel"):  # a primitive's one capsule is its own shape
            for n in range(2, MAX_PIECES + 1):
                fits[n] = fit_clusters(pts, tris, n)
                err[n] = excess(fits[n], pts, tris)
                if err[n][0] < SPLIT_GAIN * err[k][0]:
                    k = n
        vol = {n: sum(volume(*c) for c in f) for n, f in fits.items()}
        hull = hull_volume(pts)
        link = obj.name.rsplit("_", 1)[0]
        for i, (a, b, r) in enumerate(fits[k]):
            capsules.append(
                {
                    "name": f"{link}_{i}" if k > 1 else link,
                    "link": link,
                    "joint": model.names[obj.parentJoint] if obj.parentJoint > 0 else "",
                    "a": [round(float(x), 6) for x in a],
                    "b": [round(float(x), 6) for x in b],
                    "radius": round(float(r) + SAFETY, 6),
                    # how far the link's capsules reach outside its surface [m]: 90th percentile, max
                    "excess_p90": round(err[k][0], 4),
                    "excess_max": round(err[k][1], 4),
                    # the link's capsules' volume over its points' convex hull
                    "volume_over_hull": round(vol[k] / hull, 3) if hull > 0 else None,
                }
            )
        print(
            f"{kind} {obj.name:22s} {k} capsule(s): outside the surface by p90 {1e3 * err[k][0]:.1f} mm, max "
            f"{1e3 * err[k][1]:.1f} mm (one capsule: {1e3 * err[1][0]:.1f} / {1e3 * err[1][1]:.1f})"
        )
    return {"kind": kind, "fitted_by": "scripts/fit_capsules.py", "capsules": capsules}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--kind", action="append", default=None, help="robot kind (default: ur5 and yumi)")
    ap.add_argument("--out", type=Path, default=REPO / "robots" / "capsules")
    args = ap.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    for kind in args.kind or ["ur5", "yumi"]:
        data = fit_kind(kind)
        target = args.out / f"{kind}.yaml"
        header = f"# Generated by scripts/fit_capsules.py from the {kind} URDF's collision geometry; do not edit.\n"
        target.write_text(header + yaml.safe_dump(data, sort_keys=False, width=120))
        print(f"wrote {target}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
