"""recorder.delivery on loopback: the caches' sizes in seconds and bytes, history for a late
recorder (a camera-sized stream's too), the end-of-data confirmation (each key's last seq
written, also for fragmented camera frames; a recorder short of the tail unconfirmed), and a
publisher that says so when a recorder it delivered to vanished. (Link outages between hosts are in
tests/recorder/test_hosts.py.)"""

from __future__ import annotations

import signal
import threading

import pytest
from conftest import wait_until
from helpers_mcap import T0_NS, as_streamed, camera_payload, camera_stream, pose_payload, small_episode, write_recording

from teleop_aog.recorder.delivery import (
    SAMPLE_OVERHEAD_BYTES,
    CacheBudget,
    Delivery,
    Publishers,
    StreamSize,
    bounded,
    cache_samples,
    describe_short,
    plan_caches,
)
from teleop_aog.recorder.errors import RecorderError
from teleop_aog.recorder.reader import read_messages
from teleop_aog.recorder.record import BackgroundRecorder, RecordOptions, SplitPolicy
from teleop_aog.recorder.session import ZenohOptions, loopback_endpoint, open_session
from teleop_aog.utils.ports import free_port

TIMEOUT = 60



RIG_KEYS = [f"teleop/rig0/{k}" for k in ("head/pose", "left/pose", "right/pose", "left/input", "right/input", "events",
                                          "scene", "tf")]
CAMERA = "teleop/rig0/camera/head"


def test_a_cache_holds_its_seconds_at_the_streams_rate():
    assert cache_samples(60) == 7200 and cache_samples(0) == 1  # the 120 Hz bound
    assert cache_samples(60, 30) == 1800 and cache_samples(15, 90) == 1350 and cache_samples(1, 0.5) == 1


def test_a_rig_and_a_camera_fit_the_default_budget_whole():
    """60 s of a rig's 8 streams at the bounds (poses ~256 bytes, SceneInfo 2 kB, 120 Hz) and of
    a 100 kB camera at 30 Hz: 64.5 + 181.2 MB, inside the default 256 MB, every stream whole."""
    plans = plan_caches([bounded(k) for k in RIG_KEYS] + [StreamSize(CAMERA, 30, 100_000)], CacheBudget())
    assert [p.samples for p in plans] == [7200] * 8 + [1800] and not any(p.short for p in plans)
    assert [p.seconds for p in plans] == [60.0] * 9
    assert plans[-1].bytes == 1800 * (100_000 + SAMPLE_OVERHEAD_BYTES)
    poses, scene = 7 * 7200 * (256 + SAMPLE_OVERHEAD_BYTES), 7200 * (2048 + SAMPLE_OVERHEAD_BYTES)
    assert sum(p.bytes for p in plans) == poses + scene + 181_152_000
    assert sum(p.bytes for p in plans) <= CacheBudget().bytes


def test_the_largest_stream_gets_a_shorter_span_not_the_poses():
    """A 133 kB camera at 30 Hz needs 240.6 MB for 60 s, the rig 64.5 MB: in 256 MB the rig's
    streams keep their 60 s and the camera what is left, 191.5 MB: 1,432 frames, 47.7 s; the
    line says so."""
    budget = CacheBudget(60, 256)
    camera = StreamSize(CAMERA, 30, 133_000)
    plans = plan_caches([bounded(k) for k in RIG_KEYS] + [camera], budget)
    assert all(p.samples == 7200 and not p.short for p in plans[:8])
    (cam,) = plans[8:]
    left = budget.bytes - sum(p.bytes for p in plans[:8])
    assert cam.short and cam.wanted == 1800 and cam.samples == left // camera.sample_bytes == 1432
    assert sum(p.bytes for p in plans) <= budget.bytes
    assert round(cam.seconds, 1) == 47.7
    assert describe_short(plans, budget) == \
        "teleop/rig0/camera/head: 133 kB at 30 Hz needs 241 MB for 60 s; --cache-mb 256 holds 48 s of it"
    assert describe_short(plans[:8], budget) is None


def test_two_cameras_share_what_the_poses_leave_equally():
    """Two cameras over the budget: each gets half of what the poses leave (max-min fair), so
    the smaller camera, which needs less than half, keeps its whole span."""
    small, large = StreamSize("teleop/rig0/camera/left", 15, 50_000), StreamSize(CAMERA, 30, 200_000)
    poses = [bounded(k, 90) for k in RIG_KEYS[:5]]
    plans = plan_caches(poses + [small, large], CacheBudget(60, 200))
    assert all(not p.short for p in plans[:6]) and plans[5].samples == 900  # 45.6 MB: whole
    left = CacheBudget(60, 200).bytes - sum(p.bytes for p in plans[:6])
    assert plans[6].short and plans[6].samples == left // large.sample_bytes
    assert sum(p.bytes for p in plans) <= 200e6


