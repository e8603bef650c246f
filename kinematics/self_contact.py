"""An arm against its own links, exactly: the mesh distance between two links two joints apart, from a table.

Two links two joints apart (the UR5's forearm and wrist_2: the forearm hangs on the elbow, wrist_2 on wrist 2)
move against each other through those two joints only, so their distance is a function of two angles, periodic in
both, whatever the other joints do. scripts/fit_self_contact.py tabulates it once per robot kind with coal's
exact mesh distance (robots/self_contact/<kind>.npz, a 2-degree grid over the torus); here it is interpolated
with periodic Catmull-Rom splines (C1: the IK's Newton steps see a continuous gradient). Contact reads 0, as coal
gives it between meshes. The capsules (kinematics/capsules.py) cannot stand in for these pairs: at the UR5's
nominal grasp its forearm's and wrist_2's capsules overlap where the meshes are 14 mm apart.

Pairs further apart along the chain depend on three joints or more and are not covered here; neither is a robot
kind without a table (the YuMi: its two arms share one URDF, whose meshes the table script cannot take apart).
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from functools import cache
from pathlib import Path

import numba as nb
import numpy as np

from kinematics import numba_cache  # noqa: F401  (keys numba's cache by all kernel sources)

from .cell_model import CellModel

TABLES_DIR = Path(__file__).resolve().parents[1] / "robots" / "self_contact"


@dataclass(frozen=True, eq=False)
class SelfContactTable:
    """One robot kind's tabulated pairs: ``joints`` (P, 2) the two joints of each pair as positions in the arm's
    own joints (its URDF's q), ``tables`` (P, N, N) the distance [m] on the grid start + step * (i, k)."""

    kind: str
    links: tuple[str, ...]
    joint_names: tuple[tuple[str, str], ...]
    joints: np.ndarray
    tables: np.ndarray
    start: float  # rad
    step: float  # rad


@cache
def robot_table(kind: str) -> SelfContactTable | None:
    """The kind's tabulated pairs, or None if it has no table (robots/self_contact/<kind>.npz)."""
    path = TABLES_DIR / f"{kind}.npz"
    if not path.is_file():
        return None
    with np.load(path) as f:
        meta = json.loads(str(f["meta"]))
        tables = np.ascontiguousarray(f["tables"], dtype=np.float64)
    pairs = meta["pairs"]
    n = tables.shape[1]
    step = float(np.deg2rad(meta["step_deg"]))
    if tables.shape != (len(pairs), n, n) or not np.isclose(n * step, 2 * np.pi) or not np.isfinite(tables).all():
        raise ValueError(f"{path}: tables {tables.shape} do not cover the torus at {meta['step_deg']} deg")
    return SelfContactTable(
        kind=kind,
        links=tuple(p["links"] for p in pairs),
        joint_names=tuple((p["joint_names"][0], p["joint_names"][1]) for p in pairs),
        joints=np.array([p["joints"] for p in pairs], dtype=np.int64).reshape(-1, 2),
        tables=tables,
        start=float(np.deg2rad(meta["grid_start_deg"])),
        step=step,
    )


@dataclass(frozen=True, eq=False)
class CellSelfPairs:
    """Every tabulated pair of every arm of a cell, as arrays for the compiled kernels: ``qa``, ``qb`` (P,) the
    pair's two joints in the cell's q, ``table`` (P,) its slice of ``tables``, ``arm`` (P,) its arm."""

    qa: np.ndarray
    qb: np.ndarray
    table: np.ndarray
    arm: np.ndarray
    names: tuple[str, ...]
    tables: np.ndarray  # (T, N, N): the cell's kinds' tables stacked
    start: float
    step: float

    @property
    def n_pairs(self) -> int:
        return len(self.qa)


def cell_self_pairs(cell: CellModel) -> CellSelfPairs:
    """The tabulated pairs of the cell's arms (none for kinds without a table). A table's joint names must be the
    arm's: a URDF whose chain differs from the table's would read the wrong angles."""
    qa: list[int] = []
    qb: list[int] = []
    table: list[int] = []
    arm_of: list[int] = []
    names: list[str] = []
    stacks: list[np.ndarray] = []
    offset: dict[str, int] = {}
    start, step = 0.0, 1.0
    for a, arm in enumerate(cell.arms):
        t = robot_table(arm.kind)
        if t is None:
            continue
        if arm.kind not in offset:
            if stacks and (t.step != step or t.start != start):
                raise ValueError(f"{arm.kind}: its self-contact grid differs from another kind's in the cell")
            offset[arm.kind] = sum(len(s) for s in stacks)
            stacks.append(t.tables)
            start, step = t.start, t.step
        own = arm.joint_names[arm.n_base :]
        for p, (ja, jb) in enumerate(t.joints):
            if (own[ja], own[jb]) != t.joint_names[p]:
                raise ValueError(
                    f"arm {arm.name!r}: its joints {own[ja]!r}, {own[jb]!r} are not the table's {t.joint_names[p]}"
                )
            qa.append(int(arm.q_idx[arm.n_base + ja]))
            qb.append(int(arm.q_idx[arm.n_base + jb]))
            table.append(offset[arm.kind] + p)
            arm_of.append(a)
            names.append(f"{arm.name}/{t.links[p]}")
    tables = np.concatenate(stacks) if stacks else np.zeros((0, 1, 1))
    return CellSelfPairs(
        qa=np.array(qa, dtype=np.int64),
        qb=np.array(qb, dtype=np.int64),
        table=np.array(table, dtype=np.int64),
        arm=np.array(arm_of, dtype=np.int64),
        names=tuple(names),
        tables=tables,
        start=start,
        step=step,
    )


@nb.njit(cache=True)
def _weights(t: float, w: np.ndarray, dw: np.ndarray) -> None:
    # Catmull-Rom's cubic convolution weights of the four nodes around t in [0, 1), and their derivatives
    t2 = t * t
    t3 = t2 * t
    w[0] = 0.5 * (-t3 + 2.0 * t2 - t)
    w[1] = 0.5 * (3.0 * t3 - 5.0 * t2 + 2.0)
    w[2] = 0.5 * (-3.0 * t3 + 4.0 * t2 + t)
    w[3] = 0.5 * (t3 - t2)
    dw[0] = 0.5 * (-3.0 * t2 + 4.0 * t - 1.0)
    dw[1] = 0.5 * (9.0 * t2 - 10.0 * t)
    dw[2] = 0.5 * (-9.0 * t2 + 8.0 * t + 1.0)
    dw[3] = 0.5 * (3.0 * t2 - 2.0 * t)


@nb.njit(cache=True)
def table_distance(tab: np.ndarray, a: float, b: float, start: float, step: float) -> tuple[float, float, float]:
    """The interpolated distance at angles (a, b) and its derivatives over a and b, on a periodic table."""
    n = tab.shape[0]
    ua = (a - start) / step
    ub = (b - start) / step
    fa = np.floor(ua)
    fb = np.floor(ub)
    ta, tb = ua - fa, ub - fb
    ia = int(fa) % n
    ib = int(fb) % n
    wa, dwa, wb, dwb = np.empty(4), np.empty(4), np.empty(4), np.empty(4)
    _weights(ta, wa, dwa)
    _weights(tb, wb, dwb)
    d = 0.0
    da = 0.0
    db = 0.0
    for i in range(4):
        row = (ia - 1 + i) % n
        for k in range(4):
            v = tab[row, (ib - 1 + k) % n]
            d += wa[i] * wb[k] * v
            da += dwa[i] * wb[k] * v
            db += wa[i] * dwb[k] * v
    return d, da / step, db / step


@nb.njit(cache=True)
def pair_distances(
    q: np.ndarray,
    qa: np.ndarray,
    qb: np.ndarray,
    table: np.ndarray,
    tables: np.ndarray,
    start: float,
    step: float,
    d: np.ndarray,
    grad_a: np.ndarray,
    grad_b: np.ndarray,
) -> None:
    """Every pair's distance [m] at the cell's q into ``d`` (P,), its derivatives over its two joints into
    ``grad_a``, ``grad_b`` (P,)."""
    for p in range(qa.shape[0]):
        d[p], grad_a[p], grad_b[p] = table_distance(tables[table[p]], q[qa[p]], q[qb[p]], start, step)


def distances(pairs: CellSelfPairs, q: np.ndarray) -> np.ndarray:
    """Every pair's distance [m] at the cell's configuration ``q`` (nq,)."""
    d, ga, gb = np.empty(pairs.n_pairs), np.empty(pairs.n_pairs), np.empty(pairs.n_pairs)
    if pairs.n_pairs:
        pair_distances(
            np.asarray(q, dtype=np.float64), pairs.qa, pairs.qb, pairs.table, pairs.tables, pairs.start, pairs.step,
            d, ga, gb,
        )  # fmt: skip
    return d
