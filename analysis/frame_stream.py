"""A log's planner messages aligned into frames while it is read, holding a window of steps, not the log.

The in-memory reading (:mod:`analysis.run_stream`) numbers every message's step across planner restarts and
keeps, per step, the last command and handle target of each arm and the last diagnostics; a step with all of
them is a frame. :class:`FrameStream` does the same on a sliding window: every ``flush_messages`` messages it
settles the steps more than ``horizon`` steps behind the newest one it has seen and hands their frames, in step
order, to ``on_block``; what it keeps is the window's messages, the last of each topic, step and arm (so at most
``horizon`` steps' worth plus a flush's). Logs written by the planner and the recorder are in step order to within
a few steps, so the window changes nothing; a message that arrives later than the horizon behind its step's
others is left out and counted (:attr:`late`), which the report notes.
"""

from __future__ import annotations

from array import array
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from pydantic import ValidationError

from schemas.validation import first_error
from services.runtime.mcap_log import LogMessage, MessageBatch

from . import frame_decode

HORIZON_STEPS = 1024  # 7 s at 144 Hz: far beyond the recorder's reordering
FLUSH_MESSAGES = 1 << 16
MAX_STARTS = 100_000  # planner (re)starts a log may claim; each is a few bytes
MAX_DISTINCT = 1024  # joint-name lists the commands may name (a cell has one per arm)
_FAST = {"command": "_fast_commands", "handle_target": "_fast_targets", "planner_diagnostics": "_fast_diagnostics"}


class SinkFailed(Exception):
    """An error of the stream's own (or wrapped from ``on_block``) carried out of read_log's sink: read_log takes
    a ValueError raised inside it for a damaged record. ``args[0]`` is the error."""


@dataclass
class FrameBlock:
    """Consecutive complete frames (n), per arm (A) of the cell in its order."""

    steps: np.ndarray  # (n,) step numbers across restarts
    stamp_ns: np.ndarray  # (n, A) command header stamps
    q: list[np.ndarray]  # per arm (n, width) as logged (message joint order)
    names: list[tuple[str, ...]]  # per arm: the joint names of the block's first frame
    target_xyz: np.ndarray  # (n, A, 3)
    m_logged: np.ndarray  # (n, A), NaN where the diagnostics lack the arm
    fired: np.ndarray  # (n, A) bool
    frame_time_us: np.ndarray  # (n,)
    scenarios: set[str]  # the scenarios the block's commands name
    first_scenario: str  # the first frame's first arm's


class _Kind:
    """One topic's pending messages in typed columns ((n, width) each): the file's order, old ones first."""

    def __init__(self, columns: dict[str, tuple[str, int]]):
        self.spec = {"step": ("q", 1), "stamp": ("q", 1), "arm": ("q", 1)} | columns
        self.new: dict[str, array] = {k: array(code) for k, (code, _) in self.spec.items()}
        self.blocks: dict[str, list[np.ndarray]] = {k: [] for k in self.spec}  # a decoded batch's, before new
        self.old = {k: np.zeros((0, w), dtype=_DTYPE[code]) for k, (code, w) in self.spec.items()}

    def add(self, k: str, values) -> None:
        """A batch's values of column ``k`` (n * width of them), after the messages pending before it."""
        code, w = self.spec[k]
        if len(self.new[k]):
            self.blocks[k].append(np.frombuffer(self.new[k], dtype=_DTYPE[code]).reshape(-1, w))
            self.new[k] = array(code)
        self.blocks[k].append(np.asarray(values, dtype=_DTYPE[code]).reshape(-1, w))

    def columns(self) -> dict[str, np.ndarray]:
        out = {}
        for k, (code, w) in self.spec.items():
            a = self.new[k]
            parts = [p for p in (self.old[k], *self.blocks[k]) if len(p)]
            if len(a):
                parts.append(np.frombuffer(a, dtype=_DTYPE[code]).reshape(-1, w))
            out[k] = np.concatenate(parts) if len(parts) > 1 else parts[0] if parts else np.zeros((0, w), _DTYPE[code])
        return out

    def keep(self, cols: dict[str, np.ndarray], rows: np.ndarray) -> None:
        self.old = {k: v[rows] for k, v in cols.items()}
        self.new = {k: array(code) for k, (code, _) in self.spec.items()}
        self.blocks = {k: [] for k in self.spec}


