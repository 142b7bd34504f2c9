"""EpisodeWriter and the reader on real files: round trip, invalid payloads, drops, metadata."""

import json
import time

import pytest
from helpers_mcap import RIG, T0_NS, encode, input_payload, pose_payload, scene_payload, small_episode, write_recording
from mcap.reader import make_reader

from teleop_aog.recorder import reader
from teleop_aog.recorder.errors import RecorderError
from teleop_aog.recorder.recover import recover
from teleop_aog.recorder.writer import EpisodeWriter, WriterConfig


def _summary(path):
    with open(path, "rb") as f:
        return make_reader(f).get_summary()


def test_round_trip_keeps_bytes_times_and_counts(tmp_path):
    path = tmp_path / "ep.mcap"
    msgs = small_episode(seconds=1.0)
    stats = write_recording(path, msgs, metadata={"rig": RIG, "subject": "s01"})
    got = list(reader.read_messages(path))
    assert [(m.topic, m.data, m.log_time_ns) for m in got] == [(k, p, t) for k, p, t in msgs]
    assert stats.messages == len(msgs) and stats.total_invalid == 0 and stats.total_drops == 0
    assert stats.first_log_time_ns == msgs[0][2] and stats.last_log_time_ns == msgs[-1][2]
    for m in got:  # publish time = the message's own timestamp
        ts = json.loads(m.data)["timestamp"]
        assert m.publish_time_ns == ts["sec"] * 1_000_000_000 + ts["nsec"]
    head = [m for m in got if m.topic == f"teleop/{RIG}/head/pose"]
    assert [m.sequence for m in head] == list(range(len(head)))
    assert {m.schema_name for m in head} == {"foxglove.PoseInFrame"}
    assert got[0].json()["scene"] == "F"


def test_schemas_and_channels_registered_once(tmp_path):
    path = tmp_path / "ep.mcap"
    write_recording(path, small_episode(seconds=0.5))
    summary = _summary(path)
    names = sorted(s.name for s in summary.schemas.values())
    assert names == ["foxglove.FrameTransform", "foxglove.PoseInFrame", "teleop.ControllerInput",
                     "teleop.Event", "teleop.SceneInfo"]
    assert all(s.encoding == "jsonschema" for s in summary.schemas.values())
    topics = [c.topic for c in summary.channels.values()]
    assert len(topics) == len(set(topics)) == 8
    assert all(c.message_encoding == "json" for c in summary.channels.values())
    assert summary.chunk_indexes and all(c.compression == "zstd" for c in summary.chunk_indexes)


def test_session_metadata_merges_caller_fields_and_scene(tmp_path):
    path = tmp_path / "ep.mcap"
    write_recording(path, small_episode(seconds=0.2, episode=4, scene="C"), metadata={"rig": RIG, "operator": "kim"})
    meta = reader.read_metadata(path)["teleop.session"]
    assert meta["rig"] == RIG and meta["operator"] == "kim"
    assert meta["scene"] == "C" and meta["episode"] == "4" and meta["subject"] == "s01"
    assert meta["tool_version"] and int(meta["start_time_ns"]) > 0


def test_session_rig_falls_back_to_the_keys(tmp_path):
    path = tmp_path / "ep.mcap"
    write_recording(path, [("teleop/benchrig/head/pose", pose_payload(0, T0_NS), T0_NS)], metadata={})
    assert reader.read_metadata(path)["teleop.session"]["rig"] == "benchrig"


def test_explicit_publish_time_wins(tmp_path):
    path = tmp_path / "ep.mcap"
    with EpisodeWriter(path, metadata={}, config=WriterConfig(flush_interval_s=0)) as w:
        w.write("teleop/r/head/pose", pose_payload(0, T0_NS), T0_NS + 5, publish_time_ns=42)
        w.write("misc/blob", b"\x00\x01 not json", T0_NS + 6)
    a, b = reader.read_messages(path)
    assert a.publish_time_ns == 42
    assert b.publish_time_ns == T0_NS + 6 and b.schema_name is None and b.data == b"\x00\x01 not json"


BAD = {
    "bad json": b'{"timestamp": ',
    "nan": b'{"timestamp": {"sec": 1, "nsec": 0}, "frame_id": "vr_world", "pose": {"position": {"x": NaN, "y": 0, "z": 0}, "orientation": {"x": 0, "y": 0, "z": 0, "w": 1}}, "seq": 2}',
    "wrong type": pose_payload(2, T0_NS).replace(b'"frame_id":"vr_world"', b'"frame_id":7'),
    "missing field": encode({"timestamp": {"sec": 1, "nsec": 0}, "frame_id": "vr_world", "seq": 2}),
    "1 MB junk": b"\x8f" * 1_000_000,
}


