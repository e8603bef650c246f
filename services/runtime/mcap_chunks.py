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


class LogStreamReader(StreamReader):
    """mcap's StreamReader without the MessageIndex records: a linear reader finds every message in its chunk,
    and parsing an index (a (time, offset) pair per message, eight bytes at a time) was a fifth of reading a log."""

    def _read_record(self, opcode: int, length: int):
        if opcode == Opcode.MESSAGE_INDEX:
            self._stream.read(length)
            return None
        return super()._read_record(opcode, length)