def test_a_budget_too_small_for_the_poses_cuts_them_too_but_keeps_one_sample():
    plans = plan_caches([bounded(k) for k in RIG_KEYS[:5]], CacheBudget(60, 1))  # 1 MB for 32 MB of poses
    assert all(p.short for p in plans) and len({p.samples for p in plans}) == 1
    assert sum(p.bytes for p in plans) <= 1e6
    assert describe_short(plans[:2], CacheBudget(60, 1)) == (  # several streams cut: still one line
        "--cache-mb 1 holds less than 60 s of 2 streams: teleop/rig0/head/pose: 256 B at 120 Hz needs 6.45 MB, holds 1.9 s; "
        "teleop/rig0/left/pose: 256 B at 120 Hz needs 6.45 MB, holds 1.9 s")
    assert plan_caches([StreamSize(CAMERA, 30, 10**7)], CacheBudget(60, 1))[0].samples == 1  # one frame over the budget


def test_teleop_streams_sizes_come_from_the_recording(tmp_path):
    """Each topic's largest payload, and its rate in its busiest second (x --rate; --rate 0 the
    recording's own): the 90 Hz poses, the 30 Hz camera, the 1 Hz tf, the sporadic events at
    the 1 Hz floor."""
    from teleop_aog.recorder.stream import stream_sizes

    src = tmp_path / "src.mcap"
    messages = sorted(small_episode(3.0) + camera_stream(3.0), key=lambda m: m[2])
    write_recording(src, messages)
    topics = ["teleop/rig0/head/pose", CAMERA, "teleop/rig0/tf", "teleop/rig0/events"]
    largest = [max(len(p) for k, p, _ in messages if k == t) for t in topics]
    assert stream_sizes((src,), topics, 1.0) == [StreamSize(t, hz, n) for t, hz, n in zip(topics, (90, 30, 1, 1), largest)]
    assert stream_sizes((src,), topics, 0.0) == stream_sizes((src,), topics, 1.0)
    assert [s.rate_hz for s in stream_sizes((src, src), topics, 2.5)] == [225, 75, 2.5, 2.5]


@pytest.mark.parametrize("text,seconds", [("60", 60.0), ("60s", 60.0), (" 7.5 s", 7.5), ("0", 0.0), ("2S", 2.0)])
def test_cache_takes_seconds_with_or_without_an_s(text, seconds):
    import argparse

    assert CacheBudget.from_args(argparse.Namespace(cache=text, cache_mb="64")) == CacheBudget(seconds, 64.0)


@pytest.mark.parametrize("cache,cache_mb,error", [
    ("abc", "256", "--cache abc: expected a number (60 or 60s)"),
    ("60m", "256", "--cache 60m: expected a number (60 or 60s)"),
    ("-1", "256", "--cache -1: must be >= 0 seconds"),
    ("nan", "256", "--cache nan: must be >= 0 seconds"),
    ("inf", "256", "--cache inf: must be >= 0 seconds"),
    ("60", "0", "--cache-mb 0: must be > 0 MB"),
    ("60", "lots", "--cache-mb lots: expected a number (256)"),
])
def test_a_bad_cache_value_is_refused_naming_the_flag(cache, cache_mb, error):
    import argparse

    with pytest.raises(RecorderError) as refused:
        CacheBudget.from_args(argparse.Namespace(cache=cache, cache_mb=cache_mb))
    assert str(refused.value) == error


@pytest.mark.parametrize("verb", ["stream", "synth", "xr"])
def test_a_bad_cache_value_is_one_line_and_exit_2(tmp_path, verb, teleop):
    src = tmp_path / "src.mcap"
    write_recording(src, small_episode(0.2))
    args = {"stream": ["stream", src], "synth": ["synth", "--publish", "--scene", "F", "--demos", "1"],
            "xr": ["xr", "--port", "0", "--calibration", tmp_path / "cal.json"]}[verb]
    for flags, line in ((["--cache", "1min"], "--cache 1min: expected a number (60 or 60s)"),
                        (["--cache-mb", "-5"], "--cache-mb -5: must be > 0 MB")):
        done = teleop(*args, *flags, timeout=TIMEOUT)
        assert done.returncode == 2 and done.stderr.splitlines() == [f"teleop {verb}: {line}"], done.stderr


