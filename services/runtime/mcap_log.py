"""MCAP logs keyed by the topic registry: the one log format the recorder, replay and the report share.

Layout of a log (any MCAP reader, e.g. Foxglove, opens it as it is):
- one schema per message model (encoding ``jsonschema``, name = the model's class name, data = its JSON Schema)
  and one channel per concrete zenoh key (topic = the key, message encoding ``json``);
- metadata ``cell`` = ``{"json": <the cell's meta() as JSON>}`` and ``run`` = free-form string pairs;
- one attachment ``urdf/<kind>.urdf`` per robot kind, so the kinematics can be rebuilt without the repository;
- optionally, channels outside the registry whose topics start with ``/`` (no zenoh key does), e.g. the Foxglove
  3D channels ``/foxglove/...`` (foxglove_scene/): the reader counts them in ``extra_counts`` and decodes nothing
  of them, so the registry channels read exactly as without them.

Metadata and attachments are written first, before any chunk. Crash safety: the file is at every moment a
complete MCAP (:class:`CommittedFile`): what was flushed, then a provisional DataEnd, a Footer without a summary
and the closing magic, replaced by the next flush. A recorder killed with -9 leaves a file that the mcap
library's own reader opens (with no summary it reads linearly up to that Footer) holding everything up to its
last flush; :func:`read_log` reports such a file as ``truncated`` (the writer's library string says it is ours,
and a closed log of ours always has a summary). Files cut anywhere else (copied half, disk full) are read up
to their last complete record.
"""

from __future__ import annotations

import json
import os
import struct
from collections import Counter
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, NamedTuple, TypeVar, cast

from mcap.data_stream import RecordBuilder
from mcap.exceptions import InvalidMagic, McapError
from mcap.records import Attachment, Channel, Chunk, DataEnd, Footer, Header, Message, Metadata, Schema
from mcap.stream_reader import StreamReader
from mcap.writer import LIBRARY_IDENTIFIER, CompressionType, Writer
from pydantic import BaseModel, ValidationError
from zstandard import ZstdCompressor, ZstdError

from schemas.topics import Topic, resolve
from schemas.topics import topic as lookup_topic
from schemas.validation import first_error

from .mcap_append import MessageAppender
from .mcap_chunks import ChunkMessage, LogStreamReader, chunk_batches, chunk_records

FORMAT_VERSION = "1"
LIBRARY_NAME = "multiarm-teleop log"
LIBRARY = f"{LIBRARY_NAME} v{FORMAT_VERSION}; {LIBRARY_IDENTIFIER}"
SCHEMA_ENCODING = "jsonschema"
MESSAGE_ENCODING = "json"
URDF_PREFIX = "urdf/"
URDF_MEDIA_TYPE = "application/xml"
# About half a second of a three-arm cell at 144 Hz, where zstd still sees enough repetition to compress the
# JSON about tenfold. A flush closes the open chunk early (what a killed writer loses is what came after its last
# flush, not a chunk's worth).
DEFAULT_CHUNK_SIZE = 256 * 1024
# zstd's level for the chunks. On this project's JSON (ur5_trio B's teleop replay, its 443 chunks of 256 KB) level 1
# took 28 us a frame against mcap's default (zstd's 3) 47, to 19.6 MB against 21.4, and decompressed in 9 us a frame
# against 17; lz4 18 us but 38 MB; zstd -3 17 us, 30 MB (docs/results.md, replay's third pass).
ZSTD_LEVEL = 1
MCAP_MAGIC = b"\x89MCAP0\r\n"
CUT_REASON = (
    "its writer never closed it (a killed recorder?): it ends at the provisional footer of its last flush, "
    "so what came after that flush is lost"
)
# Topics of channels outside the registry: zenoh keys never start with a slash.
EXTRA_TOPIC_PREFIX = "/"

M = TypeVar("M", bound=BaseModel)


class LogWriteError(ValueError):
    """A message or metadata the writer refuses (a key outside the registry or of another cell, a model that is
    not the key's); the message names the key and the reason."""


class LogReadError(ValueError):
    """A file that cannot be read as a log of this project; the message names the file and the reason."""


