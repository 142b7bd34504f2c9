"""utils.pacing: the pacer's schedule on a fake clock (message time / rate from the origin,
late messages due at once, never catching up), its stop, and one short run on the real clock."""

import threading
import time

import numpy as np
import pytest

from teleop_aog.utils.pacing import NS, Pacer


class FakeClock:
    """A wall clock in ns that moves only when told (or when :class:`FakeStop` waits)."""

    def __init__(self, now_ns: int = 5 * NS) -> None:
        self.now_ns = now_ns

    def __call__(self) -> int:
        return self.now_ns


class FakeStop:
    """A stop event whose waits advance the fake clock by the whole timeout (never set early)."""

    def __init__(self, clock: FakeClock, set_after: int | None = None) -> None:
        self.clock, self.waits, self.set_after = clock, [], set_after

    def is_set(self) -> bool:
        return self.set_after is not None and len(self.waits) >= self.set_after

    def wait(self, timeout: float | None = None) -> bool:
        self.waits.append(timeout)
        self.clock.now_ns += round(timeout * NS)
        return self.is_set()


@pytest.mark.parametrize("seed", range(10))
def test_each_message_goes_out_at_its_time_over_the_rate(seed):
    rng = np.random.default_rng(seed)
    rate = float(rng.choice([0.5, 1.0, 2.0, rng.uniform(0.1, 10)]))
    origin = int(rng.integers(0, 10**12))
    times = origin + np.cumsum(rng.integers(0, 50_000_000, 200))
    clock = FakeClock()
    pacer = Pacer(origin, rate, clock=clock)
    start, stop = clock.now_ns, FakeStop(clock)
    for t in times.tolist():
        if rng.random() < 0.1:  # the sender stalls now and then
            clock.now_ns += int(rng.integers(0, 200_000_000))
        expected_due = start + (t - origin) / rate
        assert pacer.due_ns(t) == pytest.approx(expected_due, abs=1)
        before = clock.now_ns
        assert not pacer.wait_for(t, stop)
        # sent when due, or at once when a stall made it late: never early, never waiting to catch up
        assert clock.now_ns == pytest.approx(max(before, expected_due), abs=1)
    assert all(w > 0 for w in stop.waits)


def test_a_late_message_is_due_now_and_the_schedule_keeps_its_origin():
    clock = FakeClock()
    pacer = Pacer(1_000, 2.0, clock=clock)
    clock.now_ns += 3 * NS  # 3 s stall: messages up to 6 s of message time are late
    stop = FakeStop(clock)
    assert pacer.delay_s(1_000 + 4 * NS) == 0.0 and not pacer.wait_for(1_000 + 4 * NS, stop) and stop.waits == []
    assert pacer.delay_s(1_000 + 8 * NS) == pytest.approx(1.0)
    assert not pacer.wait_for(1_000 + 8 * NS, stop) and stop.waits == [pytest.approx(1.0)]


def test_rate_zero_sends_everything_at_once_and_negative_is_refused():
    clock = FakeClock()
    pacer = Pacer(0, 0.0, clock=clock)
    stop = FakeStop(clock)
    assert all(pacer.delay_s(t) == 0.0 and not pacer.wait_for(t, stop) for t in (0, NS, 10**15))
    assert stop.waits == []
    with pytest.raises(ValueError, match="rate must be >= 0"):
        Pacer(0, -1.0)
    with pytest.raises(ValueError, match="rate must be >= 0"):
        Pacer(0, float("nan"))


def test_stop_ends_the_wait_and_is_reported_when_nothing_waits():
    clock = FakeClock()
    pacer = Pacer(0, 1.0, clock=clock)
    stop = FakeStop(clock, set_after=1)
    assert pacer.wait_for(NS, stop)  # set during the wait
    assert pacer.wait_for(0, stop) and len(stop.waits) == 1  # already set: no wait, still True


def test_on_the_real_clock_a_tenth_of_a_second_at_rate_two():
    pacer, stop = Pacer(0, 2.0), threading.Event()
    started = time.monotonic()
    for t in range(0, NS // 5 + 1, NS // 50):  # 0.2 s of message time
        assert not pacer.wait_for(t, stop)
    assert 0.1 <= time.monotonic() - started < 1.0
    stop.set()
    assert pacer.wait_for(10 * NS, stop)  # returns at once with the stop already set