def test_a_late_recorder_gets_the_publishers_history_and_confirms_the_end(tmp_path):
    """Samples put before the recorder existed come to it from the publisher's cache: log time =
    their arrival, publish time = their own stamp; the end-of-data query names it."""
    endpoint = loopback_endpoint(free_port())
    key = "teleop/rig0/head/pose"
    payloads = [p for k, p, _ in small_episode(1.0) if k == key]
    early, late = payloads[:40], payloads[40:]
    publisher_session = open_session(ZenohOptions(listen=(endpoint,)), listen_default=False)
    try:
        with Publishers(publisher_session, [key], cache=CacheBudget(10)) as publishers:
            for payload in early:  # nobody listens yet: they only go into the cache
                publishers.put(key, payload)
            options = RecordOptions(out_dir=tmp_path / "rec", split=SplitPolicy("none"),
                                    zenoh=ZenohOptions(connect=(endpoint,), listen=(loopback_endpoint(free_port()),)))
            written = []
            with BackgroundRecorder(options, on_written=lambda s, _: written.append(s)) as recorder:
                wait_until(lambda: len(written) >= len(early), TIMEOUT, "the history")
                for payload in late:
                    publishers.put(key, payload)
                delivery = publishers.finish()
                result = recorder.finish(TIMEOUT)
    finally:
        publisher_session.close()
    assert delivery.confirmed == delivery.seen and len(delivery.seen) == 1 and delivery.problem() is None
    (file,) = result.files
    got = [m for m in read_messages(file.path) if m.topic == key]
    assert [m.data for m in got] == payloads
    assert file.drops == {} and not file.gaps


@pytest.mark.parametrize("sig", [signal.SIGKILL, signal.SIGTERM])
def test_a_publisher_exits_1_when_a_recorder_it_delivered_to_vanished(tmp_path, sig, teleop):
    """Killed, the recorder leaves no word: the stream waits for it as long as its cache spans
    (--cache 3), then says so; stopped by its operator, it says so and is not waited for."""
    src = tmp_path / "src.mcap"
    write_recording(src, small_episode(8.0))
    endpoint = loopback_endpoint(free_port())
    recorder = teleop.popen("record", "--out", tmp_path / "rec", "--listen", endpoint, "--quiet", text=False)
    stream = teleop.popen("stream", src, "--rate", "2", "--connect", endpoint, "--wait", "30", "--cache", "3")
    try:
        wait_until(lambda: any(p.stat().st_size > 2000 for p in (tmp_path / "rec").glob("*.mcap")), TIMEOUT, "recording")
        recorder.send_signal(sig)
        recorder.wait(TIMEOUT)
        stdout, stderr = stream.communicate(timeout=TIMEOUT)
    finally:
        recorder.kill()
        stream.kill()
    assert stream.returncode == 1, stderr
    assert "Traceback" not in stderr
    if sig == signal.SIGKILL:
        assert "waiting up to 3 s for them to fetch the tail" in stderr
        assert "1 recorder(s) did not confirm the end of the data" in stderr
    else:
        assert "waiting up to" not in stderr and "was stopped (signal)" in stderr and "before the end of the data" in stderr


def test_a_recorder_at_its_own_limit_is_not_a_delivery_problem():
    delivery = Delivery(seen={"a", "b", "c"}, confirmed={"a"}, finished={"b": "1 episode(s) recorded"})
    assert delivery.problem() == "1 recorder(s) did not confirm the end of the data (c): their files may lack the tail"
    delivery.failed["c"] = "sessions/x: only 12 MB free, below --min-free 100 MB: recording stopped"
    assert delivery.problem() == "recorder c stopped: sessions/x: only 12 MB free, below --min-free 100 MB: recording stopped"
    delivery.stopped["a"] = "SIGTERM"  # after it had confirmed: it has everything
    assert "recorder a" not in delivery.problem()
    delivery.stopped["c"] = "SIGTERM"
    assert delivery.unconfirmed == set()


