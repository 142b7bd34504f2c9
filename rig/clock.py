"""The page's clock on the host's: a ping-pong estimate of the offset (Cristian's method).

The server sends ``ping`` at host time ``s0`` (ns); the page answers with its
``performance.now()`` ``c`` (ms, the timeline its XR frame times are on); the answer arrives at
``s1``. The page read its clock somewhere inside ``[s0, s1]``, so

    offset = (s0 + s1) / 2 - c        host_ns = page_ms * 1e6 + offset

is right within ``(s1 - s0) / 2``, whatever the two directions' delays are. Of the samples of
the last :attr:`ClockOffset.window_s` seconds the one with the shortest round trip is used
(the least queued, so the tightest bound), and its bound grows with its age by
:data:`SKEW_BOUND` (quartz clocks drift apart by up to tens of parts per million), so a newer
sample with a slightly longer round trip takes over when it is the tighter bound.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field

#: Bound on the drift of the headset's clock against the host's (50 ppm).
SKEW_BOUND = 50e-6


@dataclass(frozen=True)
class ClockSample:
    """One ping-pong: host send and receive times (ns) and the page's time (ms) in between."""

    host_sent_ns: int
    page_ms: float
    host_received_ns: int

    @property
    def round_trip_ns(self) -> int:
        return self.host_received_ns - self.host_sent_ns

    @property
    def offset_ns(self) -> int:
        # integers: an epoch time in ns is past float64's exact range
        return (self.host_sent_ns + self.host_received_ns) // 2 - round(self.page_ms * 1e6)

    def bound_ns(self, now_ns: int) -> float:
        """Half the round trip, plus the drift possible since the sample was taken."""
        return self.round_trip_ns / 2 + SKEW_BOUND * max(0, now_ns - self.host_received_ns)


@dataclass
class ClockOffset:
    """The offset estimate over a sliding window of ping-pong samples (module docstring)."""

    window_s: float = 10.0
    samples: deque = field(default_factory=deque)
    _best: ClockSample | None = None

    def add(self, sample: ClockSample) -> None:
        """Take one ping-pong (a negative round trip, from a clock stepped meanwhile, is ignored)."""
        if sample.round_trip_ns < 0:
            return
        self.samples.append(sample)
        horizon = sample.host_received_ns - int(self.window_s * 1e9)
        while self.samples and self.samples[0].host_received_ns < horizon:
            self.samples.popleft()
        now = sample.host_received_ns
        self._best = min(self.samples, key=lambda s: s.bound_ns(now))

    def reset(self) -> None:
        """Forget every sample (a new page: a new ``performance.now()`` origin)."""
        self.samples.clear()
        self._best = None

    @property
    def ready(self) -> bool:
        return self._best is not None

    @property
    def offset_ns(self) -> int:
        if self._best is None:
            raise ValueError("no clock sample yet")
        return self._best.offset_ns

    def uncertainty_ns(self, now_ns: int) -> float:
        """How far the true offset may be from :attr:`offset_ns` (the chosen sample's bound)."""
        if self._best is None:
            raise ValueError("no clock sample yet")
        return self._best.bound_ns(now_ns)

    def to_host_ns(self, page_ms: float) -> int:
        """A page time (ms) on the host clock (ns since the epoch)."""
        return round(page_ms * 1e6) + self.offset_ns
