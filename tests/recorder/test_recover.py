"""teleop recover: salvage truncated files, exit codes 0/3/1, and the writer's crash bound."""

import os
import signal
import subprocess
import sys
import textwrap
import time

import pytest
from helpers_mcap import small_episode, write_recording

from teleop_aog.recorder import reader
from teleop_aog.recorder.errors import RecorderError
from teleop_aog.recorder.recover import default_output, recover


def test_complete_file_recovers_everything_exit_0(tmp_path, teleop):
    src = tmp_path / "ep.mcap"
    msgs = small_episode(seconds=1.0)
    write_recording(src, msgs)
    res = teleop("recover", str(src))
    assert res.returncode == 0, res.stderr
    out = tmp_path / "ep.recovered.mcap"
    assert "complete, nothing lost" in res.stdout and f"kept {len(msgs)} messages" in res.stdout
    got = list(reader.read_messages(out))
    assert [(m.topic, m.data, m.log_time_ns) for m in got] == [(k, p, t) for k, p, t in msgs]
    meta = reader.read_metadata(out)
    assert meta["teleop.session"]["rig"] == "rig0" and meta["teleop.recovery"]["complete"] == "true"


def test_truncated_file_keeps_complete_chunks_exit_3(tmp_path, teleop):
    from teleop_aog.recorder.writer import WriterConfig

    src = tmp_path / "ep.mcap"
    msgs = small_episode(seconds=3.0)
    write_recording(src, msgs, config=WriterConfig(chunk_size=8 * 1024, flush_interval_s=0))
    data = src.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: len(data) // 2])
    out = tmp_path / "salvaged.mcap"
    res = teleop("recover", str(cut), "-o", str(out))
    assert res.returncode == 3, res.stderr
    assert "truncated" in res.stdout
    got = list(reader.read_messages(out))
    assert 0 < len(got) < len(msgs)
    # what came back is exactly a prefix of what was written (in file order = log-time order here)
    assert [(m.topic, m.data) for m in got] == [(k, p) for k, p, _ in msgs[: len(got)]]
    # the crashed file had no session record: rebuilt from the SceneInfo message
    session = reader.read_metadata(out)["teleop.session"]
    assert session["scene"] == "F" and session["recovered"] == "true"
    assert reader.info(out).scenes[0]["garment"] == "towel"


@pytest.mark.parametrize("content", [b"", b"not an mcap file at all", None])
def test_nothing_readable_exit_1_and_no_output(tmp_path, content, teleop):
    src = tmp_path / "bad.mcap"
    if content is None:  # header only: killed before the first chunk reached the disk
        write_recording(tmp_path / "ok.mcap", small_episode(seconds=0.2))
        content = (tmp_path / "ok.mcap").read_bytes()[:40]
    src.write_bytes(content)
    res = teleop.main("recover", str(src))
    assert res.returncode == 1
    assert res.stderr.strip().count("\n") == 0 and str(src) in res.stderr and "nothing could be read" in res.stderr
    assert not default_output(src).exists()


def test_missing_input_exit_2_and_output_must_differ(tmp_path, teleop):
    res = teleop.main("recover", str(tmp_path / "nope.mcap"))
    assert res.returncode == 2 and "nope.mcap: no such file" in res.stderr
    src = tmp_path / "ep.mcap"
    write_recording(src, small_episode(seconds=0.1))
    with pytest.raises(RecorderError, match="must not be the file"):
        recover(src, src)


CHILD = textwrap.dedent("""
    import sys, time
    sys.path.insert(0, {tests!r})
    from helpers_mcap import pose_payload
    from teleop_aog.recorder.writer import EpisodeWriter
    w = EpisodeWriter({path!r}, metadata={{"rig": "crash"}})
    seq = 0
    while True:
        t = time.time_ns()
        w.write("teleop/crash/head/pose", pose_payload(seq, t), t)
        w.flush_if_due()  # the owner's periodic call, as teleop record's session tick
        print(seq, t, flush=True)
        seq += 1
        time.sleep(0.001)
""")


def test_sigkill_loses_nothing_older_than_one_second(tmp_path):
    path = tmp_path / "crash.mcap"
    tests_dir = os.path.dirname(os.path.dirname(__file__))
    child = subprocess.Popen([sys.executable, "-c", CHILD.format(tests=tests_dir, path=str(path))],
                             stdout=subprocess.PIPE, text=True)
    first = child.stdout.readline()  # writing has started
    assert first
    time.sleep(2.3)  # not a multiple of the flush interval
    kill_ns = time.time_ns()
    child.send_signal(signal.SIGKILL)
    rest, _ = child.communicate(timeout=10)
    written = [tuple(map(int, line.split())) for line in [first, *rest.splitlines()] if line.strip()]
    assert len(written) > 200  # ~1 kHz for 2.3 s, less on a busy machine
    report = recover(path)
    assert report.readable and not report.complete
    assert reader.read_metadata(report.output)["teleop.session"] == {"rig": "crash", "recovered": "true"}
    kept = {m.json()["seq"] for m in reader.read_messages(report.output)}
    old = {seq for seq, t in written if t < kill_ns - 1_000_000_000}
    assert old and old <= kept, f"lost {len(old - kept)} messages older than 1 s"
    lost_ages = [(kill_ns - t) / 1e9 for seq, t in written if seq not in kept]
    print(f"written {len(written)}, kept {len(kept)}, lost {len(lost_ages)}, "
          f"oldest lost {max(lost_ages, default=0):.3f} s before the kill")


def test_unwritable_output_is_a_recorder_error(tmp_path):
    src = tmp_path / "ep.mcap"
    write_recording(src, small_episode(seconds=0.1))
    with pytest.raises(RecorderError, match="cannot create"):
        recover(src, tmp_path / "no" / "such" / "dir" / "out.mcap")


def test_damaged_chunk_stops_the_salvage_there(tmp_path):
    from mcap.reader import make_reader

    from teleop_aog.recorder.writer import WriterConfig

    src = tmp_path / "ep.mcap"
    msgs = small_episode(seconds=3.0)
    write_recording(src, msgs, config=WriterConfig(chunk_size=8 * 1024, flush_interval_s=0))
    with open(src, "rb") as f:
        chunks = make_reader(f).get_summary().chunk_indexes
    data = bytearray(src.read_bytes())
    second = chunks[1]
    mid = second.chunk_start_offset + second.chunk_length // 2
    data[mid:mid + 32] = bytes(32)
    src.write_bytes(bytes(data))
    report = recover(src)
    assert not report.complete and report.problem.startswith("damaged")
    got = list(reader.read_messages(report.output))
    assert 0 < len(got) < len(msgs)
    assert [m.data for m in got] == [p for _, p, _ in msgs[: len(got)]]
