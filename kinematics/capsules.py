"""A cell's arms as capsules (a segment and a radius per collision object, robots/capsules/<kind>.yaml, fitted by
scripts/fit_capsules.py to contain the URDF's collision geometry) and the pairs a clearance check watches: the
capsules of a list of links against the payload sphere, and against the arm's own listed links two or more joints
apart, as analysis/clearance.py pairs the meshes. A cheap, conservative stand-in for the meshes (a capsule
distance is never more than the meshes'), meant for a per-frame guard of scenario D (docs/results.md, "A
clearance guard for D").

A capsule is fixed to a joint of the cell's Pinocchio model (its parent joint, or for a robot's fixed base the
universe, or a mobile base's yaw joint); its segment's ends are given in that joint's frame, so the joint
placements the planner's compiled kinematics computes (kinematics/joint_kernels.py) place them.
``capsule_kernels.pair_distances`` gives every pair's distance and its gradient over q.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from schemas.cell import capsule_table

from .cell_model import CellModel, placement_se3

SPHERE = -1  # a pair's second member: the payload sphere


@dataclass(frozen=True, eq=False)
class CellCapsules:
    """Every capsule of the cell and the guarded pairs, as arrays for the compiled kernels."""

    joint: np.ndarray  # (C,) int64: the cell model's joint the capsule is fixed to (0: the world)
    a: np.ndarray  # (C, 3) segment ends in that joint's frame
    b: np.ndarray  # (C, 3)
    radius: np.ndarray  # (C,)
    arm: np.ndarray  # (C,) int64: the arm whose links it covers (-1: a robot's fixed base)
    names: tuple[str, ...]
    pair_i: np.ndarray  # (P,) int64: a capsule
    pair_j: np.ndarray  # (P,) int64: a capsule, or SPHERE
    pair_arm: np.ndarray  # (P,) int64: the arm the pair guards
    pair_self: np.ndarray  # (P,) bool: an arm's own links (else the payload)

    @property
    def n_pairs(self) -> int:
        return len(self.pair_i)


def cell_capsules(cell: CellModel, links: Sequence[str], apart: int = 2) -> CellCapsules:
    """The capsules of ``links`` (link names of the arms' robot kinds, e.g. the links past a UR5's elbow) on
    every arm of the cell, and their pairs: each against the payload sphere, and an arm's own ``apart`` or more
    joints apart along it (its robot's base counting as no joint; capsule_kernels.without_touching_at_rest leaves
    out the self pairs that overlap at the rest pose)."""
    model = cell.model
    wanted = set(links)
    joint: list[int] = []
    a: list[np.ndarray] = []
    b: list[np.ndarray] = []
    radius: list[float] = []
    arm_of: list[int] = []
    names: list[str] = []
    depth: list[int] = []
    for robot in cell.config.robots:
        arms = [i for i, arm in enumerate(cell.arms) if arm.robot == robot.name]
        if robot.mobile_base is None:
            fixed_joint, fixed_place = 0, placement_se3(robot.base)
        else:
            fixed_joint = model.getJointId(f"{robot.name}/base_yaw")
            fixed_place = model.frames[model.getFrameId(f"{robot.name}/mobile_base")].placement
        table = capsule_table(robot.kind)
        unknown = sorted(wanted - {c["link"] for c in table})
        if unknown:
            known = sorted({c["link"] for c in table})
            raise ValueError(
                f"links: robot kind {robot.kind!r} has no capsules for {unknown} (robots/capsules/"
                f"{robot.kind}.yaml has {known})"
            )
        for c in table:
            if c["link"] not in wanted:
                continue
            ends = np.array([c["a"], c["b"]], dtype=float)
            if c["joint"] == "":
                j, owner, d = fixed_joint, -1, 0
                ends = ends @ fixed_place.rotation.T + fixed_place.translation
            else:
                found = next((i for i in arms if c["joint"] in cell.arms[i].joint_names), None)
                if found is None:
                    continue  # a joint no arm of the cell moves (a YuMi arm the cell leaves out)
                owner = found
                j = model.getJointId(f"{robot.name}/{c['joint']}")
                own = cell.arms[owner].joint_names[cell.arms[owner].n_base :]
                d = own.index(c["joint"]) + 1
            joint.append(j)
            a.append(ends[0])
            b.append(ends[1])
            radius.append(float(c["radius"]))
            arm_of.append(owner)
            name = f"{robot.name}/{c['name']}"
            names.append(name if name not in names else f"{name}_{names.count(name)}")  # two objects of a link
            depth.append(d)
    robot_of = [n.split("/", 1)[0] for n in names]
    pairs: list[tuple[int, int, int, bool]] = []  # (capsule, capsule or SPHERE, the arm guarded, an own pair)
    for i, owner in enumerate(arm_of):
        if owner >= 0:
            pairs.append((i, SPHERE, owner, False))
    for i in range(len(names)):
        for j in range(i + 1, len(names)):
            if robot_of[i] != robot_of[j] or abs(depth[i] - depth[j]) < apart:
                continue
            owners = {arm_of[i], arm_of[j]} - {-1}
            if len(owners) != 1:  # two arms of one robot: not an arm's own links
                continue
            pairs.append((i, j, owners.pop(), True))
    table_p = np.array(pairs, dtype=np.int64).reshape(-1, 4)
    return CellCapsules(
        joint=np.array(joint, dtype=np.int64),
        a=np.ascontiguousarray(a, dtype=float).reshape(-1, 3),
        b=np.ascontiguousarray(b, dtype=float).reshape(-1, 3),
        radius=np.array(radius, dtype=float),
        arm=np.array(arm_of, dtype=np.int64),
        names=tuple(names),
        pair_i=np.ascontiguousarray(table_p[:, 0]),
        pair_j=np.ascontiguousarray(table_p[:, 1]),
        pair_arm=np.ascontiguousarray(table_p[:, 2]),
        pair_self=table_p[:, 3].astype(bool),
    )


def pair_names(caps: CellCapsules) -> list[str]:
    return [
        f"{caps.names[i]}-{'payload' if j == SPHERE else caps.names[j].split('/', 1)[1]}"
        for i, j in zip(caps.pair_i, caps.pair_j)
    ]


__all__ = ["SPHERE", "CellCapsules", "capsule_table", "cell_capsules", "pair_names"]
