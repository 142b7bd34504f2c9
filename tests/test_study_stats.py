"""replay.stats: the tests (run by scipy.stats) computed by hand on paper-sized inputs, the
paper's own printed numbers reproduced, and the guards for what scipy cannot take."""

from __future__ import annotations

import math

import numpy as np
import pytest

from teleop_aog.replay.stats import (
    PAPER,
    PLAN,
    fit_landscape,
    format_p,
    friedman,
    friedman_min_p,
    landscape,
    paper_tests,
    wilcoxon_min_p,
    wilcoxon_signed_rank,
)


def _normal_p(z: float) -> float:
    """Two-sided p of a standard normal Z, from math.erf."""
    return 2 * (1 - 0.5 * (1 + math.erf(abs(z) / math.sqrt(2))))


def test_wilcoxon_z_by_hand():
    # d = y - x = [1, -2, 3, 3, 0, 5]: the zero is dropped, n = 5; |d| ranks 1, 2, 3.5, 3.5, 5
    x = np.array([0, 2, 0, 1, 4, 0.0])
    y = np.array([1, 0, 3, 4, 4, 5.0])
    res = wilcoxon_signed_rank(x, y, ("x", "y"))
    w_plus = 1 + 3.5 + 3.5 + 5
    var = 5 * 6 * 11 / 24 - (2**3 - 2) / 48
    assert res.statistic == pytest.approx(w_plus)
    assert res.z == pytest.approx((w_plus - 5 * 6 / 4) / math.sqrt(var))
    assert res.n == 6 and res.n_used == 5
    assert res.p == pytest.approx(_normal_p(res.z))
    assert res.z > 0  # y is the larger group
    assert "rough" in res.note  # fewer than 10 non-zero pairs: computed, with a warning


# N = 14 pairs whose differences d = y - x give the paper's Z values (Section V-D-2): the ranks
# of |d|, ties averaged, and the tie sizes t written out, so Z is computed here by hand.
PAPER_WILCOXON = [
    # (groups, d, W+, non-zero n, tie sizes, the paper's text)
    (("A", "D"), [1] * 7 + [2] * 5 + [3, 4], 105, 14, (7, 5), "Z = 3.359, p < .001"),
    (("B", "E"), [1] * 6 + [2] * 4 + [3] * 3 + [4], 105, 14, (6, 4, 3), "Z = 3.336"),
    (("C", "F"), [1] * 12 + [2, 3], 105, 14, (12,), "Z = 3.556"),
    # one zero (dropped: n = 13) and two negative |d| = 2 (ranks 4 each: W- = 8, W+ = 91 - 8)
    (("D", "E"), [-2, -2, 0] + [2] * 5 + [3] * 3 + [4] * 3, 83, 13, (7, 3, 3), "Z = 2.673"),
    (("E", "F"), [1] * 12 + [2, 2], 105, 14, (12, 2), "Z = 3.557, p < .001"),
]


@pytest.mark.parametrize("groups, d, w_plus, n, ties, paper", PAPER_WILCOXON, ids=["-".join(g) for g, *_ in PAPER_WILCOXON])
def test_wilcoxon_paper_sized_by_hand(groups, d, w_plus, n, ties, paper):
    x = np.full(14, 3.0)
    y = x + np.array(d, dtype=float)
    res = wilcoxon_signed_rank(x, y, groups)
    var = n * (n + 1) * (2 * n + 1) / 24 - sum(t**3 - t for t in ties) / 48
    z = (w_plus - n * (n + 1) / 4) / math.sqrt(var)
    assert res.statistic == pytest.approx(w_plus) and res.n_used == n and res.n == 14
    assert res.z == pytest.approx(z) and res.z > 0  # the second group is the larger
    assert res.p == pytest.approx(_normal_p(z))
    assert res.text().startswith(paper) and res.note == ""
    flipped = wilcoxon_signed_rank(y, x)  # the groups swapped: Z changes sign, p does not
    assert flipped.z == pytest.approx(-z) and flipped.p == pytest.approx(res.p)
    assert flipped.statistic == pytest.approx(n * (n + 1) / 2 - w_plus)  # W+ of the swap is W-


def test_wilcoxon_all_equal_is_no_difference():
    res = wilcoxon_signed_rank([1, 2, 3], [1, 2, 3])
    assert res.p == 1.0 and res.n_used == 0 and res.z == 0.0 and res.statistic == 0.0 and "no difference" in res.note


def test_wilcoxon_bad_input():
    with pytest.raises(ValueError, match="same non-zero length"):
        wilcoxon_signed_rank([1, 2], [1, 2, 3])
    with pytest.raises(ValueError, match="finite"):
        wilcoxon_signed_rank([1, float("nan")], [1, 2])


def _blocks(*rankings: tuple[tuple[float, ...], int]) -> list[np.ndarray]:
    """Three related groups from (the scores of one block, how many such blocks)."""
    rows = np.array([r for r, count in rankings for _ in range(count)], dtype=float)
    return [rows[:, j] for j in range(3)]


