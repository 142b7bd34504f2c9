"""teleop stream -> teleop record over real zenoh on loopback, into real MCAP files.

Two subprocesses for the end-to-end path; the engines in-process (two sessions, one port) where
a test needs to see inside (options, split modes, episode bookkeeping).
"""

import io
import json
import re
import threading
import time
from types import SimpleNamespace

import pytest
from conftest import wait_until
import msgspec
from helpers_mcap import T0_NS, as_streamed, event_payload, pose_payload, scene_payload, small_episode, write_recording
from msgspec import UNSET

from teleop_aog.recorder.errors import RecorderError
from teleop_aog.recorder.messages import EpisodeStart
from teleop_aog.recorder.reader import find_recordings, info, read_messages
from teleop_aog.recorder.record import RECORDER_EVENTS_KEY, BackgroundRecorder, Controls, Recorder, RecordOptions, SplitPolicy
from teleop_aog.recorder.session import ZenohOptions, loopback_endpoint
from teleop_aog.recorder.status import LogControls, format_summary
from teleop_aog.recorder.stream import EpisodeStarts, StreamOptions, stream, with_episode_start
from teleop_aog.recorder.writer import WriterConfig
from teleop_aog.utils.ports import free_port

TIMEOUT = 60


def _by_topic(messages):
    out = {}
    for m in messages:
        out.setdefault(m.topic, []).append(m)
    return out


def _episodes(n, seconds=0.5, gap_ns=200_000_000):
    """n consecutive small episodes (numbers 0..n-1), each stream's seq continuous across them."""
    msgs, t0 = [], T0_NS
    for ep in range(n):
        part = small_episode(seconds, t0_ns=t0, episode=ep)
        msgs += part
        t0 = part[-1][2] + gap_ns
    return _renumber_streams(msgs)


def _renumber_streams(msgs):
    """Make every stream's seq continuous across concatenated episodes (no false drops)."""
    counters, out = {}, []
    for key, payload, t in msgs:
        obj = json.loads(payload)
        obj["seq"] = counters.get(key, 0)
        counters[key] = obj["seq"] + 1
        out.append((key, json.dumps(obj, separators=(",", ":")).encode(), t))
    return out


def _feed(rec: Recorder, samples) -> None:
    """Hand ``(key, payload, arrival_ns)`` samples to a Recorder as zenoh's callback would."""
    for key, payload, arrival_ns in samples:
        rec.write(key, payload, arrival_ns)


class InProcess(BackgroundRecorder):
    """The record engine in a thread on a free loopback port; counts what reached the writer."""

    def __init__(self, options_kw, endpoint=None, controls=None):
        self.endpoint = endpoint or loopback_endpoint(free_port())
        super().__init__(RecordOptions(zenoh=ZenohOptions(listen=(self.endpoint,)), **options_kw), controls=controls,
                         on_written=self._on_written)
        self.written = 0
        self._cond = threading.Condition()

    def _on_written(self, _sample, _ns):
        with self._cond:
            self.written += 1
            self._cond.notify_all()

    def wait_written(self, n, timeout=TIMEOUT):
        with self._cond:
            assert self._cond.wait_for(lambda: self.written >= n, timeout), f"only {self.written} of {n} arrived"

    def finish(self, timeout=TIMEOUT, *, wait=False):
        return super().finish(timeout, wait=wait)

    def stream(self, paths, **kw):
        return stream(StreamOptions(paths=tuple(paths), zenoh=ZenohOptions(connect=(self.endpoint,)),
                                    match_timeout_s=20, **kw))