class CommittedFile:
    """The file under the MCAP writer, laid out so that a writer killed at any moment (kill -9) leaves a complete
    MCAP: whatever was committed, followed by a DataEnd, a Footer without a summary and the closing magic.

    The writer's output collects in memory; each flush commits it: the new records and a fresh provisional tail
    are written in place of the old tail, the part past the old tail first, then the old tail's own bytes. Up to
    the last write the file still reads as before (a linear reader stops at the old Footer, which is where a
    seeking reader, finding the new Footer without a summary at the end, reads from). A plain write() of a
    whole buffer could be cut mid-record by the kill (the kernel stops a write between pages for a fatal
    signal); here only a kill inside the last write, of the old tail's 50 bytes, could, when those straddle a
    page. Written data is in the kernel's page cache, which a killed process does not take with it; there is no
    fsync, which would be for power loss.
    """

    def __init__(self, path: Path):
        self._fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
        self._committed = 0  # bytes up to the provisional tail
        self._tail = 0  # length of the provisional tail now in the file
        self._pending = bytearray()

    # the part of the file object interface mcap's Writer uses
    def write(self, data: bytes) -> int:
        self._pending += data
        return len(data)

    def tell(self) -> int:
        return self._committed + len(self._pending)

    def flush(self) -> None:
        self._commit(final=False)

    def close(self, commit: bool = True) -> None:
        """Commit what is pending as the file's end (the writer's own DataEnd, summary and Footer) and close;
        ``commit=False`` drops it instead (a writer that failed half-way), leaving the file as of the last flush."""
        if self._fd < 0:
            return
        try:
            if commit:
                self._commit(final=True)
        finally:
            os.close(self._fd)
            self._fd = -1

    def _commit(self, final: bool) -> None:
        if not self._pending and not final and self._tail:
            return
        data = bytes(self._pending) + (b"" if final else PROVISIONAL_TAIL)
        at, old = self._committed, self._tail
        if len(data) > old:
            _pwrite_all(self._fd, data[old:], at + old)
        _pwrite_all(self._fd, data[: min(old, len(data))], at)
        if final:
            os.ftruncate(self._fd, at + len(data))
        self._committed += len(self._pending)
        self._tail = 0 if final else len(PROVISIONAL_TAIL)
        self._pending.clear()


def _pwrite_all(fd: int, data: bytes, offset: int) -> None:
    view = memoryview(data)
    while view:
        n = os.pwrite(fd, view, offset)
        view, offset = view[n:], offset + n


def _provisional_tail() -> bytes:
    rb = RecordBuilder()
    DataEnd(data_section_crc=0).write(rb)
    Footer(summary_start=0, summary_offset_start=0, summary_crc=0).write(rb)
    return rb.end() + MCAP_MAGIC


PROVISIONAL_TAIL = _provisional_tail()


def chunk_compressor() -> Callable[[bytes], bytes]:
    """A LogWriter's chunk compression, zstd at ZSTD_LEVEL: a compressor per writer (one is not for two threads)."""
    return ZstdCompressor(level=ZSTD_LEVEL).compress


