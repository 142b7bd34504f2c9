"""A running ``teleop record`` process: malformed input, SIGINT/SIGTERM, SIGKILL + recover.

The recorder is a real subprocess connected to the test's loopback session (the project's
pytest plugin: ``zenoh_session``, ``zenoh_endpoint``, ``fixture_stream``).
"""

import json
import random
import signal
import threading
import time

import pytest
from conftest import own_listen, wait_until
from helpers_mcap import event_payload, pose_payload, small_episode, stamp, write_recording
from mcap.reader import make_reader

from teleop_aog.recorder.reader import read_messages

TIMEOUT = 60
RIG = "teleop/rig0"


def _publishers(session, keys, timeout=TIMEOUT, recorder=None):
    """BLOCK + RELIABLE publishers, returned once each one matches the recorder's subscriber
    (``recorder``: its process, whose stderr explains a recorder that never subscribed)."""
    import zenoh

    pubs, matched = {}, threading.Semaphore(0)
    listeners = []
    for key in keys:
        pub = session.declare_publisher(key, congestion_control=zenoh.CongestionControl.BLOCK,
                                        reliability=zenoh.Reliability.RELIABLE)
        fired = []

        def on_status(status, fired=fired):
            if status.matching and not fired:
                fired.append(True)
                matched.release()
        listeners.append(pub.declare_matching_listener(on_status))
        if pub.matching_status.matching and not fired:
            fired.append(True)
            matched.release()
        pubs[key] = pub
    for key in keys:
        if not matched.acquire(timeout=timeout):
            why = ""
            if recorder is not None:
                recorder.kill()
                why = recorder.communicate(timeout=10)[1]
            raise AssertionError(f"{key}: the recorder never subscribed; its stderr: {why!r}")
    return pubs, listeners


def _pose_with(seq, t_ns, **pose_fields):
    obj = json.loads(pose_payload(seq, t_ns))
    obj["pose"]["position"].update(pose_fields)
    return json.dumps(obj).encode()


def test_malformed_payloads_are_counted_kept_and_do_not_stop_it(tmp_path, zenoh_session, zenoh_endpoint, teleop):
    out = tmp_path / "out"
    rec = teleop.popen("record", "--out", out, "--connect", zenoh_endpoint, *own_listen(), "--episodes", "1")
    try:
        head, events, scene, weird = f"{RIG}/head/pose", f"{RIG}/events", f"{RIG}/scene", f"{RIG}/weird"
        pubs, _ = _publishers(zenoh_session, [head, events, scene, weird], recorder=rec)
        now = time.time_ns()
        missing = json.loads(pose_payload(3, now))
        del missing["pose"]
        junk = random.Random(7).randbytes(1_000_000)
        bad = [
            b'{"timestamp": {"sec": 1, ',                      # bad JSON
            _pose_with(1, now, x=float("nan")),                 # NaN (not JSON)
            _pose_with(2, now, x="a"),                          # wrong type
            json.dumps(missing).encode(),                       # missing field
            junk,                                               # 1 MB junk
        ]
        good = [pose_payload(0, now), pose_payload(4, now + 1)]
        pubs[events].put(event_payload(0, now, "episode_start"))
        pubs[head].put(good[0])
        for payload in bad:
            pubs[head].put(payload)
        pubs[events].put(b"not an event")
        pubs[scene].put(b"[1, 2")
        pubs[weird].put(b'{"a": 1}')
        pubs[head].put(good[1])
        assert rec.poll() is None  # still running
        pubs[events].put(event_payload(1, now + 2, "episode_end"))  # ends it: everything before was handled
        stdout, stderr = rec.communicate(timeout=TIMEOUT)
    finally:
        rec.kill()
    assert rec.returncode == 0, stderr
    assert "Traceback" not in stderr
    (path,) = out.glob("*.mcap")
    assert path.name == "X_000.mcap"  # no valid SceneInfo: scene unknown
    topics = {}
    for m in read_messages(path):
        topics.setdefault(m.topic, []).append(m)
    assert [m.data for m in topics[head]] == good
    assert [m.data for m in topics[f"_invalid/{head}"]] == bad
    assert [m.data for m in topics[f"_invalid/{events}"]] == [b"not an event"]
    assert [m.data for m in topics[f"_invalid/{scene}"]] == [b"[1, 2"]
    assert [m.data for m in topics[weird]] == [b'{"a": 1}'] and topics[weird][0].schema_name is None
    assert "drops 0, invalid 7, unknown keys 1" in stdout
    assert f"invalid on {head} (kept on _invalid/{head}), first: not JSON" in stdout
    assert f"unknown key {weird}: 1 messages" in stdout