def test_stream_to_record_in_two_processes_keeps_every_payload_and_its_order(tmp_path, zenoh_endpoint, teleop):
    src = tmp_path / "src.mcap"
    msgs = small_episode(2.0)
    write_recording(src, msgs)
    out = tmp_path / "session"
    rec = teleop.popen("record", "--out", str(out), "--listen", zenoh_endpoint, "--episodes", "1")
    try:
        started_ns = time.time_ns()
        st = teleop("stream", str(src), "--connect", zenoh_endpoint, "--rate", "2", "--wait", "30", timeout=TIMEOUT)
        assert st.returncode == 0, st.stderr
        assert f"sent {len(msgs)} messages on 8 topics" in st.stdout
        # No barrier check here: with --episodes 1 the recorder may finish on the episode_end
        # event before the stream's end-of-data query reaches it (the barrier is tested with a
        # recorder that stays up: test_stream_options_topics_offset_rate_dir).
        assert "(1 full pass)" in st.stdout
        assert "teleop/rig0/head/pose" in st.stdout
        stdout, stderr = rec.communicate(timeout=TIMEOUT)
    finally:
        rec.kill()
    assert rec.returncode == 0, stderr
    assert "stopped: 1 episode(s) recorded" in stdout and "drops 0, invalid 0, unknown keys 0" in stdout
    files = sorted(out.glob("*.mcap"))
    assert [f.name for f in files] == ["F_000.mcap"]  # scene from SceneInfo, episode from the event

    original = _by_topic(read_messages(src))
    recorded = _by_topic(read_messages(files[0]))
    assert recorded.keys() == original.keys()
    for topic, sent in original.items():
        got = recorded[topic]
        # same bytes, same order (the SceneInfo of this offline file gets an episode_start)
        assert [as_streamed(topic, m.data) for m in got] == [as_streamed(topic, m.data) for m in sent], topic
        assert [m.publish_time_ns for m in got] == [m.publish_time_ns for m in sent], topic
        in_order = sorted(got, key=lambda m: m.sequence)
        logs = [m.log_time_ns for m in in_order]
        assert logs == sorted(logs) and started_ns <= logs[0] <= logs[-1] <= time.time_ns()
    # log time is arrival: at --rate 2 the 2 s recording took about 1 s to arrive
    everything = sorted(m.log_time_ns for ms in recorded.values() for m in ms)
    assert 0.8 < (everything[-1] - everything[0]) / 1e9 < 3.0
    assert info(files[0]).metadata["teleop.session"]["scene"] == "F"


def test_stream_waits_for_a_subscriber_and_gives_up_clearly(tmp_path, teleop):
    src = tmp_path / "src.mcap"
    write_recording(src, small_episode(0.2))
    endpoint = loopback_endpoint(free_port())
    res = teleop("stream", str(src), "--connect", endpoint, "--wait", "0.5", timeout=TIMEOUT)
    assert res.returncode == 2
    assert res.stderr.strip().splitlines()[-1] == (
        "teleop stream: teleop/rig0/scene: no subscriber matched within 0.5 s "
        "(is `teleop record` running, and are --connect/--listen right?)")


def test_stream_started_before_the_recorder_waits_for_it(tmp_path, teleop):
    src = tmp_path / "src.mcap"
    msgs = small_episode(0.3)
    write_recording(src, msgs)
    endpoint = loopback_endpoint(free_port())
    st = teleop.popen("stream", str(src), "--connect", endpoint, "--rate", "0", "--wait", "30")
    try:
        # the stream is up and retrying its connection before anything listens
        assert st.stderr.readline().startswith("waiting for a subscriber")
        rec = InProcess({"out_dir": tmp_path / "out", "episodes": 1}, endpoint=endpoint)
        with rec:
            rec.wait_written(len(msgs))
            result = rec.finish(wait=True)
        assert st.wait(TIMEOUT) == 0
    finally:
        st.kill()
    assert result.messages == len(msgs)