class LogWriter:
    """Writes one run's log. Use as a context manager; the file is complete (indexed) only after close."""

    def __init__(
        self,
        path: str | Path,
        cell_meta: dict,
        run_meta: dict[str, str],
        urdf_texts: dict[str, str],
        chunk_size: int = DEFAULT_CHUNK_SIZE,
    ):
        bad = {k: type(v).__name__ for k, v in run_meta.items() if not isinstance(k, str) or not isinstance(v, str)}
        if bad:
            raise LogWriteError(f"run metadata must map strings to strings; not strings: {bad}")
        self.path = Path(path)
        # A log holds one cell; a key of another cell is a wiring mistake worth failing on.
        self.cell = (cell_meta.get("config") or {}).get("name")
        self._stream = CommittedFile(self.path)
        # Writer only writes, tells and flushes, which is all a CommittedFile does of a file object
        stream = cast(IO[bytes], self._stream)
        self._writer = Writer(stream, chunk_size=chunk_size, compression=CompressionType.ZSTD)
        self._writer.start(library=LIBRARY)
        appender = MessageAppender(self._writer, chunk_size, chunk_compressor())
        self._append, self._append_many = appender.add, appender.add_many
        self._schemas: dict[type[BaseModel], int] = {}
        self._channels: dict[str, tuple[int, Topic]] = {}
        self._extra: dict[str, int] = {}
        self.counts: Counter[str] = Counter()
        self.extra_counts: Counter[str] = Counter()
        # key or extra topic -> (channel id, the counter of its sequence numbers): write_many's one lookup
        self._ids: dict[str, tuple[int, Counter[str]]] = {}
        self._closed = False
        self._writer.add_metadata("cell", {"json": json.dumps(cell_meta, sort_keys=True)})
        self._writer.add_metadata("run", dict(run_meta))
        for kind, text in sorted(urdf_texts.items()):
            self._writer.add_attachment(
                create_time=0,
                log_time=0,
                name=f"{URDF_PREFIX}{kind}.urdf",
                media_type=URDF_MEDIA_TYPE,
                data=text.encode("utf-8"),
            )
        self.flush()  # a complete file from the start: header, metadata and attachments, no messages yet

    def __enter__(self) -> LogWriter:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def write(self, key: str, msg: BaseModel, log_time_ns: int) -> None:
        channel_id, t = self._channel(key)
        if not isinstance(msg, t.model):
            raise LogWriteError(f"key {key!r} carries {t.model.__name__}, got {type(msg).__name__}")
        self._add(key, channel_id, msg.model_dump_json().encode(), log_time_ns)

    def write_json(self, key: str, data: bytes, log_time_ns: int) -> None:
        """A message as JSON bytes the caller has validated against the key's model (the recorder stores what
        was on the wire rather than dumping it again: at 1 kHz input that is half its work)."""
        self._add(key, self._channel(key)[0], data, log_time_ns)

    def _add(self, key: str, channel_id: int, data: bytes, log_time_ns: int) -> None:
        self._append(channel_id, int(log_time_ns), data, self.counts[key])
        self.counts[key] += 1

    def write_many(self, items: list[tuple[str, bytes]], log_time_ns: int) -> None:
        """Messages at one log time, in order: each ``(key, data)`` as :meth:`write_json` of a registry key or
        :meth:`write_extra` of an extra channel's topic would write it (the same file), in one append."""
        ids = self._ids
        try:
            resolved = [ids[key] for key, _ in items]
        except KeyError:
            # every key resolved before anything is counted: a refused key leaves the counts as they were
            for key, _ in items:
                if key not in ids:
                    self._channel(key)
            resolved = [ids[key] for key, _ in items]
        batch = []
        for (channel_id, counts), (key, data) in zip(resolved, items):
            batch.append((channel_id, data, counts[key]))
            counts[key] += 1
        self._append_many(int(log_time_ns), batch)

    def extra_channel(self, topic: str, schema_name: str, schema: bytes, metadata: dict[str, str] | None = None) -> int:
        """A JSON channel outside the registry (e.g. one of Foxglove's schemas); returns its id for
        :meth:`write_extra`. Its topic must start with ``/``, which no zenoh key does, so it cannot shadow one."""
        if not topic.startswith(EXTRA_TOPIC_PREFIX) or topic in self._extra:
            raise LogWriteError(f"refusing extra channel {topic!r}: must start with {EXTRA_TOPIC_PREFIX!r}, once")
        schema_id = self._writer.register_schema(name=schema_name, encoding=SCHEMA_ENCODING, data=schema)
        self._extra[topic] = self._writer.register_channel(
            topic=topic, message_encoding=MESSAGE_ENCODING, schema_id=schema_id, metadata=dict(metadata or {})
        )
        self._ids[topic] = (self._extra[topic], self.extra_counts)
        return self._extra[topic]

    def write_extra(self, topic: str, data: bytes, log_time_ns: int) -> None:
        """A message, as JSON bytes, on a channel made by :meth:`extra_channel`."""
        self._append(self._extra[topic], int(log_time_ns), data, self.extra_counts[topic])
        self.extra_counts[topic] += 1

    def add_metadata(self, name: str, data: dict[str, str]) -> None:
        """Another metadata record, e.g. a recorder's end-of-run summary; a later record of a name wins."""
        self._writer.add_metadata(name, dict(data))

    def flush(self) -> None:
        """Close the open chunk and push it to the OS, so a live recorder can bound what a crash loses."""
        self._writer.flush()

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        try:
            self._writer.finish()
        except BaseException:
            self._stream.close(commit=False)  # the file stays as of its last flush, complete
            raise
        self._stream.close()

    def _channel(self, key: str) -> tuple[int, Topic]:
        known = self._channels.get(key)
        if known is not None:
            return known
        try:
            t, cell, arm = resolve(key)
        except KeyError as e:
            raise LogWriteError(f"refusing key {key!r}: not in the topic registry ({e.args[0]})") from None
        if self.cell is not None and cell != self.cell:
            raise LogWriteError(f"refusing key {key!r}: this log is for cell {self.cell!r}, the key for {cell!r}")
        schema_id = self._schemas.get(t.model)
        if schema_id is None:
            schema_id = self._writer.register_schema(
                name=t.model.__name__,
                encoding=SCHEMA_ENCODING,
                data=json.dumps(t.model.model_json_schema(), sort_keys=True).encode(),
            )
            self._schemas[t.model] = schema_id
        channel_meta = {"topic": t.name} | ({"arm": arm} if arm is not None else {})
        channel_id = self._writer.register_channel(
            topic=key, message_encoding=MESSAGE_ENCODING, schema_id=schema_id, metadata=channel_meta
        )
        self._channels[key] = (channel_id, t)
        self._ids[key] = (channel_id, self.counts)
        return self._channels[key]


