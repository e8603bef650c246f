"""The offline replay's log side: the planner's frames in, in blocks of plain arrays; every message of each frame,
the Foxglove transforms and the MCAP chunks out.

The planner loop (``replay._run``) and the log path cost about as much as each other per frame, and the log path
needs nothing from the planner but its outputs. So by default the writer runs in a forked child process and the
two halves share the machine's cores: the loop fills a block of frames, sends it down a pipe and plans on while
the child writes. The log does not depend on where the writer runs: the same code builds the same messages in the
same order (``tests/test_replay.py`` compares a run written in-process with one written by the child, message for
message). The child inherits the input frames and the cell at the fork; what crosses the pipe per frame is only
what the step computed.

Errors: a message the writer refuses (a non-finite number) ends the run as it did in one process, with the
frame's number; a child that dies or fails otherwise raises in the parent, and the parent never leaves it running.
"""

from __future__ import annotations

import contextlib
import multiprocessing
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from foxglove_scene import frame_kernel, json_kernel
from foxglove_scene.frame_kernel import rotation_quaternions
from foxglove_scene.log_sink import FoxgloveLog
from kinematics.cell_model import CellModel
from schemas.topics import topic
from services.runtime.mcap_log import LogWriter

from . import replay_messages as msg
from .core.planner import StepOutput
from .log_targets import Frames, ReplayError

SOURCE = "replay"
BLOCK = 256  # frames a block: ~0.3 MB of arrays on four arms, a pipe write per ~0.1 s of planning


class Block:
    """A block of planned frames (frame ``k0`` first): per frame one row of numbers, copied when added (the
    planner may reuse its arrays), turned into arrays once per block by :meth:`rows` for the pipe."""

    def __init__(self, n_arms: int, nq: int, size: int = BLOCK):
        self.k0, self.n_arms, self.nq, self.size = 0, n_arms, nq, size
        self._rows: list[np.ndarray] = []
        self._targets: list[list[np.ndarray]] = []

    @property
    def n(self) -> int:
        return len(self._rows)

    @property
    def full(self) -> bool:
        return len(self._rows) == self.size

    def add(self, out: StepOutput, q_cmd: np.ndarray, dq: np.ndarray, lag: float | None) -> None:
        self._targets.append([t.homogeneous for t in out.targets])
        # iterations and the step's choice are small integers: exact as floats
        times = (out.solve_time_s, out.frame_time_s, np.nan if lag is None else lag)
        row = (out.manipulability, out.pos_err, out.rot_err, out.free_angle, out.iterations, out.manip_choice)
        self._rows.append(np.concatenate((*row, q_cmd, dq, times)))

    def rows(self) -> dict[str, Any]:
        """The block as arrays (n frames): targets (n, A, 4, 4), q and dq (n, nq), m, pos_err, rot_err,
        free_angle, iterations, choice (n, A), solve_s, frame_s, lag (n,); then the block is empty for the
        frames after it."""
        A, nq, n = self.n_arms, self.nq, len(self._rows)
        x = np.array(self._rows).reshape(n, 6 * A + 2 * nq + 3)
        out: dict[str, Any] = {"k0": self.k0, "targets": np.array(self._targets).reshape(n, A, 4, 4)}
        for i, name in enumerate(("m", "pos_err", "rot_err", "free_angle", "iterations", "choice")):
            out[name] = x[:, i * A : (i + 1) * A]
        out["iterations"] = out["iterations"].astype(np.int64)
        out["choice"] = np.sign(out["choice"]).astype(np.int8)
        out["q"], out["dq"] = x[:, 6 * A : 6 * A + nq], x[:, 6 * A + nq : 6 * A + 2 * nq]
        out["solve_s"], out["frame_s"], out["lag"] = x[:, -3], x[:, -2], x[:, -1]
        self.k0 += n
        self._rows, self._targets = [], []
        return out


def target_poses(targets_h: np.ndarray) -> np.ndarray:
    """(n, A, 4, 4) placements -> (n, A, 7): x, y, z, qx, qy, qz, qw, the quaternion as ``pin.Quaternion(R)``'s
    (the same doubles, one compiled call for the block)."""
    n, A = targets_h.shape[:2]
    quats = np.empty((n * A, 4))
    rotation_quaternions(np.ascontiguousarray(targets_h[:, :, :3, :3]).reshape(-1, 3, 3), quats)
    return np.concatenate((targets_h[:, :, :3, 3], quats.reshape(n, A, 4)), axis=2)


def _taker(idx: np.ndarray) -> Callable[[list[float]], list[float]]:
    """An arm's joints out of a list of the cell's q, as ``q[idx].tolist()`` of the array: a slice where they are
    contiguous (an arm sharing a mobile base with another is not)."""
    i = [int(v) for v in idx]
    if i == list(range(i[0], i[0] + len(i))):
        s = slice(i[0], i[0] + len(i))
        return lambda values: values[s]
    return lambda values: [values[j] for j in i]


