"""The way from the planner's solution to the joint commands, with no bus: the acceleration- and jerk-limiter
(``core/limiter.py``), then the velocity guard, then the arm-against-arm check (kinematics/arm_contact.py), and
last an arm against its own links (kinematics/self_contact.py). The planner service (service.py) is its shell:
it stamps, publishes and says why it is walking.

What it keeps from one command to the next is the last command (``q``) and when it was made, the limiter's and
the guard's state, and whether the arms still lag the solution (``behind``: the service then sends catch-up
commands while no target comes)."""

from __future__ import annotations

import itertools
import logging
import time
from typing import Protocol

import numpy as np

from kinematics.arm_contact import ArmContact
from kinematics.cell_model import CellModel
from kinematics.mobile_base import on_arcs
from kinematics.self_contact import SelfContact
from schemas.options import GuardMode

from .core.limiter import JointLimiter
from .velocity_guard import GuardStep, VelocityGuard

log = logging.getLogger("planner")


class LimitsMissing(ValueError):
    """The cell file lacks the per-joint limits the limiter needs."""


class Bases(Protocol):
    """What the command path tells the planner: where the differential-drive bases are after a cut or a hold
    (``Planner.bases_at``), so its heading planner drives on from there; and a solution turned by whole turns of
    joints (``Planner.turned``), where the commands' straight way to it goes through an arm's own links."""

    def bases_at(self, q: np.ndarray) -> None: ...

    def turned(self, shift: np.ndarray) -> None: ...


# An arm held off its own links whose straight way to its solution goes through them looks at most this often [s]
# for the same solution turned by whole turns of up to two of its joints (a UR5's wrist_2 at -4.9 rad is the pose
# it has at 1.4 rad, and the way round the other side can be clear).
TURN_RETRY_S = 0.5
# A turned solution keeps this far inside the joint's limits [rad]: the IK's barrier acts within its margin (0.05),
# and the arm keeps room to move on after it got there.
TURN_ROOM_RAD = 0.5


