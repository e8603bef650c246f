"""A chunk's records with ``struct.unpack_from`` over the decompressed bytes: what ``mcap.stream_reader``'s
``breakup_chunk`` yields, at a fraction of its cost for messages.

mcap's reader parses every message field by field through a ``ReadDataStream`` (a BytesIO read and an unpack per
field) and builds a ``Message`` object for each: on an hour-long log (~7 M messages, most of them joint states a
report does not decode) that was most of ``teleop-report``'s time. Here a message is a ``(channel_id, log_time,
data)`` tuple sliced from the chunk; channels and schemas inside a chunk are still read by mcap's own record
classes. As ``breakup_chunk``, the whole chunk is parsed before any of it is used, so a damaged chunk yields
nothing and raises (``EndOfFile`` for a record past the chunk's end, ``struct.error``, a ``ZstdError``), which
``read_log`` reports as a damaged tail.
"""

from __future__ import annotations

import struct
from collections.abc import Container
from io import BytesIO
from typing import NamedTuple

import zstandard
from mcap.data_stream import ReadDataStream
from mcap.exceptions import EndOfFile
from mcap.opcode import Opcode
from mcap.records import Channel, Chunk, Message, Schema
from mcap.stream_reader import StreamReader, breakup_chunk

_RECORD = struct.Struct("<BQ")  # opcode, length
_MESSAGE = struct.Struct("<HIQQ")  # channel id, sequence, log time, publish time
_HEAD = struct.Struct("<BQH")  # a record's opcode and length, and a message's channel id
_TIME = struct.Struct("<Q")  # a message's log time (after channel id and sequence)


class ChunkMessage(NamedTuple):
    channel_id: int
    log_time: int
    data: bytes


def chunk_records(chunk: Chunk) -> list:
    """The chunk's messages (ChunkMessage), channels and schemas in order; CRCs unchecked, as mcap's reader by
    default. Compressions other than zstd and none (never written by LogWriter) go through mcap's own code."""
    if chunk.compression == "zstd":
        data = zstandard.decompress(chunk.data, chunk.uncompressed_size)
    elif chunk.compression == "":
        data = bytes(chunk.data)
    else:
        return [r for r in breakup_chunk(chunk) if isinstance(r, (Message, Channel, Schema))]
    out: list[ChunkMessage | Channel | Schema] = []
    pos, end = 0, len(data)
    message_op, channel_op, schema_op = int(Opcode.MESSAGE), int(Opcode.CHANNEL), int(Opcode.SCHEMA)
    unpack_record, unpack_message = _RECORD.unpack_from, _MESSAGE.unpack_from
    while pos < end:
        opcode, length = unpack_record(data, pos)
        body = pos + 9
        nxt = body + length
        if nxt > end:
            raise EndOfFile()
        if opcode == message_op:
            if length < 22:
                raise EndOfFile()
            channel_id, _, log_time, _ = unpack_message(data, body)
            out.append(ChunkMessage(channel_id, log_time, data[body + 22 : nxt]))
        elif opcode == channel_op:
            out.append(Channel.read(ReadDataStream(BytesIO(data[body:nxt]))))
        elif opcode == schema_op:
            out.append(Schema.read(ReadDataStream(BytesIO(data[body:nxt]))))
        pos = nxt
    return out


class ChunkBatch(NamedTuple):
    """A chunk's messages by channel, for a reader that takes a chunk at a time."""

    records: list  # the chunk's channels and schemas, in order
    counted: dict[int, int]  # messages per channel of ``skip``: counted, not kept
    messages: dict[int, tuple[list[int], list[bytes]]]  # per other channel: its log times and data, in file order
    orphans: dict[int, int]  # messages per channel id neither known before nor defined earlier in the chunk


def chunk_batches(chunk: Chunk, known: Container[int], skip: Container[int]) -> ChunkBatch:
    """As :func:`chunk_records`, grouped by channel: a channel's messages in file order (the order between
    channels is not kept). ``known``: the channel ids defined before the chunk; ``skip``: those whose messages are
    only counted (nothing is sliced out of the chunk for them: most of a session log's messages are joint
    states no report reads)."""
    records: list = []
    counted: dict[int, int] = {}
    messages: dict[int, tuple[list[int], list[bytes]]] = {}
    orphans: dict[int, int] = {}
    defined: set[int] = set()
    if chunk.compression not in ("zstd", ""):  # never written by LogWriter: mcap's own code, then grouped
        for r in chunk_records(chunk):
            if not isinstance(r, ChunkMessage):
                records.append(r)
                if isinstance(r, Channel):
                    defined.add(r.id)
            elif r.channel_id not in known and r.channel_id not in defined:
                orphans[r.channel_id] = orphans.get(r.channel_id, 0) + 1
            elif r.channel_id in skip:
                counted[r.channel_id] = counted.get(r.channel_id, 0) + 1
            else:
                times, datas = messages.setdefault(r.channel_id, ([], []))
                times.append(r.log_time)
                datas.append(r.data)
        return ChunkBatch(records, counted, messages, orphans)
    data = zstandard.decompress(chunk.data, chunk.uncompressed_size) if chunk.compression else bytes(chunk.data)
    pos, end = 0, len(data)
    message_op, channel_op, schema_op = int(Opcode.MESSAGE), int(Opcode.CHANNEL), int(Opcode.SCHEMA)
    unpack_head, unpack_record, unpack_time = _HEAD.unpack_from, _RECORD.unpack_from, _TIME.unpack_from
    while pos < end:
        # opcode, length and (of a message) its channel in one unpack: most messages are only counted
        if end - pos >= _HEAD.size:
            opcode, length, channel_id = unpack_head(data, pos)
        else:
            (opcode, length), channel_id = unpack_record(data, pos), -1
        body = pos + 9
        nxt = body + length
        if nxt > end:
            raise EndOfFile()
        if opcode == message_op:
            if length < 22:
                raise EndOfFile()
            if channel_id in skip:
                counted[channel_id] = counted.get(channel_id, 0) + 1
            else:
                group = messages.get(channel_id)
                if group is None:
                    if channel_id not in known and channel_id not in defined:
                        orphans[channel_id] = orphans.get(channel_id, 0) + 1
                        pos = nxt
                        continue
                    group = messages[channel_id] = ([], [])
                group[0].append(unpack_time(data, body + 6)[0])
                group[1].append(data[body + 22 : nxt])
        elif opcode == channel_op:
            channel = Channel.read(ReadDataStream(BytesIO(data[body:nxt])))
            defined.add(channel.id)
            records.append(channel)
        elif opcode == schema_op:
            records.append(Schema.read(ReadDataStream(BytesIO(data[body:nxt]))))
        pos = nxt
    return ChunkBatch(records, counted, messages, orphans)


class LogStreamReader(StreamReader):
    """mcap's StreamReader without the MessageIndex records: a linear reader finds every message in its chunk,
    and parsing an index (a (time, offset) pair per message, eight bytes at a time) was a fifth of reading a log."""

    def _read_record(self, opcode: int, length: int):
        if opcode == Opcode.MESSAGE_INDEX:
            self._stream.read(length)
            return None
        return super()._read_record(opcode, length)
