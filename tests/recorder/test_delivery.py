"""recorder.delivery on loopback: history for a late recorder, the end-of-data confirmation, and
a publisher that says so when a recorder it delivered to vanished. (Link outages between hosts
are in tests/recorder/test_hosts.py.)"""

from __future__ import annotations

import signal

import pytest
from conftest import wait_until
from helpers_mcap import T0_NS, small_episode, write_recording

from teleop_aog.recorder.delivery import Delivery, Publishers, cache_samples
from teleop_aog.recorder.reader import read_messages
from teleop_aog.recorder.record import BackgroundRecorder, RecordOptions, SplitPolicy
from teleop_aog.recorder.session import ZenohOptions, loopback_endpoint, open_session
from teleop_aog.utils.ports import free_port

TIMEOUT = 60



def test_cache_holds_a_minute_of_a_quest_stream():
    assert cache_samples(60) == 7200 and cache_samples(0) == 1


def test_a_late_recorder_gets_the_publishers_history_and_confirms_the_end(tmp_path):
    """Samples put before the recorder existed come to it from the publisher's cache: log time =
    their arrival, publish time = their own stamp; the end-of-data query names it."""
    endpoint = loopback_endpoint(free_port())
    key = "teleop/rig0/head/pose"
    payloads = [p for k, p, _ in small_episode(1.0) if k == key]
    early, late = payloads[:40], payloads[40:]
    publisher_session = open_session(ZenohOptions(listen=(endpoint,)), listen_default=False)
    try:
        with Publishers(publisher_session, [key], cache_s=10) as publishers:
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
    from helpers_mcap import pose_payload

    from teleop_aog.recorder.writer import GAPS_KEY

    endpoint = loopback_endpoint(free_port())
    head, scene = "teleop/rig0/head/pose", "teleop/rig0/scene"
    first_seq = {head: 0, scene: 0}
    publisher_session = open_session(ZenohOptions(listen=(endpoint,)), listen_default=False)
    try:
        with Publishers(publisher_session, [head, scene], cache_s=0) as publishers:  # a cache of 1 sample a key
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


def test_a_recorder_that_joins_a_live_rig_gets_its_whole_history(tmp_path):
    """Five streams published without pause while a recorder starts (live samples arrive
    during its history fetch, which is what made zenoh-ext's own history drop the cached
    samples of some streams): the file holds every sample of every stream once, in order, and
    no gap."""
    import threading

    from helpers_mcap import pose_payload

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
        with Publishers(publisher_session, keys, cache_s=60) as publishers:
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