_DTYPE = {"q": np.int64, "d": np.float64}


class FrameStream:
    """The sink (one call per decoded message, file order); :meth:`finish` settles the rest."""

    def __init__(
        self,
        cell_arms: list[str],
        on_block: Callable[[FrameBlock], None],
        flush_messages: int = FLUSH_MESSAGES,
        horizon: int = HORIZON_STEPS,
    ):
        self.arms = list(cell_arms)
        self._arm = {a: i for i, a in enumerate(self.arms)}
        self.on_block = on_block
        self.flush_messages, self.horizon = flush_messages, horizon
        self.q_width = [0] * len(self.arms)
        self.ragged: str | None = None
        self._cmd = _Kind({"names": ("q", 1), "scenario": ("q", 1), "seq0": ("q", 1)})
        self._cmd_q: list[array] = [array("d") for _ in self.arms]  # per cell arm: its commands' q, widths differ
        self._cmd_q_blocks: list[list[np.ndarray]] = [[] for _ in self.arms]  # decoded batches', before _cmd_q
        self._cmd_q_old: list[np.ndarray] = [np.zeros((0, 1)) for _ in self.arms]
        self._tgt = _Kind({"xyz": ("d", 3)})
        self._diag = _Kind({"frame_time": ("d", 1), "m": ("d", len(self.arms)), "fired": ("q", len(self.arms))})
        self.names: list[tuple[str, ...]] = []
        self._names: dict[tuple[str, ...], int] = {}
        self.scenarios: list[str] = []
        self._scenario: dict[str, int] = {}
        self._pending = 0
        self.starts: list[int] = []  # sorted start stamps (commands with header seq 0)
        self._start_set: set[int] = set()
        self._inst_max: list[int] = []  # per instance: the largest step seen (0 at least, as the in-memory reading)
        self._frozen = 0  # instances below this one have steps of later instances settled: their offsets hold
        self._settled = -1  # every step key up to this one is settled
        self.incomplete = 0
        self.late = 0
        self.frames = 0

    # --- per message ---------------------------------------------------------------------------------------

    def __call__(self, m: LogMessage) -> None:
        if self._add(m):
            self._pending += 1
            self._maybe_flush()

    def batches(self, batches: list[MessageBatch]) -> list[tuple[int, str]]:
        """A chunk's messages, a channel at a time (read_log's batch sink): each batch decoded by
        :mod:`analysis.frame_decode` or, where it does not take it, message by message through the models.
        Returns the messages that did not decode; settles only after the whole chunk (its channels' messages
        are not interleaved, so settling between them could leave a later channel's messages behind)."""
        errors: list[tuple[int, str]] = []
        try:
            for i, b in enumerate(batches):
                name = b.topic.name
                try:
                    # a per-arm message on a channel of no arm names its own: through the models, as it comes
                    if name not in _FAST or (b.arm is None and name != "planner_diagnostics"):
                        raise frame_decode.NotFast
                    self._pending += getattr(self, _FAST[name])(b)
                except frame_decode.NotFast:
                    for t, data in zip(b.log_times, b.data):
                        try:
                            msg = b.topic.model.model_validate_json(data)
                        except ValidationError as e:
                            errors.append((i, first_error(e)))
                            continue
                        except ValueError as e:
                            errors.append((i, str(e)))
                            continue
                        self._pending += self._add(LogMessage(b.key, name, b.arm, t, msg))
        except SinkFailed:
            raise
        except Exception as e:  # a ValueError would pass for a damaged record in read_log
            raise SinkFailed(e) from e
        self._maybe_flush()
        return errors

    def _maybe_flush(self) -> None:
        if self._pending >= self.flush_messages:
            try:
                self._flush(final=False)
            except SinkFailed:
                raise
            except Exception as e:  # a ValueError would pass for a damaged record in read_log
                raise SinkFailed(e) from e

    def _name_id(self, names: tuple[str, ...]) -> int:
        i = self._names.get(names)
        if i is None:
            if len(self.names) >= MAX_DISTINCT:
                raise SinkFailed(ValueError(f"commands name more than {MAX_DISTINCT} different joint lists"))
            i = self._names[names] = len(self.names)
            self.names.append(names)
        return i

    def _scenario_id(self, sc: str) -> int:
        i = self._scenario.get(sc)
        if i is None:
            i = self._scenario[sc] = len(self.scenarios)
            self.scenarios.append(sc)
        return i

    def _fast_commands(self, b: MessageBatch) -> int:
        step, stamp, seq, joint_names, sc, q, flat = frame_decode.commands(b.data)
        a = self._arm.get(b.arm, -1)  # type: ignore[arg-type]
        ids = [self._name_id(n) for n in joint_names]
        k, n_msgs = self._cmd, len(step)
        k.add("step", step)
        k.add("stamp", stamp)
        k.add("arm", np.full(n_msgs, a))
        k.add("seq0", np.asarray(seq) == 0)
        k.add("names", ids)
        k.add("scenario", [self._scenario_id(s) for s in sc])
        if a >= 0:
            widths = set(map(len, q))
            if self.q_width[a] == 0:
                self.q_width[a] = len(q[0])
            if widths == {self.q_width[a]}:
                if len(self._cmd_q[a]):
                    self._cmd_q_blocks[a].append(np.frombuffer(self._cmd_q[a], dtype=np.float64))
                    self._cmd_q[a] = array("d")
                self._cmd_q_blocks[a].append(flat)
            else:
                for row in q:
                    self._cmd_q_row(a, row)
        return n_msgs

    def _fast_targets(self, b: MessageBatch) -> int:
        step, stamp, xyz = frame_decode.targets(b.data)
        k = self._tgt
        k.add("step", step)
        k.add("stamp", stamp)
        k.add("arm", np.full(len(step), self._arm.get(b.arm, -1)))  # type: ignore[arg-type]
        k.add("xyz", xyz)
        return len(step)

    def _fast_diagnostics(self, b: MessageBatch) -> int:
        step, stamp, frame_time, m, fired = frame_decode.diagnostics(b.data, self._arm, len(self.arms))
        k = self._diag
        k.add("step", step)
        k.add("stamp", stamp)
        k.add("arm", np.full(len(step), -1))
        k.add("frame_time", frame_time)
        k.add("m", m)
        k.add("fired", fired)
        return len(step)

    def _cmd_q_row(self, a: int, q) -> None:
        if self.q_width[a] == 0:
            self.q_width[a] = len(q)
        if len(q) != self.q_width[a]:
            w = self.q_width[a]
            self.ragged = self.ragged or f"arm {self.arms[a]!r}: commands of {w} and {len(q)} joints"
            q = (list(q) + [np.nan] * w)[:w]
        self._cmd_q[a].extend(q)

    def _add(self, m: LogMessage) -> bool:
        """The message's numbers into the pending columns; False for a topic the frames do not use."""
        t, msg = m.topic_name, m.msg
        if t == "command":
            a = self._arm.get(m.arm or msg.arm, -1)  # type: ignore[attr-defined]
            k = self._cmd
            self._common(k, msg, a)
            k.new["seq0"].append(msg.header.seq == 0)  # type: ignore[attr-defined]
            k.new["names"].append(self._name_id(tuple(msg.names)))  # type: ignore[attr-defined]
            k.new["scenario"].append(self._scenario_id(msg.scenario))  # type: ignore[attr-defined]
            if a >= 0:
                self._cmd_q_row(a, msg.q)  # type: ignore[attr-defined]
        elif t == "handle_target":
            a = self._arm.get(m.arm or msg.arm, -1)  # type: ignore[attr-defined]
            self._common(self._tgt, msg, a)
            self._tgt.new["xyz"].extend(msg.pose.position.as_list())  # type: ignore[attr-defined]
        elif t == "planner_diagnostics":
            k = self._diag
            self._common(k, msg, -1)
            k.new["frame_time"].append(msg.frame_time_us)  # type: ignore[attr-defined]
            m_row: list[float] = [np.nan] * len(self.arms)
            fired_row = [0] * len(self.arms)
            for d in msg.arms:  # type: ignore[attr-defined]
                a = self._arm.get(d.arm, -1)
                if a >= 0:  # an arm named twice: its last entry, as a dict of the message's arms keeps it
                    m_row[a] = d.manipulability
                    fired_row[a] = d.manip_step != "none"
            k.new["m"].extend(m_row)
            k.new["fired"].extend(fired_row)
        else:
            return False
        return True

    def _common(self, k: _Kind, msg, arm: int) -> None:
        k.new["step"].append(msg.step)
        k.new["stamp"].append(msg.header.stamp_ns)
        k.new["arm"].append(arm)

    def finish(self) -> None:
        self._flush(final=True)

    # --- settling --------------------------------------------------------------------------------------------

    def _flush(self, final: bool) -> None:
        self._pending = 0
        cols = {"cmd": self._cmd.columns(), "tgt": self._tgt.columns(), "diag": self._diag.columns()}
        cmd = cols["cmd"]
        for s in np.unique(cmd["stamp"][cmd["seq0"][:, 0] > 0]).tolist():
            if s not in self._start_set:
                if len(self.starts) >= MAX_STARTS:
                    raise SinkFailed(ValueError(f"more than {MAX_STARTS} planner starts (commands with header seq 0)"))
                self._start_set.add(s)
                self.starts.append(s)
        self.starts.sort()
        keys, late, inst = {}, {}, {}
        for name, c in cols.items():
            keys[name], late[name], inst[name] = self._keys(c["step"][:, 0], c["stamp"][:, 0])
            self.late += int(late[name].sum())
        newest = max((int(k.max()) for k in keys.values() if len(k)), default=self._settled)
        upto = newest if final else newest - self.horizon
        q_rows = self._q_columns()
        cmd_arm = cmd["arm"][:, 0]
        if upto > self._settled:
            ok = {n: ~late[n] & (keys[n] <= upto) for n in keys}
            settled_inst = [int(inst[n][ok[n]].max()) for n in keys if ok[n].any()]
            self._frozen = max([self._frozen, *settled_inst])
            self._settle(keys, ok, cols, cmd_arm, q_rows)
        self._settled = max(self._settled, upto)
        keep = {n: _last_of_each(keys[n], cols[n]["arm"][:, 0], ~late[n] & (keys[n] > self._settled)) for n in keys}
        self._cmd.keep(cmd, keep["cmd"])
        self._tgt.keep(cols["tgt"], keep["tgt"])
        self._diag.keep(cols["diag"], keep["diag"])
        kept = np.zeros(len(cmd_arm), bool)
        kept[keep["cmd"]] = True
        for a in range(len(self.arms)):
            self._cmd_q_old[a] = q_rows[a][kept[cmd_arm == a]]
            self._cmd_q[a] = array("d")
            self._cmd_q_blocks[a] = []

    def _keys(self, step: np.ndarray, stamp: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Each message's step key across restarts (its instance by its stamp, as the in-memory reading), whether
        it came too late (its step is settled already, or it is past the last step of an instance whose
        successors' steps are settled) and its instance."""
        if len(step) == 0:
            return np.zeros(0, np.int64), np.zeros(0, bool), np.zeros(0, np.int64)
        n_inst = max(1, len(self.starts))
        inst = np.maximum(0, np.searchsorted(np.asarray(self.starts, np.int64), stamp, side="right") - 1)
        self._inst_max.extend([0] * (n_inst - len(self._inst_max)))
        inst_max = np.asarray(self._inst_max, dtype=np.int64)
        frozen = inst < self._frozen
        late_frozen = frozen & (step > inst_max[inst])
        if not frozen.all():
            np.maximum.at(inst_max, inst[~frozen], step[~frozen])
            self._inst_max = inst_max.tolist()
        offsets = np.concatenate([[0], np.cumsum(inst_max[:-1] + 1)])
        k = offsets[inst] + step
        return k, late_frozen | (k <= self._settled), inst

    def _q_columns(self) -> list[np.ndarray]:
        """Per cell arm, its pending commands' q rows (in the order of that arm's pending commands)."""
        out = []
        for a, new in enumerate(self._cmd_q):
            w = max(self.q_width[a], 1)
            flat = [*self._cmd_q_blocks[a], np.frombuffer(new, dtype=np.float64)] if len(new) else self._cmd_q_blocks[a]
            fresh = (np.concatenate(flat) if len(flat) > 1 else flat[0]).reshape(-1, w) if flat else np.zeros((0, w))
            old = self._cmd_q_old[a]
            out.append(np.concatenate([old, fresh]) if len(old) else fresh)
        return out

    def _settle(self, keys, ok, cols, cmd_arm, q_rows) -> None:
        all_keys = np.concatenate([keys[n][ok[n]] for n in keys])
        if len(all_keys) == 0:
            return
        steps = np.unique(all_keys)
        n_arms = len(self.arms)
        table = {}
        for name in ("cmd", "tgt"):
            out = np.full(len(steps) * n_arms, -1, dtype=np.int64)
            arm = cols[name]["arm"][:, 0]
            sel = np.flatnonzero(ok[name] & (arm >= 0))
            _last_wins(out, np.searchsorted(steps, keys[name][sel]) * n_arms + arm[sel], sel)
            table[name] = out.reshape(len(steps), n_arms)
        d = np.full(len(steps), -1, dtype=np.int64)
        sel = np.flatnonzero(ok["diag"])
        _last_wins(d, np.searchsorted(steps, keys["diag"][sel]), sel)
        complete = (d >= 0) & (table["cmd"] >= 0).all(axis=1) & (table["tgt"] >= 0).all(axis=1)
        self.incomplete += int((~complete).sum())
        if not complete.any() or self.ragged:
            return
        cr, tr, dr = table["cmd"][complete], table["tgt"][complete], d[complete]
        arm_row = np.zeros(len(cmd_arm), dtype=np.int64)  # a command's row among its arm's pending ones
        for a in range(n_arms):
            of_arm = np.flatnonzero(cmd_arm == a)
            arm_row[of_arm] = np.arange(len(of_arm))
        cmd, tgt, diag = cols["cmd"], cols["tgt"], cols["diag"]
        names_id, scen = cmd["names"][:, 0], cmd["scenario"][:, 0]
        self.frames += int(complete.sum())
        self.on_block(
            FrameBlock(
                steps=steps[complete],
                stamp_ns=cmd["stamp"][cr, 0],
                q=[q_rows[a][arm_row[cr[:, a]]] for a in range(n_arms)],
                names=[self.names[names_id[cr[0, a]]] for a in range(n_arms)],
                target_xyz=tgt["xyz"][tr],
                m_logged=diag["m"][dr],
                fired=diag["fired"][dr] > 0,
                frame_time_us=diag["frame_time"][dr, 0],
                scenarios={self.scenarios[i] for i in np.unique(scen[cr]).tolist()},
                first_scenario=self.scenarios[scen[cr[0, 0]]],
            )
        )


def _last_of_each(keys: np.ndarray, arm: np.ndarray, pending: np.ndarray) -> np.ndarray:
    """The rows still pending, less those a later one of the same (step, arm) supersedes (only the last counts):
    what the window holds is then at most a message per topic, step and arm, even where steps stand still."""
    rows = np.flatnonzero(pending)
    if len(rows) == 0:
        return rows
    pair = np.stack([keys[rows], arm[rows]], axis=1)[::-1]
    _, last_in_rev = np.unique(pair, axis=0, return_index=True)
    return np.sort(rows[::-1][last_in_rev])


def _last_wins(out: np.ndarray, keys: np.ndarray, values: np.ndarray) -> None:
    """out[key] = the value of the key's last occurrence."""
    if len(keys) == 0:
        return
    unique, first_in_rev = np.unique(keys[::-1], return_index=True)
    out[unique] = values[::-1][first_in_rev]
