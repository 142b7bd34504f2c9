"""Debouncing a signal in [0, 1] into on/off with two thresholds: how a grip or trigger value
becomes a closed or open hand. The one rule behind the rig's grasp and release events and its
calibration touches (``rig/bridge.py``), the learner's segmentation from the grip alone
(``learner/segment.py``) and the clutch and gripper of live teleoperation (``replay/live.py``),
so a hand closes at the same sample everywhere.

The state turns on at a value strictly above ``on`` and off at a value strictly below ``off``;
any other value (between the thresholds, exactly at one, NaN) keeps it. :class:`Hysteresis`
is the state machine for a live stream, one value at a time; :func:`hysteresis` gives the same
states for a whole recorded signal at once.
"""

from __future__ import annotations

import numpy as np

#: The thresholds every caller uses: 0.5 means holding, +-0.1 of hysteresis around it.
ON_ABOVE, OFF_BELOW = 0.6, 0.4


def _check(on: float, off: float) -> None:
    if not 0.0 <= off < on <= 1.0:
        raise ValueError(f"Hysteresis: expected 0 <= off < on <= 1, got off={off}, on={on}")


class Hysteresis:
    """A debounced on/off signal: on above ``on``, off below ``off`` (module docstring).

    ``state`` is the current state (``initial`` before any value).
    """

    def __init__(self, on: float = ON_ABOVE, off: float = OFF_BELOW, initial: bool = False) -> None:
        _check(on, off)
        self.on, self.off = on, off
        self.state = initial

    def update(self, value: float) -> bool:
        """The state after ``value``."""
        if not self.state and value > self.on:
            self.state = True
        elif self.state and value < self.off:
            self.state = False
        return self.state


def hysteresis(values, on: float = ON_ABOVE, off: float = OFF_BELOW, initial: bool = False) -> np.ndarray:
    """The state after each of ``values`` (N,): (N,) bool, what :meth:`Hysteresis.update`
    returns for them in order from ``initial``.

    A value above ``on`` sets the state, one below ``off`` clears it, and every other keeps
    the state of the last one that did, so each sample's state is that of the latest setting
    or clearing value at or before it.
    """
    _check(on, off)
    v = np.asarray(values, dtype=float).reshape(-1)
    decided = np.where(v > on, 1, np.where(v < off, 0, -1))  # NaN compares False both ways: -1
    index = np.where(decided >= 0, np.arange(len(v)), -1)
    last = np.maximum.accumulate(index) if len(v) else index
    return np.where(last >= 0, decided[last] == 1, bool(initial))
