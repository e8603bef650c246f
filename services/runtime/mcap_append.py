"""Messages into an open ``mcap.writer.Writer``'s chunk with one ``struct.pack`` each: the same bytes, indexes
and statistics as ``Writer.add_message``, at a fraction of its cost.

``Writer.add_message`` builds a ``Message`` record object and writes it field by field through ``RecordBuilder``
(six ``struct.pack`` calls, a seek back for the length), then updates the statistics and the chunk's message
index: about 30 µs a message here, the largest single cost of an offline replay (11 messages a frame on three
arms, more with the Foxglove channels). This appender does the same bookkeeping in place on the writer's own
objects, which belong to the pinned mcap release (requirements.lock); ``tests/test_mcap_append.py`` checks that a
file written through it is byte for byte the file ``Writer.add_message`` writes, so a change of mcap's internals
fails a test rather than a log.
"""

from __future__ import annotations

import struct
from itertools import chain

from mcap.data_stream import RecordBuilder
from mcap.opcode import Opcode
from mcap.records import MessageIndex
from mcap.writer import Writer

# opcode, record length, channel id, sequence, log time, publish time (the MCAP spec's Message record)
_HEAD = struct.Struct("<BQHIQQ")
_MESSAGE_OPCODE = 0x05
_FIXED = 2 + 4 + 8 + 8  # the record's fields before its data


class _PackedIndex(MessageIndex):
    """A chunk's message index written with one ``struct.pack`` (mcap's writes each record's two fields by
    ``write8``: a tenth of a replay's log path); the same bytes."""

    def write(self, stream: RecordBuilder) -> None:
        records = self.records
        stream.start_record(Opcode.MESSAGE_INDEX)
        stream.write(struct.pack(f"<HI{2 * len(records)}Q", self.channel_id, 16 * len(records), *chain(*records)))
        stream.finish_record()


class MessageAppender:
    """Appends Message records to ``writer``'s open chunk; the writer must chunk (its default)."""

    def __init__(self, writer: Writer, chunk_size: int):
        self._writer = writer
        self._chunk = writer._Writer__chunk_builder  # type: ignore[attr-defined]
        self._stats = writer._Writer__statistics  # type: ignore[attr-defined]
        self._finalize = writer._Writer__finalize_chunk  # type: ignore[attr-defined]
        if self._chunk is None:
            raise ValueError("MessageAppender needs a chunked MCAP writer")
        self._chunk_size = chunk_size

    def add(self, channel_id: int, log_time: int, data: bytes, sequence: int) -> None:
        """As ``Writer.add_message(channel_id, log_time, data, publish_time=log_time, sequence)``."""
        stats, chunk = self._stats, self._chunk
        if stats.message_count == 0 or log_time < stats.message_start_time:
            stats.message_start_time = log_time
        if log_time > stats.message_end_time:
            stats.message_end_time = log_time
        stats.channel_message_counts[channel_id] += 1
        stats.message_count += 1

        if chunk.num_messages == 0 or log_time < chunk.message_start_time:
            chunk.message_start_time = log_time
        if log_time > chunk.message_end_time:
            chunk.message_end_time = log_time
        buf = chunk.record_writer._buffer  # a new BytesIO after every chunk: looked up each time
        offset = buf.tell()
        index = chunk.message_indices.get(channel_id)
        if not index:  # as ChunkBuilder: an index whose records a reset emptied is replaced too
            index = chunk.message_indices[channel_id] = _PackedIndex(channel_id=channel_id, records=[])
        index.records.append((log_time, offset))
        chunk.num_messages += 1
        buf.write(_HEAD.pack(_MESSAGE_OPCODE, _FIXED + len(data), channel_id, sequence, log_time, log_time))
        buf.write(data)
        if offset + _HEAD.size + len(data) > self._chunk_size:
            self._finalize()

    def add_many(self, log_time: int, items: list[tuple[int, bytes, int]]) -> None:
        """As :meth:`add` of each ``(channel_id, data, sequence)`` in turn, all at ``log_time``: one write per
        chunk touched and the statistics' times once (a replay frame's dozen messages share a stamp)."""
        if not items:
            return
        stats, chunk, limit = self._stats, self._chunk, self._chunk_size
        if stats.message_count == 0 or log_time < stats.message_start_time:
            stats.message_start_time = log_time
        if log_time > stats.message_end_time:
            stats.message_end_time = log_time
        stats.message_count += len(items)
        counts, pack, head_size = stats.channel_message_counts, _HEAD.pack, _HEAD.size
        buf = chunk.record_writer._buffer
        offset = buf.tell()
        parts: list[bytes] = []
        for channel_id, data, sequence in items:
            counts[channel_id] += 1
            if chunk.num_messages == 0 or log_time < chunk.message_start_time:
                chunk.message_start_time = log_time
            if log_time > chunk.message_end_time:
                chunk.message_end_time = log_time
            index = chunk.message_indices.get(channel_id)
            if not index:
                index = chunk.message_indices[channel_id] = _PackedIndex(channel_id=channel_id, records=[])
            index.records.append((log_time, offset))
            chunk.num_messages += 1
            parts.append(pack(_MESSAGE_OPCODE, _FIXED + len(data), channel_id, sequence, log_time, log_time))
            parts.append(data)
            offset += head_size + len(data)
            if offset > limit:  # the chunk closes after this message, as add's would
                buf.write(b"".join(parts))
                parts = []
                self._finalize()
                buf = chunk.record_writer._buffer
                offset = buf.tell()
        if parts:
            buf.write(b"".join(parts))
