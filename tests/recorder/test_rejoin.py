"""Publishers met again (recorder/rejoin.py): on loopback, with real zenoh sessions, caches and
MCAP files. The outage itself (a link down past the lease) needs test hosts:
tests/recorder/test_hosts.py runs it end to end."""

from __future__ import annotations

import threading

from conftest import wait_until
from helpers_mcap import T0_NS, event_payload, pose_payload

from teleop_aog.recorder.delivery import CacheBudget, Publishers, fetch_history
from teleop_aog.recorder.reader import read_messages
from teleop_aog.recorder.record import STEERING, Intake, Recorder, RecordOptions
from teleop_aog.recorder.rejoin import CATCH_UP_S, SETTLE_S, HeldSamples, PublisherWatch, publisher_of_sample, publisher_of_token
from teleop_aog.recorder.session import ZenohOptions, loopback_endpoint, open_session
from teleop_aog.utils.ports import free_port

TIMEOUT = 60
POSE, EVENTS = "teleop/rig0/head/pose", "teleop/rig0/events"


def test_a_token_key_names_its_data_key_and_publisher():
    token = "teleop/rig0/head/pose/@adv/pub/9603f7279ca9c6bb555c96a9f44fe646/6/_"
    assert publisher_of_token(token) == ("teleop/rig0/head/pose", ("9603f7279ca9c6bb555c96a9f44fe646", 6))
    for other in ("teleop/rig0/head/pose", "teleop/rig0/head/pose/@adv/pub/zid", "/@adv/pub/zid/6/_",
                  "teleop/x/@adv/pub/zid/eid/_"):
        assert publisher_of_token(other) is None


def _held(ns: int, sn: int, key: str = "k") -> tuple:
    """A held entry as the intake makes it: (put order, key, payload, arrival, sample)."""
    return ((ns, "", sn), key, b"%d" % ns, 0, None)


A, B = ("z1", 1), ("z1", 2)


def test_held_samples_go_out_in_put_order_as_far_as_the_publishers_catching_up_have_come():
    """A pose stream and the events (which steer the files) catching up: a pose goes out once
    the events have come as far, an event once every stream has."""
    held = HeldSamples(STEERING)
    held.lose(A, "rig0/head/pose", last_sn=9)
    held.lose(B, "rig0/events", last_sn=4)
    assert held.keys == {"rig0/head/pose": A, "rig0/events": B}
    for i, ns in enumerate((10, 20, 30, 40)):
        held.add(A, 10 + i, _held(ns, 10 + i, "rig0/head/pose"))
    assert held.ready() == []  # the events have brought nothing yet: one may have been put at 11
    held.add(B, 5, _held(25, 5, "rig0/events"))
    assert [e[0][0] for e in held.ready()] == [10, 20, 25]
    assert held.back(A, 13, now=0.0) and not held.back(A, 13, now=0.0)  # counted once
    assert held.ready() == []  # the poses have caught up (13); the events are still at 25
    held.add(B, 6, _held(35, 6, "rig0/events"))
    assert [e[0][0] for e in held.ready()] == [30, 35]
    held.add(A, 14, _held(50, 14, "rig0/head/pose"))  # live, after catching up: held while the events catch up
    assert held.ready() == []
    held.back(B, 6, now=0.0)
    assert [e[0][0] for e in held.ready()] == [40, 50]  # all caught up: the rest, in order
    assert not held.keys and held.ready() == []


def test_streams_that_do_not_steer_the_files_are_not_held_for_each_other():
    """The events caught up: a camera and the poses still catching up go out as they come."""
    held = HeldSamples(STEERING)
    held.lose(A, "rig0/camera/head", last_sn=0)
    held.lose(B, "rig0/head/pose", last_sn=0)
    held.lose(("z1", 3), "rig0/events", last_sn=2)
    held.back(("z1", 3), 2, now=0.0)
    held.add(A, 1, _held(30, 1, "rig0/camera/head"))
    assert [e[0][0] for e in held.ready()] == [30]
    held.add(B, 1, _held(20, 1, "rig0/head/pose"))
    assert [e[0][0] for e in held.ready()] == [20]