def test_stream_options_topics_offset_rate_dir(tmp_path):
    folder = tmp_path / "two"
    first, second = small_episode(1.0, episode=0), small_episode(1.0, episode=1, t0_ns=T0_NS + 10**10)
    write_recording(folder / "F_000.mcap", first)
    write_recording(folder / "F_001.mcap", second)
    (folder / "notes.txt").write_text("not a recording")
    assert [p.name for p in find_recordings(folder)] == ["F_000.mcap", "F_001.mcap"]

    offset_ns = 500_000_000
    def expected(msgs):
        t0 = msgs[0][2]
        return [(k, p) for k, p, t in msgs if t - t0 >= offset_ns and ("head/pose" in k or "input" in k)]
    want = expected(first) + expected(second)

    with InProcess({"out_dir": tmp_path / "out", "split": SplitPolicy("none")}) as rec:
        started = time.monotonic()
        result = rec.stream(find_recordings(folder), rate=0, topics=r"head/pose|input$", start_offset_s=0.5)
        assert time.monotonic() - started < 5  # rate 0: no pacing (1 s of data twice)
        rec.wait_written(len(want))
        done = rec.finish()
    assert result.total == len(want) and result.passes == 1 and not result.interrupted and result.synced == 1
    assert set(result.sent) == {"teleop/rig0/head/pose", "teleop/rig0/left/input", "teleop/rig0/right/input"}
    (only,) = done.files
    got = [(m.topic, m.data) for m in sorted(read_messages(only.path), key=lambda m: m.log_time_ns)]
    assert sorted(got) == sorted(want)


def test_stream_loop_until_stopped_and_pacing(tmp_path):
    src = tmp_path / "src.mcap"
    msgs = [m for m in small_episode(0.5) if "head/pose" in m[0]]
    write_recording(src, msgs)
    stop = threading.Event()
    with InProcess({"out_dir": tmp_path / "out", "split": SplitPolicy("none")}) as rec:
        box = {}
        thread = threading.Thread(target=lambda: box.update(r=stream(
            StreamOptions(paths=(src,), loop=True, rate=4.0, match_timeout_s=20,
                          zenoh=ZenohOptions(connect=(rec.endpoint,))), stop=stop)))
        started = time.monotonic()
        thread.start()
        rec.wait_written(2 * len(msgs) + 1)  # into the third pass
        stop.set()
        thread.join(TIMEOUT)
        result = box["r"]
        rec.wait_written(result.total)
        done = rec.finish()
    elapsed = time.monotonic() - started
    assert result.interrupted and result.passes >= 2
    assert elapsed >= 2 * (msgs[-1][2] - msgs[0][2]) / 1e9 / 4.0  # paced at 4x, not flat out
    assert done.counts == result.sent
    # each pass restarts seq: the writer calls it a publisher restart, not a drop
    assert done.drops == {} and done.files[0].restarts["teleop/rig0/head/pose"] == result.passes


def test_bad_stream_input_is_exit_2(tmp_path, teleop):
    empty_dir = tmp_path / "empty"
    empty_dir.mkdir()
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(b"hello")
    src = tmp_path / "src.mcap"
    write_recording(src, small_episode(0.1))
    slash = tmp_path / "ros-style.mcap"
    write_recording(slash, [("/tf", b"{}", T0_NS)])
    cases = [
        ([str(empty_dir)], f"{empty_dir}: no .mcap files in this directory"),
        ([str(junk)], f"{junk}: not an MCAP file (bad magic)"),
        ([str(src), "--topics", "("], "--topics '(': not a regular expression"),
        ([str(src), "--topics", "nothing-matches"], "no messages to stream matching --topics 'nothing-matches'"),
        ([str(src), "--rate", "-1"], "--rate -1.0: must be >= 0"),
        ([str(src), "--rate", "nan"], "--rate nan: must be >= 0"),
        ([str(slash)], "/tf: not a zenoh key expression (Invalid Key Expr `/tf`: empty chunks are forbidden"),
    ]
    for args, message in cases:
        res = teleop.main("stream", *args, "--quiet")
        assert res.returncode == 2, (args, res.stderr)
        assert message in res.stderr and len(res.stderr.strip().splitlines()) == 1, res.stderr


