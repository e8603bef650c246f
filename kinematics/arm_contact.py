"""Arm against arm: the capsules (kinematics/capsules.py) of different arms, and of an arm and another robot's base,
kept apart. A move is refused if it brings a watched pair under the cell's minimum (``arm_contact.min_distance_m``,
else its robot kinds' default, schemas/cell.py) AND closer than the pair is now, at its end or anywhere on the
joints' straight way there; a move that takes every pair under it no closer always passes, so arms that came close
can be led out. The simulator's command inbox checks each
arm's command against the others' last applied ones (kinematics/command_check.py); the planner checks every arm's
next command together before it is published (services/planner/service.py). Distances are
capsule_kernels.pair_distances', compiled; a pair whose capsules' bounding spheres are further apart than the
minimum gets that bound (it cannot be under it), so most pairs cost a sphere test.

Pairs: two capsules on different arms (two arms of one YuMi included), an arm's capsule and another robot's base
capsules (a YuMi's body; a mobile base's move with its joints), and two robots' bases if either moves. An arm and
its own robot's body are its self pairs, not watched here. ``arm_contact.exclude`` names pairs in contact by design.

An arm against its own links three or more joints apart, and against its own robot's base (``own_link_capsules``;
``ArmContact(cell, own=True)``, which kinematics/self_contact.py's check includes): the same rule under the
own-links minimum, for the robot kinds of schemas/cell.py's ``OWN_CAPSULE_KINDS``. Closer pairs along the chain
are the tables' (kinematics/self_contact.py): their capsules overlap where the meshes do not.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from schemas.cell import OWN_CAPSULE_KINDS

from .capsule_kernels import CapsuleModel, furthest_move
from .capsules import CellCapsules, cell_capsules
from .cell_model import CellModel

# A step steered off a pair in the way leaves it moving apart by this much [m] (72 mm/s at 144 Hz), so arms held at
# the minimum always get out, even where their solution lies straight through each other.
STEER_APART_M = 5e-4


@dataclass(frozen=True)
class TooClose:
    """The pair that a move brings under the minimum and closer: its names and distances [m]."""

    pair: str
    arms: tuple[str, str]
    now: float
    then: float
    min_distance: float
    capsules: tuple[int, int] = (-1, -1)

    def __str__(self) -> str:
        who = f"{self.arms[0]} against {self.arms[1]}" if self.arms[0] != self.arms[1] else f"{self.arms[0]}'s own"
        return (
            f"{self.pair} ({who}) would be {self.then * 1e3:.1f} mm apart, closer "
            f"than now ({self.now * 1e3:.1f} mm) and under the {self.min_distance * 1e3:.0f} mm minimum"
        )


def inter_arm_capsules(cell: CellModel) -> CellCapsules:
    """The watched capsules of the cell (its ``arm_contact.links``) and the pairs between different arms."""
    cfg = cell.config.arm_contact
    links = sorted({link for kind in {r.kind for r in cell.config.robots} for link in cfg.links.get(kind, [])})
    caps = cell_capsules(cell, links)
    robot_of = [n.split("/", 1)[0] for n in caps.names]
    mobile = {r.name for r in cell.config.robots if r.mobile_base is not None}
    known = set(caps.names)
    for pair in cfg.exclude:
        unknown = [n for n in pair if n not in known]
        if unknown:
            raise ValueError(f"arm_contact.exclude: no watched capsule {unknown[0]!r} (known: {sorted(known)})")
    excluded = {frozenset(p) for p in cfg.exclude}
    pairs: list[tuple[int, int, int]] = []
    for i in range(len(caps.names)):
        for j in range(i + 1, len(caps.names)):
            ai, aj = int(caps.arm[i]), int(caps.arm[j])
            if ai < 0 and aj < 0:  # two bases: only if one moves
                if robot_of[i] == robot_of[j] or not ({robot_of[i], robot_of[j]} & mobile):
                    continue
            elif ai < 0 or aj < 0:  # an arm and a base: another robot's only
                if robot_of[i] == robot_of[j]:
                    continue
            elif ai == aj:
                continue
            if frozenset((caps.names[i], caps.names[j])) in excluded:
                continue
            pairs.append((i, j, ai if ai >= 0 else aj))
    return _with_pairs(caps, pairs, own=False)


def _with_pairs(caps: CellCapsules, pairs: list[tuple[int, int, int]], own: bool) -> CellCapsules:
    """``caps`` with ``pairs`` (capsule, capsule, the arm guarded) instead of its own, all own-link pairs or none."""
    t = np.array(pairs, dtype=np.int64).reshape(-1, 3)
    return CellCapsules(
        caps.joint, caps.a, caps.b, caps.radius, caps.arm, caps.names,
        np.ascontiguousarray(t[:, 0]), np.ascontiguousarray(t[:, 1]), np.ascontiguousarray(t[:, 2]),
        np.full(len(t), own, dtype=bool),
    )  # fmt: skip


# Links this many joints apart along an arm or more are watched as capsules; closer ones are the tables'.
OWN_JOINTS_APART = 3


def own_link_capsules(cell: CellModel) -> CellCapsules:
    """The watched capsules of the arms of ``OWN_CAPSULE_KINDS`` and the pairs of one arm's own links
    ``OWN_JOINTS_APART`` or more joints apart, or of an arm's link that far from its own robot's base (the base
    counts as no joint): capsules.py's self pairs at that distance, less ``arm_contact.exclude``."""
    cfg = cell.config.arm_contact
    kinds = {r.kind for r in cell.config.robots} & OWN_CAPSULE_KINDS
    links = sorted({link for kind in kinds for link in cfg.links.get(kind, [])})
    caps = cell_capsules(cell, links, apart=OWN_JOINTS_APART)
    excluded = {frozenset(p) for p in cfg.exclude}
    pairs = [
        (int(i), int(j), int(a))
        for i, j, a, own in zip(caps.pair_i, caps.pair_j, caps.pair_arm, caps.pair_self)
        if own and frozenset((caps.names[i], caps.names[j])) not in excluded
    ]
    return _with_pairs(caps, pairs, own=True)