class LogMessage(NamedTuple):
    key: str
    topic_name: str
    arm: str | None
    log_time_ns: int
    msg: BaseModel


@dataclass
class LogData:
    """A log read into memory. ``messages`` holds the decoded messages of the topics asked for, log-time order."""

    path: Path
    cell_meta: dict
    run_meta: dict[str, str]
    urdf_texts: dict[str, str]
    metadata: dict[str, dict[str, str]]  # every metadata record by name, ``cell`` and ``run`` included
    attachments: dict[str, bytes]
    counts: Counter  # messages in the file per key, decoded or not, asked for or not
    decode_errors: int
    decode_error_reasons: Counter  # (key, reason) -> count
    truncated: bool  # the writer never finished (killed recorder: a provisional footer; a cut file: none)
    truncation_reason: str | None
    _messages: list[LogMessage] = field(repr=False, default_factory=list)
    extra_counts: Counter = field(default_factory=Counter)  # messages per channel outside the registry ("/...")

    @property
    def cell(self) -> str | None:
        return (self.cell_meta.get("config") or {}).get("name")

    @property
    def keys(self) -> list[str]:
        return sorted(self.counts)

    def messages(self, topic_name: str | None = None, arm: str | None = None) -> Iterator[LogMessage]:
        """``(key, topic_name, arm, log_time_ns, msg)`` in log-time order, optionally of one topic / arm."""
        if topic_name is not None:
            lookup_topic(topic_name)  # an unknown name is a typo, not an empty topic
        for m in self._messages:
            if (topic_name is None or m.topic_name == topic_name) and (arm is None or m.arm == arm):
                yield m

    def by_topic(self, topic_name: str, arm: str | None = None) -> list[BaseModel]:
        return [m.msg for m in self.messages(topic_name, arm)]

    def by_topic_as(self, topic_name: str, model: type[M], arm: str | None = None) -> list[M]:
        """by_topic, as the topic's model (a wrong ``model`` is a TypeError, not a silent empty list)."""
        msgs = self.by_topic(topic_name, arm)
        typed = [m for m in msgs if isinstance(m, model)]
        if len(typed) != len(msgs):
            raise TypeError(f"{topic_name} does not hold {model.__name__} messages")
        return typed

    def by_arm(self, topic_name: str) -> dict[str, list[BaseModel]]:
        """A per-arm topic's messages grouped by arm, arms in the order they first appear."""
        out: dict[str, list[BaseModel]] = {}
        for m in self.messages(topic_name):
            if m.arm is None:
                raise ValueError(f"{topic_name!r} is not a per-arm topic")
            out.setdefault(m.arm, []).append(m.msg)
        return out

    def log_times(self, topic_name: str, arm: str | None = None) -> list[int]:
        return [m.log_time_ns for m in self.messages(topic_name, arm)]