def test_friedman_paper_numbers_by_hand():
    # 14 blocks: rank sums 14, 30, 40 -> chi2 = 12/(14*3*4) * (14^2 + 30^2 + 40^2) - 3*14*4 = 172/7
    high = friedman(_blocks(((1, 2, 3), 12), ((1, 3, 2), 2)))
    assert high.statistic == pytest.approx(172 / 7) and high.p == pytest.approx(math.exp(-172 / 14))
    assert high.text() == "χ²(2, N = 14) = 24.571, p < .001" == PAPER[("friedman", ("D", "E", "F"))]
    # two of each of the six rankings and (1, 2, 3) twice: rank sums 26, 28, 30 -> chi2 = 4/7
    perms = [((1, 2, 3), 4), ((1, 3, 2), 2), ((2, 1, 3), 2), ((2, 3, 1), 2), ((3, 1, 2), 2), ((3, 2, 1), 2)]
    low = friedman(_blocks(*perms))
    assert low.statistic == pytest.approx(4 / 7) and low.p == pytest.approx(math.exp(-2 / 7))
    assert low.text() == "χ²(2, N = 14) = .571, p = .751" == PAPER[("friedman", ("A", "B", "C"))]
    # ties: 4 of the blocks tie E and F (ranks 1, 2.5, 2.5), the rank sums stay 14, 30, 40;
    # tie correction 1 - 4 (2^3 - 2) / (14 (3^3 - 3)) = 13/14
    tied = friedman(_blocks(((1, 2, 3), 10), ((1, 2, 2), 4)))
    assert tied.statistic == pytest.approx(172 / 7 / (13 / 14))
    assert tied.p == pytest.approx(math.exp(-tied.statistic / 2)) and tied.df == 2 and tied.n == 14


def test_friedman_by_hand_and_text():
    # 4 blocks, 3 groups, no ties: rank sums 4, 8, 12 -> chi2 = 12/(4*3*4)*(16+64+144) - 3*4*4 = 8
    data = {"A": [1, 1, 1, 1], "B": [2, 2, 2, 2], "C": [3, 3, 3, 3]}
    res = friedman(data)
    assert res.statistic == pytest.approx(8.0)
    assert res.p == pytest.approx(math.exp(-8.0 / 2))  # chi2 with 2 df: sf = exp(-x/2)
    assert res.text() == "χ²(2, N = 4) = 8.000, p = .018"


def test_friedman_all_tied_and_bad_input():
    res = friedman({"A": [1, 2], "B": [1, 2], "C": [1, 2]})
    assert res.p == 1.0 and res.statistic == 0.0 and "tied" in res.note
    # one tied block is no degenerate case: rank sums 3, 4, 5 -> 12/24 * 50 - 24 = 1, over 1 - 24/48
    some = friedman({"A": [1, 1], "B": [1, 2], "C": [1, 3]})
    assert some.statistic == pytest.approx(1 / (1 - 24 / 48)) and some.note == ""
    with pytest.raises(ValueError, match="at least 3 groups"):
        friedman({"A": [1], "B": [2]})


def test_every_trial_failed_is_no_difference_not_nan():
    # all utilities 0 (every trial failed): scipy's statistics are 0 / 0 there, ours p = 1
    results = paper_tests({s: [0.0] * 14 for s in "ABCDEF"})
    assert len(results) == len(PLAN)
    assert all(r.p == 1.0 and r.statistic == 0.0 and "no difference" in r.note for r, _ in results)
    assert all(math.isfinite(v) for r, _ in results for v in (r.p, r.statistic, r.z or 0.0))


def test_format_p_is_paper_style():
    assert format_p(0.0004) == "p < .001"
    assert format_p(0.751) == "p = .751"
    assert format_p(1.0) == "p = 1.000"


def test_paper_tests_run_the_plan():
    rng = np.random.default_rng(7)
    util = {s: list(rng.normal(i, 1, 14)) for i, s in enumerate("ABCDEF")}
    results = paper_tests(util)
    assert [(r.test, r.groups) for r, _ in results] == [(t, g) for t, g, _ in PLAN]
    assert set(PAPER) == {(t, g) for t, g, _ in PLAN}
    assert all(r.n == 14 for r, _ in results)
    # a subset of scenes runs only the tests it can
    assert [r.groups for r, _ in paper_tests({"A": util["A"], "D": util["D"]})] == [("A", "D")]


def test_landscape_recovers_a_bilinear_surface():
    a = np.array([0.2, 0.6, 0.95, 0.2, 0.6, 0.95])
    b = np.array([0.2, 0.2, 0.2, 0.9, 0.9, 0.9])
    true = np.array([1.0, -0.5, 2.0, 3.0])
    coef = fit_landscape(a, b, landscape(true, a, b))
    assert coef == pytest.approx(true)


def test_smallest_reachable_p():
    for n in (3, 5, 6, 14):
        assert wilcoxon_min_p(n) == pytest.approx(wilcoxon_signed_rank(np.zeros(n), np.arange(1.0, n + 1)).p)
    assert wilcoxon_min_p(4) > 0.05 > wilcoxon_min_p(5)
    data = {"A": [1, 1, 1], "B": [2, 2, 2], "C": [3, 3, 3]}
    assert friedman_min_p(3, 3) == pytest.approx(friedman(data).p)