def test_seq_gap_is_reported_as_drops(tmp_path):
    msgs = small_episode(1.0)
    head = "teleop/rig0/head/pose"
    gapped = [m for m in msgs if not (m[0] == head and 10 <= json.loads(m[1])["seq"] < 15)]
    src = tmp_path / "gap.mcap"
    write_recording(src, gapped)
    with InProcess({"out_dir": tmp_path / "out"}) as rec:
        rec.stream([src], rate=0)
        rec.wait_written(len(gapped))
        done = rec.finish()
    assert done.drops == {head: 5}
    assert "drops 5, invalid 0" in format_summary(done)
    assert info(done.files[0].path).drops == 5


def test_split_by_episode_keeps_everything(tmp_path):
    msgs = _episodes(3)
    rig = "teleop/rig0"
    pre = [(f"{rig}/head/pose", pose_payload(1000 + i, T0_NS - 10**8 + i), T0_NS - 10**8 + i) for i in range(3)]
    src = tmp_path / "three.mcap"
    write_recording(src, _renumber_streams(pre + msgs))
    with InProcess({"out_dir": tmp_path / "out"}) as rec:
        rec.stream([src], rate=0)
        rec.wait_written(len(msgs) + 3)
        done = rec.finish()
    assert [s.path.name for s in done.files] == ["F_000.mcap", "F_001.mcap", "F_002.mcap"]
    assert done.episodes_done == 3 and done.messages == len(msgs) + 3 and done.drops == {}
    for ep, stats in enumerate(done.files):
        events = [m.json() for m in read_messages(stats.path) if m.topic == f"{rig}/events"]
        kinds = [(e["kind"], e["episode"]) for e in events if e["kind"].startswith("episode")]
        assert kinds == [("episode_start", ep), ("episode_end", ep)]
    # the three poses before the first episode_start went with episode 0
    first = [m for m in read_messages(done.files[0].path) if m.topic == f"{rig}/head/pose"]
    assert len(first) == 45 + 3


@pytest.mark.parametrize("split", ["none", "duration:0.3", "size:0.01"])
def test_other_split_modes_lose_nothing(tmp_path, split):
    msgs = _episodes(2, seconds=0.6)
    src = tmp_path / "two.mcap"
    write_recording(src, msgs)
    with InProcess({"out_dir": tmp_path / "out", "split": SplitPolicy.parse(split),
                    "writer": WriterConfig(chunk_size=4096, flush_interval_s=0.5)}) as rec:
        rec.stream([src], rate=2.0 if split.startswith("duration") else 0)
        rec.wait_written(len(msgs))
        done = rec.finish()
    assert done.messages == len(msgs) and done.drops == {}
    total = sum(1 for s in done.files for _ in read_messages(s.path))
    assert total == len(msgs)
    if split == "none":
        assert [s.path.name for s in done.files] == ["F_000.mcap"]
    else:
        assert len(done.files) >= 2, [s.path.name for s in done.files]
        names = [s.path.name for s in done.files]
        assert len(set(names)) == len(names) and names[0] == "F_000.mcap"


def test_split_policy_parse():
    assert SplitPolicy.parse("episode") == SplitPolicy("episode")
    assert SplitPolicy.parse("size:2.5") == SplitPolicy("size", 2.5e6)
    assert SplitPolicy.parse("duration:30") == SplitPolicy("duration", 30.0)
    for bad in ("sizes:1", "size:", "size:-1", "duration:abc", "episode:3", ""):
        with pytest.raises(RecorderError, match="--split .*expected none, episode, size:MB or duration:S"):
            SplitPolicy.parse(bad)