def is_mcap(path: str | Path) -> bool:
    try:
        with open(path, "rb") as f:
            return f.read(len(MCAP_MAGIC)) == MCAP_MAGIC
    except OSError:
        return False


class MessageBatch(NamedTuple):
    """One channel's messages of a chunk, undecoded: what a reader that decodes for itself gets."""

    key: str
    topic: Topic
    arm: str | None
    log_times: list[int]
    data: list[bytes]


# A batch sink: one call per chunk with its wanted channels' messages; returns the (index into the list of
# batches, reason) of each message it could not decode, which read_log counts as the decoder's own errors.
BatchSink = Callable[[list[MessageBatch]], list[tuple[int, str]]]


def read_log(
    path: str | Path,
    topics: Iterable[str] | None = None,
    sink: Callable[[LogMessage], None] | None = None,
    batch_sink: BatchSink | None = None,
) -> LogData:
    """Read a log written by :class:`LogWriter` (or any MCAP with registry keys and a ``cell`` record).

    ``topics``: registry topic names to decode (default all); others are only counted. The file is scanned
    linearly rather than through its summary, so a file cut short yields every message of its complete chunks
    (``truncated`` tells). Messages that do not decode into their registry model are counted, not raised.
    ``sink``: each decoded message is handed to it as it is read, in file order, and none is kept (the
    returned LogData has no messages): a reader of an hour-long log holds what the sink keeps, not the log.
    ``batch_sink``: instead of ``sink``, the wanted messages undecoded, a chunk at a time grouped by channel
    (each channel's in file order); the sink decodes them and names those that do not decode.
    """
    if sink is not None and batch_sink is not None:
        raise ValueError("read_log: give sink or batch_sink, not both")
    path = Path(path)
    wanted = None if topics is None else {lookup_topic(n).name for n in topics}
    if not path.is_file():
        raise LogReadError(f"{path}: no such file")
    if not is_mcap(path):
        raise LogReadError(f"{path}: not an MCAP file (bad magic bytes)")

    schemas: dict[int, Schema] = {}
    channels: dict[int, tuple[Channel, Topic | None, str | None, str | None]] = {}
    metadata: dict[str, dict[str, str]] = {}
    attachments: dict[str, bytes] = {}
    counts: Counter[str] = Counter()
    extra: Counter[str] = Counter()
    errors: Counter[tuple[str, str]] = Counter()
    decoded: list[LogMessage] = []
    # channels whose messages are counted and not decoded (registry topics not asked for): most of a session
    # log's messages are joint states the report does not read, so they skip _decode's lookups
    counted_only: dict[int, str] = {}
    out = _SinkList(sink) if sink is not None else decoded
    truncated = True
    reason: str | None = "no footer"
    ours = False
    batched = [False]  # a batch sink was handed a message

    with open(path, "rb") as f:
        records = LogStreamReader(f, emit_chunks=True).records
        try:
            for record in records:
                if isinstance(record, Chunk) and batch_sink is not None:
                    _read_batch(record, channels, schemas, wanted, counts, extra, errors, counted_only, batch_sink)
                    batched[0] = True
                elif isinstance(record, Chunk):
                    for r in chunk_records(record):
                        if isinstance(r, ChunkMessage):
                            key = counted_only.get(r.channel_id)
                            if key is not None:
                                counts[key] += 1
                            else:
                                _decode(r, channels, wanted, counts, extra, errors, out)
                        elif isinstance(r, Channel):
                            _add_channel(r, channels, wanted, counted_only)
                        else:
                            schemas[r.id] = r
                elif isinstance(record, Message) and batch_sink is not None:
                    one = ChunkMessage(record.channel_id, record.log_time, bytes(record.data))
                    _batch_messages(
                        {},
                        {one.channel_id: ([one.log_time], [one.data])},
                        channels,
                        wanted,
                        counts,
                        extra,
                        errors,
                        batch_sink,
                    )
                    batched[0] = True
                elif isinstance(record, Message):
                    _decode(record, channels, wanted, counts, extra, errors, out)
                elif isinstance(record, Channel):
                    _add_channel(record, channels, wanted, counted_only)
                elif isinstance(record, Schema):
                    schemas[record.id] = record
                elif isinstance(record, Metadata):
                    metadata[record.name] = dict(record.metadata)
                elif isinstance(record, Attachment):
                    attachments[record.name] = bytes(record.data)
                elif isinstance(record, Header):
                    ours = record.library.startswith(LIBRARY_NAME)
                elif isinstance(record, Footer):
                    if ours and record.summary_start == 0:
                        truncated, reason = True, CUT_REASON
                    else:
                        truncated, reason = False, None
        except InvalidMagic:
            raise LogReadError(f"{path}: not an MCAP file (bad magic bytes)") from None
        except (McapError, ZstdError, struct.error, ValueError) as e:
            # EndOfFile (an McapError): the last record was cut. The others: the tail is damaged. Either way
            # every record read before stays valid.
            truncated = True
            detail = f": {e}" if str(e) else ""
            reason = f"stopped at an incomplete or damaged record ({type(e).__name__}{detail})"
        if truncated and not decoded and not metadata and not (sink is not None and out) and not batched[0]:
            raise LogReadError(f"{path}: an MCAP file with nothing readable ({reason})")

    cell_record = metadata.get("cell")
    if cell_record is None or "json" not in cell_record:
        raise LogReadError(f"{path}: no 'cell' metadata record: not a log of this project (or cut before it)")
    try:
        cell_meta = json.loads(cell_record["json"])
    except json.JSONDecodeError as e:
        raise LogReadError(f"{path}: the 'cell' metadata is not valid JSON: {e}") from None

    decoded.sort(key=lambda m: m.log_time_ns)  # stable: equal times keep file order (one frame's messages)
    urdf_texts = {
        name[len(URDF_PREFIX) : -len(".urdf")]: data.decode("utf-8")
        for name, data in attachments.items()
        if name.startswith(URDF_PREFIX) and name.endswith(".urdf")
    }
    return LogData(
        path=path,
        cell_meta=cell_meta,
        run_meta=metadata.get("run", {}),
        urdf_texts=urdf_texts,
        metadata=metadata,
        attachments=attachments,
        counts=counts,
        decode_errors=sum(errors.values()),
        decode_error_reasons=errors,
        truncated=truncated,
        truncation_reason=reason,
        _messages=decoded,
        extra_counts=extra,
    )