@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM])
def test_signal_finishes_an_indexed_file_and_prints_a_summary(tmp_path, zenoh_endpoint, fixture_stream, signum, teleop):
    src = tmp_path / "src.mcap"
    write_recording(src, small_episode(1.0))
    out = tmp_path / "out"
    rec = teleop.popen("record", "--out", out, "--connect", zenoh_endpoint, *own_listen())
    try:
        handle = fixture_stream(src, rate=4.0, loop=True, timeout=30)
        # wait for data on disk (the writer flushes twice a second)
        wait_until(lambda: any(p.stat().st_size > 2000 for p in out.glob("*.mcap")), TIMEOUT, "a flushed chunk")
        rec.send_signal(signum)
        stdout, stderr = rec.communicate(timeout=TIMEOUT)
    finally:
        rec.kill()
    assert rec.returncode == 0, stderr
    assert f"stopped: {signal.Signals(signum).name}" in stdout
    sent = handle.stop()
    assert sent.total > 0
    files = sorted(out.glob("*.mcap"))
    assert files
    total = 0
    for path in files:
        with open(path, "rb") as f:
            reader = make_reader(f)
            summary = reader.get_summary()
            assert summary is not None and summary.statistics is not None, path
            count = sum(1 for _ in reader.iter_messages())
            assert count == summary.statistics.message_count > 0
            total += count
    assert f"recorded {total} messages in {len(files)} file(s)" in stdout


def test_sigkill_then_recover_gets_back_everything_older_than_one_second(tmp_path, zenoh_session, zenoh_endpoint, teleop):
    out = tmp_path / "out"
    rec = teleop.popen("record", "--out", out, "--connect", zenoh_endpoint, *own_listen(), "--quiet")
    keys = [f"{RIG}/{p}/pose" for p in ("head", "left", "right")] + [f"{RIG}/{h}/input" for h in ("left", "right")]
    sent, stop = [], threading.Event()
    try:
        pubs, _ = _publishers(zenoh_session, keys, recorder=rec)

        def publish_at_90_hz():
            seq, start = 0, time.monotonic()
            while not stop.is_set():
                for key in keys:
                    now = time.time_ns()
                    payload = json.loads(pose_payload(seq, now))
                    if key.endswith("input"):
                        payload = {"timestamp": stamp(now), "hand": key.split("/")[2], "seq": seq, "trigger": 0.0,
                                   "grip": 0.0, "buttons": dict.fromkeys(("a", "b", "x", "y", "thumbstick", "menu"), False),
                                   "thumbstick": {"x": 0.0, "y": 0.0}}
                    data = json.dumps(payload).encode()
                    pubs[key].put(data)
                    sent.append((key, data, now))
                seq += 1
                stop.wait(max(0.0, start + seq / 90 - time.monotonic()))  # pacing at 90 Hz

        publisher = threading.Thread(target=publish_at_90_hz, daemon=True)
        publisher.start()
        wait_until(lambda: len(sent) >= 5 * 90 * 2.5, TIMEOUT, "2.5 s of streams")
        kill_ns = time.time_ns()
        rec.send_signal(signal.SIGKILL)
        rec.wait(TIMEOUT)
        stop.set()
        publisher.join(TIMEOUT)
    finally:
        rec.kill()
    (crashed,) = out.glob("*.mcap")
    salvaged = tmp_path / "salvaged.mcap"
    res = teleop("recover", crashed, "-o", salvaged, timeout=TIMEOUT)
    assert res.returncode == 3, res.stdout + res.stderr  # truncated: the tail was lost
    back = {(m.topic, m.data) for m in read_messages(salvaged)}
    sent_set = {(k, d) for k, d, _ in sent}
    assert back <= sent_set  # nothing made up
    old = [(k, d) for k, d, t in sent if t < kill_ns - 1_000_000_000 - 10_000_000]
    assert len(old) > 500
    missing = [x for x in old if x not in back]
    print(f"sent {len(sent)}, salvaged {len(back)}, older than 1 s {len(old)}")
    assert not missing, f"{len(missing)} of {len(old)} messages older than 1 s were lost"


def test_looping_stream_stops_on_sigint_and_says_what_it_sent(tmp_path, zenoh_session, zenoh_endpoint, teleop):
    src = tmp_path / "src.mcap"
    msgs = small_episode(0.5)
    write_recording(src, msgs)
    got = []
    sub = zenoh_session.declare_subscriber("teleop/**", lambda s: got.append(s.payload.to_bytes()))
    st = teleop.popen("stream", src, "--loop", "--rate", "4", "--connect", zenoh_endpoint)
    try:
        wait_until(lambda: len(got) > 2 * len(msgs), TIMEOUT, "two passes")
        st.send_signal(signal.SIGINT)
        stdout, stderr = st.communicate(timeout=TIMEOUT)
    finally:
        st.kill()
    assert st.returncode == 0, stderr
    first = stdout.splitlines()[0]
    assert first.startswith(f"{src}: interrupted after ") and "full passes)" in first
    total = int(first.split("interrupted after ")[1].split()[0])
    wait_until(lambda: len(got) >= total, TIMEOUT, "the last messages")
    sub.undeclare()
    assert len(got) == total and total > 2 * len(msgs)