class FrameWriter:
    """Writes the frames' messages into a new log at ``path`` (the replay's part file)."""

    def __init__(
        self,
        path: Path,
        cell: CellModel,
        run_meta: dict[str, str],
        frames: Frames,
        scenario: str,
        foxglove: bool,
        limited: bool,
    ):
        self.frames, self.scenario, self.limited = frames, scenario, limited
        name = cell.config.name
        arms = cell.arms
        self.arm_names = [a.name for a in arms]
        self.payload_key = topic("payload_target").key(name)
        self.diag_key = topic("planner_diagnostics").key(name)
        self.handle_keys = [topic("handle_target").key(name, a.name) for a in arms]
        self.command_keys = [topic("command").key(name, a.name) for a in arms]
        self.joint_names = [list(a.joint_names) for a in arms]
        self.q_takes = [_taker(a.q_idx) for a in arms]
        self.busy_s = 0.0  # time spent writing frames: beside the loop's, what bounds the replay
        self.log = LogWriter(path, cell.meta(), run_meta, cell.urdf_texts())
        try:
            self.fox = FoxgloveLog(self.log, cell) if foxglove else None
        except BaseException:
            self.log.close()
            raise

    def write(self, rows: dict[str, Any]) -> None:
        t0 = time.perf_counter()
        self._write(rows)
        self.busy_s += time.perf_counter() - t0

    def _write(self, rows: dict[str, Any]) -> None:
        frames, log, fox, scenario = self.frames, self.log, self.fox, self.scenario
        arm_names, q_takes = self.arm_names, self.q_takes
        k0, n = rows["k0"], len(rows["q"])
        stamps = frames.t_ns[k0 : k0 + n].tolist()
        payloads = np.hstack((frames.position[k0 : k0 + n], frames.quat_xyzw[k0 : k0 + n]))
        targets = target_poses(rows["targets"])
        diag_cols = [rows[c] for c in ("m", "pos_err", "rot_err", "free_angle")]
        times = [rows["solve_s"] * 1e6, rows["frame_s"] * 1e6] + ([rows["lag"]] if self.limited else [])
        # every number of the block finite: the messages need no check of their own (one that is not: the
        # frame's own checks find it and say which)
        check = not all(np.isfinite(a).all() for a in (payloads, targets, *diag_cols, *times))
        # the block's numbers as Python floats at once; per frame and arm a slice of them
        payload_l, targets_l, q_l, dq_l = payloads.tolist(), targets.tolist(), rows["q"].tolist(), rows["dq"].tolist()
        m_l, pos_l, rot_l, free_l = (c.tolist() for c in diag_cols)
        its_l, choice_l = rows["iterations"].tolist(), rows["choice"].tolist()
        solve_l, frame_l = rows["solve_s"].tolist(), rows["frame_s"].tolist()
        lag_l = rows["lag"].tolist() if self.limited else [None] * n
        fox_msgs = None
        if fox is not None:  # as the recorder feeds it: the step's target, then each arm's messages
            fox_msgs = fox.steps_messages(range(k0, k0 + n), stamps, payloads, targets, rows["q"], stamps)
        payload_key, diag_key, handle_keys, command_keys = (
            self.payload_key,
            self.diag_key,
            self.handle_keys,
            self.command_keys,
        )
        for i in range(n):
            k, stamp = k0 + i, stamps[i]
            header = msg.header(k, stamp)
            q_cmd, dq, targets_i = q_l[i], dq_l[i], targets_l[i]
            try:
                batch = [(payload_key, msg.payload_target(header, payload_l[i], SOURCE, check))]
                for a, arm in enumerate(arm_names):
                    take = q_takes[a]
                    batch.append((handle_keys[a], msg.handle_target(header, arm, targets_i[a], k, check)))
                    command = msg.joint_command(header, arm, self.joint_names[a], take(q_cmd), take(dq), scenario, k)
                    batch.append((command_keys[a], command))
                diag = msg.diagnostics_of(
                    header,
                    arm_names,
                    m_l[i],
                    pos_l[i],
                    rot_l[i],
                    free_l[i],
                    its_l[i],
                    choice_l[i],
                    solve_l[i],
                    frame_l[i],
                    scenario,
                    k,
                    lag_l[i],
                    check,
                )
            except msg.NotFinite as e:
                raise ReplayError(f"frame {k}: {e}") from None
            if k == 0:  # the models' own check, once: the dicts must stay what model_dump_json writes
                self._check_first(batch, diag)
            if fox_msgs is not None:
                batch += fox_msgs[i]
            batch.append((diag_key, diag))
            log.write_many(batch, stamp)

    def _check_first(self, batch: list[tuple[str, bytes]], diag: bytes) -> None:
        topics = ["payload_target"] + ["handle_target", "command"] * len(self.arm_names)
        for topic_name, (_, d) in zip(topics, batch):
            msg.check_message(topic_name, d)
        msg.check_message("planner_diagnostics", diag)

    def finish(self) -> int:
        """The Foxglove stream's end and the file's index; returns the registry messages written."""
        if self.fox is not None:
            self.fox.finish()
        self.log.close()
        return sum(self.log.counts.values())

    def abandon(self) -> None:
        self.log.close()


