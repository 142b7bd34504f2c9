"""Pacing timestamped output against the wall clock: the one rule behind ``teleop stream``
(``recorder/stream.py``, a recording at its original timing) and ``teleop synth --publish``
(``fixtures/synth.py``, synthetic demos as a live rig would send them).

A :class:`Pacer` maps a message's time (ns on the source's own clock) to the monotonic wall
clock: message time ``t`` is due ``(t - origin) / rate`` after the pacer was made, so ``rate``
2.0 plays twice as fast and 0 sends everything at once. A message already late is due now:
the pacer never sleeps to catch up or skips ahead, so the schedule keeps its origin and a
stall delays only the messages sent during it.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Protocol

NS = 1_000_000_000


class Stop(Protocol):
    """What :meth:`Pacer.wait_for` waits on (a :class:`threading.Event`)."""

    def is_set(self) -> bool: ...

    def wait(self, timeout: float | None = None) -> bool: ...


class Pacer:
    """Message time -> wall clock at ``rate`` x real time, from ``origin_ns`` at the moment it
    is made (module docstring). ``clock`` is the wall clock in ns (``time.monotonic_ns``)."""

    def __init__(self, origin_ns: int, rate: float, *, clock: Callable[[], int] = time.monotonic_ns) -> None:
        if not rate >= 0:
            raise ValueError(f"Pacer: rate must be >= 0 (0 = no pacing), got {rate}")
        self.origin_ns, self.rate, self._clock = origin_ns, rate, clock
        self.wall0_ns = clock()

    def due_ns(self, t_ns: int) -> float:
        """When message time ``t_ns`` is due on the wall clock, ns (now, at ``rate`` 0)."""
        if self.rate == 0:
            return float(self._clock())
        return self.wall0_ns + (t_ns - self.origin_ns) / self.rate

    def delay_s(self, t_ns: int) -> float:
        """Seconds until message time ``t_ns`` is due (0 if it is already)."""
        return max(0.0, (self.due_ns(t_ns) - self._clock()) / NS)

    def wait_for(self, t_ns: int, stop: Stop) -> bool:
        """Wait until message time ``t_ns`` is due; True if ``stop`` was set (meanwhile or before)."""
        delay = self.delay_s(t_ns)
        if delay > 0:
            return stop.wait(delay)
        return stop.is_set()