class _SinkList(list):
    """A list that keeps nothing: each message appended goes to the sink; true once one has."""

    def __init__(self, sink: Callable[[LogMessage], None]):
        super().__init__()
        self._sink, self._any = sink, False

    def append(self, m: LogMessage) -> None:
        self._any = True
        self._sink(m)

    def __bool__(self) -> bool:
        return self._any


def read_log_metadata(path: str | Path) -> dict[str, dict[str, str]]:
    """The metadata records a log holds before its first message (a LogWriter writes them all there), without
    reading on; {} for a file that is not an MCAP or is cut before them."""
    return read_log_head(path)[0]


def read_log_head(path: str | Path) -> tuple[dict[str, dict[str, str]], dict[str, str]]:
    """The metadata records and the URDF texts (by robot kind) a log holds before its first message, without
    reading on: what a reader needs to rebuild the cell before the messages stream by. ({}, {}) for a file that
    is not an MCAP or is cut before them."""
    metadata: dict[str, dict[str, str]] = {}
    urdf_texts: dict[str, str] = {}
    try:
        with open(path, "rb") as f:
            for record in StreamReader(f).records:
                if isinstance(record, Metadata):
                    metadata[record.name] = dict(record.metadata)
                elif isinstance(record, Attachment):
                    name = record.name
                    if name.startswith(URDF_PREFIX) and name.endswith(".urdf"):
                        urdf_texts[name[len(URDF_PREFIX) : -len(".urdf")]] = bytes(record.data).decode("utf-8")
                elif isinstance(record, (Message, Channel)):
                    break
    except (OSError, McapError, ZstdError, struct.error, ValueError):
        pass
    return metadata, urdf_texts


