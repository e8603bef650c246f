"""An arm against its own links, exactly: the mesh distance between two links two joints apart, from a table.

Two links two joints apart (the UR5's forearm and wrist_2: the forearm hangs on the elbow, wrist_2 on wrist 2)
move against each other through those two joints only, so their distance is a function of two angles, periodic in
both, whatever the other joints do. scripts/fit_self_contact.py tabulates it once per robot kind with coal's
exact mesh distance (robots/self_contact/<kind>.npz, a 2-degree grid over the torus); here it is interpolated
with periodic Catmull-Rom splines (C1: the IK's Newton steps see a continuous gradient). Contact reads 0, as coal
gives it between meshes. The capsules (kinematics/capsules.py) cannot stand in for these pairs: at the UR5's
nominal grasp its forearm's and wrist_2's capsules overlap where the meshes are 14 mm apart.

Pairs further apart along the chain depend on three joints or more: :class:`SelfContact` watches them, and an arm
against its own robot's base, as capsules (kinematics/arm_contact.py's ``own_link_capsules``: far enough apart
along the chain, their capsules clear each other) under the same minimum, for the robot kinds that have them. A
robot kind without a table or such capsules is not covered (the YuMi: its two arms share one URDF, whose meshes
the table script cannot take apart, and its links' capsules overlap its body's where the arms work).
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from functools import cache
from pathlib import Path

import numba as nb
import numpy as np

from kinematics import numba_cache  # noqa: F401  (keys numba's cache by all kernel sources)

from .arm_contact import STEER_APART_M, ArmContact, TooClose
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


@nb.njit(cache=True)
def closer_pair(
    q_now: np.ndarray,
    q_next: np.ndarray,
    qa: np.ndarray,
    qb: np.ndarray,
    table: np.ndarray,
    tables: np.ndarray,
    start: float,
    step: float,
    min_distance: np.ndarray,
    d_now: np.ndarray,
    d_next: np.ndarray,
) -> int:
    """The pair ``q_next`` brings under its ``min_distance`` AND closer than at ``q_now`` (the nearest at
    ``q_next`` of those), or -1; ``d_next`` (P,) every pair's distance at ``q_next``, ``d_now`` at ``q_now`` where
    one is under (the others untouched). One call a command: the distances at ``q_now`` only where needed."""
    best = -1
    for p in range(qa.shape[0]):
        d_next[p] = table_distance(tables[table[p]], q_next[qa[p]], q_next[qb[p]], start, step)[0]
        if d_next[p] < min_distance[p]:
            d_now[p] = table_distance(tables[table[p]], q_now[qa[p]], q_now[qb[p]], start, step)[0]
            if d_next[p] < d_now[p] and (best < 0 or d_next[p] < d_next[best]):
                best = p
    return best


@nb.njit(cache=True)
def closer_pair_on_way(
    q_now: np.ndarray,
    q_next: np.ndarray,
    qa: np.ndarray,
    qb: np.ndarray,
    table: np.ndarray,
    tables: np.ndarray,
    start: float,
    step: float,
    min_distance: np.ndarray,
    d_now: np.ndarray,
    d_next: np.ndarray,
    slope: float,
    closest: float,
) -> int:
    """``closer_pair`` at ``q_next`` and at points on the joints' straight way there, no further apart than
    ``closest`` [m] of distance change at ``slope`` [m/rad]: the first pair found, ``d_next`` at its point."""
    turn = 0.0
    for p in range(qa.shape[0]):
        turn = max(turn, abs(q_next[qa[p]] - q_now[qa[p]]), abs(q_next[qb[p]] - q_now[qb[p]]))
    n = max(int(np.ceil(slope * turn / closest)), 1)
    q = q_next.copy()
    for i in range(1, n):
        for j in range(q.shape[0]):
            q[j] = q_now[j] + (q_next[j] - q_now[j]) * (i / n)
        k = closer_pair(q_now, q, qa, qb, table, tables, start, step, min_distance, d_now, d_next)
        if k >= 0:
            return k
    return closer_pair(q_now, q_next, qa, qb, table, tables, start, step, min_distance, d_now, d_next)


def steepest(pairs: CellSelfPairs) -> float:
    """How fast a pair's distance can change with its two joints [m/rad, both joints' shares summed]: the tables'
    steepest node-to-node slope along each angle, times 1.25 for the splines' overshoot between nodes."""
    slope = 0.0
    for t in pairs.tables:
        along = [np.abs(np.diff(t, axis=ax, append=np.take(t, [0], axis=ax))).max() / pairs.step for ax in (0, 1)]
        slope = max(slope, float(sum(along)))
    return 1.25 * slope


