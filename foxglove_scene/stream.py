"""The registry's messages in, Foxglove's out: the one stateful piece every writer of the 3D channels shares.

Fed every message of a run in log order (the recorder as it writes, replay as it steps, the converter as it
reads), it answers the Foxglove messages to write beside it, as ``(topic, json bytes, log time)``:
- a payload target: its pose as ``payload`` (at home until the first one, if anything else comes first);
- joint commands, and handle targets, each grouped by (step, stamp), the planner's one step: when every arm of
  the group has arrived, or the next group starts (so a lost message still leaves the step drawn, with that
  arm's last joints), one message: the first link of every moving joint from forward kinematics (frames.py), or every
  ``target/<arm>``.
Input is not trusted: commands whose joint names are not the arm's, or whose q is not finite, are counted in
``skipped`` and leave the arm where it was.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Callable

import numpy as np
from pydantic import BaseModel

from kinematics.cell_model import CellModel
from schemas.messages import HandleTarget, JointCommand, PayloadTarget

from .channels import ROBOTS_TF, ROOT_FRAME, SCENE, STATIC_TF, TARGETS_TF
from .frames import CellFrames, pose_transforms_json, pose_transforms_json_many, se3_pose
from .scene import scene_update

Out = list[tuple[str, bytes, int]]
# The registry topics the 3D channels are drawn from (feed's branches)
DRAWN_TOPICS = frozenset({"payload_target", "command", "handle_target"})
MAX_NAME_LISTS = 64  # joint-name orders remembered; a publisher inventing lists must not grow the cache


class _StepGroup:
    """Messages of one step from every arm, closed when complete or when another step's message arrives."""

    def __init__(self, n_arms: int, close: Callable[[int, int, dict], bytes | None]):
        self.n_arms, self._close = n_arms, close
        self.key: tuple[int, int] | None = None
        self.items: dict[str, object] = {}
        self.log_time = 0

    def add(self, key: tuple[int, int], arm: str, item, log_time_ns: int) -> list[tuple[bytes | None, int]]:
        out = self.flush() if self.key is not None and key != self.key else []
        self.key, self.log_time = key, log_time_ns
        self.items[arm] = item
        if len(self.items) == self.n_arms:
            out += self.flush()
        return out

    def flush(self) -> list[tuple[bytes | None, int]]:
        if self.key is None:
            return []
        (step, stamp), items = self.key, self.items
        self.key, self.items = None, {}
        return [(self._close(step, stamp, items), self.log_time)]