@pytest.mark.parametrize("kind", list(BAD))
def test_invalid_payload_is_counted_and_kept_beside_intact_neighbours(tmp_path, kind):
    path = tmp_path / "ep.mcap"
    key = "teleop/r/left/pose"
    msgs = [(key, pose_payload(0, T0_NS), T0_NS), (key, pose_payload(1, T0_NS + 10), T0_NS + 10),
            (key, BAD[kind], T0_NS + 20), (key, pose_payload(3, T0_NS + 30), T0_NS + 30)]
    stats = write_recording(path, msgs)
    assert stats.invalid == {key: 1} and key in stats.invalid_reasons
    got = list(reader.read_messages(path))
    assert [(m.topic, m.data) for m in got] == [
        (key, msgs[0][1]), (key, msgs[1][1]), (f"_invalid/{key}", BAD[kind]), (key, msgs[3][1])]
    assert got[2].schema_name is None
    if kind in ("wrong type", "missing field"):  # still JSON, only not the schema
        assert got[2].json()["seq"] == 2
    else:
        with pytest.raises(RecorderError, match=f"_invalid/{key} at {T0_NS + 20} ns: not JSON"):
            got[2].json()
    # the invalid message was received, so it is not a drop, whether or not it carried seq 2
    expected_drops = 0 if kind in ("nan", "wrong type", "missing field") else 1
    assert stats.total_drops == expected_drops
    fi = reader.info(path)
    assert fi.invalid == {key: 1} and fi.drops == expected_drops


def test_seq_gaps_are_drops_and_a_reset_is_a_restart(tmp_path):
    path = tmp_path / "ep.mcap"
    key = "teleop/r/right/input"
    seqs = [0, 1, 2, 5, 6, 10, 0, 1, 2]  # 2 + 3 lost, then the publisher restarted
    msgs = [(key, input_payload(s, T0_NS + i), T0_NS + i) for i, s in enumerate(seqs)]
    stats = write_recording(path, msgs)
    assert stats.drops == {key: 5} and stats.restarts == {key: 1}
    (topic,) = reader.info(path).topics
    assert (topic.drops, topic.restarts, topic.count) == (5, 1, len(seqs))


def test_gap_records_name_each_gap_and_survive_recover_and_info(tmp_path):
    """A live recorder's writer (gap_records) writes each seq gap down as a teleop.Gap before the
    sample after it; writers sharing a StreamMemory see a gap across their two files."""
    from teleop_aog.recorder.writer import GAPS_KEY, StreamMemory

    key = "teleop/r/head/pose"
    config = WriterConfig(flush_interval_s=0, gap_records=True)
    memory = StreamMemory()
    first, second = tmp_path / "a.mcap", tmp_path / "b.mcap"
    with EpisodeWriter(first, metadata={}, config=config, memory=memory) as w:
        for seq in (0, 1, 2, 7, 8):  # seq 3-6 never arrived
            w.write(key, pose_payload(seq, T0_NS + seq * 10**7), T0_NS + seq * 10**7 + 5)
    with EpisodeWriter(second, metadata={}, config=config, memory=memory) as w:
        for seq in (20, 21):  # 9-19 lost across the file boundary
            w.write(key, pose_payload(seq, T0_NS + seq * 10**7), T0_NS + seq * 10**7 + 5)
    gaps = [m for m in reader.read_messages(first) if m.topic == GAPS_KEY]
    assert [m.decode().first_seq for m in gaps] == [3]
    gap = gaps[0].decode()
    assert (gap.last_seq, gap.count, gap.start.ns, gap.end.ns) == (6, 4, T0_NS + 2 * 10**7, T0_NS + 7 * 10**7)
    topics = [m.topic for m in reader.read_messages(first)]
    assert topics.index(GAPS_KEY) == 3  # before the sample after the gap
    fi = reader.info(second)
    assert fi.gaps == [{"stream": key, "first_seq": 9, "last_seq": 19, "count": 11,
                        "start_ns": T0_NS + 8 * 10**7, "end_ns": T0_NS + 20 * 10**7}]
    assert "gap: 11 samples of teleop/r/head/pose lost (seq 9-19, 0.12 s)" in reader.format_info(fi)
    salvaged = recover(first, tmp_path / "a.recovered.mcap").output
    assert [m.decode() for m in reader.read_messages(salvaged) if m.topic == GAPS_KEY] == [gap]
    plain = write_recording(tmp_path / "plain.mcap", [(key, pose_payload(s, T0_NS + s), T0_NS + s) for s in (0, 5)])
    assert plain.drops == {key: 4} and not plain.gaps  # files written offline keep their data's gaps as they are


