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
import zlib
from collections.abc import Callable
from itertools import chain

from mcap.data_stream import RecordBuilder
from mcap.opcode import Opcode
from mcap.records import Chunk, ChunkIndex, MessageIndex
from mcap.writer import CompressionType, IndexType, Writer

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
    """Appends Message records to ``writer``'s open chunk; the writer must chunk (its default).

    ``compress``: the zstd compression of the writer's chunks (bytes -> a zstd frame), in place of mcap's
    ``zstandard.compress`` at zstd's default level; the writer must compress with zstd. Its chunks are then closed
    by :meth:`_finalize_chunk`, mcap's ``__finalize_chunk`` record for record (the same file when ``compress`` is
    ``zstandard.compress``: tests/test_mcap_append.py), which the writer's own flush and finish call too."""

    def __init__(self, writer: Writer, chunk_size: int, compress: Callable[[bytes], bytes] | None = None):
        self._writer = writer
        self._chunk = writer._Writer__chunk_builder  # type: ignore[attr-defined]
        self._stats = writer._Writer__statistics  # type: ignore[attr-defined]
        self._finalize = writer._Writer__finalize_chunk  # type: ignore[attr-defined]
        if self._chunk is None:
            raise ValueError("MessageAppender needs a chunked MCAP writer")
        self._chunk_size = chunk_size
        if compress is not None:
            if writer._Writer__compression != CompressionType.ZSTD:  # type: ignore[attr-defined]
                raise ValueError("a chunk compressor needs a writer that compresses with zstd")
            self._compress = compress
            # the writer calls self.__finalize_chunk(), an attribute looked up on the instance first
            writer._Writer__finalize_chunk = self._finalize = self._finalize_chunk  # type: ignore[attr-defined]

    def _finalize_chunk(self) -> None:
        """mcap 1.6's ``Writer.__finalize_chunk``, with ``compress`` for its ``zstandard.compress``."""
        w, chunk = self._writer, self._chunk
        if chunk.num_messages == 0:
            return
        self._stats.chunk_count += 1
        chunk_data = chunk.end()
        compressed = self._compress(chunk_data)
        record = Chunk(
            compression="zstd",
            data=compressed,
            message_start_time=chunk.message_start_time,
            message_end_time=chunk.message_end_time,
            uncompressed_crc=zlib.crc32(chunk_data) if w._Writer__enable_crcs else 0,  # type: ignore[attr-defined]
            uncompressed_size=len(chunk_data),
        )
        flush, stream = w._Writer__flush, w._Writer__stream  # type: ignore[attr-defined]
        builder = w._Writer__record_builder  # type: ignore[attr-defined]
        flush()
        chunk_start_offset = stream.tell()
        record.write(builder)
        index = ChunkIndex(
            message_start_time=record.message_start_time,
            message_end_time=record.message_end_time,
            chunk_start_offset=chunk_start_offset,
            chunk_length=builder.count,
            message_index_offsets={},
            message_index_length=0,
            compression=record.compression,
            compressed_size=len(compressed),
            uncompressed_size=record.uncompressed_size,
        )
        flush()
        message_index_start_offset = stream.tell()
        if w._Writer__index_types & IndexType.MESSAGE:  # type: ignore[attr-defined]
            for channel_id, message_index in chunk.message_indices.items():
                index.message_index_offsets[channel_id] = message_index_start_offset + builder.count
                message_index.write(builder)
        index.message_index_length = builder.count
        flush()
        w._Writer__chunk_indices.append(index)  # type: ignore[attr-defined]
        chunk.reset()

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
        chunk touched, and the statistics' and the chunk's times once per chunk (a replay frame's dozen messages
        share a stamp, so the checks add's makes per message come out the same after the first)."""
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
        indices = chunk.message_indices  # cleared, not replaced, when a chunk closes
        left = len(items)
        self._chunk_times(log_time)
        for channel_id, data, sequence in items:
            counts[channel_id] += 1
            index = indices.get(channel_id)
            if not index:
                index = indices[channel_id] = _PackedIndex(channel_id=channel_id, records=[])
            index.records.append((log_time, offset))
            size = len(data)
            parts.append(pack(_MESSAGE_OPCODE, _FIXED + size, channel_id, sequence, log_time, log_time))
            parts.append(data)
            offset += head_size + size
            left -= 1
            if offset > limit:  # the chunk closes after this message, as add's would
                chunk.num_messages += len(parts) // 2
                buf.write(b"".join(parts))
                parts = []
                self._finalize()
                buf = chunk.record_writer._buffer
                offset = buf.tell()
                if left:
                    self._chunk_times(log_time)
        if parts:
            chunk.num_messages += len(parts) // 2
            buf.write(b"".join(parts))

    def _chunk_times(self, log_time: int) -> None:
        chunk = self._chunk
        if chunk.num_messages == 0 or log_time < chunk.message_start_time:
            chunk.message_start_time = log_time
        if log_time > chunk.message_end_time:
            chunk.message_end_time = log_time
