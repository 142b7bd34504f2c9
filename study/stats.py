"""The study's statistics, as the paper's Section V-D-2 reports them: pure functions on per-trial
utility scores. ``scipy.stats`` runs the tests; this module picks their options, guards the
inputs they cannot take and formats the results the paper's way (no pybullet).

- :func:`wilcoxon_signed_rank`: paired two-sided Wilcoxon signed-rank test with the normal
  approximation (``scipy.stats.wilcoxon``): ``d_i = y_i - x_i``; zero differences dropped
  (Wilcoxon's method, ``n`` = the non-zero pairs); ranks of ``|d_i|`` with ties averaged;
  ``W+`` = the sum of the ranks of the positive ``d_i``;

  .. math:: Z = \\frac{W^+ - n(n+1)/4}{\\sqrt{n(n+1)(2n+1)/24 - \\sum_t (t^3 - t)/48}}

  (``t`` = the size of each group of tied ``|d_i|``), no continuity correction, and the
  two-sided ``p = 2 (1 - \\Phi(|Z|))``: the SPSS-style Z the paper quotes. The paper prints
  ``|Z|``; the sign kept here says which group is larger (positive: the second).
- :func:`friedman`: Friedman's test over k related groups (``scipy.stats.friedmanchisquare``;
  blocks = trials, ranks within each block with ties averaged),

  .. math:: \\chi^2 = \\frac{12}{n k (k+1)} \\sum_j R_j^2 - 3 n (k+1)

  divided by the tie correction ``1 - \\sum (t^3 - t) / (n (k^3 - k))``, ``df = k - 1``,
  ``p`` from the chi-square distribution.
- :func:`paper_tests`: the paper's eight tests on a ``{scene: scores}`` table (the study
  passes one score per replication: the mean of its trials), each with an effect size and its
  bootstrap 95 % CI (:func:`effect_size`) and, for the Wilcoxon tests, the exact p.
- Effect sizes: :func:`paired_difference` (the mean paired difference, ``y - x``),
  :func:`rank_biserial` (the matched-pairs rank-biserial correlation
  ``r = (W^+ - W^-) / (n(n+1)/2)``, in [-1, 1]), :func:`kendall_w` (Kendall's coefficient of
  concordance for the Friedman test, ``W = chi^2 / (n (k - 1))``, in [0, 1]); confidence
  intervals by :func:`bootstrap_ci` (``scipy.stats.bootstrap``, BCa, 9,999 resamples, seeded;
  resampling the pairs or blocks, i.e. the replications).
- Power: :func:`mde_paired`, the minimum detectable effect of a paired comparison at 80 %
  power from the paired differences' own SD (the two-sided paired t-test at alpha = .05,
  exact by the noncentral t distribution; the Wilcoxon test's asymptotic efficiency against
  it is 3/pi = 0.955 for normal differences, so its MDE is about 2 % larger), and
  :func:`replications_for`, the fewest replications whose MDE is at most a target.
- :func:`spearman`: Spearman's rho with its p and a bootstrap CI (the KETF against the outcome).
- :func:`fit_landscape`: the Fig. 8a surface, ``U = c0 + c1 alpha + c2 beta + c3 alpha beta``
  by least squares over the scene means.

Degenerate inputs, where scipy's statistic is 0 / 0 (every pair equal; every block tied
across the groups), give ``statistic 0, p = 1`` and a note instead of NaN: "no difference
observed" is a result, and a NaN p is false in every comparison (``p >= .05`` included, so
the report would call it significant).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import stats as st

#: The paper's results (Section V-D-2) as it prints them, to print beside ours.
PAPER = {
    ("wilcoxon", ("A", "D")): "Z = 3.359, p < .001",
    ("wilcoxon", ("B", "E")): "Z = 3.336, p < .05",
    ("wilcoxon", ("C", "F")): "Z = 3.556, p < .05",
    ("friedman", ("A", "B", "C")): "χ²(2, N = 14) = .571, p = .751",
    ("friedman", ("D", "E", "F")): "χ²(2, N = 14) = 24.571, p < .001",
    ("wilcoxon", ("D", "E")): "Z = 2.673, p < 0.01",
    ("wilcoxon", ("E", "F")): "Z = 3.557, p < 0.001",
    ("wilcoxon", ("D", "F")): "Z = 3.557, p < 0.001",
}

#: The paper's analysis plan: (test, groups, what it asks).
PLAN = (
    ("wilcoxon", ("A", "D"), "beta at alpha_1 (low physics)"),
    ("wilcoxon", ("B", "E"), "beta at alpha_2 (median physics)"),
    ("wilcoxon", ("C", "F"), "beta at alpha_3 (high physics)"),
    ("friedman", ("A", "B", "C"), "alpha at beta_1 (low interaction)"),
    ("friedman", ("D", "E", "F"), "alpha at beta_2 (high interaction)"),
    ("wilcoxon", ("D", "E"), "alpha_1 vs alpha_2 at beta_2"),
    ("wilcoxon", ("E", "F"), "alpha_2 vs alpha_3 at beta_2"),
    ("wilcoxon", ("D", "F"), "alpha_1 vs alpha_3 at beta_2"),
)


@dataclass(frozen=True)
class StatResult:
    """One test's outcome.

    ``n`` the blocks (trials, the paper's N); ``n_used`` the non-zero pairs (Wilcoxon) or
    ``n``; ``statistic`` ``W+`` (Wilcoxon) or chi-square; ``z`` signed Z (Wilcoxon only);
    ``df`` degrees of freedom (Friedman only); ``p`` two-sided; ``means`` per group.
    """

    test: str
    groups: tuple[str, ...]
    n: int
    n_used: int
    statistic: float
    z: float | None
    df: int | None
    p: float
    means: tuple[float, ...]
    note: str = ""

    def text(self) -> str:
        """The result as the paper prints it, e.g. ``Z = 3.359, p < .001, N = 14``."""
        if self.test == "wilcoxon":
            return f"Z = {abs(self.z):.3f}, {format_p(self.p)}, N = {self.n}"
        return f"χ²({self.df}, N = {self.n}) = {_no_zero(self.statistic, 3)}, {format_p(self.p)}"

    def to_json(self) -> dict:
        return {
            "test": self.test, "groups": list(self.groups), "n": self.n, "n_used": self.n_used,
            "statistic": _r(self.statistic), "z": None if self.z is None else _r(self.z), "df": self.df,
            "p": _r(self.p, 8), "means": [_r(m) for m in self.means], "note": self.note, "text": self.text(),
        }


def _r(v: float, digits: int = 6) -> float:
    return round(float(v), digits)


def _no_zero(v: float, digits: int) -> str:
    """APA style: no leading zero for values below 1 (``.571``)."""
    s = f"{v:.{digits}f}"
    return s[1:] if s.startswith("0.") else s


def format_p(p: float) -> str:
    """``p < .001`` below a thousandth, else ``p = .xxx`` (APA style, as the paper prints)."""
    if p < 0.001:
        return "p < .001"
    return f"p = {_no_zero(p, 3)}"


def _paired(x, y) -> tuple[np.ndarray, np.ndarray]:
    x, y = np.asarray(x, dtype=float), np.asarray(y, dtype=float)
    if x.ndim != 1 or x.shape != y.shape or len(x) == 0:
        raise ValueError(f"paired samples: expected two 1-D arrays of the same non-zero length, got {x.shape} and {y.shape}")
    if not (np.isfinite(x).all() and np.isfinite(y).all()):
        raise ValueError("paired samples: values must be finite")
    return x, y


def wilcoxon_signed_rank(x, y, groups: tuple[str, str] = ("x", "y")) -> StatResult:
    """Paired two-sided Wilcoxon signed-rank test, normal approximation (module docstring).

    Z is scipy's ``zstatistic`` of the one-sided test ``y > x``: that call's statistic is
    ``W+`` and its Z keeps its sign, where the two-sided call returns ``min(W+, W-)`` and
    ``-|Z|``. The two-sided ``p = 2 (1 - Phi(|Z|))`` is that of scipy's two-sided call.

    Parameters
    ----------
    x, y : array_like, shape (N,)
        Paired scores (trial i of each group under the same conditions).
    groups : (str, str)
        Names of the groups, for the report.

    Returns
    -------
    StatResult
        ``statistic`` W+, ``z`` signed, ``n_used`` the non-zero pairs. Every pair equal:
        ``W+ = 0, Z = 0, p = 1`` with a note (scipy's Z is 0 / 0 there). Fewer than 10
        non-zero pairs: computed, with a note that the normal approximation is rough.
    """
    x, y = _paired(x, y)
    n = int(np.count_nonzero(y - x))
    means = (float(x.mean()), float(y.mean()))
    if n == 0:
        return StatResult("wilcoxon", tuple(groups), len(x), 0, 0.0, 0.0, None, 1.0, means,
                          note="every pair equal: no difference observed")
    res = st.wilcoxon(y, x, zero_method="wilcox", correction=False, method="asymptotic", alternative="greater")
    z = float(res.zstatistic)
    p = float(2.0 * st.norm.sf(abs(z)))
    note = "" if n >= 10 else f"only {n} non-zero pairs: the normal approximation is rough"
    return StatResult("wilcoxon", tuple(groups), len(x), n, float(res.statistic), z, None, p, means, note)


def friedman(samples: dict[str, np.ndarray] | list, groups: tuple[str, ...] | None = None) -> StatResult:
    """Friedman test of k >= 3 related groups (module docstring; ``scipy.stats.friedmanchisquare``).

    Parameters
    ----------
    samples : dict name -> array (N,), or a list of arrays (N,)
        Scores of each group; element i of every group is block (trial) i.
    groups : tuple of str, optional
        Names of the groups (default: the dict's keys, or ``g0, g1, ...``).

    Returns
    -------
    StatResult
        ``statistic`` the tie-corrected chi-square, ``df = k - 1``. Every block tied across
        the groups: ``chi2 = 0, p = 1`` with a note (scipy divides by a tie correction of 0 there).
    """
    if isinstance(samples, dict):
        groups = tuple(samples) if groups is None else groups
        arrays = [samples[g] for g in groups]
    else:
        arrays = list(samples)
        groups = groups or tuple(f"g{i}" for i in range(len(arrays)))
    data = np.column_stack([np.asarray(a, dtype=float) for a in arrays]) if arrays else np.zeros((0, 0))
    k = data.shape[1] if data.ndim == 2 else 0
    if k < 3 or data.shape[0] == 0:
        raise ValueError(f"friedman: expected at least 3 groups of equal non-zero length, got shape {data.shape}")
    if not np.isfinite(data).all():
        raise ValueError("friedman: values must be finite")
    n = data.shape[0]
    means = tuple(float(m) for m in data.mean(axis=0))
    if np.all(data == data[:, :1]):
        return StatResult("friedman", tuple(groups), n, n, 0.0, None, k - 1, 1.0, means,
                          note="every trial tied across the groups: no difference observed")
    res = st.friedmanchisquare(*data.T)
    return StatResult("friedman", tuple(groups), n, n, float(res.statistic), None, k - 1, float(res.pvalue), means)


@dataclass(frozen=True)
class Effect:
    """An effect size ``estimate`` with its bootstrap 95 % CI ``(low, high)``; ``kind`` names
    it (``mean difference``, ``Kendall's W``, ...); ``note`` says when the CI is degenerate."""

    kind: str
    estimate: float
    low: float
    high: float
    note: str = ""

    def text(self, digits: int = 2) -> str:
        return f"{self.estimate:.{digits}f} [{self.low:.{digits}f}, {self.high:.{digits}f}]"

    def to_json(self) -> dict:
        return {"kind": self.kind, "estimate": _r(self.estimate), "low": _r(self.low), "high": _r(self.high), "note": self.note}


@dataclass(frozen=True)
class TestRow:
    """One of the paper's tests on our data: the test, what it asks, its effect size (the mean
    paired difference for a Wilcoxon pair, Kendall's W for a Friedman triple), the
    rank-biserial r (Wilcoxon) and the exact p (Wilcoxon, when scipy can compute it: None
    otherwise)."""

    result: StatResult
    question: str
    effect: Effect
    rank_biserial: float | None = None
    p_exact: float | None = None

    def to_json(self) -> dict:
        return {**self.result.to_json(), "question": self.question, "effect": self.effect.to_json(),
                "rank_biserial": None if self.rank_biserial is None else _r(self.rank_biserial),
                "p_exact": None if self.p_exact is None else _r(self.p_exact, 8)}


def bootstrap_ci(samples, statistic, *, paired: bool = True, vectorized: bool = False, confidence: float = 0.95,
                 n_resamples: int = 9999, seed: int = 0) -> tuple[float, float, str]:
    """BCa bootstrap confidence interval of ``statistic`` (``scipy.stats.bootstrap``).

    ``samples`` is a tuple of 1-D arrays of equal length, resampled together when ``paired``
    (the pairs or blocks stay intact); ``vectorized``: ``statistic`` takes an ``axis`` keyword
    (much faster). Returns ``(low, high, note)``. Fewer than 3 values, or a statistic that
    does not vary over the resamples (BCa divides by its spread), give the point estimate as
    both ends and a note instead of NaN; where BCa cannot be computed the percentile interval
    is used, and the note says so.
    """
    import warnings

    arrays = tuple(np.asarray(a, dtype=float) for a in samples)
    point = float(statistic(*arrays, axis=-1)) if vectorized else float(statistic(*arrays))
    n = len(arrays[0])
    if n < 3:
        return point, point, f"only {n} values: no interval"
    note = ""
    for method in ("BCa", "percentile"):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # BCa's degenerate cases end as NaN, handled below
            try:
                res = st.bootstrap(arrays, statistic, paired=paired, vectorized=vectorized, confidence_level=confidence,
                                   n_resamples=n_resamples, method=method, random_state=np.random.default_rng(seed))
            except ValueError as exc:  # scipy refuses a degenerate sample
                return point, point, f"no interval ({exc})"
        low, high = float(res.confidence_interval.low), float(res.confidence_interval.high)
        if np.isfinite(low) and np.isfinite(high):
            return low, high, note
        note = "percentile interval (BCa undefined)"
    return point, point, "the statistic does not vary over the resamples: no interval"


def _mean(x, axis=-1):
    return np.mean(x, axis=axis)


def paired_difference(x, y, seed: int = 0) -> Effect:
    """The mean of ``y - x`` over the pairs, with its BCa bootstrap 95 % CI."""
    x, y = _paired(x, y)
    d = y - x
    if np.all(d == d[0]):
        return Effect("mean difference", float(d[0]), float(d[0]), float(d[0]), "every difference equal: no interval")
    low, high, note = bootstrap_ci((d,), _mean, vectorized=True, seed=seed)
    return Effect("mean difference", float(d.mean()), low, high, note)


def rank_biserial(x, y) -> float:
    """Matched-pairs rank-biserial correlation of ``y - x``: ``(W^+ - W^-) / (n (n + 1) / 2)``
    over the non-zero differences (ranks of ``|d|``, ties averaged); 0 when every pair is equal."""
    x, y = _paired(x, y)
    d = (y - x)[y != x]
    if len(d) == 0:
        return 0.0
    ranks = st.rankdata(np.abs(d))
    return float((ranks[d > 0].sum() - ranks[d < 0].sum()) / (len(d) * (len(d) + 1) / 2))


def kendall_w(*groups, axis: int | None = None):
    """Kendall's W of k >= 3 related groups (blocks = the elements of each group): the
    tie-corrected Friedman chi-square over ``n (k - 1)``, i.e.

    .. math:: W = \\frac{12 \\sum_j R_j^2 - 3 n^2 k (k+1)^2}{n^2 k (k^2 - 1) - n \\sum (t^3 - t)}

    with ``R_j`` the rank sums (ranks within each block, ties averaged) and ``t`` the sizes of
    tied groups within the blocks; 0 when every block is tied. With ``axis`` (the bootstrap's
    vectorized call) the blocks run along that axis of each group and W is computed for every
    index of the others."""
    data = np.stack([np.asarray(g, dtype=float) for g in groups], axis=-1)  # (..., n, k)
    if axis is not None and axis not in (-1, data.ndim - 2):
        data = np.moveaxis(data, axis, -2)
    n, k = data.shape[-2], data.shape[-1]
    ranks = st.rankdata(data, axis=-1)
    rank_sums = ranks.sum(axis=-2)
    # tie correction: sum over blocks of (t^3 - t) = sum over blocks of (sum_j c_j^2 ... ) via sorted runs
    srt = np.sort(data, axis=-1)
    ties = np.zeros(data.shape[:-1])
    run = np.ones(data.shape[:-1])
    for j in range(1, k):
        same = srt[..., j] == srt[..., j - 1]
        run = np.where(same, run + 1, 1.0)
        # a run of length t adds t^3 - t in total: add the increment (t^3 - t) - ((t-1)^3 - (t-1)) = 3 t^2 - 3 t
        ties += np.where(same, 3.0 * run**2 - 3.0 * run, 0.0)
    denom = n**2 * k * (k**2 - 1) - n * ties.sum(axis=-1)
    num = 12.0 * (rank_sums**2).sum(axis=-1) - 3.0 * n**2 * k * (k + 1) ** 2
    with np.errstate(invalid="ignore", divide="ignore"):
        w = np.where(denom > 0, num / np.where(denom > 0, denom, 1.0), 0.0)
    return float(w) if np.ndim(w) == 0 else w


def effect_size(test: str, samples: list, seed: int = 0) -> Effect:
    """The effect size reported beside a test: for ``wilcoxon`` the mean paired difference of
    the second group minus the first, for ``friedman`` Kendall's W (both with BCa 95 % CIs)."""
    if test == "wilcoxon":
        return paired_difference(samples[0], samples[1], seed)
    data = [np.asarray(g, dtype=float) for g in samples]
    w = kendall_w(*data)
    if np.all(np.column_stack(data) == np.column_stack(data)[:, :1]):
        return Effect("Kendall's W", w, w, w, "every block tied: no interval")
    low, high, note = bootstrap_ci(tuple(data), kendall_w, vectorized=True, seed=seed)
    return Effect("Kendall's W", w, low, high, note)


def exact_wilcoxon_p(x, y) -> float | None:
    """Two-sided exact p of the Wilcoxon signed-rank test of ``y - x`` (scipy's exact null
    distribution: no zero differences and no ties), else None."""
    x, y = _paired(x, y)
    d = y - x
    if np.any(d == 0) or len(np.unique(np.abs(d))) < len(d) or len(d) > 50:
        return None
    return float(st.wilcoxon(y, x, method="exact").pvalue)


def complete_cases(*samples) -> list[np.ndarray]:
    """The paired samples (element i of each is replication i) kept where every one is finite.
    A replication with no score for a scene (all its trials there blew up, so none is scored)
    leaves the tests that scene is in, and only those (pairwise deletion)."""
    arrays = [np.asarray(s, dtype=float) for s in samples]
    keep = np.logical_and.reduce([np.isfinite(a) for a in arrays])
    return [a[keep] for a in arrays]


def paper_tests(scores: dict[str, list[float]], seed: int = 0) -> list[TestRow]:
    """The paper's eight tests (:data:`PLAN`) on ``{scene: paired scores}`` (the study's: one
    mean utility per replication, in replication order, NaN where a replication has none),
    each on the replications every one of its scenes has (:func:`complete_cases`), with what
    it asks and its effect size; a test whose scenes are not all present, or that keeps fewer
    than 2 replications, is left out."""
    out = []
    for test, groups, question in PLAN:
        if not all(g in scores for g in groups):
            continue
        samples = complete_cases(*(scores[g] for g in groups))
        if len(samples[0]) < 2:
            continue
        if test == "wilcoxon":
            res = wilcoxon_signed_rank(samples[0], samples[1], groups)
            row = TestRow(res, question, effect_size(test, samples, seed), rank_biserial(*samples), exact_wilcoxon_p(*samples))
        else:
            row = TestRow(friedman(dict(zip(groups, samples))), question, effect_size(test, samples, seed))
        out.append(row)
    return out


@dataclass(frozen=True)
class Correlation:
    """Spearman's ``rho`` over ``n`` points, its two-sided ``p`` and a bootstrap 95 % CI of rho."""

    rho: float
    p: float
    n: int
    low: float
    high: float
    note: str = ""

    def text(self) -> str:
        return f"ρ = {self.rho:+.2f} [{self.low:+.2f}, {self.high:+.2f}], {format_p(self.p)}, n = {self.n}"

    def to_json(self) -> dict:
        return {"rho": _r(self.rho), "p": _r(self.p, 8), "n": self.n, "low": _r(self.low), "high": _r(self.high), "note": self.note}


def spearman(x, y, seed: int = 0) -> Correlation | None:
    """Spearman's rank correlation of ``x`` and ``y`` (``scipy.stats.spearmanr``) with a
    percentile bootstrap 95 % CI over the pairs; None with fewer than 3 pairs or a constant side."""
    x, y = _paired(x, y)
    if len(x) < 3 or np.all(x == x[0]) or np.all(y == y[0]):
        return None
    res = st.spearmanr(x, y)

    def rho(a, b):
        if np.all(a == a[0]) or np.all(b == b[0]):
            return 0.0  # a resample of one repeated point has no ranking
        return float(st.spearmanr(a, b).statistic)

    boot = st.bootstrap((x, y), rho, paired=True, vectorized=False, n_resamples=9999, method="percentile",
                        random_state=np.random.default_rng(seed))
    return Correlation(float(res.statistic), float(res.pvalue), len(x), float(boot.confidence_interval.low),
                       float(boot.confidence_interval.high), "percentile interval")


def wilcoxon_min_p(n: int) -> float:
    """The smallest two-sided p :func:`wilcoxon_signed_rank` can give with ``n`` non-zero pairs
    (every difference of one sign, no ties): below ``n = 5`` it never reaches .05."""
    if n < 1:
        return 1.0
    z = (n * (n + 1) / 2 - n * (n + 1) / 4) / np.sqrt(n * (n + 1) * (2 * n + 1) / 24)
    return float(2.0 * st.norm.sf(z))


def friedman_min_p(n: int, k: int) -> float:
    """The smallest p :func:`friedman` can give with ``n`` blocks and ``k`` groups (the same
    strict ranking in every block: chi-square ``n (k - 1)``)."""
    return float(st.chi2.sf(n * (k - 1), k - 1))


def fit_landscape(alpha, beta, utility) -> np.ndarray:
    """Least-squares bilinear surface ``U = c0 + c1 alpha + c2 beta + c3 alpha beta`` (Fig. 8a).

    Parameters
    ----------
    alpha, beta, utility : array_like, shape (M,)
        One point per scene (its fidelities and mean utility); M >= 1.

    Returns
    -------
    ndarray, shape (4,)
        ``(c0, c1, c2, c3)``; with fewer than 4 distinct points the minimum-norm solution.
    """
    a, b, u = (np.asarray(v, dtype=float) for v in (alpha, beta, utility))
    design = np.column_stack([np.ones_like(a), a, b, a * b])
    coef, *_ = np.linalg.lstsq(design, u, rcond=None)
    return coef


def landscape(coef: np.ndarray, alpha, beta) -> np.ndarray:
    """Evaluate :func:`fit_landscape`'s surface at ``alpha``, ``beta`` (broadcast)."""
    a, b = np.asarray(alpha, dtype=float), np.asarray(beta, dtype=float)
    return coef[0] + coef[1] * a + coef[2] * b + coef[3] * a * b


def power_paired(effect: float, sd: float, n: int, alpha: float = 0.05) -> float:
    """Power of the two-sided paired t-test at level ``alpha`` to detect a true mean
    difference ``effect`` with paired differences of SD ``sd`` over ``n`` pairs (noncentral t,
    ``scipy.stats.nct``)."""
    if n < 2 or not sd > 0:
        return float("nan")
    df, nc = n - 1, effect / (sd / np.sqrt(n))
    t = st.t.ppf(1.0 - alpha / 2.0, df)
    power = float(st.nct.sf(t, df, abs(nc)) + st.nct.cdf(-t, df, abs(nc)))
    return power if np.isfinite(power) else 1.0  # scipy's nct gives NaN far out in the tail: power 1 there


def mde_paired(sd: float, n: int, power: float = 0.8, alpha: float = 0.05) -> float:
    """The minimum detectable effect (same units as ``sd``): the smallest true mean paired
    difference the two-sided paired t-test at ``alpha`` detects with probability ``power``,
    paired differences of SD ``sd`` over ``n`` pairs (solved with ``scipy.optimize.brentq``
    on :func:`power_paired`). NaN for fewer than 2 pairs or no spread; 0 for ``sd = 0``."""
    from scipy.optimize import brentq

    if n < 2 or not np.isfinite(sd):
        return float("nan")
    if sd == 0:
        return 0.0
    hi = sd
    while power_paired(hi, sd, n, alpha) < power:
        hi *= 2.0
    return float(brentq(lambda e: power_paired(e, sd, n, alpha) - power, 0.0, hi, xtol=1e-9 * sd))


def replications_for(sd: float, target: float, power: float = 0.8, alpha: float = 0.05, most: int = 1000) -> int | None:
    """The fewest pairs (replications) whose :func:`mde_paired` is at most ``target``; None if
    more than ``most`` would be needed or ``sd`` is not finite."""
    if not np.isfinite(sd):
        return None
    if sd == 0:
        return 2
    # the normal approximation is a lower bound of the t-test's n: search upwards from it
    z = (st.norm.ppf(1.0 - alpha / 2.0) + st.norm.ppf(power)) * sd / target
    for n in range(max(2, int(z * z) - 1), most + 1):
        if mde_paired(sd, n, power, alpha) <= target:
            return n
    return None


@dataclass(frozen=True)
class PairedClaim:
    """One paired comparison the report states (``second - first``, per replication): the
    mean difference with its bootstrap 95 % CI, the Wilcoxon test, the paired SD and the
    minimum detectable effect at 80 % power from it (:func:`mde_paired`), and the
    replications that would make the MDE ``target``."""

    first: str
    second: str
    effect: Effect
    test: StatResult
    sd: float
    mde: float
    n_for_target: int | None
    target: float

    def to_json(self) -> dict:
        return {"first": self.first, "second": self.second, "effect": self.effect.to_json(), "test": self.test.to_json(),
                "sd": _r(self.sd), "mde": _r(self.mde), "n_for_target": self.n_for_target, "target": self.target}


def paired_claim(first: str, second: str, x, y, target: float = 0.5, seed: int = 0) -> PairedClaim:
    """:class:`PairedClaim` of ``y - x`` over the paired replications that have both (:func:`complete_cases`)."""
    x, y = _paired(*complete_cases(x, y))
    d = y - x
    sd = float(np.std(d, ddof=1)) if len(d) >= 2 else float("nan")
    return PairedClaim(first, second, paired_difference(x, y, seed), wilcoxon_signed_rank(x, y, (first, second)), sd,
                       mde_paired(sd, len(d)), replications_for(sd, target), target)