def _add_channel(channel: Channel, channels, wanted, counted_only: dict[int, str]) -> None:
    entry = channels[channel.id] = (channel, *_channel_topic(channel))
    t = entry[1]
    if (
        t is not None
        and wanted is not None
        and t.name not in wanted
        and not channel.topic.startswith(EXTRA_TOPIC_PREFIX)
    ):
        counted_only[channel.id] = channel.topic
    else:
        counted_only.pop(channel.id, None)


def _channel_topic(channel: Channel) -> tuple[Topic | None, str | None, str | None]:
    """(topic, arm, why not) of a channel; a key outside the registry leaves its messages undecodable."""
    if channel.message_encoding != MESSAGE_ENCODING:
        return None, None, f"message encoding {channel.message_encoding!r}, expected {MESSAGE_ENCODING!r}"
    try:
        t, _, arm = resolve(channel.topic)
    except KeyError as e:
        return None, None, str(e.args[0])
    return t, arm, None


def _read_batch(chunk: Chunk, channels, schemas, wanted, counts, extra, errors, counted_only, batch_sink) -> None:
    batch = chunk_batches(chunk, channels, counted_only)
    for r in batch.records:
        if isinstance(r, Channel):
            _add_channel(r, channels, wanted, counted_only)
        else:
            schemas[r.id] = r
    for channel_id, n in batch.orphans.items():
        errors[(f"channel {channel_id}", "message before its channel record")] += n
    for channel_id, n in batch.counted.items():
        counts[counted_only[channel_id]] += n
    _batch_messages(counted_only, batch.messages, channels, wanted, counts, extra, errors, batch_sink)


def _batch_messages(counted_only, messages, channels, wanted, counts, extra, errors, batch_sink) -> None:
    """What _decode does a message at a time, a chunk's channels at a time: count, sort out, hand on."""
    out: list[MessageBatch] = []
    for channel_id, (times, datas) in messages.items():
        key = counted_only.get(channel_id)
        if key is not None:  # a channel the chunk itself defined, of a topic not asked for
            counts[key] += len(times)
            continue
        entry = channels.get(channel_id)
        if entry is None:
            errors[(f"channel {channel_id}", "message before its channel record")] += len(times)
            continue
        channel, t, arm, why = entry
        if channel.topic.startswith(EXTRA_TOPIC_PREFIX):
            extra[channel.topic] += len(times)
            continue
        counts[channel.topic] += len(times)
        if t is None:
            errors[(channel.topic, why)] += len(times)
            continue
        if wanted is not None and t.name not in wanted:
            continue
        out.append(MessageBatch(channel.topic, t, arm, times, datas))
    if out:
        for i, why in batch_sink(out):
            errors[(out[i].key, why)] += 1


def _decode(record: Message | ChunkMessage, channels, wanted, counts, extra, errors, out: list[LogMessage]) -> None:
    entry = channels.get(record.channel_id)
    if entry is None:
        errors[(f"channel {record.channel_id}", "message before its channel record")] += 1
        return
    channel, t, arm, why = entry
    if channel.topic.startswith(EXTRA_TOPIC_PREFIX):
        extra[channel.topic] += 1
        return
    counts[channel.topic] += 1
    if t is None:
        errors[(channel.topic, why)] += 1
        return
    if wanted is not None and t.name not in wanted:
        return
    try:
        msg = t.model.model_validate_json(record.data)
    except ValidationError as e:
        errors[(channel.topic, first_error(e))] += 1
        return
    except ValueError as e:
        errors[(channel.topic, str(e))] += 1
        return
    out.append(LogMessage(channel.topic, t.name, arm, record.log_time, msg))


__all__ = [
    "EXTRA_TOPIC_PREFIX",
    "CommittedFile",
    "LogData",
    "LogMessage",
    "LogReadError",
    "LogWriteError",
    "LogWriter",
    "MessageBatch",
    "is_mcap",
    "read_log",
    "read_log_head",
    "read_log_metadata",
]
