"""Collision clearance of a cell's arms along a run, in the simulator's world (issue 9: a wider free-angle bound is
no result if it puts a wrist through the payload).

The arms are the simulator's own (services/simulator/world.py: the URDFs' collision meshes, loaded as the live
simulator loads them); the payload, which the simulator shows without a collision shape, is added here as the
cell's sphere, and the floor as the plane z = 0. Per frame and arm, pybullet's getClosestPoints gives the
smallest distance [m] (negative: penetration depth) from the arm's links to the payload sphere, to every other
arm, to its own links two or more joints away, and (links past the shoulder) to the floor. The handle's bar and
the gripper around it are not modelled: the tool frame sits on the handle, ``handle_offset`` off the sphere.

    python -m analysis.clearance [--cell ur5_trio] [--trajectory circle] [--scenario D] [--bound 90] [--every 10]
                                 [--mesh]
"""

from __future__ import annotations

import argparse
import sys
from dataclasses import dataclass

import numpy as np
import pinocchio as pin
import pybullet

from kinematics.cell_model import CellModel, placement_se3
from kinematics.robots import urdf_path
from kinematics.rotations import matrix_to_quat_floats
from schemas.options import Scenario
from services.planner.core.planner import Planner
from services.simulator.world import World

from .d_candidates import DT, cell_with_bound, payload_poses

# Closest points are searched within this distance [m]: a larger clearance reads as this.
REACH = 0.5
KINDS = ("payload", "arms", "self", "floor")


@dataclass
class Clearance:
    """Per kind (KINDS), per frame and arm (N, A): the smallest distance [m]; the link pair of the smallest."""

    dist: dict[str, np.ndarray]
    worst: dict[str, tuple[int, str, str]]  # kind -> (frame, arm, link)


class Checker:
    """The cell in a pybullet DIRECT world, with the payload sphere and the floor as collision bodies."""

    def __init__(self, cell: CellModel):
        self.cell = cell
        self.world = World(cell, gravity=False)
        c = self.world.client
        self.client = c
        shape = pybullet.createCollisionShape(
            pybullet.GEOM_SPHERE, radius=cell.config.payload.diameter / 2, physicsClientId=c
        )
        self.sphere = pybullet.createMultiBody(baseMass=0.0, baseCollisionShapeIndex=shape, physicsClientId=c)
        plane = pybullet.createCollisionShape(pybullet.GEOM_PLANE, physicsClientId=c)
        self.floor = pybullet.createMultiBody(baseMass=0.0, baseCollisionShapeIndex=plane, physicsClientId=c)
        self.bodies = [a.body for a in self.world.arms]
        self.links: list[list[int]] = []
        self.link_names: list[dict[int, str]] = []
        self.parent: list[dict[int, int]] = []
        self.moving: list[dict[int, bool]] = []  # link -> whether the joint into it moves
        for body in self.bodies:
            n = pybullet.getNumJoints(body, physicsClientId=c)
            infos = [pybullet.getJointInfo(body, j, physicsClientId=c) for j in range(n)]
            names = {-1: pybullet.getBodyInfo(body, physicsClientId=c)[0].decode()}
            names.update({j: info[12].decode() for j, info in enumerate(infos)})
            shaped = [j for j in range(-1, n) if pybullet.getCollisionShapeData(body, j, physicsClientId=c)]
            self.links.append(shaped)
            self.link_names.append(names)
            self.parent.append({j: int(info[16]) for j, info in enumerate(infos)})
            self.moving.append({j: info[2] != pybullet.JOINT_FIXED for j, info in enumerate(infos)})
        if not any(self.links):
            raise RuntimeError("pybullet loaded the arms without collision shapes (unresolved meshes?)")

    def close(self) -> None:
        self.world.close()

    def _nearest(self, a: int, b: int, link_a: int | None = None, link_b: int | None = None) -> tuple[float, int]:
        kw = {} if link_a is None else {"linkIndexA": link_a}
        if link_b is not None:
            kw["linkIndexB"] = link_b
        pts = pybullet.getClosestPoints(a, b, REACH, physicsClientId=self.client, **kw)
        if not pts:
            return REACH, -2
        k = int(np.argmin([p[8] for p in pts]))
        return float(pts[k][8]), int(pts[k][3])

    def _hops(self, i: int, x: int, y: int) -> int:
        """Moving joints between links x and y of arm i's body (a serial chain: the depths' difference)."""

        def depth(j: int) -> int:
            d = 0
            while j != -1:
                d += self.moving[i][j]
                j = self.parent[i][j]
            return d

        return abs(depth(x) - depth(y))

    def frame(self, q: np.ndarray, payload: pin.SE3) -> tuple[dict[str, np.ndarray], dict[str, list[str]]]:
        """The smallest distance of each kind per arm (A,) at configuration q with the payload at ``payload``."""
        c = self.client
        self.world.reset(q)
        pybullet.resetBasePositionAndOrientation(
            self.sphere, payload.translation.tolist(), matrix_to_quat_floats(payload.rotation), physicsClientId=c
        )
        A = len(self.bodies)
        out = {k: np.full(A, REACH) for k in KINDS}
        where = {k: [""] * A for k in KINDS}
        for i, body in enumerate(self.bodies):
            names = self.link_names[i]
            d, link = self._nearest(body, self.sphere)
            out["payload"][i], where["payload"][i] = d, names.get(link, "")
            for j, other in enumerate(self.bodies):
                if j != i and other != body:
                    d, link = self._nearest(body, other)
                    if d < out["arms"][i]:
                        out["arms"][i], where["arms"][i] = d, names.get(link, "")
            # the floor: links beyond the shoulder (the base and shoulder stand on it)
            for link in self.links[i]:
                if self._hops(i, link, -1) >= 2:
                    d, _ = self._nearest(body, self.floor, link)
                    if d < out["floor"][i]:
                        out["floor"][i], where["floor"][i] = d, names[link]
            shaped = self.links[i]
            for x in shaped:
                for y in shaped:
                    if y > x and self._hops(i, x, y) >= 2:
                        d, _ = self._nearest(body, body, x, y)
                        if d < out["self"][i]:
                            out["self"][i], where["self"][i] = d, f"{names[x]}-{names[y]}"
        return out, where