def test_manual_episodes_and_restart_without_zenoh(tmp_path):
    """The Recorder's episode logic on its own: hand-made episodes on the recorder's key."""
    rec = Recorder(RecordOptions(out_dir=tmp_path))
    now = time.time_ns()
    pose = "teleop/rig0/head/pose"
    _feed(rec, [("teleop/rig0/scene", scene_payload(0, now, scene="C"), now)])
    _feed(rec, [(pose, pose_payload(i, now + i), now + i) for i in range(5)])
    rec.toggle_episode()  # start 0 by hand: the pre-roll file becomes episode 0's
    _feed(rec, [(pose, pose_payload(5, now + 5), now + 5)])
    assert rec.restart_episode()  # discard and start again
    _feed(rec, [(pose, pose_payload(6, now + 6), now + 6)])
    rec.toggle_episode()  # end 0
    assert not rec.restart_episode()  # nothing in progress: the finished episode is kept
    rec.toggle_episode()  # start 1: a new file
    rec.toggle_episode()
    done = rec.close()
    assert [s.path.name for s in done.files] == ["C_000.mcap", "C_001.mcap"]
    assert [p.name for p in done.discarded] == ["C_000.mcap"] and done.episodes_done == 2
    first = list(read_messages(done.files[0].path))
    assert [m.json()["seq"] for m in first if m.topic == pose] == [6]
    own = [m.json() for m in first if m.topic == RECORDER_EVENTS_KEY]
    assert [(e["kind"], e["episode"], e["data"]["source"]) for e in own] == [
        ("episode_start", 0, "recorder"), ("episode_end", 0, "recorder")]
    assert {m.schema_name for m in first if m.topic == RECORDER_EVENTS_KEY} == {"teleop.Event"}


def test_restart_only_discards_a_file_that_holds_just_the_episode(tmp_path):
    rec = Recorder(RecordOptions(out_dir=tmp_path, split=SplitPolicy("none")))
    now = time.time_ns()
    _feed(rec, [("teleop/rig0/head/pose", pose_payload(0, now), now)])
    rec.toggle_episode()
    assert not rec.can_restart and not rec.restart_episode()
    done = rec.close()
    assert done.discarded == [] and done.messages == 2


def test_record_option_errors(tmp_path, teleop):
    not_dir = tmp_path / "file"
    not_dir.write_text("x")
    cases = [
        (["--out", str(not_dir)], f"{not_dir}: exists and is not a directory (--out)"),
        (["--split", "bytes:3"], "--split bytes:3: expected none, episode, size:MB or duration:S"),
        (["--duration", "0"], "--duration 0: must be > 0 seconds"),
        (["--episodes", "0"], "--episodes 0: must be >= 1"),
        (["--keys", "teleop/**/a**b"], "--keys teleop/**/a**b: not a valid key expression"),
    ]
    for args, message in cases:
        argv = ["record", "--quiet", "--listen", loopback_endpoint(free_port())]
        argv += args if args[0] == "--out" else ["--out", str(tmp_path / "o"), *args]
        res = teleop.main(*argv)
        assert res.returncode == 2, (args, res.stderr)
        assert message in res.stderr and len(res.stderr.strip().splitlines()) == 1, res.stderr


def test_record_duration_stops_by_itself_and_default_out_dir(tmp_path, teleop):
    res = teleop("record", "--duration", "0.3", "--listen", loopback_endpoint(free_port()), timeout=TIMEOUT, cwd=tmp_path)
    assert res.returncode == 0, res.stderr
    assert "stopped: --duration 0.3 s reached" in res.stdout
    assert "recorded 0 messages in 0 file(s)" in res.stdout
    (session,) = (tmp_path / "sessions").iterdir()
    assert len(session.name) == len("20260101-120000") and session.name[8] == "-"


