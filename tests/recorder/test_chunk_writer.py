"""recorder.chunk_writer against mcap's own Writer: same calls, same bytes; read back by mcap.

Every test runs with both chunk buffers: the C one (recorder._chunk) and the Python reference.
"""

import io
import random

import pytest
from mcap.reader import make_reader
from mcap.writer import CompressionType, Writer

from teleop_aog.recorder import chunk_writer
from teleop_aog.recorder.chunk_writer import ChunkWriter

try:
    from teleop_aog.recorder._chunk import ChunkBuffer as CChunkBuffer
except ImportError:
    CChunkBuffer = None


@pytest.fixture(autouse=True, params=["c", "python"])
def buffer(request, monkeypatch):
    if request.param == "c":
        if CChunkBuffer is None:
            pytest.skip("teleop_aog.recorder._chunk is not built")
        monkeypatch.setattr(chunk_writer, "ChunkBuffer", CChunkBuffer)
    else:
        monkeypatch.setattr(chunk_writer, "ChunkBuffer", chunk_writer._PyChunkBuffer)
    return request.param


def _script(seed: int, n_messages: int) -> list[tuple]:
    """A seeded sequence of writer calls: schemas and channels registered along the way,
    messages of 0-3000 bytes with log times that sometimes go backwards, flushes, metadata."""
    rng = random.Random(seed)
    calls: list[tuple] = [("schema", "s.A", "jsonschema", b'{"type":"object"}')]
    channels = 0
    t = 1_700_000_000_000_000_000
    for i in range(n_messages):
        roll = rng.random()
        if channels == 0 or roll < 0.01:
            schema_id = rng.choice([0, 1])
            metadata = {"key": f"k{channels}"} if rng.random() < 0.5 else {}
            calls.append(("channel", f"teleop/r/k{channels}", "json", schema_id, metadata))
            channels += 1
        elif roll < 0.015:
            calls.append(("schema", f"s.{i}", "jsonschema", bytes(rng.randrange(256) for _ in range(rng.randrange(40)))))
        elif roll < 0.02:
            calls.append(("flush",))
        elif roll < 0.022:
            calls.append(("metadata", f"m{i}", {"a": str(i), "b": "x" * rng.randrange(5)}))
        t += rng.randrange(-2_000_000, 20_000_000)  # arrivals are not always in order
        size = rng.choice([0, 1, 200, 220, rng.randrange(3000)])
        calls.append(("message", rng.randrange(1, channels + 1), t, rng.randbytes(size), t - rng.randrange(10**6), i))
    return calls


def _play(writer, calls) -> bytes:
    writer.start(profile="", library="teleop-aog/test")
    for call in calls:
        kind, args = call[0], call[1:]
        if kind == "schema":
            writer.register_schema(*args)
        elif kind == "channel":
            writer.register_channel(*args)
        elif kind == "message":
            channel_id, log_time, data, publish_time, sequence = args
            writer.add_message(channel_id, log_time, data, publish_time, sequence)
        elif kind == "flush":
            writer.flush()
        elif kind == "metadata":
            writer.add_metadata(*args)
    writer.finish()


@pytest.mark.parametrize("seed,n,chunk_size",
                         [(0, 0, 4096), (1, 50, 1 << 20), (2, 3000, 4096), (3, 3000, 64 * 1024), (4, 500, 1)])
def test_same_bytes_as_mcaps_writer(seed, n, chunk_size):
    calls = _script(seed, n)
    theirs, ours = io.BytesIO(), io.BytesIO()
    _play(Writer(theirs, chunk_size=chunk_size, compression=CompressionType.ZSTD), calls)
    _play(ChunkWriter(ours, chunk_size=chunk_size), calls)
    assert ours.getvalue() == theirs.getvalue()


def test_mcap_reads_back_every_message_in_both_orders():
    calls = _script(5, 2000)
    out = io.BytesIO()
    _play(ChunkWriter(out, chunk_size=8192), calls)
    sent = [c[1:] for c in calls if c[0] == "message"]
    out.seek(0)
    reader = make_reader(out)
    in_file = [(ch.id, m.log_time, m.data, m.publish_time, m.sequence)
               for _, ch, m in reader.iter_messages(log_time_order=False)]
    assert in_file == sent
    by_time = [m.log_time for _, _, m in reader.iter_messages(log_time_order=True)]
    assert by_time == sorted(s[1] for s in sent)
    summary = reader.get_summary()
    assert summary.statistics.message_count == len(sent)
    assert len(summary.chunk_indexes) == summary.statistics.chunk_count > 1


def test_bad_fields_raise_and_leave_the_chunk_as_it_was():
    out = io.BytesIO()
    w = ChunkWriter(out)
    w.start()
    w.register_channel("t", "json", 0, {})
    w.add_message(1, 5, b"{}", 5, 0)
    for bad in [(1, -1, b"{}", 5, 1), (1, 2**64, b"{}", 5, 1), (1, 5, b"{}", -1, 1), (70000, 5, b"{}", 5, 1),
                (1, 5, "text", 5, 1), (1, 5.0, b"{}", 5, 1)]:
        with pytest.raises((OverflowError, TypeError, ValueError, __import__("struct").error)):
            w.add_message(*bad)
    w.add_message(1, 6, bytearray(b"[]"), 6, 1)  # any bytes-like payload
    w.finish()
    out.seek(0)
    assert [(m.log_time, m.data) for _, _, m in make_reader(out).iter_messages()] == [(5, b"{}"), (6, b"[]")]


def test_sequence_wraps_at_mcaps_u32():
    out = io.BytesIO()
    w = ChunkWriter(out)
    w.start()
    w.register_channel("t", "json", 0, {})
    w.add_message(1, 5, b"{}", 5, 2**32 + 7)
    w.finish()
    out.seek(0)
    (_, _, m), = make_reader(out).iter_messages()
    assert m.sequence == 7


def test_the_c_chunk_buffer_is_built_where_there_is_a_compiler(buffer):
    """setup.py builds the C part as optional; on a machine with cc and Python's headers (this
    project's machines) an install without it would quietly be slower."""
    import shutil
    import sysconfig
    from pathlib import Path

    headers = Path(sysconfig.get_paths()["include"], "Python.h")
    if shutil.which("cc") is None or not headers.exists():
        pytest.skip("no C compiler or no Python headers here: the pure-Python buffer is the one in use")
    assert CChunkBuffer is not None, "pip install -e . did not build teleop_aog.recorder._chunk (see its build log)"