def test_a_sparse_stream_with_nothing_new_is_caught_up_at_once():
    held = HeldSamples(STEERING)
    held.lose(A, "rig0/events", last_sn=3)
    held.lose(B, "rig0/head/pose", last_sn=100)
    held.back(A, 3, now=0.0)  # its cache's newest is what the recorder has: nothing to wait for
    held.add(B, 101, _held(7, 101, "rig0/head/pose"))
    assert [e[0][0] for e in held.ready()] == [7]


def test_overdue_publishers_are_fetched_or_forgotten():
    held = HeldSamples()
    held.lose(A, "a", last_sn=9)
    held.lose(B, "b", last_sn=4)
    held.lose(("z2", 1), "c", last_sn=0)  # another rig, not back at all: not judged by z1's return
    held.back(A, 20, now=100.0)
    assert held.overdue(100.0 + min(SETTLE_S, CATCH_UP_S) / 2) == ([], [])
    assert held.overdue(100.0 + SETTLE_S)[1] == [B]  # z1's B never came back
    held.forget(B)
    assert held.keys == {"a": A, "c": ("z2", 1)}
    assert held.overdue(100.0 + CATCH_UP_S)[0] == [(A, "a", 10)]  # back, short of 20: fetch from 10
    held.give_up(A)
    assert held.overdue(100.0 + CATCH_UP_S) == ([], [])


def _two_episodes() -> list[tuple[str, bytes]]:
    """Episode 0 then 1, as a rig puts them: 30 poses each, the events between."""
    dt = 10_000_000
    out = [(EVENTS, event_payload(0, T0_NS, "episode_start", episode=0))]
    out += [(POSE, pose_payload(i, T0_NS + i * dt)) for i in range(30)]
    out += [(EVENTS, event_payload(1, T0_NS + 30 * dt, "episode_end", episode=0)),
            (EVENTS, event_payload(2, T0_NS + 31 * dt, "episode_start", episode=1))]
    out += [(POSE, pose_payload(i, T0_NS + (i + 2) * dt)) for i in range(30, 60)]
    return out


def test_a_lost_rigs_samples_wait_and_are_written_in_the_order_it_put_them(tmp_path):
    """Real samples of a real rig's publishers, handed to the intake as zenoh-ext brings them
    back after an outage: lost after the first 10 poses, then every pose before the events.
    Held until both streams have caught up (their caches' newest samples), then written in
    put order: each episode's file holds exactly its own samples, each once."""
    endpoint = loopback_endpoint(free_port())
    put = _two_episodes()
    rig = open_session(ZenohOptions(listen=(endpoint,)), listen_default=False)
    near = open_session(ZenohOptions(connect=(endpoint,), listen=(loopback_endpoint(free_port()),)), listen_default=False)
    try:
        samples = []
        subscribers = [near.declare_subscriber(k, samples.append) for k in (POSE, EVENTS)]
        with Publishers(rig, [POSE, EVENTS], cache=CacheBudget(10)) as publishers:
            publishers.wait_matched(TIMEOUT, threading.Event())
            for key, payload in put:
                publishers.put(key, payload)
            wait_until(lambda: len(samples) == len(put), TIMEOUT, "every sample")
            publisher = {k: publisher_of_sample(next(s for s in samples if str(s.key_expr) == k)) for k in (POSE, EVENTS)}
            newest = {k: max(s.source_info.source_sn for s in fetch_history(near, k, publisher=publisher[k], parameters="_max=1"))
                      for k in (POSE, EVENTS)}
        for s in subscribers:
            s.undeclare()
    finally:
        near.close()
        rig.close()
    assert newest == {POSE: 59, EVENTS: 2}
    recorder = Recorder(RecordOptions(out_dir=tmp_path / "rec", min_free_mb=0))
    intake = Intake(recorder)
    early = [s for s in samples if str(s.key_expr) == EVENTS][:1] + [s for s in samples if str(s.key_expr) == POSE][:10]
    for sample in early:  # before the outage: live
        intake.callback(sample)
    for key in (POSE, EVENTS):
        intake.lose(publisher[key], key)
    rest = [s for s in samples if all(s is not e for e in early)]
    for sample in rest:  # every pose first ...
        if str(sample.key_expr) == POSE:
            intake.callback(sample)
    intake.back(publisher[POSE], newest[POSE])
    assert sum(recorder.received.values()) == len(early)  # held: the events may still bring something older
    for sample in rest:  # ... then the events
        if str(sample.key_expr) == EVENTS:
            intake.callback(sample)
    assert sum(recorder.received.values()) == put.index((EVENTS, event_payload(2, T0_NS + 31 * 10_000_000, "episode_start",
                                                                               episode=1))) + 1  # up to the events' latest
    intake.back(publisher[EVENTS], newest[EVENTS])
    result = intake.close()
    files = sorted((tmp_path / "rec").glob("*.mcap"))
    assert [p.name for p in files] == ["X_000.mcap", "X_001.mcap"]
    boundary = put.index((EVENTS, event_payload(2, T0_NS + 31 * 10_000_000, "episode_start", episode=1)))
    assert [[(m.topic, m.data) for m in read_messages(p)] for p in files] == [put[:boundary], put[boundary:]]
    assert result.rejoins == 2 and result.duplicates == 0


