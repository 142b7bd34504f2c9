"""recorder.chunk_reader against mcap's own reader, on our files, mcap's files and damaged ones;
its log-time merge against a stable sort of the same messages."""

import io
import random
from pathlib import Path

import pytest
from mcap.reader import make_reader
from mcap.writer import CompressionType, Writer
from test_chunk_writer import _play, _script

from teleop_aog.recorder.chunk_reader import McapFormatError, read_file_messages, read_file_messages_by_log_time
from teleop_aog.recorder.chunk_writer import ChunkWriter

FIXTURES = sorted(Path(__file__).resolve().parents[2].glob("fixtures/recordings/*/*.mcap"))


def _tuple(topic, schema, log_time, publish_time, sequence, data):
    return topic, schema, log_time, publish_time, sequence, data


def _theirs(path):
    with open(path, "rb") as f:
        return [(c.topic, s.name if s is not None else None, m.log_time, m.publish_time, m.sequence, m.data)
                for s, c, m in make_reader(f).iter_messages(log_time_order=False)]


def test_reads_every_committed_fixture_as_mcap_does():
    assert len(FIXTURES) >= 18
    for path in FIXTURES:
        assert list(read_file_messages(path, _tuple)) == _theirs(path), path


@pytest.mark.parametrize("writer", ["ours", "mcap-zstd", "mcap-none", "mcap-unchunked"])
def test_reads_what_either_writer_wrote(tmp_path, writer):
    calls = _script(11, 3000)
    out = io.BytesIO()
    if writer == "ours":
        w = ChunkWriter(out, chunk_size=8192)
    else:
        w = Writer(out, chunk_size=8192, use_chunking=writer != "mcap-unchunked",
                   compression=CompressionType.NONE if writer != "mcap-zstd" else CompressionType.ZSTD)
    _play(w, calls)
    path = tmp_path / "f.mcap"
    path.write_bytes(out.getvalue())
    got = list(read_file_messages(path, _tuple))
    assert got == _theirs(path)
    assert len(got) == sum(c[0] == "message" for c in calls)


def test_damage_gives_a_format_error_never_another_exception(tmp_path):
    """Flipped bytes and cut files: every read either succeeds or raises McapFormatError."""
    good = FIXTURES[0].read_bytes()
    rng = random.Random(7)
    errors = 0
    for trial in range(300):
        data = bytearray(good)
        if trial % 3 == 0:
            data = data[: rng.randrange(9, len(data))]
        for _ in range(rng.choice([1, 4, 32])):
            data[rng.randrange(8, len(data))] = rng.randrange(256)
        path = tmp_path / f"bad{trial}.mcap"
        path.write_bytes(bytes(data))
        for read in (lambda: read_file_messages(path, _tuple), lambda: read_file_messages_by_log_time(path, _tuple, _LOG)):
            try:
                list(read())
            except McapFormatError:
                errors += 1
    assert errors > 200  # most damage is caught (chunk CRCs, lengths, zstd frames)


def test_bad_chunk_crc_is_reported(tmp_path):
    out = io.BytesIO()
    _play(ChunkWriter(out, chunk_size=1 << 20), _script(3, 200))
    data = bytearray(out.getvalue())
    crc_at = data.index(b"zstd") - 4 - 4  # the CRC field sits just before the compression string
    data[crc_at] ^= 0xFF
    path = tmp_path / "crc.mcap"
    path.write_bytes(bytes(data))
    with pytest.raises(McapFormatError, match="CRC mismatch"):
        list(read_file_messages(path, _tuple))


def _LOG(message):
    return message[2]


def _written(tmp_path, writer, calls, chunk_size=8192):
    out = io.BytesIO()
    if writer == "ours":
        w = ChunkWriter(out, chunk_size=chunk_size)
    else:
        w = Writer(out, chunk_size=chunk_size, use_chunking=writer != "mcap-unchunked",
                   compression=CompressionType.NONE if writer != "mcap-zstd" else CompressionType.ZSTD)
    _play(w, calls)
    path = tmp_path / f"{writer}.mcap"
    path.write_bytes(out.getvalue())
    return path


@pytest.mark.parametrize("writer", ["ours", "mcap-zstd", "mcap-none", "mcap-unchunked"])
def test_the_log_time_merge_is_a_stable_sort(tmp_path, writer):
    calls = _script(12, 4000)  # log times that sometimes go backwards, across chunk boundaries too
    path = _written(tmp_path, writer, calls)
    merged = list(read_file_messages_by_log_time(path, _tuple, _LOG))
    assert merged == sorted(read_file_messages(path, _tuple), key=_LOG)
    assert len(merged) == sum(c[0] == "message" for c in calls)
    # equal log times: kept in file order
    tied = [("schema", "s", "jsonschema", b"{}"), ("channel", "a", "json", 1, {}), ("channel", "b", "json", 1, {})]
    tied += [("message", 1 + i % 2, 10 ** 9 * (i // 4), bytes([i]), 0, i) for i in range(40)]
    path = _written(tmp_path, writer, tied, chunk_size=64)
    assert [m[5] for m in read_file_messages_by_log_time(path, _tuple, _LOG)] == [bytes([i]) for i in range(40)]


def test_the_merge_holds_about_one_chunk_of_a_recorders_file(tmp_path):
    calls = _script(13, 6000)
    path = _written(tmp_path, "ours", calls, chunk_size=16 * 1024)
    with open(path, "rb") as f:
        chunks = make_reader(f).get_summary().chunk_indexes
    assert len(chunks) > 20
    made = [0]

    def counting(*fields):
        made[0] += 1
        return _tuple(*fields)

    held = []
    for i, _ in enumerate(read_file_messages_by_log_time(path, counting, _LOG)):
        held.append(made[0] - i)  # read and not yet handed on
    total = sum(c[0] == "message" for c in calls)
    assert len(held) == total and max(held) < 3 * total / len(chunks)  # about a chunk's worth, not the file


def test_the_merge_refuses_a_chunk_that_starts_later_than_its_messages(tmp_path):
    import struct

    path = _written(tmp_path, "ours", _script(14, 500), chunk_size=4096)
    with open(path, "rb") as f:
        first = make_reader(f).get_summary().chunk_indexes[0]
    data = bytearray(path.read_bytes())
    at = first.chunk_start_offset + 9  # the chunk record's message_start_time
    struct.pack_into("<Q", data, at, first.message_end_time + 1)
    path.write_bytes(bytes(data))
    assert len(list(read_file_messages(path, _tuple))) == 500  # the file order does not use it
    with pytest.raises(McapFormatError, match="precedes its chunk's declared start"):
        list(read_file_messages_by_log_time(path, _tuple, _LOG))