def test_a_repeated_or_earlier_seq_is_no_gap_record(tmp_path):
    """A sample sent again with its seq (a looped stream's one scene message) or a publisher
    that restarted is counted as a restart, never written down as a gap (a negative one was)."""
    from teleop_aog.recorder.writer import GAPS_KEY

    key = "teleop/r/head/pose"
    path = tmp_path / "ep.mcap"
    with EpisodeWriter(path, metadata={}, config=WriterConfig(flush_interval_s=0, gap_records=True)) as w:
        for i, seq in enumerate((0, 1, 1, 2, 0, 1)):
            w.write(key, pose_payload(seq, T0_NS + i * 10**7), T0_NS + i * 10**7)
    assert w.stats.gaps == [] and w.stats.restarts == {key: 2} and w.stats.invalid == {}
    assert not any(m.topic in (GAPS_KEY, f"_invalid/{GAPS_KEY}") for m in reader.read_messages(path))


def _live_scene(seq: int, t_ns: int, start_ns: int, first_seq: dict[str, int], episode: int = 0) -> bytes:
    """A live rig's SceneInfo: with ``episode_start`` (the episode's start, each stream's first seq)."""
    scene = json.loads(scene_payload(seq, t_ns, episode=episode, rig="r"))
    scene["episode_start"] = {"timestamp": {"sec": start_ns // 10**9, "nsec": start_ns % 10**9}, "first_seq": first_seq}
    return encode(scene)


def test_a_recorder_that_joins_mid_episode_writes_down_what_it_lacks_from_the_episode_start(tmp_path):
    """The live writer sets each stream's first sample against the episode start a SceneInfo
    announces: a stream first seen at a later seq gets a leading teleop.Gap from the episode's
    first seq on (before its first sample when the SceneInfo came first, else with the
    SceneInfo); a stream first seen at its first seq, and later episodes, get none."""
    from teleop_aog.recorder.writer import GAPS_KEY

    head, left, right, scene = (f"teleop/r/{k}" for k in ("head/pose", "left/pose", "right/input", "scene"))
    first_seq = {head: 10, left: 0, right: 5, scene: 3, "teleop/r/events": 7}
    start_ns, ms = T0_NS, 10**6
    path = tmp_path / "late.mcap"
    with EpisodeWriter(path, metadata={}, config=WriterConfig(flush_interval_s=0, gap_records=True)) as w:
        w.write(left, pose_payload(30, T0_NS + 300 * ms), T0_NS + 301 * ms)  # before any SceneInfo: judged later
        w.write(scene, _live_scene(5, T0_NS + 310 * ms, start_ns, first_seq), T0_NS + 311 * ms)
        w.write(head, pose_payload(50, T0_NS + 320 * ms), T0_NS + 321 * ms)
        w.write(right, input_payload(5, T0_NS + 330 * ms, hand="right"), T0_NS + 331 * ms)  # from its first: complete
        w.write(head, pose_payload(51, T0_NS + 340 * ms), T0_NS + 341 * ms)
        later = {head: 900, left: 900, right: 900, scene: 40, "teleop/r/events": 20}
        w.write(scene, _live_scene(6, T0_NS + 350 * ms, T0_NS + 345 * ms, later, episode=1), T0_NS + 351 * ms)
    gaps = {g.stream: (g.first_seq, g.last_seq, g.count, g.start.ns, g.end.ns) for g in w.stats.gaps}
    assert gaps == {left: (0, 29, 30, start_ns, T0_NS + 300 * ms), scene: (3, 4, 2, start_ns, T0_NS + 310 * ms),
                    head: (10, 49, 40, start_ns, T0_NS + 320 * ms)}
    assert w.stats.drops == {left: 30, scene: 2, head: 40}
    topics = [m.topic for m in reader.read_messages(path)]
    assert topics == [left, GAPS_KEY, GAPS_KEY, scene, GAPS_KEY, head, right, head, scene]
    fi = reader.info(path)
    assert sorted((g["stream"], g["first_seq"], g["count"]) for g in fi.gaps) == [(head, 10, 40), (left, 0, 30), (scene, 3, 2)]
    assert "gap: 40 samples of teleop/r/head/pose lost (seq 10-49" in reader.format_info(fi)
    older = tmp_path / "older.mcap"  # a SceneInfo without episode_start (older rigs and files): nothing to set against
    with EpisodeWriter(older, metadata={}, config=WriterConfig(flush_interval_s=0, gap_records=True)) as w:
        w.write(scene, scene_payload(5, T0_NS, rig="r"), T0_NS)
        w.write(head, pose_payload(50, T0_NS), T0_NS)
    assert w.stats.gaps == [] and w.stats.drops == {}


def test_a_restarted_publishers_stream_is_set_against_its_new_episode_start(tmp_path):
    """A publisher that restarted (seq back to a low value) mid-way: its streams are judged
    anew against the next SceneInfo's episode start, not the old publisher's."""
    head, scene = "teleop/r/head/pose", "teleop/r/scene"
    path = tmp_path / "restart.mcap"
    with EpisodeWriter(path, metadata={}, config=WriterConfig(flush_interval_s=0, gap_records=True)) as w:
        w.write(scene, _live_scene(0, T0_NS, T0_NS, {head: 0, scene: 0}), T0_NS)
        for seq in range(3):
            w.write(head, pose_payload(seq, T0_NS + seq), T0_NS + seq)
        w.write(head, pose_payload(2, T0_NS + 10), T0_NS + 10)  # a new publisher, first seen at seq 2
        w.write(scene, _live_scene(1, T0_NS + 20, T0_NS + 5, {head: 0, scene: 0}), T0_NS + 20)
    assert [(g.stream, g.first_seq, g.last_seq) for g in w.stats.gaps] == [(head, 0, 1)]
    assert w.stats.restarts == {head: 1}


def test_unknown_keys_are_recorded_schemaless_and_reported(tmp_path):
    path = tmp_path / "ep.mcap"
    stats = write_recording(path, [("robot/status", b'{"ok": true, "seq": 0}', T0_NS),
                                   ("robot/status", b'{"ok": true, "seq": 3}', T0_NS + 1)])
    assert stats.unknown == {"robot/status": 2} and stats.drops == {"robot/status": 2}
    fi = reader.info(path)
    assert fi.unknown == ["robot/status"] and fi.topics[0].schema_name is None


def test_time_bound_flush_puts_chunks_on_disk_while_open(tmp_path):
    path = tmp_path / "ep.mcap"
    w = EpisodeWriter(path, metadata={}, config=WriterConfig(flush_interval_s=0.5))
    start = time.monotonic()
    assert not w.flush_if_due(start + 1.0)  # nothing to flush yet
    w.write("teleop/r/head/pose", pose_payload(0, T0_NS), T0_NS)
    size0 = path.stat().st_size
    assert not w.flush_if_due(start) and path.stat().st_size == size0  # not due yet
    assert w.flush_if_due(start + 1.0)
    assert path.stat().st_size > size0 and w.stats.flushes == 1
    salvaged = recover(path, tmp_path / "salvaged.mcap")  # the open file, as a crash would leave it
    assert salvaged.messages == 1
    assert [m.data for m in reader.read_messages(tmp_path / "salvaged.mcap")] == [pose_payload(0, T0_NS)]
    assert not w.flush_if_due(start + 2.0)  # flushed already: nothing new
    stats = w.close()
    assert w.close() is stats
    assert len(list(reader.read_messages(path))) == 1
    with pytest.raises(RecorderError, match="write after close"):
        w.write("teleop/r/head/pose", pose_payload(1, T0_NS), T0_NS)


def test_unwritable_path_is_a_recorder_error(tmp_path):
    (tmp_path / "file").write_text("x")
    with pytest.raises(RecorderError, match="cannot create"):
        EpisodeWriter(tmp_path / "file" / "ep.mcap", metadata={})


@pytest.mark.parametrize(
    ("content", "problem"),
    [(b"", "empty file"), (b"hello world, not mcap", "not an MCAP file"), (None, "truncated")],
)
def test_reader_rejects_bad_files_naming_them(tmp_path, content, problem):
    path = tmp_path / "bad.mcap"
    if content is None:
        write_recording(tmp_path / "good.mcap", small_episode(seconds=0.2))
        content = (tmp_path / "good.mcap").read_bytes()[:-100]
    path.write_bytes(content)
    for call in (reader.read_messages, reader.read_metadata, reader.info):
        with pytest.raises(RecorderError, match=problem) as err:
            call(path)
        assert str(err.value).startswith(f"{path}: ")
    with pytest.raises(RecorderError, match="no such file"):
        reader.read_messages(tmp_path / "missing.mcap")


def test_corrupt_chunk_is_a_recorder_error(tmp_path):
    path = tmp_path / "ep.mcap"
    write_recording(path, small_episode(seconds=0.5))
    data = bytearray(path.read_bytes())
    chunk = _summary(path).chunk_indexes[0]
    mid = chunk.chunk_start_offset + chunk.chunk_length // 2
    data[mid:mid + 64] = b"\x00" * 64
    path.write_bytes(bytes(data))
    with pytest.raises(RecorderError, match="corrupt MCAP data"):
        list(reader.read_messages(path))


def test_first_invalid_reason_per_key_is_kept(tmp_path):
    key = "teleop/r/head/pose"
    bad_type = pose_payload(0, T0_NS).replace(b'"frame_id":"vr_world"', b'"frame_id":7')
    stats = write_recording(tmp_path / "ep.mcap", [(key, bad_type, T0_NS), (key, b"{}", T0_NS + 1)])
    assert stats.invalid == {key: 2}
    assert stats.invalid_reasons[key] == "frame_id: 7 is not of type 'string'"
