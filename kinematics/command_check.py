"""The contract every consumer of joint commands follows, the simulator now and a robot driver later: a command
is applied only if it names exactly the arm's joints, every value is finite and within the joint's URDF limits,
and no joint moves further from the last applied command than its URDF velocity limit allows in
``max_step_s`` per command the move spans (the planner's velocity guard credits at most that much time per
command, so its commands always pass). A consumer that looks at every command passes one; one that takes the
newest only (latest wins, as the simulator does) passes how many commands lie between the last applied one and
this one by their sequence numbers: each of those moved no further than the bound. A refused command is not
applied, not partly either: the arm holds the last applied one. Refusals are counted by reason, for the
consumer's diagnostics and log.

Arm against arm (kinematics/arm_contact.py): a command is also refused ("too_close") if it would bring one of its
arm's watched capsules under the cell's ``arm_contact.min_distance_m`` from another arm's (at their last applied
commands) AND closer than they are now; moving apart, or no closer, always passes, so arms that came close can be
led out. It is looked at last, after every cheaper check passed.

An arm against its own links (kinematics/self_contact.py): a command is refused ("self_contact") if it would bring
one of its arm's tabulated pairs (two links two joints apart, e.g. a UR5's forearm and wrist_2, as exact mesh
distances from a table) under the cell's ``arm_contact.self_min_distance_m`` (else its robot kind's) AND closer
than they are now; the same rule, so an arm that got close can be led out; the same for its links three or more
joints apart and against its own base, as capsules (kinematics/arm_contact.py's ``own_link_capsules``; a UR5's).
Looked at before arm against arm.

No network here; the consumer calls :meth:`CommandCheck.check` for each command it receives.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from .arm_contact import ArmContact
from .cell_model import CellModel
from .self_contact import SelfContact

# Rounding slack: a command exactly at a limit or at the velocity bound passes.
RTOL = 1e-9
ATOL = 1e-12
# The planner's guard credits at most 0.05 s per command (guard_max_dt_s); the same here by default.
DEFAULT_MAX_STEP_S = 0.05
REASONS = (
    "unknown_arm", "joint_names", "length", "non_finite", "outside_limits", "too_fast", "self_contact", "too_close",
)  # fmt: skip


@dataclass(frozen=True)
class Verdict:
    q: np.ndarray | None  # the command in the cell's joint order if accepted
    reason: str | None  # one of REASONS if refused
    detail: str = ""

    @property
    def accepted(self) -> bool:
        return self.reason is None


@dataclass
class _ArmBounds:
    joints: tuple[str, ...]
    lower: np.ndarray
    upper: np.ndarray
    max_step: np.ndarray
    last: np.ndarray


class CommandCheck:
    """``check = CommandCheck(cell, q0)``; then ``check(arm, names, q)`` per command: a :class:`Verdict`.
    ``arm_contact``: False leaves arm against arm unchecked, ``self_contact``: False an arm against its own links
    (a single-arm test rig, a test's random walk; never a real cell)."""

    def __init__(
        self,
        cell: CellModel,
        q0: np.ndarray,
        max_step_s: float = DEFAULT_MAX_STEP_S,
        arm_contact: bool = True,
        self_contact: bool = True,
    ):
        if not max_step_s > 0:
            raise ValueError(f"max_step_s must be positive, got {max_step_s}")
        q0 = np.asarray(q0, dtype=float)
        if q0.shape != (cell.nq,):
            raise ValueError(f"q0 has shape {q0.shape}, the cell {cell.nq} joints")
        self.max_step_s = max_step_s
        self._arms = {
            a.name: _ArmBounds(
                tuple(a.joint_names), a.lower.copy(), a.upper.copy(), a.velocity * max_step_s, q0[a.q_idx].copy()
            )
            for a in cell.arms
        }
        self._arm_index = {a.name: a.q_idx for a in cell.arms}
        self._q = q0.copy()  # the cell at every arm's last applied command
        self.contact = ArmContact(cell) if arm_contact and len(cell.arms) > 1 else None
        own = SelfContact(cell) if self_contact else None
        self.self_contact = own if own is not None and own.watched else None
        self.accepted = 0
        self.refused: Counter[str] = Counter()

    def __call__(self, arm: str, names: Sequence[str], q: Sequence[float], commands: float = 1.0) -> Verdict:
        """``commands``: how many commands' bounds the move from the last applied one may take (>= 1; the
        superseded commands in between plus this one)."""
        v = self._verdict(arm, names, q, max(1.0, float(commands)) if np.isfinite(commands) else 1.0)
        if v.q is not None:
            self._arms[arm].last = v.q
            self._q[self._arm_index[arm]] = v.q
            self.accepted += 1
        else:
            self.refused[v.reason or "refused"] += 1
        return v

    def last(self, arm: str) -> np.ndarray:
        """The last applied command of ``arm`` (its start configuration before any)."""
        return self._arms[arm].last.copy()

    def _verdict(self, arm: str, names: Sequence[str], q: Sequence[float], commands: float) -> Verdict:
        b = self._arms.get(arm)
        if b is None:
            return Verdict(None, "unknown_arm", f"no arm {arm!r}")
        if len(names) != len(set(names)) or set(names) != set(b.joints):
            return Verdict(None, "joint_names", f"names {list(names)}, expected {list(b.joints)}")
        if len(q) != len(b.joints):
            return Verdict(None, "length", f"{len(q)} values for {len(b.joints)} joints")
        order = [list(names).index(n) for n in b.joints]
        cmd = np.asarray(q, dtype=float)[order]
        if not np.all(np.isfinite(cmd)):
            return Verdict(None, "non_finite", "a value is not finite")
        slack_lo = RTOL * np.abs(b.lower) + ATOL
        slack_hi = RTOL * np.abs(b.upper) + ATOL
        outside = (cmd < b.lower - slack_lo) | (cmd > b.upper + slack_hi)
        if outside.any():
            i = int(np.argmax(outside))
            return Verdict(
                None,
                "outside_limits",
                f"{b.joints[i]} at {cmd[i]:.6g}, limits [{b.lower[i]:.6g}, {b.upper[i]:.6g}]",
            )
        step = np.abs(cmd - b.last)
        bound = b.max_step * commands
        over = step > bound * (1 + RTOL) + ATOL
        if over.any():
            i = int(np.argmax(step / bound))
            span = "in one command" if commands == 1 else f"over {commands:g} commands"
            return Verdict(
                None,
                "too_fast",
                f"{b.joints[i]} would move {step[i]:.4g} rad {span}, over its {bound[i]:.4g} "
                f"({b.max_step[i] / self.max_step_s:.4g} rad/s x {self.max_step_s:g} s"
                + ("" if commands == 1 else f" x {commands:g}")
                + ")",
            )
        if self.contact is None and self.self_contact is None:
            return Verdict(cmd, None)
        q_next = self._q.copy()
        q_next[self._arm_index[arm]] = cmd
        if self.self_contact is not None:
            own = self.self_contact.too_close(self._q, q_next, arm)
            if own is not None:
                return Verdict(None, "self_contact", str(own))
        if self.contact is not None:
            hit = self.contact.too_close(self._q, q_next, arm)
            if hit is not None:
                return Verdict(None, "too_close", str(hit))
        return Verdict(cmd, None)
