"""The recorder service: every message under teleop/<cell>/ into one MCAP log, in the format offline runs write.

    python -m services.recorder.service --cell ur5_trio --out logs/run.mcap   (or --out logs/ for a dated name)

One wildcard subscriber takes ``teleop/<cell>/**`` into a zenoh FIFO channel (in zenoh, no Python per sample):
a receive thread wakes when a sample is there, lets the burst it starts come in (``receive_linger_s``, 0.5 ms;
0: off), stamps each with the time it takes it (the receive time: the first sample's exactly, the others' at
most the linger late) and hands them over in one batch, however many came (so the GIL changes hands once a
batch, not once a message, and the writer works on a burst after it, not amid it); one writer thread checks each
against the topic registry's model and writes the bytes as received (log time = receive time). Keys outside
the registry and payloads that do not decode into their model are counted and skipped. Chunks are flushed at
least every ``flush_period_s``, so a killed recorder leaves a file whose flushed chunks ``read_log`` recovers;
SIGINT/SIGTERM closes the file properly, with the recorder's counts and its lag (receive to write) as a
``recorder`` metadata record. Beside the registry's channels it writes Foxglove's 3D channels (``/foxglove/...``,
foxglove_scene/: the robots from forward kinematics of the commands, the targets, the geometry) for at most one
planner step and one payload target every ``FOXGLOVE_PERIOD_NS`` of their stamps (a viewer draws 60 a second;
1 kHz input would otherwise make forward kinematics most of the recorder's work), unless ``--no-foxglove``.
Holds the liveliness token ``health/recorder``.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import queue
import sys
import threading
import time
from collections import Counter
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np
import zenoh
from pydantic import BaseModel, ConfigDict, Field, ValidationError

from foxglove_scene.log_sink import FoxgloveLog
from kinematics.cell_model import CellModel
from schemas.cell import CellFileError
from schemas.ranges import Bytes, PeriodS
from schemas.topics import NAMESPACE, TOPICS, Topic, resolve
from schemas.validation import first_error
from services.runtime.bus import BusConfig, add_bus_arguments, bus_config_from_args, declare_health, open_session
from services.runtime.lifecycle import Lifecycle, add_run_arguments, config_from_args, freeze_heap, setup_logging
from services.runtime.mcap_log import DEFAULT_CHUNK_SIZE, LogWriter

from .foxglove_rate import FoxgloveRate

log = logging.getLogger("recorder")

SERVICE_NAME = "recorder"
FLUSH_PERIOD_S = 0.5
# Distinct unknown keys kept by name in the summary; a misbehaving publisher inventing keys must not grow it.
MAX_UNKNOWN_KEYS = 50
_STOP = object()
MAX_PAYLOAD_BYTES = max(t.max_bytes for t in TOPICS.values())
# Samples zenoh holds for the receive thread (a few seconds of everything at 1 kHz input); past that zenoh's
# receive waits, which pushes back on the publishers rather than dropping anything here.
CHANNEL_CAPACITY = 65536
# The 3D channels draw at most one planner step and one payload target in this much of their stamps' time.
FOXGLOVE_PERIOD_NS = 5_000_000
# After a batch's first sample the receive thread waits this long before it takes what else came. A burst (a
# planner step's commands, a state tick's three states, a headset packet's two messages) is then one batch and
# one writer wake-up, written after the burst instead of amid it, while the control path's processes (bridge,
# router, planner) want the cores for the same burst: on the 2-core bench machine the recorder woke about 9
# times per 144 Hz packet. The later samples' receive stamps are up to this much late: 0.5 ms is within one
# wake-up of this thread on a loaded core. 3 ms had cut the recorder's CPU a packet by 18-30 % (README) but made
# the log's times say too little of when each message came; with 0.5 ms and the planner's after-commands delay
# the 144 Hz packet -> command p50 fell by 0.25 ms (paired median of 12 alternating rounds, docs/results.md).
RECEIVE_LINGER_S = 0.0005
# Messages of a batch whose receive-to-write lag is taken with one write time (the slice's end).
LAG_SLICE = 64
# Receive-to-write lag histogram: 0.1 ms bins up to 10 s (one more for anything later).
LAG_BIN_NS = 100_000
LAG_BINS = 100_000


class RecorderConfig(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)

    cell: str = Field(description="cell name (cells/<name>.yaml) or path to a cell file")
    # a str keeps a trailing slash, which log_path_for reads as "a directory"
    out: str | Path = Field(description="the log file, or a directory for a dated file name in it (see log_path_for)")
    bus: BusConfig = BusConfig()
    flush_period_s: PeriodS = Field(FLUSH_PERIOD_S, description="seconds between chunk flushes")
    chunk_size: Bytes = Field(DEFAULT_CHUNK_SIZE, description="MCAP chunk size [bytes]")
    overwrite: bool = False
    run_meta: dict[str, str] = Field(default_factory=dict, description="extra run metadata, e.g. trajectory=teleop")
    foxglove: bool = Field(True, description="also write the Foxglove 3D channels (foxglove_scene/)")
    receive_linger_s: float = Field(
        RECEIVE_LINGER_S, ge=0, le=0.1, description="after a batch's first sample, wait this long for the rest"
    )


class LagHistogram:
    """Receive-to-write lag of every message recorded, in fixed bins: bounded memory however long the run. Plain
    Python per message (0.3 us): most batches are a few messages long, where numpy's ``add.at`` and the array it
    needs cost 6 us a batch, a fifth of recording the message itself."""

    def __init__(self) -> None:
        self.counts = [0] * (LAG_BINS + 1)
        self.max_ns = 0

    def add(self, done_ns: int, received_ns: Iterable[int]) -> None:
        """The messages received at ``received_ns`` [ns], written by ``done_ns``."""
        counts, top = self.counts, self.max_ns
        for t in received_ns:
            lag = done_ns - t
            i = lag // LAG_BIN_NS
            if i >= LAG_BINS:
                i = LAG_BINS
            elif i < 0:  # the wall clock stepped back
                i = 0
            counts[i] += 1
            if lag > top:
                top = lag
        self.max_ns = top

    def percentiles_ms(self) -> dict[str, float]:
        """p50, p99 (upper bin edges) and max [ms]; empty before the first message."""
        counts = np.array(self.counts, dtype=np.int64)
        n = int(counts.sum())
        if n == 0:
            return {}
        cum = np.cumsum(counts)
        edge = {k: (int(np.searchsorted(cum, q * n)) + 1) * LAG_BIN_NS / 1e6 for k, q in (("p50", 0.5), ("p99", 0.99))}
        return {**{k: min(v, self.max_ns / 1e6) for k, v in edge.items()}, "max": self.max_ns / 1e6}


@dataclass
class RecorderStats:
    received: int = 0
    written: int = 0
    unknown_keys: int = 0
    decode_errors: int = 0  # oversized ones included
    oversized: int = 0
    write_errors: int = 0
    foxglove_errors: int = 0
    deletes: int = 0
    flushes: int = 0
    batches: int = 0  # what the receive thread handed over: one per wake-up of the writer at most
    # Where a lag spike comes from: the writer's longest flush and longest batch (wall time), each with the writer
    # thread's CPU time over it; wall far over CPU is the thread blocked (the disk, a core) rather than working.
    flush_us_max: int = 0
    flush_cpu_us: int = 0
    batch_us_max: int = 0
    batch_cpu_us: int = 0
    max_queue: int = 0  # messages received and not yet recorded, the most seen at a flush
    foxglove_steps_skipped: int = 0  # planner steps the 3D channels left out (foxglove_rate.py)
    foxglove_targets_skipped: int = 0  # payload targets the same
    first_error: str | None = None
    unknown: Counter = field(default_factory=Counter)
    lag: LagHistogram = field(default_factory=lambda: LagHistogram())

    def as_metadata(self) -> dict[str, str]:
        fields = {k: str(v) for k, v in vars(self).items() if isinstance(v, int)}
        fields["unknown"] = json.dumps(dict(self.unknown), sort_keys=True)
        fields |= {f"lag_ms_{k}": f"{v:.3f}" for k, v in self.lag.percentiles_ms().items()}
        if self.first_error:
            fields["first_error"] = self.first_error
        return fields


def _reason(e: Exception) -> str:
    return first_error(e) if isinstance(e, ValidationError) else str(e).splitlines()[0]


def log_path_for(out: str | Path, cell: str, now: datetime | None = None) -> Path:
    """``out`` itself, or a dated file in it when it names a directory: an existing one, or a path ending in a
    slash or without a file suffix (``logs/``, ``logs``)."""
    text = str(out)
    path = Path(out)
    if path.is_dir() or text.endswith(("/", os.sep)) or not path.suffix:
        stamp = (now or datetime.now()).strftime("%Y%m%d-%H%M%S")
        return path / f"{cell}_{stamp}.mcap"
    return path


class Recorder:
    """``with Recorder(config) as rec: ...`` records until the block ends. Pass ``session`` to share an open one."""

    def __init__(
        self,
        config: RecorderConfig,
        session: zenoh.Session | None = None,
        before_subscribing: Callable[[], object] | None = None,
    ):
        self.config = config
        # called once everything is built, before the first sample can arrive (the service's freeze_heap: its
        # one long collection then delays no message)
        self._before_subscribing = before_subscribing
        self.session = session
        self._own_session = session is None
        self.stats = RecorderStats()
        self.path: Path | None = None
        self.failed: str | None = None
        self._queue: queue.SimpleQueue = queue.SimpleQueue()  # batches from the receive thread to the writer
        self._taken = 0  # samples the receive thread has handed over
        self._receiver: threading.Thread | None = None
        self._fox_rate = FoxgloveRate(FOXGLOVE_PERIOD_NS)
        self._topics: dict[str, tuple[Topic, str | None] | None] = {}
        self._writer: LogWriter | None = None
        self._fox: FoxgloveLog | None = None
        self._thread: threading.Thread | None = None
        self._sub: zenoh.Subscriber | None = None
        self._token: zenoh.LivelinessToken | None = None
        self._final_counts: Counter[str] = Counter()

    def __enter__(self) -> Recorder:
        cell = CellModel.load(self.config.cell)
        self.cell = cell.config.name
        self.key_expr = f"{NAMESPACE}/{self.cell}/**"
        start_ns = time.time_ns()
        started = datetime.fromtimestamp(start_ns / 1e9, UTC)
        path = log_path_for(self.config.out, self.cell, started.astimezone())
        if path.exists() and not self.config.overwrite:
            raise FileExistsError(f"{path} exists; choose another --out or pass --overwrite")
        run_meta = {
            "source": "live",
            "cell": self.cell,
            "start_time": started.isoformat(),
            "start_time_ns": str(start_ns),
            **self.config.run_meta,
        }
        try:
            # the bus first: a recorder that cannot join it leaves no empty log behind
            session = self.session = self.session if self.session is not None else open_session(self.config.bus)
            path.parent.mkdir(parents=True, exist_ok=True)
            writer = LogWriter(path, cell.meta(), run_meta, cell.urdf_texts(), chunk_size=self.config.chunk_size)
            self._writer = writer
            self.path = path
            if self.config.foxglove:
                self._start_foxglove(writer, cell, start_ns)
            self._thread = threading.Thread(target=self._drain, args=(writer,), name="recorder-writer", daemon=True)
            self._thread.start()
            if self._before_subscribing is not None:
                self._before_subscribing()
            self._sub = session.declare_subscriber(self.key_expr, zenoh.handlers.FifoChannel(CHANNEL_CAPACITY))
            self._receiver = threading.Thread(
                target=self._receive, args=(self._sub.handler,), name="recorder-receive", daemon=True
            )
            self._receiver.start()
            self._token = declare_health(session, self.cell, SERVICE_NAME)
        except BaseException:
            self._close()
            raise
        log.info("recording %s into %s", self.key_expr, path)
        return self

    def __exit__(self, *exc) -> None:
        self._close(exc[1] if exc and exc[0] is not None else None)

    def _receive(self, channel: Any) -> None:
        """The receive thread: wait (GIL released) until zenoh holds samples, then take all it holds, each
        stamped with the time it was taken (the receive time, to within this thread's wake-up), as one batch."""
        now = time.time_ns
        linger = self.config.receive_linger_s
        try:
            while True:
                sample = channel.recv()
                batch = [(now(), sample)]
                if linger > 0:
                    time.sleep(linger)
                while (sample := channel.try_recv()) is not None:
                    batch.append((now(), sample))
                self._taken += len(batch)
                self.stats.batches += 1
                self._queue.put(batch)
        except zenoh.ZError:  # undeclared: the channel is closed and empty
            return

    def _drain(self, writer: LogWriter) -> None:
        period = self.config.flush_period_s
        next_flush = time.monotonic() + period
        dirty = False
        while True:
            try:
                item = self._queue.get(timeout=max(0.0, next_flush - time.monotonic()))
            except queue.Empty:
                item = None
            if item is _STOP:
                break
            if item is not None:
                dirty |= self._record_batch(writer, item)
            now = time.monotonic()
            if now >= next_flush:
                self.stats.max_queue = max(self.stats.max_queue, self._taken - self.stats.received)
                dirty |= self._foxglove_pending()
                if dirty and self.failed is None:
                    dirty = not self._flush(writer)
                next_flush = now + period
        while True:  # what arrived before the subscriber was undeclared still goes in
            try:
                item = self._queue.get_nowait()
            except queue.Empty:
                break
            if item is not _STOP:
                self._record_batch(writer, item)

    def _record_batch(self, writer: LogWriter, batch: list[tuple[int, zenoh.Sample]]) -> bool:
        t0, c0 = time.perf_counter_ns(), time.thread_time_ns()
        wrote = self._record_slices(writer, batch)
        wall = (time.perf_counter_ns() - t0) // 1000
        if wall > self.stats.batch_us_max:
            self.stats.batch_us_max, self.stats.batch_cpu_us = wall, (time.thread_time_ns() - c0) // 1000
        return wrote

    def _record_slices(self, writer: LogWriter, batch: list[tuple[int, zenoh.Sample]]) -> bool:
        wrote = False
        # the lag is taken per slice: a long batch's first message is written well before its last
        for start in range(0, len(batch), LAG_SLICE):
            part = batch[start : start + LAG_SLICE]
            for t_ns, sample in part:
                payload = sample.payload
                # a payload no topic could carry is not even copied out of zenoh
                data = payload.to_bytes() if len(payload) <= MAX_PAYLOAD_BYTES else None
                wrote |= self._record(writer, t_ns, str(sample.key_expr), sample.kind, data)
            self.stats.lag.add(time.time_ns(), (t for t, _ in part))
        return wrote

    def _record(self, writer: LogWriter, t_ns: int, key: str, kind: zenoh.SampleKind, payload: bytes | None) -> bool:
        s = self.stats
        s.received += 1
        if kind != zenoh.SampleKind.PUT:
            s.deletes += 1
            return False
        resolved = self._topic(key)
        if resolved is None:
            s.unknown_keys += 1
            if key in s.unknown or len(s.unknown) < MAX_UNKNOWN_KEYS:
                s.unknown[key] += 1
            return False
        t, arm = resolved
        if payload is None or len(payload) > t.max_bytes:
            s.decode_errors += 1
            s.oversized += 1
            self._error(f"{key}: an oversized {t.model.__name__} (over {t.max_bytes} bytes)")
            return False
        try:
            msg = t.model.model_validate_json(payload)
        except (ValidationError, ValueError) as e:
            s.decode_errors += 1
            self._error(f"{key}: undecodable {t.model.__name__}: {_reason(e)}")
            return False
        if self.failed is not None:
            return False
        try:
            writer.write_json(key, payload, t_ns)
        except Exception as e:  # the file is the product: count, keep going, and let the service loop decide
            s.write_errors += 1
            self._error(f"{key}: write failed: {type(e).__name__}: {e}")
            if isinstance(e, OSError):
                self.failed = str(e)
            return False
        s.written += 1
        fox = self._fox
        if fox is not None and fox.wants(t.name) and self._fox_rate(t.name, arm, msg, t_ns):
            self._foxglove(t.name, arm, msg, t_ns)
        return True

    def _start_foxglove(self, writer: LogWriter, cell: CellModel, start_ns: int) -> None:
        try:
            self._fox = FoxgloveLog(writer, cell, start_ns=start_ns)
        except (OSError, ValueError) as e:  # a URDF or mesh the scene cannot take: record without the 3D view
            self.stats.foxglove_errors += 1
            self._error(f"foxglove channels not written: {type(e).__name__}: {e}")

    def _foxglove_pending(self) -> bool:
        """The newest planner step and payload target the 3D channels held back, unless a later one was drawn
        (foxglove_rate.py): called each flush period and at the end, so the view at rest shows the arms' place."""
        if self._fox is None:
            return False
        pending = self._fox_rate.take_pending()
        for topic_name, arm, msg, t_ns in pending:
            self._foxglove(topic_name, arm, msg, t_ns)
        skipped = self._fox_rate.skipped
        self.stats.foxglove_steps_skipped = skipped["steps"]
        self.stats.foxglove_targets_skipped = skipped["payload_targets"]
        return bool(pending)

    def _foxglove(self, topic_name: str, arm: str | None, msg: BaseModel, t_ns: int) -> None:
        assert self._fox is not None
        try:
            self._fox.feed(topic_name, arm, msg, t_ns)
        except Exception as e:  # the 3D channels are a view: never let them cost a registry message
            self.stats.foxglove_errors += 1
            self._error(f"foxglove channels: {type(e).__name__}: {e}")
            if isinstance(e, OSError):
                self.failed = str(e)

    def _flush(self, writer: LogWriter) -> bool:
        t0, c0 = time.perf_counter_ns(), time.thread_time_ns()
        try:
            writer.flush()
        except OSError as e:
            self.failed = str(e)
            self._error(f"flush failed: {e}")
            return False
        self.stats.flushes += 1
        wall = (time.perf_counter_ns() - t0) // 1000
        if wall > self.stats.flush_us_max:
            self.stats.flush_us_max, self.stats.flush_cpu_us = wall, (time.thread_time_ns() - c0) // 1000
        return True

    def _topic(self, key: str) -> tuple[Topic, str | None] | None:
        try:
            return self._topics[key]
        except KeyError:
            pass
        found: tuple[Topic, str | None] | None
        try:
            t, cell, arm = resolve(key)
            found = (t, arm) if cell == self.cell else None
        except KeyError:
            found = None
        self._topics[key] = found
        return found

    def _error(self, text: str) -> None:
        if self.stats.first_error is None:
            self.stats.first_error = text
            log.warning("%s (further errors are only counted)", text)

    def _close(self, error: BaseException | None = None) -> None:
        if self._sub is not None:
            self._sub.undeclare()  # closes the channel: the receive thread hands over what it still holds, and ends
            self._sub = None
        if self._receiver is not None:
            self._receiver.join()
            self._receiver = None
        if self._token is not None:
            self._token.undeclare()
            self._token = None
        if self._thread is not None:
            self._queue.put(_STOP)
            self._thread.join()
            self._thread = None
        if self._writer is not None:
            if self._fox is not None and self.failed is None:
                try:
                    self._foxglove_pending()
                    self._fox.finish()
                except Exception as e:  # as in _foxglove: the registry's channels still close properly
                    self.stats.foxglove_errors += 1
                    log.error("foxglove channels: %s: %s", type(e).__name__, e)
            summary = self.stats.as_metadata() | {"stop_time": datetime.now(UTC).isoformat()}
            if error is not None:
                summary["stopped_by"] = f"{type(error).__name__}: {error}"
            self._final_counts = Counter(self._writer.counts)
            try:
                self._writer.add_metadata(SERVICE_NAME, summary)
                self._writer.close()
            except OSError as e:
                log.error("closing %s failed: %s", self.path, e)
            self._writer = None
        if self._own_session and self.session is not None and not self.session.is_closed():
            self.session.close()

    @property
    def counts(self) -> Counter:
        """Messages written per key (kept after close)."""
        return Counter(self._writer.counts) if self._writer is not None else self._final_counts

    def summary_line(self) -> str:
        s = self.stats
        return (
            f"{s.written} messages written to {self.path} ({s.received} received, {s.unknown_keys} unknown keys, "
            f"{s.decode_errors} undecodable, {s.write_errors} write errors, {s.flushes} flushes, "
            f"max queue {s.max_queue})"
        )


def main(config: RecorderConfig, *, duration_s: float | None = None, status_period_s: float = 10.0) -> Recorder:
    """Record until SIGINT/SIGTERM, ``duration_s`` or a failing disk; returns the closed recorder."""
    with Lifecycle(duration_s) as life, Recorder(config, before_subscribing=freeze_heap) as rec:
        print(f"recorder: recording {rec.key_expr} into {rec.path}", flush=True)
        next_status = time.monotonic() + status_period_s
        while life.wait(0.2):
            if rec.failed:
                log.error("stopping: the log cannot be written (%s)", rec.failed)
                life.stop("write failure")
            elif time.monotonic() >= next_status:
                log.info("%d messages so far", rec.stats.written)
                next_status += status_period_s
    print(f"recorder: stopped ({life.stop_reason}): {rec.summary_line()}", flush=True)
    for key, n in sorted(rec.counts.items()):
        print(f"recorder:   {n:8d}  {key}", flush=True)
    return rec


def _parse_meta(items: list[str], parser: argparse.ArgumentParser) -> dict[str, str]:
    out = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep or not key:
            parser.error(f"--meta takes KEY=VALUE, got {item!r}")
        out[key] = value
    return out


def _parse_args(argv=None) -> tuple[RecorderConfig, argparse.Namespace]:
    parser = argparse.ArgumentParser(
        prog="python -m services.recorder.service",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("--cell", required=True, help="cell name (cells/<name>.yaml) or path to a cell file")
    parser.add_argument(
        "--out",
        required=True,
        help="the MCAP log to write, or a directory (existing, ending in /, or without a suffix) "
        "for a dated name in it",
    )
    parser.add_argument("--overwrite", action="store_true", help="replace an existing log at --out")
    parser.add_argument(
        "--meta",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="extra run metadata, repeatable (e.g. trajectory=teleop operator=A)",
    )
    parser.add_argument(
        "--flush-period",
        type=float,
        default=FLUSH_PERIOD_S,
        help="seconds between chunk flushes: the most a killed recorder loses",
    )
    parser.add_argument("--chunk-size", type=int, default=DEFAULT_CHUNK_SIZE, help="MCAP chunk size [bytes]")
    parser.add_argument(
        "--receive-linger",
        type=float,
        default=RECEIVE_LINGER_S,
        help="seconds the receive thread waits after a batch's first sample for the rest of its burst (0: none)",
    )
    parser.add_argument(
        "--no-foxglove", action="store_true", help="leave out the Foxglove 3D channels (/foxglove/...) of the log"
    )
    add_run_arguments(parser)
    add_bus_arguments(parser)
    args = parser.parse_args(argv)
    config = config_from_args(
        parser,
        lambda: RecorderConfig(
            cell=args.cell,
            out=args.out,
            bus=bus_config_from_args(args),
            flush_period_s=args.flush_period,
            chunk_size=args.chunk_size,
            overwrite=args.overwrite,
            run_meta=_parse_meta(args.meta, parser),
            foxglove=not args.no_foxglove,
            receive_linger_s=args.receive_linger,
        ),
    )
    return config, args


if __name__ == "__main__":
    _config, _args = _parse_args()
    setup_logging(_args.log_level)
    try:
        main(_config, duration_s=_args.duration)
    except (CellFileError, FileExistsError) as _e:
        print(f"recorder: error: {_e}", file=sys.stderr)
        sys.exit(2)
