"""utils.hysteresis: the state machine and the array function give the same states, and both
follow the rule (on strictly above ``on``, off strictly below ``off``, else kept)."""

import numpy as np
import pytest

from teleop_aog.utils.hysteresis import OFF_BELOW, ON_ABOVE, Hysteresis, hysteresis


def _signal(rng: np.random.Generator, n: int, on: float, off: float) -> np.ndarray:
    """A random walk folded into [0, 1], with the thresholds themselves, NaNs, 0 and 1 mixed in."""
    v = np.abs((np.cumsum(rng.normal(0, 0.15, n)) + 1) % 2 - 1)
    kind = rng.integers(0, 20, n)
    for k, value in enumerate((on, off, np.nan, 0.0, 1.0)):
        v[kind == k] = value
    return v


@pytest.mark.parametrize("seed", range(20))
def test_the_object_and_the_array_function_agree_on_random_signals(seed):
    rng = np.random.default_rng(seed)
    off = float(rng.uniform(0.0, 0.9))
    on = float(rng.uniform(off + 0.01, 1.0))
    initial = bool(rng.integers(2))
    values = _signal(rng, int(rng.integers(0, 400)), on, off)
    machine = Hysteresis(on, off, initial)
    stepped = [machine.update(v) for v in values.tolist()]
    assert hysteresis(values, on, off, initial).tolist() == stepped
    # and each state follows the rule from the one before it
    before = [initial, *stepped[:-1]]
    for prev, v, now in zip(before, values.tolist(), stepped):
        assert now == (v > on if not prev else not v < off)


def test_the_thresholds_themselves_and_between_keep_the_state():
    values = [0.6, 0.61, 0.6, 0.45, 0.4, 0.39, 0.4, 0.5, 0.601, float("nan"), 0.0]
    expected = [False, True, True, True, True, False, False, False, True, True, False]
    assert (ON_ABOVE, OFF_BELOW) == (0.6, 0.4)
    assert hysteresis(values).tolist() == expected
    h = Hysteresis()
    assert [h.update(v) for v in values] == expected


def test_empty_and_initially_on():
    assert hysteresis([]).shape == (0,) and hysteresis([]).dtype == bool
    assert hysteresis([0.5, 0.3], initial=True).tolist() == [True, False]
    h = Hysteresis(initial=True)
    assert h.state and h.update(0.5) and not h.update(0.3)


@pytest.mark.parametrize("on, off", [(0.4, 0.6), (0.5, 0.5), (1.1, 0.2), (0.8, -0.1)])
def test_thresholds_out_of_order_or_range_are_refused(on, off):
    with pytest.raises(ValueError, match="expected 0 <= off < on <= 1"):
        Hysteresis(on, off)
    with pytest.raises(ValueError, match="expected 0 <= off < on <= 1"):
        hysteresis([0.5], on, off)