class ArmContact:
    """``contact.too_close(q_now, q_next, arm=None)``: the watched pair ``q_next`` brings under the minimum and
    closer than at ``q_now``, or None. ``arm``: only the pairs that arm's joints move (the others cannot change
    between the two, every joint but the arm's being the same); None: every pair. ``own``: an arm's own links
    (``own_link_capsules``) under the own-links minimum, not two arms' (check ``n_pairs``: a cell may have none)."""

    def __init__(self, cell: CellModel, own: bool = False):
        self.cell = cell
        self.own = own
        if own:
            kinds = {r.kind for r in cell.config.robots} & OWN_CAPSULE_KINDS
            self.min_distance = max((cell.config.self_contact_min_m(k) for k in kinds), default=1.0)
            self.caps = own_link_capsules(cell)
        else:
            self.min_distance = cell.config.arm_contact_min_m
            self.caps = inter_arm_capsules(cell)
        self.model = CapsuleModel(cell, self.caps)
        self._all = self.model.pairs
        model = cell.model
        moved = np.zeros((len(cell.arms), len(self.caps.names)), dtype=bool)  # the capsules an arm's joints move
        for k, j in enumerate(self.caps.joint.tolist()):
            chain: set[int] = set()
            while j > 0:
                chain.add(int(model.joints[j].idx_q))
                j = model.parents[j]
            for a, arm in enumerate(cell.arms):
                moved[a, k] = bool(chain & set(arm.q_idx.tolist()))
        self._moves = moved
        self._arm_q = [arm.q_idx for arm in cell.arms]
        ends = self._all.T
        self._of_arm = {arm.name: self._all[moved[a][ends[0]] | moved[a][ends[1]]] for a, arm in enumerate(cell.arms)}
        self._now = np.empty(len(self._all))
        self._next = np.empty(len(self._all))
        self._way = np.empty(len(self._all))
        self.names = [f"{self.caps.names[i]}-{self.caps.names[j]}" for i, j in self._all]
        # Compiled (or loaded from numba's cache) here, not at the first command: a simulator whose first check
        # took a second then found every arm's newest command a second's motion from its start and refused it.
        if len(self._all):
            self.model.fill_pairs(cell.rest_q, self._all, self.min_distance, self._next)
        self.checks = 0

    @property
    def n_pairs(self) -> int:
        return len(self._all)

    def pairs_of(self, arm: str | None) -> np.ndarray:
        return self._all if arm is None else self._of_arm[arm]

    def distances(self, q: np.ndarray, arm: str | None = None) -> np.ndarray:
        """Every watched pair's distance [m] (``arm``'s pairs only if given), exact: no bounding-sphere cut."""
        pairs = self.pairs_of(arm)
        out = np.empty(len(pairs))
        self.model.fill_pairs(q, pairs, np.inf, out)
        return out

    def clear(self, q: np.ndarray) -> bool:
        """No watched pair under the minimum at ``q``."""
        if not len(self._all):
            return True
        d = self._next[: len(self._all)]
        self.model.fill_pairs(q, self._all, self.min_distance, d)
        return bool(np.all(d >= self.min_distance))

    def too_close(self, q_now: np.ndarray, q_next: np.ndarray, arm: str | None = None) -> TooClose | None:
        """``arm``: that arm's command against the others' (a consumer's check). None: every arm's together, and
        (what a consumer applying them one at a time, in any order, would see) each arm's alone against the
        others at either command: the planner's commands then pass every consumer's check."""
        self.checks += 1
        if not len(self._all):
            return None
        if arm is not None:
            return self._closer(q_now, q_next, self._of_arm[arm])
        if self.own:  # a pair moves with one arm's joints only: no order of the arms' commands matters
            return self._closer(q_now, q_next, self._all)
        # A pair at (one arm's next, the other's now) is no nearer than at both next less how far the other's
        # capsules moved (a segment's points move no further than its ends), and on one arm's way there no nearer
        # than that less how far its own moved: only where some pair is within twice the furthest move can an
        # order of the commands bring it under the minimum.
        moved = self._moved(q_now, q_next)
        near_m = self.min_distance + 2.0 * moved
        hit = self._closer(q_now, q_next, self._all, near_m, moved)
        if hit is not None or moved == 0.0:
            return hit
        near = self._next[: len(self._all)] < near_m
        if not near.any():
            return None
        caps = np.unique(self._all[near])
        for a, arm_ in enumerate(self.cell.arms):
            if not self._moves[a][caps].any():
                continue
            mine = self._of_arm[arm_.name]
            alone = q_now.copy()
            alone[arm_.q_idx] = q_next[arm_.q_idx]  # this arm first: the others still at now
            hit = self._closer(q_now, alone, mine)
            if hit is None:
                rest = q_next.copy()
                rest[arm_.q_idx] = q_now[arm_.q_idx]  # this arm last: the others already at next
                hit = self._closer(rest, q_next, mine)
            if hit is not None:
                return hit
        return None

    def _moved(self, q_a: np.ndarray, q_b: np.ndarray) -> float:
        """How far the furthest capsule end moves from ``q_a`` to ``q_b`` [m] (one pair's distance: its kinematics)."""
        self.model.fill_pairs(q_a, self._all[:1], np.inf, self._way[:1])
        return self._moved_from(self.model.world.copy(), q_b)

    def _moved_from(self, world: np.ndarray, q: np.ndarray) -> float:
        """How far the furthest capsule end is at ``q`` from where it is in ``world`` (the model's, copied) [m]."""
        self.model.fill_pairs(q, self._all[:1], np.inf, self._way[:1])
        return float(furthest_move(world, self.model.world))

    def _closer(
        self,
        q_now: np.ndarray,
        q_next: np.ndarray,
        pairs: np.ndarray,
        far: float | None = None,
        moved: float | None = None,
    ) -> TooClose | None:
        """The pair of ``pairs`` under the minimum and closer than at ``q_now`` at ``q_next`` or on the way there
        (the nearest at the first configuration where one is), or None; ``self._next`` keeps the distances at
        ``q_next`` (bounds past ``far``, default the minimum). ``moved``: ``_moved(q_now, q_next)`` if known."""
        d_next = self._next[: len(pairs)]
        self.model.fill_pairs(q_next, pairs, self.min_distance if far is None else far, d_next)
        if moved is None:  # the kinematics at q_next are the fill's: one more pass, at q_now
            moved = self._moved_from(self.model.world.copy(), q_now)
        # Two capsules close by at most twice the furthest move. Checked at points along the joints' straight way
        # no more than the minimum's worth of closing apart, a pair cannot pass under it (or through the other)
        # between two of them: at the ends alone, a command after a 50 ms pause, 0.3 m of capsule motion at the
        # velocity bound, could take a link through another arm's. (The ends' move bounds the way's to second
        # order in the step: a few mm at the guard's 50 ms.)
        n = int(np.ceil(2.0 * moved / self.min_distance))
        d_now: np.ndarray | None = None
        if n > 1:
            d_way = self._way[: len(pairs)]
            for k in range(1, n):
                self.model.fill_pairs(q_now + (q_next - q_now) * (k / n), pairs, self.min_distance, d_way)
                under = np.flatnonzero(d_way < self.min_distance)
                if not len(under):
                    continue
                if d_now is None:
                    d_now = self._now[: len(pairs)]
                    self.model.fill_pairs(q_now, pairs, np.inf, d_now)
                hit = self._hit(pairs, under, d_now, d_way)
                if hit is not None:
                    return hit
        under = np.flatnonzero(d_next < self.min_distance)
        if not len(under):
            return None
        if d_now is None:
            d_now = self._now[: len(pairs)]
            self.model.fill_pairs(q_now, pairs, np.inf, d_now)  # exact: the refusal says how far apart they are
        return self._hit(pairs, under, d_now, d_next)

    def _hit(self, pairs: np.ndarray, under: np.ndarray, d_now: np.ndarray, d_then: np.ndarray) -> TooClose | None:
        """Of the ``under`` pairs, the nearest at ``d_then`` of those closer than at ``d_now``, or None."""
        closer = under[d_then[under] < d_now[under]]
        if not len(closer):
            return None
        k = int(closer[np.argmin(d_then[closer])])
        i, j = pairs[k]
        arms = tuple(self._owner(int(c)) for c in (i, j))
        name = f"{self.caps.names[i]}-{self.caps.names[j]}"
        return TooClose(
            name, (arms[0], arms[1]), float(d_now[k]), float(d_then[k]), self.min_distance, (int(i), int(j))
        )

    def steer(self, q_now: np.ndarray, q_next: np.ndarray, bound: np.ndarray, tries: int = 4) -> np.ndarray | None:
        """A step from ``q_now`` towards ``q_next`` that ``too_close`` lets through, or None: the step less what
        takes the pairs in the way closer (each arm's share projected off their distances' gradients at ``q_now``,
        leaving it moving them apart by ``STEER_APART_M``), scaled into ``bound`` (per joint, the velocity
        guard's). Arms held at the minimum on a straight way to their solution that first closes a pair would
        otherwise wait for ever; this slides them along the pair, or apart."""
        dq = np.array(q_next - q_now, dtype=float)
        blocking: set[tuple[int, int]] = set()
        for _ in range(tries):
            q = q_now + dq
            hit = self.too_close(q_now, q)
            if hit is None:
                return q
            d = self._next[: len(self._all)]
            self.model.fill_pairs(q, self._all, self.min_distance, d)
            blocking |= {(int(i), int(j)) for i, j in self._all[d < self.min_distance]} | {hit.capsules}
            pairs = np.array(sorted(blocking), dtype=np.int64).reshape(-1, 2)
            self.model.fill_pairs(q_now, pairs, np.inf, self._now[: len(pairs)], np.inf)
            grads = self.model.grad[: len(pairs)]
            # each arm's own share moves the pair apart: a consumer may apply any arm's command first
            for _pass in range(3):  # a few rounds: one pair's correction may close another
                for g in grads:
                    for idx in self._arm_q:
                        ga = g[idx]
                        gg, gd = float(ga @ ga), float(ga @ dq[idx])
                        if gg > 1e-18 and gd < STEER_APART_M:
                            dq[idx] += (STEER_APART_M - gd) / gg * ga
            over = float(np.max(np.abs(dq) / np.maximum(bound, 1e-12)))
            if over > 1.0:
                dq = dq / over
        return None

    def _owner(self, c: int) -> str:
        a = int(self.caps.arm[c])
        return self.cell.arms[a].name if a >= 0 else self.caps.names[c].split("/", 1)[0] + " base"


__all__ = ["OWN_JOINTS_APART", "ArmContact", "TooClose", "inter_arm_capsules", "own_link_capsules"]