def test_a_rig_whose_session_closes_is_lost_and_a_new_one_on_its_key_is_written_at_once(tmp_path):
    """The watch: a rig's publishers going away (their tokens deleted) are lost; a new rig on
    the same key (another session) is not the lost one back: its samples are written at once,
    and the lost one is waited for no longer."""
    endpoint = loopback_endpoint(free_port())
    near = open_session(ZenohOptions(listen=(endpoint,)), listen_default=False)
    recorder = Recorder(RecordOptions(out_dir=tmp_path / "rec", min_free_mb=0))
    intake = Intake(recorder)
    watch = PublisherWatch(near, ["teleop/**"], intake)
    seen = []
    subscribers = [near.declare_subscriber(POSE, intake.callback), near.declare_subscriber(POSE, seen.append)]
    try:
        for n, written in ((5, 5), (3, 8)):
            rig = open_session(ZenohOptions(connect=(endpoint,)), listen_default=False)
            try:
                with Publishers(rig, [POSE], cache=CacheBudget(10)) as publishers:
                    publishers.wait_matched(TIMEOUT, threading.Event())
                    for i in range(n):
                        publishers.put(POSE, pose_payload(i, T0_NS + i))
                    wait_until(lambda: recorder.received.get(POSE, 0) == written, TIMEOUT, f"{written} samples written")
                    publisher = publisher_of_sample(seen[-1])
                    assert not intake.is_lost(publisher)
            finally:
                rig.close()
            wait_until(lambda: intake.is_lost(publisher), TIMEOUT, "the publisher lost")
        watch.poll()
    finally:
        for subscriber in subscribers:
            subscriber.undeclare()
        watch.undeclare()
        near.close()
    result = intake.close()
    assert result.rejoins == 0 and result.counts[POSE] == 8


def test_beyond_the_hold_limit_the_earliest_are_written_and_counted():
    """A camera's backlog while the events have brought nothing: held up to the limit, then the
    earliest go out (counted as early) so that memory stays bounded."""
    held = HeldSamples(STEERING, limit_bytes=25)
    held.lose(A, "rig0/camera/head", last_sn=0)
    held.lose(B, "rig0/events", last_sn=0)
    for sn in range(1, 4):
        held.add(A, sn, ((sn * 10, "", sn), "rig0/camera/head", b"x" * 10, 0, None))
    assert [e[0][0] for e in held.ready()] == [10]  # 30 bytes held: one out, 20 left
    assert held.early == 1 and held.bytes == 20
    held.back(B, 0, now=0.0)
    assert [e[0][0] for e in held.ready()] == [20, 30] and held.early == 1 and held.bytes == 0


