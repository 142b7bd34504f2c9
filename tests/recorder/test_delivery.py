"""recorder.delivery on loopback: history for a late recorder, the end-of-data confirmation, and
a publisher that says so when a recorder it delivered to vanished. (Link outages between hosts
are in tests/recorder/test_hosts.py.)"""

from __future__ import annotations

import signal

import pytest
from conftest import wait_until
from helpers_mcap import small_episode, write_recording

from teleop_aog.recorder.delivery import Delivery, Publishers, cache_samples
from teleop_aog.recorder.reader import read_messages
from teleop_aog.recorder.record import BackgroundRecorder, RecordOptions, SplitPolicy
from teleop_aog.recorder.session import ZenohOptions, loopback_endpoint, open_session
from teleop_aog.utils.ports import free_port

TIMEOUT = 60


def test_cache_holds_a_minute_of_a_quest_stream():
    assert cache_samples(60) == 7200 and cache_samples(0) == 1


@pytest.mark.xfail(strict=False, raises=AssertionError, reason=(
    "known limit (docs/hosts.md): zenoh-ext's advanced subscriber can hold live samples back while it fetches a late "
    "joiner's history, and the recorder may confirm the end before they are delivered; passes alone, failed in 3 of 4 "
    "full suites on a loaded 2-core machine"))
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
                                    zenoh=ZenohOptions(connect=(endpoint,)))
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