def test_a_recorder_short_of_the_tail_is_named_with_what_it_had():
    delivery = Delivery(seen={"a", "b", "c"}, confirmed={"a"},
                        lacking={"b": {CAMERA: (112, 149), "teleop/rig0/head/pose": (None, 449)}, "a": {CAMERA: (1, 2)}})
    assert delivery.problem() == (
        f"recorder b had not written the end of the data when last asked ({CAMERA} at seq 112 of 149, "
        "teleop/rig0/head/pose short of seq 449): its file may lack the tail; "
        "1 recorder(s) did not confirm the end of the data (c): their files may lack the tail")
    delivery.stopped["b"] = "signal"  # its operator stopped it: said once, as stopped
    assert delivery.problem() == ("recorder b was stopped (signal) before the end of the data: its file lacks the tail; "
                                  "1 recorder(s) did not confirm the end of the data (c): their files may lack the tail")


def _live_scene(seq: int, t_ns: int, first_seq: dict[str, int]) -> bytes:
    """A live rig's SceneInfo, announcing the episode's start (``episode_start``)."""
    import json

    from helpers_mcap import encode, scene_payload

    scene = json.loads(scene_payload(seq, t_ns))
    scene["episode_start"] = {"timestamp": {"sec": T0_NS // 10**9, "nsec": 0}, "first_seq": first_seq}
    return encode(scene)


def test_a_recorder_that_joins_late_has_every_sample_or_a_gap_record_for_it(tmp_path):
    """A publisher whose cache holds one sample, a recorder that joins after 100 samples of an
    episode: whatever history brings, every seq from the episode's start on is in the file or
    in exactly one teleop.Gap record, and none is in both."""
    from teleop_aog.recorder.writer import GAPS_KEY

    endpoint = loopback_endpoint(free_port())
    head, scene = "teleop/rig0/head/pose", "teleop/rig0/scene"
    first_seq = {head: 0, scene: 0}
    publisher_session = open_session(ZenohOptions(listen=(endpoint,)), listen_default=False)
    try:
        with Publishers(publisher_session, [head, scene], cache=CacheBudget(0)) as publishers:  # a cache of 1 sample a key
            publishers.put(scene, _live_scene(0, T0_NS, first_seq))
            for seq in range(100):  # nobody listens yet
                publishers.put(head, pose_payload(seq, T0_NS + seq * 10**7))
            options = RecordOptions(out_dir=tmp_path / "rec", split=SplitPolicy("none"), zenoh=ZenohOptions(connect=(endpoint,), listen=(loopback_endpoint(free_port()),)))
            written = []
            with BackgroundRecorder(options, on_written=lambda s, _: written.append(s)) as recorder:
                wait_until(lambda: publishers.matched == {head, scene}, TIMEOUT, "the recorder matching")
                publishers.put(scene, _live_scene(1, T0_NS + 10**9, first_seq))
                for seq in range(100, 150):
                    publishers.put(head, pose_payload(seq, T0_NS + seq * 10**7))
                wait_until(lambda: any(k == head and b'"seq":149' in p for k, p, _ in written), TIMEOUT, "the last sample")
                result = recorder.finish(TIMEOUT)
    finally:
        publisher_session.close()
    (file,) = result.files
    messages = list(read_messages(file.path))
    have = {key: [m.decode().seq for m in messages if m.topic == key] for key in (head, scene)}
    gaps = [m.decode() for m in messages if m.topic == GAPS_KEY]
    assert have[head] and have[head][0] > 0, "the test needs a recorder that missed the episode's start"
    for key, last in ((head, 149), (scene, 1)):
        in_gaps = [s for g in gaps if g.stream == key for s in range(g.first_seq, g.last_seq + 1)]
        assert sorted(have[key] + in_gaps) == list(range(last + 1)), (key, have[key], in_gaps)
    assert file.gaps == gaps and sum(g.count for g in gaps) == sum(file.drops.values())


def test_a_recorder_that_meets_a_stream_of_an_offline_file_past_its_cache_has_a_gap_record_for_the_start(tmp_path):
    """``teleop stream`` of a file written offline (SceneInfo without ``episode_start``), with
    caches of one sample a key, and a recorder that joins 1.5 s into the episode: every seq
    of every stream from the episode's start is in its file or in exactly one gap record."""
    from helpers_mcap import scene_payload

    from teleop_aog.recorder.stream import StreamOptions, stream
    from teleop_aog.recorder.writer import GAPS_KEY

    msgs = small_episode(3.0)
    msgs += [("teleop/rig0/scene", scene_payload(s, T0_NS + s * 10**9), T0_NS + s * 10**9) for s in (1, 2)]
    src = tmp_path / "offline.mcap"
    write_recording(src, sorted(msgs, key=lambda m: m[2]))
    endpoint = loopback_endpoint(free_port())
    session = open_session(ZenohOptions(listen=(endpoint,)), listen_default=False)
    sent = {}
    try:
        with BackgroundRecorder(_recorder_options(tmp_path / "first", endpoint)) as first:
            streaming = threading.Thread(target=lambda: sent.update(stream(
                StreamOptions(paths=(src,), cache=CacheBudget(0), match_timeout_s=20), session=session).sent))
            streaming.start()
            try:
                threading.Event().wait(1.5)
                with BackgroundRecorder(_recorder_options(tmp_path / "late", endpoint)) as late:
                    streaming.join(TIMEOUT)
                    result = late.finish(TIMEOUT)
            finally:
                streaming.join(TIMEOUT)
            first.finish(TIMEOUT)
    finally:
        session.close()
    (file,) = result.files
    messages = list(read_messages(file.path))
    gaps = [m.decode() for m in messages if m.topic == GAPS_KEY]
    assert sum(sent.values()) == len(msgs)
    for key, count in sent.items():
        have = [m.decode().seq for m in messages if m.topic == key]
        in_gaps = [s for g in gaps if g.stream == key for s in range(g.first_seq, g.last_seq + 1)]
        assert sorted(have + in_gaps) == list(range(count)), (key, have[:3], in_gaps[-3:])
    head = [m.decode().seq for m in messages if m.topic == "teleop/rig0/head/pose"]
    assert head[0] > 90, "the test needs a recorder that met the stream later than its caches span"


def test_a_recorder_that_joins_a_live_rig_gets_its_whole_history(tmp_path):
    """Five streams published without pause while a recorder starts (live samples arrive
    during its history fetch, which is what made zenoh-ext's own history drop the cached
    samples of some streams): the file holds every sample of every stream once, in order, and
    no gap."""
    endpoint = loopback_endpoint(free_port())
    keys = [f"teleop/rig0/k{i}/pose" for i in range(5)]
    stop, sent = threading.Event(), [0]
    publisher_session = open_session(ZenohOptions(listen=(endpoint,)), listen_default=False)

    def publish(publishers) -> None:
        while not stop.is_set():
            for key in keys:
                publishers.put(key, pose_payload(sent[0], T0_NS + sent[0] * 10**6))
            sent[0] += 1
            stop.wait(0.002)

    try:
        with Publishers(publisher_session, keys, cache=CacheBudget(60)) as publishers:
            rig = threading.Thread(target=publish, args=(publishers,), daemon=True)
            rig.start()
            try:  # the rig stops before its publishers go, whatever happens
                wait_until(lambda: sent[0] >= 500, TIMEOUT, "the rig's first samples")
                # the recorder listens on a port of its own (not the default 7447 another test may hold)
                options = RecordOptions(out_dir=tmp_path / "rec", split=SplitPolicy("none"),
                                        zenoh=ZenohOptions(connect=(endpoint,), listen=(loopback_endpoint(free_port()),)))
                with BackgroundRecorder(options) as recorder:
                    wait_until(lambda: publishers.matched == set(keys), TIMEOUT, "the recorder matching")
                    stop.wait(1.0)
                    stop.set()
                    rig.join()
                    delivery = publishers.finish()
                    result = recorder.finish(TIMEOUT)
            finally:
                stop.set()
                rig.join()
    finally:
        stop.set()
        publisher_session.close()
    assert delivery.problem() is None
    (file,) = result.files
    messages = list(read_messages(file.path))
    for key in keys:
        assert [m.decode().seq for m in messages if m.topic == key] == list(range(sent[0])), key
    assert not file.gaps and file.drops == {} and result.history >= 5 * 500


def _recorder_options(tmp_path, endpoint: str) -> RecordOptions:
    # the recorder listens on a port of its own (not the default 7447 another test may hold)
    return RecordOptions(out_dir=tmp_path / "rec", split=SplitPolicy("none"),
                         zenoh=ZenohOptions(connect=(endpoint,), listen=(loopback_endpoint(free_port()),)))


def test_a_late_recorder_gets_a_camera_streams_whole_cache(tmp_path):
    """4 s of a 100 kB camera at 30 Hz (12 MB) and of the head's poses put before the recorder
    existed, then 1 s more: the file holds every frame and pose, byte for byte, once, no gap."""
    endpoint = loopback_endpoint(free_port())
    head = "teleop/rig0/head/pose"
    frames = [p for _, p, _ in camera_stream(5.0)]
    poses = [pose_payload(i, T0_NS + i * 10**9 // 90) for i in range(450)]
    early = 120  # frames before the recorder, 4 s
    publisher_session = open_session(ZenohOptions(listen=(endpoint,)), listen_default=False)
    try:
        streams = [StreamSize(CAMERA, 30, len(frames[0])), StreamSize(head, 90, max(map(len, poses)))]
        with Publishers(publisher_session, streams, cache=CacheBudget(10)) as publishers:
            assert publishers.plans[CAMERA].samples == 300 and not publishers.plans[CAMERA].short

            def put(i: int) -> None:
                publishers.put(CAMERA, frames[i])
                for j in range(3 * i, 3 * i + 3):
                    publishers.put(head, poses[j])

            for i in range(early):  # nobody listens yet: they only go into the caches
                put(i)
            written = []
            with BackgroundRecorder(_recorder_options(tmp_path, endpoint), on_written=lambda s, _: written.append(s)) as recorder:
                wait_until(lambda: len(written) >= 4 * early, TIMEOUT, "the history")
                for i in range(early, len(frames)):
                    put(i)
                delivery = publishers.finish()  # confirmed: every frame is written
                result = recorder.finish(TIMEOUT)
    finally:
        publisher_session.close()
    assert delivery.problem() is None and delivery.confirmed == delivery.seen
    (file,) = result.files
    messages = list(read_messages(file.path))
    assert [m.data for m in messages if m.topic == CAMERA] == frames
    assert [m.data for m in messages if m.topic == head] == poses
    assert file.drops == {} and not file.gaps and result.history >= 4 * early


def test_a_cache_cut_by_the_budget_holds_the_last_frames_and_says_so(tmp_path, capsys):
    """--cache 10 within 4 MB: the head's poses keep their 10 s (900 x 840 bytes), the camera
    the rest, 32 frames (not 300), and one line says so; a recorder that joins after 100 frames
    gets exactly the last 32 of them."""
    endpoint = loopback_endpoint(free_port())
    head = "teleop/rig0/head/pose"
    budget = CacheBudget(10, 4)
    streams = [StreamSize(CAMERA, 30, 100_000), StreamSize(head, 90, 200)]
    frames = [camera_payload(i, T0_NS + i * 10**9 // 30) for i in range(100)]
    held = (budget.bytes - 900 * (200 + SAMPLE_OVERHEAD_BYTES)) // (100_000 + SAMPLE_OVERHEAD_BYTES)
    assert held == 32
    publisher_session = open_session(ZenohOptions(listen=(endpoint,)), listen_default=False)
    try:
        with Publishers(publisher_session, streams, cache=budget, name="teleop camera") as publishers:
            plan = publishers.plans[CAMERA]
            assert plan.samples == held and publishers.plans[head].samples == 900 and not publishers.plans[head].short
            assert capsys.readouterr().err.splitlines() == [
                "teleop camera: teleop/rig0/camera/head: 100 kB at 30 Hz needs 30.2 MB for 10 s; --cache-mb 4 holds 1.1 s of it"]
            assert publishers.cache_s == 10  # the poses hold the asked span: a lost recorder is waited for that long
            for frame in frames:
                publishers.put(CAMERA, frame)
            written = []
            with BackgroundRecorder(_recorder_options(tmp_path, endpoint), on_written=lambda s, _: written.append(s)) as recorder:
                wait_until(lambda: len(written) >= held, TIMEOUT, "the history")
                publishers.finish()
                result = recorder.finish(TIMEOUT)
    finally:
        publisher_session.close()
    (file,) = result.files
    assert [m.data for m in read_messages(file.path) if m.topic == CAMERA] == frames[-held:]


def test_teleop_stream_sizes_each_cache_from_the_recording_and_says_what_does_not_fit(tmp_path, teleop):
    """A recording with a 100 kB camera beside the poses, streamed with --cache 10s --cache-mb 5:
    one line names the camera and the span it keeps; the recorder, there from the start, gets
    every message."""
    src = tmp_path / "src.mcap"
    write_recording(src, sorted(small_episode(2.0) + camera_stream(2.0), key=lambda m: m[2]))
    sent = [(m.topic, m.data) for m in read_messages(src)]
    endpoint = loopback_endpoint(free_port())
    written = []
    options = RecordOptions(out_dir=tmp_path / "rec", split=SplitPolicy("none"), zenoh=ZenohOptions(listen=(endpoint,)))
    with BackgroundRecorder(options, on_written=lambda s, _: written.append(s)) as recorder:
        done = teleop("stream", src, "--connect", endpoint, "--wait", "30", "--cache", "10s", "--cache-mb", "5", "--quiet",
                      timeout=TIMEOUT)
        wait_until(lambda: len(written) >= len(sent), TIMEOUT, "every message")
        result = recorder.finish(TIMEOUT)
    assert done.returncode == 0, done.stderr
    # the poses at 90 Hz keep their 10 s (5 x 900 samples, ~3.8 MB), the camera what is left
    (line,) = done.stderr.splitlines()
    assert line.startswith("teleop stream: teleop/rig0/camera/head: 100 kB at 30 Hz needs 30.2 MB for 10 s; --cache-mb 5 "
                           "holds ") and line.endswith(" s of it"), line
    (file,) = result.files
    assert sorted(as_streamed(m.topic, m.data) for m in read_messages(file.path)) == sorted(as_streamed(*m) for m in sent)


def _record_what_is_put(tmp_path, streams, put, *, keys=("teleop/**",), held=None, **finish):
    """A recorder on loopback, then ``put(publishers)`` and ``publishers.finish(**finish)`` at
    once, the recorder stopped right after: (delivery, samples written when finish returned,
    result, the recorder's id). ``held(sample)``, called in zenoh's thread after each sample
    is written, can hold the recorder's writing back (a slow disk)."""
    endpoint = loopback_endpoint(free_port())
    written = []

    def on_written(sample, _) -> None:
        written.append(sample)
        if held is not None:
            held(sample)

    options = RecordOptions(out_dir=tmp_path / "rec", keys=keys, split=SplitPolicy("none"),
                            zenoh=ZenohOptions(connect=(endpoint,), listen=(loopback_endpoint(free_port()),)))
    publisher_session = open_session(ZenohOptions(listen=(endpoint,)), listen_default=False)
    try:
        with Publishers(publisher_session, streams, cache=CacheBudget(10)) as publishers:
            with BackgroundRecorder(options, on_written=on_written) as recorder:
                publishers.wait_matched(TIMEOUT, threading.Event())  # as the publishing verbs do
                put(publishers)
                delivery = publishers.finish(**finish)
                at_finish = len(written)
                result = recorder.finish(TIMEOUT)  # at once: what it has not written by now is lost
    finally:
        publisher_session.close()
    (recorder_id,) = delivery.seen
    return delivery, at_finish, result, recorder_id


@pytest.mark.parametrize("size", [100_000, 1_000])
def test_the_end_of_data_is_confirmed_once_every_frame_is_written(tmp_path, size):
    """150 camera frames put at once, then finish, then the recorder stopped at once: 100 kB
    frames are fragmented by zenoh and used to be overtaken by the end-of-data query (the
    confirmation came with 77-146 written, docs/hosts.md); the query names frame 149, so the
    confirmation comes only once it is written, and the file holds all 150. 1 kB frames the
    same, as before."""
    frames = [camera_payload(i, T0_NS + i * 10**9 // 30, size=size) for i in range(150)]

    def put(publishers) -> None:
        for frame in frames:
            publishers.put(CAMERA, frame)
        assert publishers.last_seqs() == {CAMERA: 149}

    delivery, _, result, _ = _record_what_is_put(tmp_path, [StreamSize(CAMERA, 30, size)], put)
    assert delivery.confirmed == delivery.seen and delivery.problem() is None and not delivery.lacking
    (file,) = result.files
    assert [m.data for m in read_messages(file.path) if m.topic == CAMERA] == frames
    assert file.drops == {} and not file.gaps


def test_a_recorder_that_has_not_written_the_tail_is_not_confirmed(tmp_path):
    """The recorder's writing held back after the head's pose 100 of 150 (a slow disk; zenoh
    still answers queries meanwhile): it answers the query "not yet, at seq 100", again until
    the attempt's time is up, so the publisher reports it unconfirmed with what it had;
    once the writing goes on, asked again, it confirms."""
    head = "teleop/rig0/head/pose"
    poses = [pose_payload(i, T0_NS + i * 10**9 // 90) for i in range(150)]
    gate, holding = threading.Event(), threading.Event()

    def held(sample) -> None:
        if sample[0] == head and sample[1] == poses[100]:
            holding.set()
            gate.wait(TIMEOUT)

    second = {}

    def put(publishers) -> None:
        for pose in poses:
            publishers.put(head, pose)
        wait_until(holding.is_set, TIMEOUT, "the recorder holding pose 100")
        first = publishers.finish(timeout_s=1.0, attempts=1, patient=False)
        second["problem"], second["lacking"] = first.problem(), dict(first.lacking)
        second["confirmed"] = set(first.confirmed)
        gate.set()

    try:
        delivery, _, result, recorder_id = _record_what_is_put(tmp_path, [head], put, held=held)
    finally:
        gate.set()
    assert second["confirmed"] == set() and second["lacking"] == {recorder_id: {head: (100, 149)}}
    assert second["problem"] == (f"recorder {recorder_id} had not written the end of the data when last asked "
                                 f"({head} at seq 100 of 149): its file may lack the tail")
    assert delivery.confirmed == {recorder_id} and delivery.problem() is None and not delivery.lacking
    (file,) = result.files
    assert [m.data for m in read_messages(file.path) if m.topic == head] == poses


def test_a_recorder_confirms_the_keys_it_records_and_keys_without_seq_are_not_named(tmp_path):
    """A recorder of the camera alone confirms though the head's poses never reach it; a key
    whose payloads have no seq is left out of the query (the reply's order covers it)."""
    head, plain = "teleop/rig0/head/pose", "teleop/rig0/camera/info"
    frames = [camera_payload(i, T0_NS + i * 10**9 // 30) for i in range(30)]

    def put(publishers) -> None:
        for i, frame in enumerate(frames):
            publishers.put(CAMERA, frame)
            publishers.put(head, pose_payload(i, T0_NS + i * 10**7))
            publishers.put(plain, b'{"width": 640, "height": 480}')
        assert publishers.last_seqs() == {CAMERA: 29, head: 29}

    streams = [StreamSize(CAMERA, 30, 100_000), head, plain]
    delivery, _, result, _ = _record_what_is_put(tmp_path, streams, put, keys=("teleop/rig0/camera/**",))
    assert delivery.confirmed == delivery.seen and delivery.problem() is None
    (file,) = result.files
    assert [m.data for m in read_messages(file.path) if m.topic == CAMERA] == frames
    assert {m.topic for m in read_messages(file.path)} == {CAMERA, plain}


def test_a_query_without_a_payload_gets_the_recorders_id_as_before(tmp_path):
    """An older publisher's or a user's end-of-data query (no payload) is answered with the
    recorder's id alone, at once; an unreadable payload the same."""
    import zenoh

    from teleop_aog.recorder.delivery import RECORDER_SYNC_KEY, sync_with_recorders

    endpoint = loopback_endpoint(free_port())
    session = open_session(ZenohOptions(listen=(endpoint,)), listen_default=False)
    try:
        with Publishers(session, [CAMERA]) as publishers:
            with BackgroundRecorder(_recorder_options(tmp_path, endpoint)):
                wait_until(lambda: publishers.delivery.seen, TIMEOUT, "the recorder's token")
                (recorder_id,) = publishers.delivery.seen
                for payload in (None, b"not json", b'{"other": 1}'):
                    replies = session.get(RECORDER_SYNC_KEY, target=zenoh.QueryTarget.ALL, payload=payload, timeout=TIMEOUT)
                    assert [r.ok.payload.to_bytes() for r in replies if r.ok is not None] == [recorder_id.encode()]
                assert sync_with_recorders(session, TIMEOUT) == {recorder_id: {}}
                assert sync_with_recorders(session, TIMEOUT, {CAMERA: 0}) == {recorder_id: {CAMERA: None}}
    finally:
        session.close()


def test_a_gap_record_accounts_for_the_seqs_it_names():
    """The recorder's memory of a stream (written 0-2, then 6-7: a gap record for 3-5): the
    last seq written and those of the last gap record are in its files; later ones are not."""
    import tempfile
    from pathlib import Path

    from teleop_aog.recorder.writer import EpisodeWriter, StreamMemory, WriterConfig

    head, memory = "teleop/rig0/head/pose", StreamMemory()
    with tempfile.TemporaryDirectory() as tmp:
        with EpisodeWriter(Path(tmp) / "a.mcap", metadata={}, config=WriterConfig(gap_records=True), memory=memory) as w:
            for seq in (0, 1, 2, 6, 7):
                w.write(head, pose_payload(seq, T0_NS + seq), T0_NS + seq)
        assert [(g.first_seq, g.last_seq) for g in w.stats.gaps] == [(3, 5)]
    assert [memory.accounts_for(head, s) for s in range(9)] == [False, False, False, True, True, True, False, True, False]
    assert not memory.accounts_for("teleop/rig0/left/pose", 0)