class MeshPayload:
    """The arms' own collision meshes (coal's BVH, through Pinocchio's URDF geometry) against the payload sphere:
    the exact mesh distance, where pybullet's getClosestPoints measures each link's convex hull (pybullet makes a
    moving body's mesh convex), which lies outside the mesh wherever the link is concave (the UR5's forearm, a
    tube between two housings). Penetration reads as 0 or less."""

    def __init__(self, cell: CellModel):
        coal = pin.coal  # pinocchio's collision library, as it exports it
        self._coal = coal
        self.cell = cell
        self.radius = cell.config.payload.diameter / 2
        self.sphere = coal.Sphere(self.radius)
        self.arms = []
        for arm in cell.arms:
            robot = next(r for r in cell.config.robots if r.name == arm.robot)
            if robot.mobile_base is not None:
                raise ValueError(f"arm {arm.name!r} is on a mobile base: the mesh check is for fixed bases")
            path = urdf_path(arm.kind)
            model = pin.buildModelFromUrdf(str(path))
            # the meshes are named package://<package>/...: the package's parent directory resolves them
            geom = pin.buildGeomFromUrdf(
                model, str(path), pin.GeometryType.COLLISION, package_dirs=[str(p) for p in path.resolve().parents]
            )
            names = [model.names[j] for j in range(1, model.njoints)]
            if tuple(names) != tuple(arm.joint_names):
                raise ValueError(f"arm {arm.name!r}: its URDF's joints {names} are not the cell's {arm.joint_names}")
            base = placement_se3(robot.base)
            self.arms.append((arm, model, model.createData(), geom, geom.createData(), base))

    def self_distance(self, q: np.ndarray) -> tuple[np.ndarray, list[str]]:
        """Per arm (A,): the smallest distance [m] between its own link meshes two or more joints apart, and the
        pair."""
        coal = self._coal
        req = coal.DistanceRequest()
        out, where = np.full(len(self.arms), np.inf), [""] * len(self.arms)
        for i, (arm, model, data, geom, gdata, _) in enumerate(self.arms):
            pin.updateGeometryPlacements(model, data, geom, gdata, q[arm.q_idx])
            objs = geom.geometryObjects
            tf = [coal.Transform3s(p.rotation, p.translation) for p in gdata.oMg]
            for x in range(len(objs)):
                for y in range(x + 1, len(objs)):
                    if abs(objs[x].parentJoint - objs[y].parentJoint) < 2:
                        continue
                    d = coal.distance(objs[x].geometry, tf[x], objs[y].geometry, tf[y], req, coal.DistanceResult())
                    if d < out[i]:
                        out[i] = d
                        where[i] = f"{objs[x].name.rsplit('_', 1)[0]}-{objs[y].name.rsplit('_', 1)[0]}"
        return out, where

    def frame(self, q: np.ndarray, payload: pin.SE3) -> tuple[np.ndarray, list[str]]:
        """Per arm (A,): the smallest mesh-to-sphere distance [m] and the link it is from."""
        coal = self._coal
        centre = coal.Transform3s(np.eye(3), payload.translation)
        req = coal.DistanceRequest()
        out, where = np.empty(len(self.arms)), [""] * len(self.arms)
        for i, (arm, model, data, geom, gdata, base) in enumerate(self.arms):
            pin.updateGeometryPlacements(model, data, geom, gdata, q[arm.q_idx])
            best = np.inf
            for k, obj in enumerate(geom.geometryObjects):
                place = base * gdata.oMg[k]
                res = coal.DistanceResult()
                d = coal.distance(
                    obj.geometry, coal.Transform3s(place.rotation, place.translation), self.sphere, centre, req, res
                )
                if d < best:
                    best, where[i] = d, obj.name.rsplit("_", 1)[0]
            out[i] = best
        return out, where