def _child(conn, args: tuple, parent_end) -> None:
    """The writer process: blocks until ``None``, then reports when the last frame was written and the count."""
    # the fork gave us the parent's end too: while we hold it, a parent killed outright (SIGKILL) never closes the
    # pipe and recv() would wait for ever, holding the parent's stderr open
    parent_end.close()
    try:
        writer = FrameWriter(*args)
        try:
            while (rows := conn.recv()) is not None:
                writer.write(rows)
            written_at = time.perf_counter()
            conn.send(("done", written_at, writer.finish(), writer.busy_s))
        except BaseException:
            writer.abandon()
            raise
    except BaseException as e:  # whatever it is, the parent raises it; the child only reports
        with contextlib.suppress(OSError):  # a parent that is gone has nobody to tell
            conn.send(("error", type(e).__name__, str(e)))
    finally:
        conn.close()


class Writers:
    """The replay loop's end of the writer: ``add`` a frame, ``finish`` (returns when the last frame was written
    and the messages written). ``separate``: write in a forked child (where the platform forks), else here."""

    def __init__(self, path: Path, cell: CellModel, run_meta, frames: Frames, scenario, foxglove, limited, separate):
        self.n_arms, self.nq = len(cell.arms), cell.nq
        self.block = Block(self.n_arms, self.nq)
        frame_kernel.load()  # here, before the fork: the child inherits the compiled kernels
        json_kernel.load()
        args = (path, cell, run_meta, frames, scenario, foxglove, limited)
        self._proc: Any = None  # the child (a ForkProcess) and our end of its pipe, when it writes
        self._conn: Any = None
        self._local: FrameWriter | None = None
        # a daemonic process (a multiprocessing pool's worker) may not start children: it writes itself
        forks = "fork" in multiprocessing.get_all_start_methods() and not multiprocessing.current_process().daemon
        if separate and forks:
            ctx = multiprocessing.get_context("fork")
            self._conn, child = ctx.Pipe()
            self._proc = ctx.Process(target=_child, args=(child, args, self._conn), name="replay-writer", daemon=True)
            self._proc.start()
            child.close()
        else:
            self._local = FrameWriter(*args)

    def add(self, out: StepOutput, q_cmd: np.ndarray, dq: np.ndarray, lag: float | None) -> dict[str, Any] | None:
        """Returns the block's arrays when this frame completed a block (handed to the writer), else None."""
        self.block.add(out, q_cmd, dq, lag)
        return self._send() if self.block.full else None

    def _send(self) -> dict[str, Any] | None:
        if not self.block.n:
            return None
        rows = self.block.rows()
        if self._local is not None:
            self._local.write(rows)
            return rows
        if self._conn.poll():  # the child answers early only to say it failed
            self._raise(self._conn.recv())
        try:
            self._conn.send(rows)
        except (BrokenPipeError, ConnectionResetError):
            self._raise(self._reply())
        return rows

    def finish(self) -> tuple[dict[str, Any] | None, float, int, float]:
        """(the last block's arrays or None, when the last frame was written, the registry messages written, the
        writer's time spent writing frames)."""
        last = self._send()
        if self._local is not None:
            written_at = time.perf_counter()
            w, self._local = self._local, None
            return last, written_at, w.finish(), w.busy_s
        with contextlib.suppress(BrokenPipeError, ConnectionResetError):  # a dead child's reply says why
            self._conn.send(None)
        reply = self._reply()
        if reply[0] != "done":
            self._raise(reply)
        self._proc.join()
        return last, reply[1], reply[2], reply[3]

    def _reply(self) -> tuple:
        try:
            return self._conn.recv()
        except EOFError:
            self._proc.join(5)
            code = self._proc.exitcode
            return ("error", "RuntimeError", f"the replay's writer process ended without a word (exit code {code})")

    @staticmethod
    def _raise(reply: tuple) -> None:
        _, kind, text = reply
        if kind == "ReplayError":
            raise ReplayError(text)
        if kind == "KeyboardInterrupt":
            raise KeyboardInterrupt
        raise RuntimeError(f"the replay's writer failed: {kind}: {text}")

    def close(self) -> None:
        """Ends the child if a failure left it running (it is ours: its handle, never a name)."""
        if self._local is not None:
            self._local.abandon()
            self._local = None
        if self._proc is not None:
            if self._proc.is_alive():
                self._proc.terminate()
            self._proc.join()
            self._conn.close()
            self._proc = None

    def __enter__(self) -> Writers:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
