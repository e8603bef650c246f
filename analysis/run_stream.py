"""A log's planner messages gathered as they are read, into compact columns: the in-memory reading.

``analysis.runs.analyze`` measures every frame of a log held this way; it is the reference the report's streamed
reading (``analysis.run_streamed``, memory bounded by the cell) must equal, and the reading of a log whose head
holds no cell. What the report measures of a message is a few numbers (a command's stamp and q, a handle target's
position, the diagnostics' frame time, m and step kind per arm); the collector keeps the numbers in typed arrays
(8 bytes a value) and drops the message. After the stream, :meth:`Collected.frames` numbers the planner steps
across restarts and keeps the last message per step and arm (a dict per (step, arm), filled in file order).
"""

from __future__ import annotations

from array import array
from dataclasses import dataclass

import numpy as np

from services.runtime.mcap_log import LogMessage

PLANNER_TOPICS = ("command", "handle_target", "planner_diagnostics")
MAX_ARM_NAMES = 1024


class Collector:
    """The sink: one call per decoded message, in file order."""

    def __init__(self) -> None:
        # arms by first appearance (the cell's are known only once the log's metadata is: after the stream)
        self.arms: list[str] = []
        self._arm: dict[str, int] = {}
        # every planner message: (step, stamp) for the step numbering; kind 0 command, 1 target, 2 diagnostics
        self.step, self.stamp, self.kind, self.arm = array("q"), array("q"), array("b"), array("h")
        self.seq0 = array("b")  # a command with header seq 0: a planner (re)start
        self.row = array("q")  # index into the kind's own columns (-1: an arm not in the cell)
        self.q: list[array] = []
        self.q_width: list[int] = []
        self.names_id = array("q")  # per command row (of an arm with an index)
        self.cmd_stamp = array("q")
        self.names: list[tuple[str, ...]] = []
        self._names: dict[tuple[str, ...], int] = {}
        self.scenario_id = array("b")
        self.scenarios: list[str] = []
        self._cmd_rows: list[int] = []
        self.cmd_arm_row = array("q")  # per command row of a cell arm: its row in q[arm]
        self.xyz = array("d")
        self.frame_time = array("d")
        # per (diagnostics row, arm): m and whether the step was kept
        self.diag_row, self.diag_arm, self.m_logged, self.fired = array("q"), array("h"), array("d"), array("b")
        self.ragged: str | None = None

    def __call__(self, m: LogMessage) -> None:
        t, msg = m.topic_name, m.msg
        if t == "command":
            a = self._arm_index(m.arm or msg.arm)  # type: ignore[attr-defined]
            self._common(msg, 0, a, msg.header.seq == 0)  # type: ignore[attr-defined]
            if a < 0:
                self.row.append(-1)
                return
            q = msg.q  # type: ignore[attr-defined]
            if self.q_width[a] == 0:
                self.q_width[a] = len(q)
            if len(q) != self.q_width[a]:
                self.ragged = self.ragged or f"arm {self.arms[a]!r}: commands of {self.q_width[a]} and {len(q)} joints"
                q = (list(q) + [np.nan] * self.q_width[a])[: self.q_width[a]]
            self.row.append(len(self.names_id))
            self.cmd_stamp.append(msg.header.stamp_ns)  # type: ignore[attr-defined]
            self.q[a].extend(q)
            self.cmd_arm_row.append(self._cmd_rows[a])
            self._cmd_rows[a] += 1
            names = tuple(msg.names)  # type: ignore[attr-defined]
            i = self._names.get(names)
            if i is None:
                i = self._names[names] = len(self.names)
                self.names.append(names)
            self.names_id.append(i)
            sc = msg.scenario  # type: ignore[attr-defined]
            if sc not in self.scenarios:
                self.scenarios.append(sc)
            self.scenario_id.append(self.scenarios.index(sc))
        elif t == "handle_target":
            a = self._arm_index(m.arm or msg.arm)  # type: ignore[attr-defined]
            self._common(msg, 1, a, False)
            self.row.append(len(self.xyz) // 3 if a >= 0 else -1)
            if a >= 0:
                self.xyz.extend(msg.pose.position.as_list())  # type: ignore[attr-defined]
        elif t == "planner_diagnostics":
            self._common(msg, 2, -1, False)
            r = len(self.frame_time)
            self.row.append(r)
            self.frame_time.append(msg.frame_time_us)  # type: ignore[attr-defined]
            for d in msg.arms:  # type: ignore[attr-defined]
                a = self._arm_index(d.arm)
                if a >= 0:
                    self.diag_row.append(r)
                    self.diag_arm.append(a)
                    self.m_logged.append(d.manipulability)
                    self.fired.append(d.manip_step != "none")

    def _arm_index(self, name: str) -> int:
        a = self._arm.get(name)
        if a is None:
            if len(self.arms) >= MAX_ARM_NAMES:
                return -1  # a log inventing arm names: theirs are not the cell's anyway
            a = self._arm[name] = len(self.arms)
            self.arms.append(name)
            self.q.append(array("d"))
            self.q_width.append(0)
            self._cmd_rows.append(0)
        return a

    def _common(self, msg, kind: int, arm: int, seq0: bool) -> None:
        self.step.append(msg.step)
        self.stamp.append(msg.header.stamp_ns)
        self.kind.append(kind)
        self.arm.append(arm)
        self.seq0.append(seq0)

    def drop_message_index(self) -> None:
        """Frees the per-message columns, which only :meth:`Collected.frames` reads: of an hour's log they are
        half of what the collector holds, and the report's metrics need only the per-step columns after it."""
        self.step, self.stamp, self.kind, self.arm = array("q"), array("q"), array("b"), array("h")
        self.seq0, self.row = array("b"), array("q")

    def result(self) -> Collected:
        return Collected(self)


@dataclass
class Frames:
    """The complete steps (sorted) and, per step, the rows of their messages."""

    steps: np.ndarray  # (N,)
    cmd_rows: np.ndarray  # (N, A) rows of the command columns (names_id, scenario_id, cmd_arm_row)
    tgt_rows: np.ndarray  # (N, A) rows of xyz
    diag_rows: np.ndarray  # (N,) rows of the diagnostics columns
    incomplete: int
    planner_starts: int


class Collected:
    def __init__(self, c: Collector):
        self.c = c

    def diagnostics_by_arm(self, cell_arms: list[str]) -> tuple[np.ndarray, np.ndarray]:
        """(n_diag, A) m as logged (NaN where a diagnostics message lacks the arm) and kept-step flags; an arm
        named twice in one message: its last entry, as a dict of the message's arms keeps it."""
        c = self.c
        n, A = len(c.frame_time), len(cell_arms)
        m = np.full(n * A, np.nan)
        fired = np.zeros(n * A, dtype=bool)
        if len(c.diag_row):
            col = np.array([cell_arms.index(a) if a in cell_arms else -1 for a in c.arms], dtype=np.int64)
            arm_col = col[np.frombuffer(c.diag_arm, dtype=np.int16)]
            sel = np.flatnonzero(arm_col >= 0)
            keys = np.frombuffer(c.diag_row, dtype=np.int64)[sel] * A + arm_col[sel]
            _last_wins(m, keys, np.frombuffer(c.m_logged, dtype=np.float64)[sel])
            flags = np.zeros(n * A, dtype=np.int64)
            _last_wins(flags, keys, np.frombuffer(c.fired, dtype=np.int8)[sel].astype(np.int64))
            fired = flags.astype(bool)
        return m.reshape(n, A), fired.reshape(n, A)

    def q_rows(self, arm: str, rows: np.ndarray) -> np.ndarray:
        """(len(rows), n) the q of the given command rows of ``arm``, as logged (message joint order)."""
        c = self.c
        a = c._arm[arm]
        width = c.q_width[a]
        q = np.frombuffer(c.q[a], dtype=np.float64).reshape(-1, width)
        return q[np.frombuffer(c.cmd_arm_row, dtype=np.int64)[rows]]

    def frames(self, cell_arms: list[str]) -> Frames:
        """The steps with a command and a handle target of every one of ``cell_arms`` and diagnostics."""
        c = self.c
        step = np.frombuffer(c.step, dtype=np.int64) if len(c.step) else np.zeros(0, np.int64)
        stamp = np.frombuffer(c.stamp, dtype=np.int64) if len(c.stamp) else np.zeros(0, np.int64)
        kind = np.frombuffer(c.kind, dtype=np.int8) if len(c.kind) else np.zeros(0, np.int8)
        arm = np.frombuffer(c.arm, dtype=np.int16) if len(c.arm) else np.zeros(0, np.int16)
        seq0 = np.frombuffer(c.seq0, dtype=np.int8).astype(bool) if len(c.seq0) else np.zeros(0, bool)
        row = np.frombuffer(c.row, dtype=np.int64) if len(c.row) else np.zeros(0, np.int64)
        starts = np.unique(stamp[(kind == 0) & seq0])
        k = step
        if len(starts) >= 2:  # a restarted planner counts from 0 again: its steps follow on from the last instance's
            inst = np.maximum(0, np.searchsorted(starts, stamp, side="right") - 1)
            last = np.zeros(len(starts), dtype=np.int64)
            np.maximum.at(last, inst, step)
            offsets = np.concatenate([[0], np.cumsum(last[:-1] + 1)])
            k = offsets[inst] + step
        # every message's step, as its index among the sorted steps (no Python object per message: on an hour's
        # log a list and a dict of them were the report's largest allocation)
        all_steps, pos = np.unique(k, return_inverse=True)
        pos = pos.reshape(-1).astype(np.int64, copy=False)
        n_arms = max(1, len(c.arms))
        cmd = np.full((len(all_steps), n_arms), -1, dtype=np.int64)
        tgt = np.full((len(all_steps), n_arms), -1, dtype=np.int64)
        diag = np.full(len(all_steps), -1, dtype=np.int64)
        # the last message of a (step, arm) wins, as a dict filled in file order would keep it
        for kind_id, out in ((0, cmd), (1, tgt)):
            sel = np.flatnonzero((kind == kind_id) & (arm >= 0))
            _last_wins(out.reshape(-1), pos[sel] * n_arms + arm[sel], row[sel])
        sel = np.flatnonzero(kind == 2)
        _last_wins(diag, pos[sel], row[sel])
        cols = [c._arm.get(a, -1) for a in cell_arms]
        if any(i < 0 for i in cols):  # an arm of the cell with no message at all: no step is complete
            cmd = np.full((len(all_steps), len(cell_arms)), -1, dtype=np.int64)
            tgt = cmd.copy()
        else:
            cmd, tgt = cmd[:, cols], tgt[:, cols]
        complete = (diag >= 0) & (cmd >= 0).all(axis=1) & (tgt >= 0).all(axis=1)
        return Frames(
            all_steps[complete],
            cmd[complete],
            tgt[complete],
            diag[complete],
            int((~complete).sum()),
            len(starts),
        )


def _last_wins(out: np.ndarray, keys: np.ndarray, values: np.ndarray) -> None:
    """out[key] = the value of the key's last occurrence."""
    if len(keys) == 0:
        return
    rev_keys = keys[::-1]
    unique, first_in_rev = np.unique(rev_keys, return_index=True)
    out[unique] = values[::-1][first_in_rev]