def along(cell: CellModel, q: np.ndarray, payloads: list[pin.SE3], every: int = 1, mesh: bool = False) -> Clearance:
    """Clearance at every ``every``-th frame of a run: ``q`` (N, nq), ``payloads`` N poses; ``mesh``: also the
    exact mesh distances to the payload and between an arm's own links (kinds ``payload_mesh``, ``self_mesh``:
    MeshPayload)."""
    if len(q) != len(payloads):
        raise ValueError(f"{len(q)} configurations for {len(payloads)} payload poses")
    checker = Checker(cell)
    meshes = MeshPayload(cell) if mesh else None
    kinds = KINDS + (("payload_mesh", "self_mesh") if mesh else ())
    try:
        frames = range(0, len(q), max(1, every))
        dist = {k: np.empty((len(frames), len(cell.arms))) for k in kinds}
        worst: dict[str, tuple[int, str, str]] = {}
        best = {k: np.inf for k in kinds}
        for n, f in enumerate(frames):
            d, where = checker.frame(q[f], payloads[f])
            if meshes is not None:
                d["payload_mesh"], where["payload_mesh"] = meshes.frame(q[f], payloads[f])
                d["self_mesh"], where["self_mesh"] = meshes.self_distance(q[f])
            for k in kinds:
                dist[k][n] = d[k]
                a = int(np.argmin(d[k]))
                if d[k][a] < best[k]:
                    best[k] = d[k][a]
                    worst[k] = (f, cell.arms[a].name, where[k][a])
        return Clearance(dist, worst)
    finally:
        checker.close()


def run_q(cell: CellModel, trajectory: str, scenario: Scenario) -> tuple[np.ndarray, list[pin.SE3]]:
    """The planner's solutions (N, nq) along a trajectory (no limiter), and the payload poses."""
    planner = Planner(cell, scenario)
    planner.start()
    poses = payload_poses(cell, trajectory)
    return np.array([planner.step(p, DT).q for p in poses]), poses


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m analysis.clearance", description=__doc__.splitlines()[0])
    ap.add_argument("--cell", default="ur5_trio")
    ap.add_argument("--trajectory", default="circle")
    ap.add_argument("--scenario", default="D", choices=("A", "B", "C", "D"))
    ap.add_argument("--bound", type=float, default=None, help="ik.free_angle_bound_deg [deg] (default: the cell's)")
    ap.add_argument("--every", type=int, default=10, help="check every n-th frame")
    ap.add_argument("--mesh", action="store_true", help="also the exact mesh distance to the payload (coal)")
    args = ap.parse_args(argv)
    if args.bound is not None and not (np.isfinite(args.bound) and 0.0 < args.bound < 180.0):
        ap.error(f"--bound must be in (0, 180) degrees, got {args.bound}")
    if args.every < 1:
        ap.error("--every must be at least 1")
    cell = cell_with_bound(args.cell, args.bound)
    q, poses = run_q(cell, args.trajectory, args.scenario)
    c = along(cell, q, poses, args.every, args.mesh)
    for k, d in c.dist.items():
        f, arm, link = c.worst[k]
        inside = np.count_nonzero((d <= 0).any(axis=1))  # coal reads contact between meshes as 0
        print(
            f"{args.trajectory} {args.scenario} {k:12s} min {1e3 * d.min():7.1f} mm (frame {f}, {arm}, {link}); "
            f"{inside} of {len(d)} checked frames at or below 0"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
