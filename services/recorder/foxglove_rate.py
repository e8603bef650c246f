"""How often the recorder draws the 3D channels: at most one planner step and one payload target per period of
their own header stamps. A viewer shows 60 frames a second, and forward kinematics of every step of 1 kHz input
would be most of the recorder's work (bench/recorder_profile.py), so the steps in between are left out of the 3D
channels (never out of the registry's: every message is still recorded).

A planner step is one group of messages, its commands and handle targets (same step number and stamp); a group
is drawn whole or not at all. The newest group left out is held, and handed back by :meth:`FoxgloveRate.take_pending`
(the recorder asks once a flush period and at the end) unless a later group was drawn meanwhile: so when the
payload comes to rest the view shows where it is, a flush period late at most.
"""

from __future__ import annotations

from pydantic import BaseModel

from schemas.messages import HandleTarget, JointCommand, PayloadTarget

Item = tuple[str, str | None, BaseModel, int]  # (topic name, arm, message, log time)


class _Lane:
    def __init__(self, period_ns: int):
        self.period_ns = period_ns
        self.key: object = None
        self.drawn = False
        self.next_ns: int | None = None
        self.pending: list[Item] = []
        self.pending_stamp = 0
        self.skipped = 0  # groups never drawn

    def admit(self, key: object, stamp_ns: int, item: Item) -> bool:
        if key != self.key:
            self.key = key
            # stamps far behind the last drawn one: a restarted publisher, whose clock starts over
            restarted = self.next_ns is not None and stamp_ns < self.next_ns - 2 * self.period_ns
            self.drawn = self.next_ns is None or stamp_ns >= self.next_ns or restarted
            self.skipped += bool(self.pending)  # the group held so far: superseded
            self.pending = []
            if self.drawn:
                self.next_ns = stamp_ns + self.period_ns
            else:
                self.pending_stamp = stamp_ns
        if not self.drawn:
            self.pending.append(item)
        return self.drawn

    def take_pending(self) -> list[Item]:
        items, self.pending = self.pending, []
        if items:  # that group is drawn now, and whatever of it still comes with it
            self.drawn = True
            self.next_ns = self.pending_stamp + self.period_ns
        return items


class FoxgloveRate:
    """``rate(topic_name, arm, msg, log_time_ns)``: True if the message goes to the 3D channels now, False if it
    is held back (its group may come back from :meth:`take_pending`). Messages the 3D channels do not draw
    from always pass."""

    def __init__(self, period_ns: int):
        self._steps = _Lane(period_ns)
        self._targets = _Lane(period_ns)

    def __call__(self, topic_name: str, arm: str | None, msg: BaseModel, log_time_ns: int) -> bool:
        item = (topic_name, arm, msg, log_time_ns)
        if isinstance(msg, JointCommand | HandleTarget):
            return self._steps.admit((msg.step, msg.header.stamp_ns), msg.header.stamp_ns, item)
        if isinstance(msg, PayloadTarget):
            return self._targets.admit(msg.header.seq, msg.header.stamp_ns, item)
        return True

    def take_pending(self) -> list[Item]:
        """The newest held-back step and payload target, in log-time order; nothing if a later one was drawn."""
        return sorted(self._steps.take_pending() + self._targets.take_pending(), key=lambda item: item[3])

    @property
    def skipped(self) -> dict[str, int]:
        """Planner steps and payload targets never drawn."""
        return {"steps": self._steps.skipped, "payload_targets": self._targets.skipped}
