"""A run's log segments read as one log: a recorder restarted during a run wrote the rest of it to new files
beside the first (services/runtime/segments.py names them)."""

from __future__ import annotations

import dataclasses
import itertools
from collections import Counter
from collections.abc import Callable, Iterable
from pathlib import Path

from services.runtime.mcap_log import BatchSink, LogData, LogMessage, MessageBatch, read_log, read_log_metadata
from services.runtime.segments import RUN_ID_KEY, first_segment, later_segments, segment_number


def runs_of(paths: Iterable[str | Path]) -> list[Path]:
    """The logs to measure, one per run: a later segment whose first segment is given too is part of that run's
    reading, so it is not a run of its own."""
    given = [Path(p) for p in paths]
    firsts = {p.resolve() for p in given if segment_number(p) == 1}
    out: list[Path] = []
    for p in given:
        if segment_number(p) > 1 and first_segment(p).resolve() in firsts:
            continue
        if p not in out:
            out.append(p)
    return out


def read_run(path: str | Path, topics: Iterable[str] | None = None) -> tuple[LogData, list[str]]:
    """The log at ``path`` with its later segments (those beside it that carry its ``run_id``) joined on, in
    order; and notes on what the joining found."""
    path = Path(path)
    first = read_log(path, topics)
    run_id = first.run_meta.get(RUN_ID_KEY)
    segments, notes = [first], []
    for p in later_segments(path) if segment_number(path) == 1 else []:
        data = read_log(p, topics)
        if run_id is None or data.run_meta.get(RUN_ID_KEY) != run_id:
            notes.append(f"{p.name} is named as a later segment of this log but is not of its run: left out")
            continue
        segments.append(data)
    if len(segments) == 1:
        return first, notes
    gaps = []
    for a, b in itertools.pairwise(segments):
        ends, starts = [m.log_time_ns for m in a.messages()], [m.log_time_ns for m in b.messages()]
        if ends and starts:
            gaps.append(f"{(min(starts) - max(ends)) * 1e-9:.1f} s")
    notes.append(
        f"read as one run from {len(segments)} segments ({', '.join(d.path.name for d in segments)}): the recorder "
        f"restarted; nothing was recorded for {', '.join(gaps) or 'an unknown time'} between them"
    )
    return join(segments), notes


def stream_run(
    path: str | Path,
    topics: Iterable[str] | None,
    sink: Callable[[LogMessage], None] | None = None,
    batch_sink: BatchSink | None = None,
) -> tuple[LogData, list[str]]:
    """As :func:`read_run`, but each decoded message goes to ``sink`` as it is read (segment after segment, each
    in file order) and none is kept: the returned LogData holds the run's metadata, counts and truncation.
    ``batch_sink``: instead, the messages undecoded a chunk at a time (``read_log``'s)."""
    path = Path(path)
    span: list[list[int]] = []

    def _extend(lo: int, hi: int) -> None:
        s = span[-1]
        if not s:
            s.extend((lo, hi))
        else:
            s[0], s[1] = min(s[0], lo), max(s[1], hi)

    def timed(m: LogMessage) -> None:
        _extend(m.log_time_ns, m.log_time_ns)
        sink(m)  # type: ignore[misc]

    def timed_batches(batches: list[MessageBatch]) -> list[tuple[int, str]]:
        for b in batches:
            _extend(min(b.log_times), max(b.log_times))
        return batch_sink(batches)  # type: ignore[misc]

    def read(p: Path) -> LogData:
        if batch_sink is not None:
            return read_log(p, topics, batch_sink=timed_batches)
        return read_log(p, topics, sink=timed)

    span.append([])
    first = read(path)
    run_id = first.run_meta.get(RUN_ID_KEY)
    segments, spans, notes = [first], [span[-1]], []
    for p in later_segments(path) if segment_number(path) == 1 else []:
        # a later segment's run id is in its metadata, before any message: read that much first
        if run_id is None or read_log_metadata(p).get("run", {}).get(RUN_ID_KEY) != run_id:
            notes.append(f"{p.name} is named as a later segment of this log but is not of its run: left out")
            continue
        span.append([])
        segments.append(read(p))
        spans.append(span[-1])
    if len(segments) == 1:
        return first, notes
    gaps = [f"{(b[0] - a[1]) * 1e-9:.1f} s" for a, b in itertools.pairwise(spans) if a and b]
    notes.append(
        f"read as one run from {len(segments)} segments ({', '.join(d.path.name for d in segments)}): the recorder "
        f"restarted; nothing was recorded for {', '.join(gaps) or 'an unknown time'} between them"
    )
    return join(segments), notes


def join(segments: list[LogData]) -> LogData:
    """One log of ``segments`` (the first's metadata; every segment's messages in log-time order)."""
    first = segments[0]
    messages = sorted((m for d in segments for m in d.messages()), key=lambda m: m.log_time_ns)
    cut = [(i, d) for i, d in enumerate(segments, 1) if d.truncated]
    return dataclasses.replace(
        first,
        counts=sum((d.counts for d in segments), Counter()),
        decode_errors=sum(d.decode_errors for d in segments),
        decode_error_reasons=sum((d.decode_error_reasons for d in segments), Counter()),
        truncated=bool(cut),
        truncation_reason="; ".join(
            f"segment {i} of {len(segments)} ({d.path.name}): {d.truncation_reason}" for i, d in cut
        )
        or None,
        _messages=messages,
    )
