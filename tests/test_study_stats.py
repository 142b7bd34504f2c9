"""replay.stats against scipy.stats and against a hand computation."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import stats as st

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
    assert res.p == pytest.approx(2 * (1 - 0.5 * (1 + math.erf(abs(res.z) / math.sqrt(2)))))
    assert res.z > 0  # y is the larger group


@pytest.mark.parametrize("seed", range(6))
def test_wilcoxon_matches_scipy(seed):
    rng = np.random.default_rng(seed)
    n = int(rng.integers(8, 30))
    x = np.round(rng.normal(5, 2, n), 1)  # rounding makes ties and zero differences
    y = np.round(x + rng.normal(0.5 * (seed % 3), 1, n), 1)
    ours = wilcoxon_signed_rank(x, y)
    ref = st.wilcoxon(x, y, method="approx", zero_method="wilcox", correction=False)
    assert abs(ours.z) == pytest.approx(abs(ref.zstatistic))
    assert ours.p == pytest.approx(ref.pvalue)


def test_wilcoxon_all_equal_is_no_difference():
    res = wilcoxon_signed_rank([1, 2, 3], [1, 2, 3])
    assert res.p == 1.0 and res.n_used == 0 and "no difference" in res.note


def test_wilcoxon_bad_input():
    with pytest.raises(ValueError, match="same non-zero length"):
        wilcoxon_signed_rank([1, 2], [1, 2, 3])
    with pytest.raises(ValueError, match="finite"):
        wilcoxon_signed_rank([1, float("nan")], [1, 2])


@pytest.mark.parametrize("seed", range(6))
def test_friedman_matches_scipy(seed):
    rng = np.random.default_rng(100 + seed)
    n, k = int(rng.integers(5, 20)), int(rng.integers(3, 5))
    data = np.round(rng.normal(0, 1, (n, k)) + np.arange(k) * 0.3 * (seed % 3), 1 if seed % 2 else 3)
    ours = friedman([data[:, j] for j in range(k)])
    ref = st.friedmanchisquare(*[data[:, j] for j in range(k)])
    assert ours.statistic == pytest.approx(ref.statistic)
    assert ours.p == pytest.approx(ref.pvalue)
    assert ours.df == k - 1 and ours.n == n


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
    with pytest.raises(ValueError, match="at least 3 groups"):
        friedman({"A": [1], "B": [2]})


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
