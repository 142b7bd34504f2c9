"""replay.stats: the tests (run by scipy.stats) computed by hand on paper-sized inputs, the
paper's own printed numbers reproduced, the effect sizes and their bootstrap intervals, and
the guards for what scipy cannot take."""

from __future__ import annotations

import math

import numpy as np
import pytest

from teleop_aog.study.stats import (
    PAPER,
    PLAN,
    bootstrap_ci,
    effect_size,
    exact_wilcoxon_p,
    fit_landscape,
    format_p,
    friedman,
    friedman_min_p,
    kendall_w,
    landscape,
    paired_difference,
    paper_tests,
    rank_biserial,
    spearman,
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
    rows = paper_tests({s: [0.0] * 6 for s in "ABCDEF"})
    assert len(rows) == len(PLAN)
    assert all(r.result.p == 1.0 and r.result.statistic == 0.0 and "no difference" in r.result.note for r in rows)
    assert all(math.isfinite(v) for r in rows for v in (r.result.p, r.result.statistic, r.result.z or 0.0))
    assert all(r.effect.estimate == r.effect.low == r.effect.high == 0.0 and r.effect.note for r in rows)


def test_format_p_is_paper_style():
    assert format_p(0.0004) == "p < .001"
    assert format_p(0.751) == "p = .751"
    assert format_p(1.0) == "p = 1.000"


def test_paper_tests_run_the_plan():
    rng = np.random.default_rng(7)
    util = {s: list(rng.normal(i, 1, 8)) for i, s in enumerate("ABCDEF")}
    rows = paper_tests(util)
    assert [(r.result.test, r.result.groups) for r in rows] == [(t, g) for t, g, _ in PLAN]
    assert set(PAPER) == {(t, g) for t, g, _ in PLAN}
    assert all(r.result.n == 8 for r in rows)
    for r in rows:  # each test carries its effect size: a paired mean difference or Kendall's W
        kind = "mean difference" if r.result.test == "wilcoxon" else "Kendall's W"
        assert r.effect.kind == kind and r.effect.low <= r.effect.estimate <= r.effect.high
        assert (r.rank_biserial is None) == (r.result.test == "friedman")
    ad = rows[0]
    assert ad.effect.estimate == pytest.approx(np.mean(np.subtract(util["D"], util["A"])))
    assert ad.p_exact == pytest.approx(exact_wilcoxon_p(util["A"], util["D"]))
    # a subset of scenes runs only the tests it can
    assert [r.result.groups for r in paper_tests({"A": util["A"], "D": util["D"]})] == [("A", "D")]
    # the same scores and seed give the same intervals
    again = paper_tests(util)
    assert [r.effect for r in again] == [r.effect for r in rows]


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


def test_rank_biserial_by_hand():
    # d = [1, -2, 3, 4]: ranks of |d| 1, 2, 3, 4; W+ = 8, W- = 2, n (n + 1) / 2 = 10
    assert rank_biserial([0, 0, 0, 0], [1, -2, 3, 4]) == pytest.approx((8 - 2) / 10)
    assert rank_biserial([0, 0, 0], [1, 2, 3]) == 1.0 and rank_biserial([1, 2, 3], [0, 0, 0]) == -1.0
    assert rank_biserial([1, 2], [1, 2]) == 0.0  # no difference


def test_kendall_w_by_hand():
    # every block ranks A < B < C: perfect concordance, W = 1; the Friedman chi2 is n (k - 1)
    assert kendall_w([1, 1, 1, 1], [2, 2, 2, 2], [3, 3, 3, 3]) == pytest.approx(1.0)
    # 2 blocks that disagree exactly (ranks 1 2 3 and 3 2 1): rank sums 4, 4, 4, W = 0
    assert kendall_w([1, 3], [2, 2], [3, 1]) == pytest.approx(0.0)
    # 3 blocks, rank sums R = (4, 5, 9): chi2 = 12 / (3 * 3 * 4) * (16 + 25 + 81) - 3 * 3 * 4 = 4.667, W = chi2 / 6
    assert kendall_w([1, 2, 1], [2, 1, 2], [3, 3, 3]) == pytest.approx((12 / 36 * 122 - 36) / 6)


def test_paired_difference_and_its_interval():
    x = np.array([1.0, 2.0, 3.0, 4.0, 5.0, 6.0])
    y = x + np.array([0.5, 1.5, 1.0, 2.0, 0.0, 1.0])
    e = paired_difference(x, y, seed=3)
    assert e.estimate == pytest.approx(1.0) and e.low < 1.0 < e.high and e.high - e.low < 2.0
    assert e == paired_difference(x, y, seed=3)  # seeded
    flat = paired_difference(x, x + 2.0)  # every difference equal: the interval is the point
    assert (flat.estimate, flat.low, flat.high) == (2.0, 2.0, 2.0) and "equal" in flat.note


def test_bootstrap_interval_covers_the_mean_at_about_its_level():
    # 200 samples of 8 from N(0, 1): the BCa 95 % interval of the mean should cover 0 in
    # roughly 95 % of them (BCa is a little liberal at n = 8: accept 82-99 %)
    rng = np.random.default_rng(11)
    covered = 0
    for k in range(200):
        v = rng.normal(0.0, 1.0, 8)
        low, high, _ = bootstrap_ci((v,), np.mean, n_resamples=999, seed=k)
        covered += low <= 0.0 <= high
    assert 0.82 <= covered / 200 <= 0.99, covered
    low, high, note = bootstrap_ci((np.array([1.0, 2.0]),), np.mean)
    assert low == high == 1.5 and "only 2" in note


def test_effect_size_of_a_friedman_triple():
    rng = np.random.default_rng(5)
    groups = [rng.normal(m, 0.3, 8) for m in (0.0, 1.0, 2.0)]
    e = effect_size("friedman", groups)
    assert e.kind == "Kendall's W" and e.estimate == pytest.approx(kendall_w(*groups)) and 0 <= e.low <= e.estimate <= e.high <= 1


def test_exact_wilcoxon_p():
    # n = 6 differences of one sign, no ties: the exact two-sided p is 2 / 2^6
    assert exact_wilcoxon_p(np.zeros(6), np.arange(1.0, 7.0)) == pytest.approx(2 / 64)
    assert exact_wilcoxon_p(np.zeros(3), [1.0, 1.0, 2.0]) is None  # a tie: no exact distribution
    assert exact_wilcoxon_p(np.zeros(3), [0.0, 1.0, 2.0]) is None  # a zero difference


def test_spearman():
    x = np.arange(10.0)
    r = spearman(x, -x**3)
    assert r.rho == pytest.approx(-1.0) and r.p < 0.001 and r.n == 10 and r.low <= r.rho <= r.high
    assert spearman(x, np.ones(10)) is None and spearman([1.0, 2.0], [2.0, 1.0]) is None
