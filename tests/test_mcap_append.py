"""The fast message path of the log writer: byte for byte what mcap's own Writer.add_message writes."""

import io
import random

import pytest
import zstandard
from mcap.reader import make_reader
from mcap.writer import CompressionType, Writer

from services.runtime.mcap_append import MessageAppender


def _file(fast: bool, chunk_size: int, grouped: bool = False, compress=None) -> bytes:
    """3000 messages through mcap's add_message, the appender's add, or (``grouped``) its add_many a log time at
    a time; ``compress``: the appender's chunk compression (its own chunk closing), else mcap's."""
    out = io.BytesIO()
    w = Writer(out, chunk_size=chunk_size, compression=CompressionType.ZSTD)
    w.start(library="test")
    schema = w.register_schema(name="S", encoding="jsonschema", data=b"{}")
    channels = [w.register_channel(topic=f"t{i}", message_encoding="json", schema_id=schema) for i in range(5)]
    appender = MessageAppender(w, chunk_size, compress)
    append = appender.add
    rng = random.Random(7)
    t = 1_000
    seq = [0] * len(channels)
    add_many = appender.add_many
    group: list[tuple[int, bytes, int]] = []
    for k in range(3000):
        # mostly increasing times, some repeated and some earlier, as a recorder's arrivals can be
        step = rng.choice([0, 0, 1, 7, 1000, -3])
        if grouped and step and group:  # a replay frame's messages: one log time, appended at once
            add_many(t, group)
            group = []
        t += step
        c = rng.randrange(len(channels))
        data = ('{"k":' + str(k) + ',"pad":"' + "x" * rng.randrange(0, 300) + '"}').encode()
        if grouped:
            group.append((channels[c], data, seq[c]))
        elif fast:
            append(channels[c], t, data, seq[c])
        else:
            w.add_message(channels[c], log_time=t, data=data, publish_time=t, sequence=seq[c])
        seq[c] += 1
        if k == 1500:
            if group:
                add_many(t, group)
                group = []
            w.flush()  # a flush mid-chunk, as the recorder's
    add_many(t, group)
    w.finish()
    return out.getvalue()


@pytest.mark.parametrize("chunk_size", [4096, 256 * 1024])
def test_appended_messages_make_the_same_file_as_add_message(chunk_size):
    fast, slow = _file(True, chunk_size), _file(False, chunk_size)
    assert fast == slow
    reader = make_reader(io.BytesIO(fast))
    summary = reader.get_summary()
    assert summary is not None and summary.statistics.message_count == 3000
    assert len(list(reader.iter_messages())) == 3000


@pytest.mark.parametrize("chunk_size", [4096, 256 * 1024])
def test_messages_appended_a_log_time_at_a_time_make_the_same_file(chunk_size):
    assert _file(True, chunk_size, grouped=True) == _file(False, chunk_size)


@pytest.mark.parametrize("grouped", [False, True])
def test_chunks_closed_by_the_appender_are_the_ones_mcap_closes(grouped):
    """With mcap's own compression the appender's chunk closing writes mcap's file; at another zstd level only
    the chunks' compressed bytes differ: the same messages read back."""
    mcap_own = _file(False, 4096)
    assert _file(True, 4096, grouped, compress=zstandard.compress) == mcap_own
    level_1 = _file(True, 4096, grouped, compress=zstandard.ZstdCompressor(level=1).compress)
    assert level_1 != mcap_own

    def messages(data: bytes) -> list:
        reader = make_reader(io.BytesIO(data))
        return [(c.topic, m.log_time, m.sequence, m.data) for _, c, m in reader.iter_messages(log_time_order=False)]

    assert messages(level_1) == messages(mcap_own) and len(messages(level_1)) == 3000
    summary = make_reader(io.BytesIO(level_1)).get_summary()
    assert summary is not None and summary.statistics.chunk_count == len(summary.chunk_indexes) > 10


def test_a_chunk_compressor_needs_a_zstd_writer():
    w = Writer(io.BytesIO(), compression=CompressionType.LZ4)
    w.start()
    with pytest.raises(ValueError, match="zstd"):
        MessageAppender(w, 1024, zstandard.compress)


def test_an_unchunked_writer_is_refused():
    w = Writer(io.BytesIO(), use_chunking=False)
    w.start()
    with pytest.raises(ValueError, match="chunked"):
        MessageAppender(w, 1024)
