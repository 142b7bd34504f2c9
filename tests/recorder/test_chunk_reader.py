"""recorder.chunk_reader against mcap's own reader, on our files, mcap's files and damaged ones."""

import io
import random
from pathlib import Path

import pytest
from mcap.reader import make_reader
from mcap.writer import CompressionType, Writer
from test_chunk_writer import _play, _script

from teleop_aog.recorder.chunk_reader import McapFormatError, read_file_messages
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
        try:
            list(read_file_messages(path, _tuple))
        except McapFormatError:
            errors += 1
    assert errors > 100  # most damage is caught (chunk CRCs, lengths, zstd frames)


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