def test_a_publisher_met_after_the_start_is_held_until_its_cache_is_fetched(tmp_path):
    """A rig that published before the recorder met it (its first 20 poses only in its cache),
    then an episode_start and 10 poses live: every live sample, of either key, is held until
    the recorder has fetched the pose publisher's cache, then the file holds all in the order
    put, each once (zenoh-ext's own late-publisher history can drop the 20)."""
    endpoint = loopback_endpoint(free_port())
    rig = open_session(ZenohOptions(listen=(endpoint,)), listen_default=False)
    near = open_session(ZenohOptions(connect=(endpoint,), listen=(loopback_endpoint(free_port()),)), listen_default=False)
    recorder = Recorder(RecordOptions(out_dir=tmp_path / "rec", min_free_mb=0))
    intake = Intake(recorder)
    put = [(POSE, pose_payload(i, T0_NS + i)) for i in range(20)] + [(EVENTS, event_payload(0, T0_NS + 20, "episode_start"))]
    put += [(POSE, pose_payload(i, T0_NS + i + 1)) for i in range(20, 30)]
    try:
        with Publishers(rig, [POSE, EVENTS], cache=CacheBudget(10)) as publishers:
            for key, payload in put[:20]:  # nobody listens yet: only into the cache
                publishers.put(key, payload)
            live = []
            subscribers = [near.declare_subscriber(k, live.append) for k in (POSE, EVENTS)]
            publishers.wait_matched(TIMEOUT, threading.Event())
            for key, payload in put[20:]:
                publishers.put(key, payload)
            wait_until(lambda: len(live) == 11, TIMEOUT, "the live samples")
            publisher = publisher_of_sample(next(s for s in live if str(s.key_expr) == POSE))
            assert intake.meet(publisher, POSE)
            for sample in live:
                intake.callback(sample)
            assert recorder.received == {}  # all held until the cache is fetched, the event too
            intake.fetched(publisher, fetch_history(near, POSE, publisher=publisher, parameters="_sn=0.."))
            assert not intake.meet(publisher, POSE)  # written from now on: met once
            for subscriber in subscribers:
                subscriber.undeclare()
    finally:
        near.close()
        rig.close()
    result = intake.close()
    (path,) = sorted((tmp_path / "rec").glob("*.mcap"))
    assert [(m.topic, m.data) for m in read_messages(path)] == put
    assert result.duplicates == 0 and result.history == 30  # the cache's 20-29 came live: not taken from it


def test_a_forgotten_publishers_held_samples_keep_their_keys_later_samples_behind_them():
    """A publisher waited for no longer still has samples held: its key stays held, so that a
    later sample of the key (another publisher's) cannot be written ahead of them."""
    held = HeldSamples(STEERING)
    held.lose(A, "rig0/head/pose", last_sn=0)
    held.lose(B, "rig0/events", last_sn=0)
    held.add(A, 1, _held(10, 1, "rig0/head/pose"))
    held.forget(A)
    assert held.keys == {"rig0/events": B} and held.holds("rig0/head/pose") and held.ready() == []
    held.add(None, -1, _held(20, 1, "rig0/head/pose"))  # behind it, whoever sent it
    held.back(B, 0, now=0.0)
    assert [e[0][0] for e in held.ready()] == [10, 20] and not held.holds("rig0/head/pose")


def _samples_of(rigs: int, key: str, n: int) -> list[list]:
    """``n`` real zenoh samples on ``key`` from each of ``rigs`` rig sessions (advanced
    publishers, each its own source_info), as a recorder's subscriber receives them."""
    out = []
    for r in range(rigs):
        endpoint = loopback_endpoint(free_port())
        rig = open_session(ZenohOptions(listen=(endpoint,)), listen_default=False)
        near = open_session(ZenohOptions(connect=(endpoint,)), listen_default=False)
        try:
            samples: list = []
            subscriber = near.declare_subscriber(key, samples.append)
            with Publishers(rig, [key], cache=CacheBudget(10)) as publishers:
                publishers.wait_matched(TIMEOUT, threading.Event())
                for i in range(n):
                    publishers.put(key, pose_payload(r * n + i, T0_NS + (r * n + i) * 1_000_000))
                wait_until(lambda: len(samples) == n, TIMEOUT, f"rig {r}'s samples")
            subscriber.undeclare()
            out.append(samples)
        finally:
            near.close()
            rig.close()
    return out