class FoxgloveStream:
    def __init__(self, cell: CellModel, urdf_texts: dict[str, str] | None = None):
        self.cell = cell
        self.frames = CellFrames(cell)
        self._joints = {a.name: a.joint_names for a in cell.arms}
        self._orders: dict[tuple[str, tuple[str, ...]], np.ndarray | None] = {}
        self._commands = _StepGroup(len(cell.arms), self._robots)
        self._targets = _StepGroup(len(cell.arms), self._handle_targets)
        self._urdf_texts = urdf_texts
        self.notes: list[str] = []
        self.skipped: Counter[str] = Counter()
        self.steps = 0  # robot transform messages answered
        self._start_stamp = 0
        self._payload_posed = False

    @property
    def static_frames(self) -> list[str]:
        return [f"payload/handle/{a.name}" for a in self.cell.arms] + self.frames.static

    def start(self, stamp_ns: int, log_time_ns: int) -> Out:
        """The scene and the static frames (fixed links, tools, the handles on the payload). The robots' moving
        links come with the first step, the payload with its first target (or at home, stamped now, if anything
        else comes first), so no frame has two poses at one stamp and the tree has one root from the start."""
        scene, self.notes = scene_update(self.cell, self._urdf_texts, stamp_ns)
        self._start_stamp = stamp_ns
        static = [("payload", f"payload/handle/{a.name}", se3_pose(a.handle)) for a in self.cell.arms]
        # stamped 0, the convention for transforms that hold at any time
        fixed = pose_transforms_json(static + self.frames.static_poses(), 0)
        return [(SCENE, scene, log_time_ns)] + self._emit(STATIC_TF, [(fixed, log_time_ns)])

    def wants(self, topic_name: str) -> bool:
        """Whether :meth:`feed` would do anything with a message of this topic: those it draws from, and any
        message until the payload is posed (the first one poses it at home); a caller may skip the rest."""
        return topic_name in DRAWN_TOPICS or not self._payload_posed

    def feed(self, topic_name: str, arm: str | None, msg: BaseModel, log_time_ns: int) -> Out:
        if topic_name == "payload_target" and isinstance(msg, PayloadTarget):
            self._payload_posed = True
            data = pose_transforms_json([(ROOT_FRAME, "payload", msg.pose.as_list())], msg.header.stamp_ns)
            return self._emit(TARGETS_TF, [(data, log_time_ns)])
        return self._home(log_time_ns) + self._feed(topic_name, arm, msg, log_time_ns)

    def _home(self, log_time_ns: int) -> Out:
        if self._payload_posed:
            return []
        self._payload_posed = True
        home = pose_transforms_json([(ROOT_FRAME, "payload", se3_pose(self.cell.home))], self._start_stamp)
        return self._emit(TARGETS_TF, [(home, log_time_ns)])

    def _feed(self, topic_name: str, arm: str | None, msg: BaseModel, log_time_ns: int) -> Out:
        if topic_name == "command" and isinstance(msg, JointCommand):
            if arm is None or arm not in self._joints:
                self.skipped["command of an arm not in the cell"] += 1
                return []
            q = self._q(arm, msg)
            return self._emit(ROBOTS_TF, self._commands.add((msg.step, msg.header.stamp_ns), arm, q, log_time_ns))
        if topic_name == "handle_target" and isinstance(msg, HandleTarget):
            if arm is None or arm not in self._joints:
                self.skipped["handle target of an arm not in the cell"] += 1
                return []
            key = (msg.step, msg.header.stamp_ns)
            return self._emit(TARGETS_TF, self._targets.add(key, arm, msg.pose.as_list(), log_time_ns))
        return []

    def feed_step(
        self,
        step: int,
        stamp_ns: int,
        payload: list[float],
        targets: list[list[float]],
        qs: list[np.ndarray],
        log_time_ns: int,
    ) -> Out:
        """One whole planner step of every arm, as :meth:`feed` of its payload target, then each arm's handle
        target and command (arm order) would answer; for a writer that holds the step's values, not messages
        (the offline replay). ``qs`` in each arm's joint order, every value finite (the caller checked)."""
        if self._commands.key is not None or self._targets.key is not None:
            raise RuntimeError("feed_step after an incomplete step fed message by message")
        self._payload_posed = True
        out = self._emit(
            TARGETS_TF, [(pose_transforms_json([(ROOT_FRAME, "payload", payload)], stamp_ns), log_time_ns)]
        )
        names = [a.name for a in self.cell.arms]
        out += self._emit(TARGETS_TF, [(self._handle_targets(step, stamp_ns, dict(zip(names, targets))), log_time_ns)])
        return out + self._emit(ROBOTS_TF, [(self._robots(step, stamp_ns, dict(zip(names, qs))), log_time_ns)])

    def feed_steps(
        self,
        steps: list[int],
        stamps_ns: list[int],
        payloads: np.ndarray,
        targets: np.ndarray,
        qs: np.ndarray,
        log_times_ns: list[int],
    ) -> list[Out]:
        """:meth:`feed_step` of n whole steps in a row, one answer per step, the same messages; the arithmetic a
        block at a time (the offline replay's writer). ``payloads`` (n, 7), ``targets`` (n, arms, 7) in arm order,
        ``qs`` (n, nq) cell configurations whose arms' joints (each arm's ``q_idx``) are the commands, every value
        finite (the caller checked)."""
        if self._commands.key is not None or self._targets.key is not None:
            raise RuntimeError("feed_steps after an incomplete step fed message by message")
        n = len(steps)
        if n == 0:
            return []
        self._payload_posed = True
        arms = self.cell.arms
        payload_tf = pose_transforms_json_many([(ROOT_FRAME, "payload")], np.asarray(payloads)[:, None, :], stamps_ns)
        target_frames = [(ROOT_FRAME, f"target/{a.name}") for a in arms]
        targets_tf = pose_transforms_json_many(target_frames, targets, stamps_ns)
        cell_q = np.tile(self.frames.q, (n, 1))  # joints of no arm stay where they were, as set_arm leaves them
        for a in arms:
            cell_q[:, a.q_idx] = qs[:, a.q_idx]
        robots_tf = self.frames.transforms_json_many(cell_q, stamps_ns)
        self.frames.set_cell(cell_q[-1])
        self.steps += sum(d is not None for d in robots_tf)
        return [
            self._emit(TARGETS_TF, [(p, t), (h, t)]) + self._emit(ROBOTS_TF, [(r, t)])
            for p, h, r, t in zip(payload_tf, targets_tf, robots_tf, log_times_ns)
        ]

    def finish(self, log_time_ns: int = 0) -> Out:
        """The last groups, if they never completed (and the payload at home, if nothing ever posed it)."""
        out = self._emit(ROBOTS_TF, self._commands.flush()) + self._emit(TARGETS_TF, self._targets.flush())
        return out + self._home(max([log_time_ns] + [t for _, _, t in out]))

    def _emit(self, topic: str, items: list[tuple[bytes | None, int]]) -> Out:
        out = []
        for data, log_time in items:
            if data is None:
                self.skipped[f"{topic}: not finite"] += 1
            else:
                out.append((topic, data, log_time))
        return out

    def _robots(self, step: int, stamp: int, qs: dict) -> bytes | None:
        for arm, q in qs.items():
            if q is not None:
                self.frames.set_arm(arm, q)
        data = self.frames.transforms_json(stamp)
        self.steps += data is not None
        return data

    def _handle_targets(self, step: int, stamp: int, poses: dict) -> bytes | None:
        return pose_transforms_json([(ROOT_FRAME, f"target/{arm}", p) for arm, p in poses.items()], stamp)

    def _q(self, arm: str, msg: JointCommand) -> np.ndarray | None:
        names = tuple(msg.names)
        order = self._orders.get((arm, names), False)
        if order is False:
            # Messages may name joints with or without the robot prefix the cell model adds.
            short = [n.rsplit("/", 1)[-1] for n in names]
            wanted = self._joints[arm]
            order = np.array([short.index(j) for j in wanted]) if set(wanted) <= set(short) else None
            if len(self._orders) < MAX_NAME_LISTS:
                self._orders[(arm, names)] = order
        if order is None or len(msg.q) != len(names):
            self.skipped["command with other joint names"] += 1
            return None
        q = np.asarray(msg.q, dtype=float)[order]
        if not np.isfinite(q).all():
            self.skipped["command with non-finite q"] += 1
            return None
        return q