class CommandPath:
    """``next(solution, stamp_ns, planner)`` -> (q, dq, guard step) over the cell's q; ``reset(measured, stamp)``
    after a (re)start or a driver's restart. Raises LimitsMissing for a cell without the limits its limiter needs,
    and the limiter's LimiterError from ``next``."""

    def __init__(
        self,
        cell: CellModel,
        *,
        velocity_factor: float,
        guard_mode: GuardMode,
        guard_max_dt_s: float,
        frame_s: float,
        limit_commands: bool,
    ):
        self.cell = cell
        self.max_dt_s = guard_max_dt_s
        # every joint once, in the arms' order (a base under two arms is theirs both: one joint to the guard)
        self.guard_idx = np.array(list(dict.fromkeys(np.concatenate([a.q_idx for a in cell.arms]).tolist())))
        v_cell = np.empty(cell.nq)
        for a in cell.arms:
            v_cell[a.q_idx] = a.velocity
        diff = [b for b in cell.bases if b.config.kind == "diff_drive"]  # one a robot, whatever its arms
        self.diff_q = np.array([b.q_idx for b in diff], dtype=int).reshape(-1, 3)
        self._diff_velocity = (
            np.array([cell.arms[b.arms[0]].velocity[:3] for b in diff]).reshape(-1, 3) * velocity_factor
        )
        # After a (re)start the first command is credited one frame at most, however long the settling took.
        self.frame_s = frame_s
        self.guard = VelocityGuard(
            v_cell[self.guard_idx], velocity_factor, guard_mode, guard_max_dt_s, reset_credit_s=frame_s
        )
        self.contact = ArmContact(cell) if len(cell.arms) > 1 else None
        self.contact_holds = 0
        self._contact_logged: set[str] = set()  # the pairs a hold was logged for
        own = SelfContact(cell)
        self.self_contact = own if own.watched else None  # a YuMi has neither table nor capsule pairs
        self.self_contact_holds = 0
        self.turns = 0  # solutions turned to go round an arm's own links
        self._turn_tried: dict[str, int] = {}  # arm -> the stamp of its last look [ns]
        span = cell.upper - cell.lower
        joints = [a.q_idx[a.n_base :] for a in cell.arms]  # not a mobile base's x, y, yaw
        self._turnable = [j[np.isfinite(span[j]) & (span[j] > 2 * np.pi + 1e-9)] for j in joints]
        self.limiter: JointLimiter | None = None
        self.limited_q = cell.limited_q()
        if limit_commands:
            try:
                v, acc, jerk = cell.joint_limits()
            except ValueError as exc:  # names what the cell file lacks
                raise LimitsMissing(str(exc)) from None
            # every joint but the differential-drive bases', which the heading planner bounds (core/limiter.py)
            idx = self.limited_q
            lower, upper = cell.lower[idx], cell.upper[idx]
            self.limiter = JointLimiter(velocity_factor * v[idx], acc[idx], jerk[idx], lower=lower, upper=upper)
        self.stamp_last: int | None = None  # of the last command; None: none since the (re)start
        self.command_last_ns: int | None = None  # when the last command was made (monotonic; catch_up.py)
        self.lag: float | None = None
        self.behind = True  # the last command was limited: the arms still lag the planner's solution
        self.q: np.ndarray | None = None  # the last command

    def reset(self, measured: np.ndarray, stamp_ns: int) -> None:
        """The commands go on from ``measured`` (the guard's and the limiter's state), one frame's credit first."""
        self.guard.reset(measured[self.guard_idx], stamp_ns)
        if self.limiter is not None:
            self.limiter.reset(measured[self.limited_q])
        self.stamp_last = self.command_last_ns = None
        self.q = measured
        self.behind = True

    def dt(self, stamp_ns: int) -> float:
        """The time a command at ``stamp_ns`` is credited: since the last command (one frame after a (re)start),
        at most ``guard_max_dt_s``."""
        prev = self.stamp_last
        if prev is None:
            return self.frame_s
        return min(max((stamp_ns - prev) * 1e-9, 1e-4), self.max_dt_s)

    def next(
        self, solution: np.ndarray | None, stamp_ns: int, planner: Bases
    ) -> tuple[np.ndarray, np.ndarray, GuardStep]:
        """The next command (q, dq over the cell's q) towards ``solution`` through the limiter and then the guard,
        at ``stamp_ns``; it becomes the last command."""
        last = self.q
        if solution is None or last is None:
            raise RuntimeError("start() the planner service before it publishes commands")
        wanted = solution
        limited = False
        self.lag = None
        if self.limiter is not None:
            step = self.limiter(solution[self.limited_q], self.dt(stamp_ns))
            wanted = solution.copy()
            wanted[self.limited_q] = step.q  # the differential-drive bases as the heading planner drove them
            limited, self.lag = step.limited, step.lag
        self.stamp_last = stamp_ns
        self.command_last_ns = time.monotonic_ns()
        g = self.guard(wanted[self.guard_idx], stamp_ns)
        q = last.copy()
        q[self.guard_idx] = g.q
        if g.limited:
            if len(self.diff_q):
                # The guard scales the whole step, which takes a differential-drive base's arc off its arc: back
                # on it (kinematics/mobile_base.py), within the guard's bounds. The guard, the limiter and the
                # heading planner go on from there, at rest (the guard's cut stops the arms).
                d = self.diff_q
                q[d], _ = on_arcs(last[d], q[d], self._diff_velocity * g.dt_s)
                self.guard.moved_to(q[self.guard_idx])
                planner.bases_at(q)
            if self.limiter is not None:
                self.limiter.hold(q[self.limited_q])
        held = self._hold_if_too_close(last, q, g.dt_s, planner, solution)
        if held is not None:
            q = held
        # after: a step steered off two arms' pair too
        held_self = self._hold_if_self_contact(last, q, g.dt_s, planner, solution)
        if held_self is not None:
            q = held_self
        dq = (q - last) / g.dt_s if g.dt_s > 0 else np.zeros_like(q)
        self.q = q
        self.behind = g.limited or limited or held is not None or held_self is not None
        return q, dq, g

    def _hold_if_too_close(
        self, last: np.ndarray, q: np.ndarray, dt_s: float, planner: Bases, solution: np.ndarray
    ) -> np.ndarray | None:
        """Two arms: ``q`` would bring two arms too close (and closer). Then every arm moves together on a
        step steered off the pair (``ArmContact.steer``, within the guard's bound: they slide along it or
        apart), or, where none passes, holds ``last``; the guard, the limiter and the heading planner go on from
        there, at rest; counted and the pair logged once. None: ``q`` passes as it is."""
        if self.contact is None:
            return None
        hit = self.contact.too_close(last, q)
        if hit is None:
            return None
        self.contact_holds += 1
        steered = self.contact.steer(last, q, self._step_bound(dt_s))
        out = last.copy() if steered is None else steered
        if len(self.diff_q):
            out[self.diff_q] = last[self.diff_q]  # a diff-drive base's step off its arc: no; it holds
            if steered is not None and self.contact.too_close(last, out) is not None:
                out = last.copy()
        pace = steered is not None and self.contact.clear(solution)
        self._go_on_from(out, planner, None, self._pace(out - last, dt_s) if pace else None)
        self._log_once(
            hit.pair,
            "arms too close: every arm %s: %s (this pair is logged once; holds counted)",
            "held at the last command" if steered is None else "steered off the pair together",
            hit,
        )
        return out

    def _hold_if_self_contact(
        self, last: np.ndarray, q: np.ndarray, dt_s: float, planner: Bases, solution: np.ndarray
    ) -> np.ndarray | None:
        """With the arm-contact check: ``q`` would bring a tabulated pair of an arm's own links under the minimum
        and closer. Then the step goes on steered off the pair in its two joints (``SelfContact.steer``, within
        the guard's bound: the pair slides along or apart, the other joints as commanded) if that passes both
        checks, else every arm holds ``last``; the guard, the limiter and the heading planner go on from there (at
        rest after a hold; after a steered step only the joints it changed); counted and the pair logged once.
        None: ``q`` passes. Steering takes that arm's tool off the grasp by what the pair's joints give up;
        holding alone, arms whose straight way back first closes the pair waited for ever
        (tests/test_consumer_attacks.py's far target, D's teleop run on the ring)."""
        if self.self_contact is None:
            return None
        hit = self.self_contact.too_close(last, q)
        if hit is None:
            return None
        self.self_contact_holds += 1
        steered = self.self_contact.steer(last, q, self._step_bound(dt_s))
        if steered is not None and self.contact is not None and self.contact.too_close(last, steered) is not None:
            steered = None
        out = last.copy() if steered is None else steered
        # after a steered step only the joints it changed go on from rest: restarting every joint at rest after
        # each one made every arm crawl (jerk-limited from rest, ~0.02 rad in the 0.1 s to the next one) and lag
        # D's teleop solution by up to 2 rad
        lim = self.limited_q
        moved = None if steered is None else out[lim] != q[lim]
        clear = self.self_contact.clear(solution)
        pace = steered is not None and clear
        self._go_on_from(out, planner, moved, self._pace(out - last, dt_s) if pace else None)
        if clear:
            self._turn_round(hit.arm, out, solution, planner)
        self._log_once(
            f"{hit.arm}/{hit.pair}",
            "an arm's own links too close: %s: %s (this pair is logged once; holds counted)",
            "every arm held at the last command" if steered is None else "steered off the pair",
            hit,
        )
        return out

    def _turn_round(self, arm: str, q: np.ndarray, solution: np.ndarray, planner: Bases) -> None:
        """``arm`` held off its own links with its ``solution`` clear of them: if the straight way there from ``q``
        goes through them, the nearest of the same solution turned by a whole turn of one or two of its joints
        whose way is clear becomes the planner's (``Bases.turned``); at most every ``TURN_RETRY_S``. The steer
        slides an arm along the pair in its way, which cannot take it round to the other side: ur5_0 flipped by
        the upside-down attack (tests/test_arm_contact_live.py) turned its wrist_2 -2.4 -> -4.9 rad home, its
        wrist_3 through its forearm (coal's meshes 0 mm apart over half the way), and held there it stayed off
        its grasp; through 1.4 rad the way is 26 mm clear."""
        assert self.self_contact is not None
        stamp = self.stamp_last or 0
        if stamp - self._turn_tried.get(arm, -(1 << 62)) < TURN_RETRY_S * 1e9:
            return
        self._turn_tried[arm] = stamp
        k = next(i for i, x in enumerate(self.cell.arms) if x.name == arm)
        a = self.cell.arms[k]
        alone = q.copy()
        alone[a.q_idx] = solution[a.q_idx]
        if self.self_contact.too_close(q, alone, arm) is None:
            return  # the way is clear: the steer gets there
        lower, upper = self.cell.lower + TURN_ROOM_RAD, self.cell.upper - TURN_ROOM_RAD
        ways: list[tuple[float, np.ndarray]] = []
        for picks in itertools.chain(*(itertools.combinations(self._turnable[k], n) for n in (1, 2))):
            j = list(picks)
            for signs in itertools.product((-1.0, 1.0), repeat=len(j)):
                shift = np.zeros(self.cell.nq)
                shift[j] = 2 * np.pi * np.array(signs)
                to = solution + shift
                if np.any(to[j] < lower[j]) or np.any(to[j] > upper[j]):
                    continue
                ways.append((float(np.abs(to[a.q_idx] - q[a.q_idx]).sum()), shift))
        for _, shift in sorted(ways, key=lambda w: w[0]):
            alone[a.q_idx] = solution[a.q_idx] + shift[a.q_idx]
            if self.self_contact.too_close(q, alone, arm) is None:
                planner.turned(shift)
                self.turns += 1
                log.warning(
                    "%s: its way to the solution goes through its own links; the solution turned by whole turns "
                    "of %s, whose way round is clear",
                    arm,
                    [a.joint_names[list(a.q_idx).index(i)] for i in np.flatnonzero(shift)],
                )
                return

    def _go_on_from(
        self, out: np.ndarray, planner: Bases, moved: np.ndarray | None = None, v: np.ndarray | None = None
    ) -> None:
        """A held or steered command ``out``: the guard, the limiter (every limited joint, or only the ``moved``
        ones; at rest, or at the steered step's velocity ``v``) and the heading planner go on from it."""
        self.guard.moved_to(out[self.guard_idx])
        if self.limiter is not None:
            self.limiter.hold(out[self.limited_q], moved, v)
        if len(self.diff_q):
            planner.bases_at(out)

    def _pace(self, step: np.ndarray, dt_s: float) -> np.ndarray:
        """The limited joints' velocity over a steered ``step`` (the cell's q) of ``dt_s``: they go on at it where
        the solution lies clear of the check's pairs. The pair is then in the way, not where the arms are sent:
        from rest after each steered step, they crawled along it (one synchronised limiter problem: the jerk
        limit let them move microradians before the next steer) and a cell could stay held for ever (an arm
        turned and flipped by the upside-down attack, sent home). Where the solution itself is under the minimum
        (A's teleop on the trios), from rest keeps the arms at the pair nearest it; at the step's pace they
        slid along it past that point (ur5_trio A teleop: the tools 138 mm off the solution's, 83 from rest)."""
        return step[self.limited_q] / dt_s

    def _step_bound(self, dt_s: float) -> np.ndarray:
        """The velocity guard's bound on a step of ``dt_s``, per joint of the cell (joints the guard does not see,
        none today, 0: they stay where they are)."""
        bound = np.zeros(self.cell.nq)
        bound[self.guard_idx] = self.guard.bound(dt_s)
        return bound

    def _log_once(self, pair: str, fmt: str, *args: object) -> None:
        if pair not in self._contact_logged:
            self._contact_logged.add(pair)
            log.warning(fmt, *args)