def test_a_replaced_publishers_held_samples_are_written_before_its_successors(tmp_path):
    """A rig lost with samples held, then another publisher on its key (the rig restarted):
    the new samples wait behind the held ones; the file holds the key in the order put, and a
    reader in log-time order reads it in that order (no drop counted)."""
    first, second = _samples_of(2, POSE, 5)
    recorder = Recorder(RecordOptions(out_dir=tmp_path / "rec", min_free_mb=0))
    intake = Intake(recorder)
    intake.lose(publisher_of_sample(first[0]), POSE)
    intake.lose(("z-events", 1), EVENTS)  # its events catching up: the poses wait for them
    for sample in first + second:
        intake.callback(sample)
    assert recorder.received == {}  # the first rig's poses held; the second's wait behind them
    intake.forget(("z-events", 1))
    result = intake.close()
    (path,) = sorted((tmp_path / "rec").glob("*.mcap"))
    messages = list(read_messages(path))
    assert [m.data for m in messages] == [s.payload.to_bytes() for s in first + second]
    assert [m.log_time_ns for m in messages] == sorted(m.log_time_ns for m in messages)
    assert sum(result.drops.values()) == 0


def test_log_times_follow_the_write_order(tmp_path):
    """A sample stamped on arrival that reaches the lock after a later arrival was written is
    logged no earlier than it: a reader in log-time order sees the stream as it was written."""
    recorder = Recorder(RecordOptions(out_dir=tmp_path / "rec", min_free_mb=0))
    for seq, arrival_ns in ((0, T0_NS + 200), (1, T0_NS + 100), (2, T0_NS + 300)):
        recorder.write(POSE, pose_payload(seq, T0_NS + seq), arrival_ns)
    result = recorder.close()
    (path,) = sorted((tmp_path / "rec").glob("*.mcap"))
    assert [m.log_time_ns for m in read_messages(path)] == [T0_NS + 200, T0_NS + 200, T0_NS + 300]
    assert result.drops == {}


def test_a_met_publishers_cache_gives_only_what_did_not_come_live():
    """Met after the start: the cache's samples before its first live one are taken (only the
    cache has them); from that one on they come live, in order with the other keys, and the
    cache's copies, which could overtake samples still on their way, are left."""
    held = HeldSamples(STEERING)
    held.lose(A, "rig0/head/pose", last_sn=-1, met=True)
    for sn in (5, 6):
        held.add(A, sn, _held(sn * 10, sn, "rig0/head/pose"))
    assert held.gathering and held.ready(now=0.0) == []
    held.fetched(A, [(sn, _held(sn * 10, sn, "rig0/head/pose")) for sn in range(8)], now=0.0)
    assert [e[0][0] for e in held.ready(now=0.0)] == [0, 10, 20, 30, 40, 50, 60]  # not the cache's 70
    assert not held.gathering


def test_a_met_publisher_with_nothing_live_yet_waits_for_its_session_or_the_deadline():
    """Nothing of the met publisher came live yet: its cache is taken once its session's live
    samples have come past it (anything put later is on its way), else after CATCH_UP_S."""
    pose, tf = ("z1", 1), ("z1", 2)
    for passed_by in ("its session", "the deadline"):
        held = HeldSamples(STEERING)
        held.lose(tf, "rig0/tf", last_sn=-1, met=True)
        held.add(pose, 1, _held(10, 1, "rig0/head/pose"))  # another key of the rig, held meanwhile
        held.fetched(tf, [(0, _held(5, 0, "rig0/tf")), (1, _held(15, 1, "rig0/tf"))], now=100.0)
        assert held.ready(now=100.0) == []  # the cache's tf 1 (15) is newer than anything live: on its way?
        if passed_by == "its session":
            held.add(pose, 2, _held(20, 2, "rig0/head/pose"))
            out = held.ready(now=100.0)
        else:
            out = held.ready(now=100.0 + CATCH_UP_S)
        assert [e[0][0] for e in out] == ([5, 10, 15, 20] if passed_by == "its session" else [5, 10, 15]), passed_by