def distances(pairs: CellSelfPairs, q: np.ndarray) -> np.ndarray:
    """Every pair's distance [m] at the cell's configuration ``q`` (nq,)."""
    d, ga, gb = np.empty(pairs.n_pairs), np.empty(pairs.n_pairs), np.empty(pairs.n_pairs)
    if pairs.n_pairs:
        pair_distances(
            np.asarray(q, dtype=np.float64), pairs.qa, pairs.qb, pairs.table, pairs.tables, pairs.start, pairs.step,
            d, ga, gb,
        )  # fmt: skip
    return d


@dataclass(frozen=True)
class SelfTooClose:
    """The pair of an arm's own links that a move brings under the minimum and closer: names, distances [m]."""

    arm: str
    pair: str  # "link_a-link_b"
    now: float
    then: float
    min_distance: float

    def __str__(self) -> str:
        return (
            f"{self.arm}'s own {self.pair} would be {self.then * 1e3:.2f} mm apart, closer than now "
            f"({self.now * 1e3:.2f} mm) and under the {self.min_distance * 1e3:.1f} mm minimum"
        )


class SelfContact:
    """An arm against its own links, the rule of kinematics/arm_contact.py on the tabulated pairs:
    ``check.too_close(q_now, q_next, arm=None)`` is the pair ``q_next`` brings under its arm's minimum (the cell's
    ``arm_contact.self_min_distance_m``, else its robot kind's, schemas/cell.py) AND closer than at ``q_now``, at
    ``q_next`` or on the joints' straight way there, or None; moving apart, or no closer, always passes. ``arm``:
    that arm's pairs only (a consumer's check of its command); None: every arm's. A pair reads its own arm's two
    joints only, so arms' commands cannot interact here and the order a consumer applies them in does not matter.
    ``capsules``: the same for links further apart along the chain (module docstring), looked at after the tables;
    ``n_pairs`` counts the tabulated pairs, ``watched`` whether there is any pair at all."""

    def __init__(self, cell: CellModel):
        far = ArmContact(cell, own=True)
        self.capsules: ArmContact | None = far if far.n_pairs else None
        self.pairs = pairs = cell_self_pairs(cell)
        self.names = pairs.names
        self.min_distance = np.array(
            [cell.config.self_contact_min_m(cell.arms[a].kind) for a in pairs.arm.tolist()], dtype=np.float64
        )
        self._arm_names = [a.name for a in cell.arms]
        every = np.arange(pairs.n_pairs)
        self._subsets: dict[str | None, tuple[np.ndarray, ...]] = {None: self._subset(every)}
        for a, arm in enumerate(cell.arms):
            self._subsets[arm.name] = self._subset(np.flatnonzero(pairs.arm == a))
        self._now = np.empty(pairs.n_pairs)
        self._next = np.empty(pairs.n_pairs)
        self._slope = steepest(pairs)
        self._closest = float(self.min_distance.min()) if pairs.n_pairs else 1.0
        # Compiled (or loaded from numba's cache) here, not at the first command (kinematics/arm_contact.py: a
        # consumer whose first check took a second refused the commands that came meanwhile).
        self.checks = 0
        self.too_close(cell.rest_q, cell.rest_q)
        self.checks = 0

    def _subset(self, idx: np.ndarray) -> tuple[np.ndarray, ...]:
        p = self.pairs
        return (
            np.ascontiguousarray(p.qa[idx]), np.ascontiguousarray(p.qb[idx]), np.ascontiguousarray(p.table[idx]),
            np.ascontiguousarray(self.min_distance[idx]), idx,
        )  # fmt: skip

    @property
    def n_pairs(self) -> int:
        return self.pairs.n_pairs

    @property
    def watched(self) -> bool:
        return bool(self.pairs.n_pairs) or self.capsules is not None

    def distances(self, q: np.ndarray) -> np.ndarray:
        """Every pair's distance [m] at the cell's ``q`` (as ``distances`` above)."""
        return distances(self.pairs, q)

    def steer(self, q_now: np.ndarray, q_next: np.ndarray, bound: np.ndarray, tries: int = 4) -> np.ndarray | None:
        """A step from ``q_now`` towards ``q_next`` that ``too_close`` lets through, or None: the step less what takes
        the pairs in the way closer (in each pair's own two joints, projected off its distance's gradient at
        ``q_now``, leaving it moving apart by ``STEER_APART_M``, as kinematics/arm_contact.py steers two arms),
        scaled into ``bound`` (per joint, the velocity guard's). Only the pairs' joints change; then the capsule
        pairs' steer (``ArmContact.steer``, the arm's joints), and the result must pass both. Held instead, an arm
        whose straight way to the planner's solution first closes a pair waits for ever (live: the consumer
        attacks' far target left the arms 0.23 m off their grasp after 60 s of home targets)."""
        q = self._steer_tables(q_now, q_next, bound, tries) if self.pairs.n_pairs else np.array(q_next, dtype=float)
        if q is None or self.capsules is None:
            return q
        q = self.capsules.steer(q_now, q, bound, tries)
        if q is None or self._table_too_close(q_now, q, None) is not None:
            return None
        return q

    def _steer_tables(self, q_now: np.ndarray, q_next: np.ndarray, bound: np.ndarray, tries: int) -> np.ndarray | None:
        p = self.pairs
        dq = np.array(q_next - q_now, dtype=float)
        d, ga, gb = np.empty(p.n_pairs), np.empty(p.n_pairs), np.empty(p.n_pairs)
        pair_distances(np.asarray(q_now, dtype=np.float64), p.qa, p.qb, p.table, p.tables, p.start, p.step, d, ga, gb)
        blocking: set[int] = set()
        for _ in range(tries):
            q = q_now + dq
            if self._table_too_close(q_now, q, None) is None:
                return q
            blocking |= set(np.flatnonzero(self.distances(q) < self.min_distance).tolist())
            for _pass in range(3):  # a few rounds: two pairs of one arm share a joint
                for k in sorted(blocking):
                    a, b = p.qa[k], p.qb[k]
                    gg = ga[k] * ga[k] + gb[k] * gb[k]
                    gd = ga[k] * dq[a] + gb[k] * dq[b]
                    if gg > 1e-18 and gd < STEER_APART_M:
                        c = (STEER_APART_M - gd) / gg
                        dq[a] += c * ga[k]
                        dq[b] += c * gb[k]
            over = float(np.max(np.abs(dq) / np.maximum(bound, 1e-12)))
            if over > 1.0:
                dq = dq / over
        return None

    def clear(self, q: np.ndarray) -> bool:
        """No pair under its minimum at ``q``."""
        tables = bool(np.all(self.distances(q) >= self.min_distance))
        return tables and (self.capsules is None or self.capsules.clear(q))

    def too_close(self, q_now: np.ndarray, q_next: np.ndarray, arm: str | None = None) -> SelfTooClose | None:
        self.checks += 1
        hit = self._table_too_close(q_now, q_next, arm)
        if hit is not None or self.capsules is None:
            return hit
        far = self.capsules.too_close(q_now, q_next, arm)
        return None if far is None else self._named(far)

    def _named(self, hit: TooClose) -> SelfTooClose:
        """A capsule pair's refusal as the tables' (its arm; its capsules' names without the robot's)."""
        assert self.capsules is not None
        caps = self.capsules.caps
        i, j = hit.capsules
        arm = self._arm_names[int(max(caps.arm[i], caps.arm[j]))]
        links = "-".join(caps.names[c].split("/", 1)[1] for c in (i, j))
        return SelfTooClose(arm, links, hit.now, hit.then, hit.min_distance)

    def _table_too_close(self, q_now: np.ndarray, q_next: np.ndarray, arm: str | None) -> SelfTooClose | None:
        qa, qb, table, mins, idx = self._subsets[arm]
        if not len(idx):
            return None
        p = self.pairs
        # on the way too, at points apart by at most the minimum's worth of the distance's change: a long step
        # (after a pause) could pass a pair under it between its ends
        k = closer_pair_on_way(
            np.asarray(q_now, dtype=np.float64), np.asarray(q_next, dtype=np.float64), qa, qb, table, p.tables,
            p.start, p.step, mins, self._now, self._next, self._slope, self._closest,
        )  # fmt: skip
        if k < 0:
            return None
        i = int(idx[k])
        owner, links = self.names[i].split("/", 1)
        return SelfTooClose(owner, links, float(self._now[k]), float(self._next[k]), float(mins[k]))


__all__ = [
    "CellSelfPairs",
    "SelfContact",
    "SelfContactTable",
    "SelfTooClose",
    "cell_self_pairs",
    "closer_pair",
    "closer_pair_on_way",
    "distances",
    "pair_distances",
    "robot_table",
    "steepest",
    "table_distance",
]