def test_repeated_episode_numbers_get_distinct_names(tmp_path):
    """A rig that restarts its numbering (or a looped stream): F_000, F_000-2, F_000-3."""
    rec = Recorder(RecordOptions(out_dir=tmp_path))
    for n in range(3):
        for key, payload, t in small_episode(0.1, t0_ns=T0_NS + n * 10**9):
            _feed(rec, [(key, payload, t)])
    done = rec.close()
    assert [s.path.name for s in done.files] == ["F_000.mcap", "F_000-2.mcap", "F_000-3.mcap"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["F_000-2.mcap", "F_000-3.mcap", "F_000.mcap"]


def test_pytest_plugin_fixture_stream_into_own_subscriber(tmp_path, zenoh_session, fixture_stream):
    """The plugin's documented use: a user's own subscriber on ``zenoh_session``."""
    src = tmp_path / "demo.mcap"
    write_recording(src, small_episode(0.5))
    poses = []
    sub = zenoh_session.declare_subscriber(
        "teleop/*/right/pose", lambda s: poses.append(json.loads(s.payload.to_bytes())))
    handle = fixture_stream(src, rate=0, topics="right/pose")
    result = handle.wait()
    assert handle.done and handle.sent == result.sent == {"teleop/rig0/right/pose": 45}
    assert result.synced == 0  # a plain subscriber: no recorder to confirm, no wait
    try:
        wait_until(lambda: len(poses) >= 45, TIMEOUT, what="the 45 poses delivered")  # local delivery is asynchronous
    finally:
        sub.undeclare()
    assert [p["seq"] for p in poses] == list(range(45))


def test_pytest_plugin_fixture_stream_times_out_without_subscriber(tmp_path, fixture_stream):
    src = tmp_path / "demo.mcap"
    write_recording(src, small_episode(0.1))
    with pytest.raises(RecorderError, match="no subscriber matched within 0.3 s"):
        fixture_stream(src, timeout=0.3).wait()


class SlowRecorder(InProcess):
    """A recorder whose delivery thread stalls 2 ms every 50 samples: slower than the stream."""

    def _on_written(self, sample, ns):
        super()._on_written(sample, ns)
        if self.written % 50 == 0:
            time.sleep(0.002)


def test_writer_behind_holds_zenoh_back_and_loses_nothing(tmp_path):
    """A writer slower than a full-speed stream holds zenoh's delivery back; the BLOCK
    publisher slows down and every message still arrives, in order; without a terminal the
    log line reports progress."""
    src = tmp_path / "src.mcap"
    msgs = small_episode(4.0)
    write_recording(src, msgs)
    log = io.StringIO()
    controls = LogControls(stream=log, interval_s=0.05)
    with SlowRecorder({"out_dir": tmp_path / "out"}, controls=controls) as rec:
        started = time.monotonic()
        rec.stream([src], rate=0)
        streamed_s = time.monotonic() - started
        rec.wait_written(len(msgs))
        done = rec.finish()
    assert streamed_s >= 0.002 * len(msgs) / 50 * 0.8  # the publisher was held back, not buffered past
    assert done.messages == len(msgs) and done.drops == {}
    assert [as_streamed(m.topic, m.data) for m in read_messages(done.files[0].path)] == [
        as_streamed(m.topic, m.data) for m in read_messages(src)]
    lines = log.getvalue().splitlines()
    assert lines and all(re.match(r"\[record\] \d\d:\d\d\.\d  \d+ messages \(\d+/s\) on \d+ keys, ", x) for x in lines)


@pytest.mark.parametrize("scene_first", [True, False])
def test_files_are_named_after_their_own_scene(tmp_path, scene_first):
    """Scene A then scene B: B's episode file is B_001 whether its SceneInfo comes before the
    episode_start (it lands in A's file) or after it."""
    msgs = small_episode(0.2, scene="A", episode=0) + small_episode(0.2, scene="B", episode=1, t0_ns=T0_NS + 10**9)
    if not scene_first:  # the demonstrator's order: episode_start, then scene
        msgs = sorted(msgs, key=lambda m: (m[2], not m[0].endswith("/events")))
    rec = Recorder(RecordOptions(out_dir=tmp_path))
    msgs = _renumber_streams(msgs)
    _feed(rec, msgs[:3])
    assert rec.current_name == "A_000.mcap"  # what the status shows, before the file is renamed
    _feed(rec, msgs[3:])
    done = rec.close()
    assert [s.path.name for s in done.files] == ["A_000.mcap", "B_001.mcap"]


def test_keys_subset_and_unmatched_topics(tmp_path):
    """A recorder on two key expressions: only those are recorded; the stream still sends the
    rest (nobody listens) and says which keys never matched."""
    msgs = small_episode(0.5)
    src = tmp_path / "src.mcap"
    write_recording(src, msgs)
    keys = ("teleop/rig0/head/pose", "teleop/*/events")
    want = [m for m in msgs if m[0] in ("teleop/rig0/head/pose", "teleop/rig0/events")]
    with InProcess({"out_dir": tmp_path / "out", "keys": keys, "episodes": 1}) as rec:
        result = rec.stream([src], rate=0)
        recorded = rec.finish(wait=True)
    assert set(result.unmatched) == {k for k, _, _ in msgs} - {"teleop/rig0/head/pose", "teleop/rig0/events"}
    assert result.total == len(msgs)
    assert recorded.counts == {"teleop/rig0/head/pose": 45, "teleop/rig0/events": 4}
    got = [(m.topic, m.data) for m in read_messages(recorded.files[0].path)]
    assert sorted(got) == sorted((k, p) for k, p, _ in want)


def test_committed_fixture_streams_through_the_recorder_unchanged(tmp_path):
    """The demonstrator's committed recordings (real scene/event/pose content), flat out."""
    from pathlib import Path

    committed = sorted((Path(__file__).parents[2] / "fixtures" / "recordings").glob("*/*.mcap"))
    assert committed, "fixtures/recordings/*/*.mcap: no committed recordings"
    src = committed[0]
    original = list(read_messages(src))
    with InProcess({"out_dir": tmp_path / "out", "split": SplitPolicy("none")}) as rec:
        result = rec.stream([src], rate=0)
        rec.wait_written(result.total)
        done = rec.finish()
    drops_in_source = {t.topic: t.drops for t in info(src).topics if t.drops}  # the demonstrator simulates some
    assert result.total == len(original) and done.drops == drops_in_source and done.invalid == {}
    got = _by_topic(read_messages(done.files[0].path))
    scene_key = next(t for t in got if t.endswith("/scene"))
    for topic, sent in _by_topic(original).items():
        if topic != scene_key:
            assert [m.data for m in got[topic]] == [m.data for m in sent], topic
    # the file was written offline: its SceneInfo gets the episode_start a live rig's has, and is
    # otherwise the same message
    start = next(m.decode() for m in original if m.topic.endswith("/events") and m.decode().kind == "episode_start")
    first = {topic: sent[0].decode().seq for topic, sent in _by_topic(original).items()}
    scenes = [m.decode() for m in got[scene_key]]
    assert [s.episode_start for s in scenes] == [EpisodeStart(timestamp=start.timestamp, first_seq=first)] * len(scenes)
    assert [msgspec.structs.replace(s, episode_start=UNSET) for s in scenes] == [m.decode() for m in original if m.topic == scene_key]


def test_a_stream_gives_each_episodes_scene_info_its_start_and_keeps_one_that_has_it():
    """EpisodeStarts: an episode from its episode_start event on (a message logged at the
    event's time is in it, before or after it in the file), each key's first sent seq; none
    before the file's first event; a recorder's own episode marks and unsent messages do not
    count; a SceneInfo that has an episode_start keeps its bytes."""
    msgs = _episodes(2)
    own_mark = (RECORDER_EVENTS_KEY, event_payload(0, T0_NS + 10**8, "episode_start", episode=7), T0_NS + 10**8)
    lead = ("teleop/rig0/head/pose", pose_payload(0, T0_NS - 10**9), T0_NS - 10**9)  # before the first event
    again = ("teleop/rig0/scene", scene_payload(99, T0_NS + 2 * 10**8), T0_NS + 2 * 10**8)  # a second in episode 0
    rows = sorted([lead, own_mark, again] + [(k, p, t) for k, p, t in msgs], key=lambda m: m[2])
    decoded = [(k, msgspec.json.decode(p), t) for k, p, t in rows]
    messages = [SimpleNamespace(topic=k, data=p, log_time_ns=t) for k, p, t in rows]  # what read_messages yields
    def sent(m, _first_ns):  # as the stream's: no recorder topics; here also a topic filter without tf
        return not m.topic.endswith("/tf") and not m.topic.startswith("teleop/_recorder/")

    starts = EpisodeStarts.of(messages, sent)
    events = [(t, o) for k, o, t in decoded if k == "teleop/rig0/events" and o["kind"] == "episode_start"]
    assert starts.times_ns == tuple(t for t, _ in events) and len(events) == 2
    for (t, event), start, (t_next, _) in zip(events, starts.starts, events[1:] + [(2**63, None)]):
        assert start.timestamp.ns == event["timestamp"]["sec"] * 10**9 + event["timestamp"]["nsec"]
        want = {}
        for k, o, tt in decoded:
            if t <= tt < t_next and sent(SimpleNamespace(topic=k), 0):
                want.setdefault(k, o["seq"])
        assert start.first_seq == want
        assert start.first_seq["teleop/rig0/scene"] == want["teleop/rig0/scene"]  # logged at the event's time, first
    assert starts.at(T0_NS - 1) is None and starts.at(events[1][0]) is starts.starts[1]
    scene = next(p for k, p, _ in msgs if k.endswith("/scene"))
    with_start = with_episode_start(scene, starts.starts[0])
    assert msgspec.json.decode(with_start)["episode_start"]["first_seq"] == starts.starts[0].first_seq
    assert with_episode_start(with_start, starts.starts[1]) == with_start  # a live rig's own is kept
    assert with_episode_start(scene, None) == scene and with_episode_start(b"{", starts.starts[0]) == b"{"


def test_two_recorders_write_the_same_data_and_none_of_each_others_control_traffic(tmp_path):
    """Two recorders of one session, side by side: each has every sample; the one that stops
    at its own limit says so on ``teleop/_recorder/done/<id>``, which the other receives (it is
    counted) and keeps out of its files, like every other recorder control key."""
    msgs = small_episode(0.5)
    src = tmp_path / "src.mcap"
    write_recording(src, msgs)
    heard = threading.Event()

    class Hears(Controls):  # the session loop's periodic look, under the recorder's lock
        def tick(self, recorder):
            if recorder.result.control:
                heard.set()
            return ()

    with InProcess({"out_dir": tmp_path / "a"}, controls=Hears()) as first:
        second_endpoint = loopback_endpoint(free_port())
        second = BackgroundRecorder(RecordOptions(zenoh=ZenohOptions(listen=(second_endpoint,), connect=(first.endpoint,)),
                                                  out_dir=tmp_path / "b", episodes=1))
        with second:
            sent = stream(StreamOptions(paths=(src,), zenoh=ZenohOptions(connect=(first.endpoint, second_endpoint)),
                                        match_timeout_s=20, rate=0))
            second_result = second.finish(TIMEOUT, wait=True)
        assert heard.wait(TIMEOUT), "the second recorder's done word never reached the first"
        first_result = first.finish()
    assert sent.total == len(msgs)
    assert first_result.control >= 1  # the other recorder's "done" arrived ...
    files = [f.path for f in first_result.files]
    topics = {m.topic for path in files for m in read_messages(path)}
    assert not any(t.startswith("teleop/_recorder/done") for t in topics), topics  # ... and was not written

    def data(result):
        return sorted(as_streamed(m.topic, m.data) for f in result.files for m in read_messages(f.path)
                      if not m.topic.startswith("teleop/_recorder/"))

    assert data(first_result) == data(second_result) == sorted(as_streamed(k, p) for k, p, _ in msgs)
