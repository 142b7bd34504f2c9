"""The study's ``report.md`` and figures, from its results alone (:class:`StudyResults`, as
:mod:`study.experiment` returns them or reads them back from ``results.json``): numpy, scipy (via
:mod:`study.stats`) and matplotlib (Agg); no pybullet, so a report can be rebuilt from a saved
table.

The unit of analysis is the replication: a scene's score in a replication is the mean utility
of its trials there (:func:`scene_scores`), and the paper's tests, the effect sizes and their
bootstrap CIs run on those K paired scores (:func:`study.stats.paper_tests`); each paired
claim carries its minimum detectable effect from the run's paired SD
(:func:`study.stats.paired_claim`). The narrative states the run's numbers only.

Figures (``figures/``): ``utility_landscape.png`` (Fig. 8a-c: the bilinear surface fitted to the
scene means with every replication's score and the means' 95 % CIs), ``scene_scores.png``
(Fig. 7b), ``ablation.png`` (learned against the uninformed default, per scene), ``ketf_vs_utility.png``,
``contact_sheet_<condition>.png`` (the final cloth of every trial, rendered from pybullet by the
trials), ``fold_sequence.png`` (Fig. 10a: the garment's area after each action, per garment).
The per-scene knowledge figures (Fig. 5) come from :mod:`learner.figures`.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from teleop_aog.replay.plan import parts_learned
from teleop_aog.study import stats
from teleop_aog.study.results import StudyResults, TrialResult

SIGNIFICANCE = 0.05


# -- the numbers ---------------------------------------------------------------------------


def trials_of(results: StudyResults, scene: str, condition: str = "learned", replication: int | None = None,
              trials: int | None = None, kind: str = "scene") -> list[TrialResult]:
    """The trials of ``kind`` of ``scene`` in ``condition`` (of one replication, or all; the
    first ``trials`` of each, or all), by replication then trial. The uninformed default is the
    same execution for every scene (it uses no knowledge): its trials, under scene ``-``, are
    every scene's ``default``."""
    if condition == "default" and kind == "scene":
        scene = "-"

    def picked(s: str, c: str) -> dict[tuple[int, int], TrialResult]:
        return {(t.replication, t.trial): t for t in results.trials if t.kind == kind and t.scene == s and t.condition == c
                and (replication is None or t.replication == replication) and (trials is None or t.trial < trials)}

    rows = picked(scene, condition)
    if kind == "scene" and condition == "learned" and scene in default_scenes(results):
        rows = {**picked("-", "default"), **rows}  # its trials not run as the scene are the default's
    return [rows[k] for k in sorted(rows)]


def default_scenes(results: StudyResults) -> set[str]:
    """The scenes whose knowledge has no low-level part (Table I's A: the procedure only): they
    execute a trial's parse graph exactly as the uninformed default does, so where the study
    ran only the default (:func:`study.experiment.trial_specs`), its execution is theirs."""
    return {m.scene for m in results.models if m.scene in results.config.scenes and not parts_learned(m.features)}


def replication_scores(results: StudyResults, scene: str, condition: str = "learned", trials: int | None = None,
                       kind: str = "scene", value=None) -> list[float] | None:
    """Per replication the mean of ``value`` (default: the utility) over its trials of
    ``scene`` in ``condition``; trials whose cloth blew up in every attempt are left out (they
    are the simulator's, not the knowledge's). NaN for a replication with none (every test
    that pairs it leaves it out, :func:`study.stats.complete_cases`); None if no replication
    has one."""
    value = value or (lambda t: t.outcome.utility)
    per = []
    for r in range(results.config.replications):
        vals = [value(t) for t in trials_of(results, scene, condition, r, trials, kind) if t.outcome.status != "blew_up"]
        vals = [v for v in vals if v is not None]
        per.append(float(np.mean(vals)) if vals else float("nan"))
    return None if np.isnan(per).all() else per


def scene_scores(results: StudyResults, condition: str = "learned", trials: int | None = None) -> dict[str, list[float]]:
    """``{scene: [mean utility of replication 0's trials, 1's, ...]}``: the paired scores the
    tests run on (replications in order, so they pair up across scenes); ``trials`` keeps only
    each replication's first ones (the default's pairs)."""
    out: dict[str, list[float]] = {}
    for s in results.config.scenes:
        per = replication_scores(results, s, condition, trials)
        if per is not None:
            out[s] = per
    return out


def _scores_text(values) -> str:
    """Per-replication scores, ``-`` for a replication without one."""
    return " ".join("-" if np.isnan(v) else f"{v:.2f}" for v in values)


def _mean_ci(values, seed: int = 0) -> tuple[float, float, float]:
    v = np.asarray(values, dtype=float)
    v = v[np.isfinite(v)]
    if len(v) == 0:
        return float("nan"), float("nan"), float("nan")
    low, high, _ = stats.bootstrap_ci((v,), np.mean, seed=seed)
    return float(v.mean()), low, high


def _ci_text(m: float, low: float, high: float, digits: int = 2) -> str:
    return "-" if not np.isfinite(m) else f"{m:.{digits}f} [{low:.{digits}f}, {high:.{digits}f}]"


@dataclass(frozen=True)
class SceneRow:
    """One scene over the whole study: fidelities, the K replication scores (learned, and the
    fallback alone if run), the trial-level aggregates of the learned condition (``n`` trials,
    ``ok`` that ran through, R and fold error of those, how many executed a ``valid``
    sequence, actions refused of those planned), the KETF per replication and the virtual
    world's record averaged over replications. ``paired`` are the learned scores over the
    trials that also ran with the fallback alone (what ``fallback`` pairs with)."""

    scene: str
    alpha: float
    beta: float
    physics: str
    interaction: str
    features: dict
    scores: list[float]
    fallback: list[float]
    paired: list[float]
    n: int
    ok: int
    size_reduction: list[float]
    fold_error_m: list[float]
    valid: int
    not_executed: int
    planned: int
    ketf: list[float]
    ketf_model: list[float]
    landing_error_m: float | None
    drag_m: float | None
    blow_ups: int


def scene_rows(results: StudyResults) -> list[SceneRow]:
    """Per-scene aggregates (:class:`SceneRow`), in the study's scene order."""
    learned, fallback = scene_scores(results, "learned"), scene_scores(results, "default")
    paired = scene_scores(results, "learned", results.config.ablation_trials) if results.config.ablation_trials else {}
    out = []
    for s in results.config.scenes:
        rows = [t.outcome for t in trials_of(results, s)]
        ok = [r for r in rows if r.ok]
        models = [m for m in results.models if m.scene == s]
        first = models[0]
        virtual = [m.virtual for m in models if m.virtual is not None]
        errors = [v.landing_error_m for v in virtual if v.landing_error_m is not None]
        out.append(SceneRow(
            scene=s, alpha=first.alpha, beta=first.beta, physics=first.physics, interaction=first.interaction,
            features=first.features, scores=learned.get(s, []), fallback=fallback.get(s, []), paired=paired.get(s, []),
            n=len(rows),
            ok=len(ok), size_reduction=[r.size_reduction for r in ok],
            fold_error_m=[r.fold_error_m for r in ok if r.fold_error_m is not None], valid=sum(1 for r in ok if r.valid),
            not_executed=sum(1 for r in ok for a in r.actions if a["skipped"] is not None or not a["ik_ok"]),
            planned=sum(len(r.actions) for r in ok),
            ketf=[m.ketf for m in sorted(models, key=lambda m: m.replication) if m.ketf is not None],
            ketf_model=[m.ketf_model for m in models if m.ketf_model is not None],
            landing_error_m=float(np.mean(errors)) if errors else None,
            drag_m=float(np.mean([v.drag_m for v in virtual])) if virtual else None,
            blow_ups=sum(v.blow_ups for v in virtual),
        ))
    return out


# -- figures -------------------------------------------------------------------------------


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def landscape_figure(rows: list[SceneRow], path: Path) -> np.ndarray:
    """Fig. 8: (a) the bilinear utility surface over (alpha, beta) fitted to the scene means,
    with every replication's score; (b) utility against alpha at each beta, (c) against beta at
    each alpha, scene means with their bootstrap 95 % CIs and the replications' scores beside
    them. Returns the fit."""
    plt = _plt()
    rows = [r for r in rows if r.scores]
    a, b = np.array([r.alpha for r in rows]), np.array([r.beta for r in rows])
    u = np.array([np.nanmean(r.scores) for r in rows])
    coef = stats.fit_landscape(a, b, u)
    fig = plt.figure(figsize=(15, 4.4))
    ax = fig.add_subplot(1, 3, 1, projection="3d")
    ga, gb = np.meshgrid(np.linspace(0, 1, 21), np.linspace(0, 1, 21))
    ax.plot_surface(ga, gb, stats.landscape(coef, ga, gb), cmap="viridis", alpha=0.55)
    for r in rows:
        ax.scatter(np.full(len(r.scores), r.alpha), np.full(len(r.scores), r.beta), r.scores, color="0.35", s=8)
    ax.scatter(a, b, u, color="k", s=30)
    for r, ui in zip(rows, u):
        ax.text(r.alpha, r.beta, ui, f" {r.scene}", fontsize=8)
    ax.set_xlabel("physics α")
    ax.set_ylabel("interaction β")
    ax.set_zlabel("utility")
    ax.set_title("(a) utility landscape (bilinear fit; grey: replications)")
    for k, (key, other, title) in enumerate((("alpha", "beta", "(b) fixing β"), ("beta", "alpha", "(c) fixing α"))):
        ax = fig.add_subplot(1, 3, 2 + k)
        levels = sorted({getattr(r, other) for r in rows})
        for j, level in enumerate(levels):
            sel = sorted((r for r in rows if getattr(r, other) == level), key=lambda r: getattr(r, key))
            xs = np.array([getattr(r, key) for r in sel]) + 0.012 * (j - (len(levels) - 1) / 2)
            cis = [_mean_ci(r.scores) for r in sel]
            ys = np.array([c[0] for c in cis])
            err = np.array([[c[0] - c[1] for c in cis], [c[2] - c[0] for c in cis]])
            line = ax.errorbar(xs, ys, yerr=err, marker="o", capsize=3, label=f"{'β' if other == 'beta' else 'α'} = {level}")
            for x, r in zip(xs, sel):
                ax.scatter(np.full(len(r.scores), x + 0.02), r.scores, s=10, alpha=0.5, color=line[0].get_color())
                ax.annotate(r.scene, (x, float(np.nanmean(r.scores))), textcoords="offset points", xytext=(-12, 4), fontsize=8)
        ax.set_xlabel("physics α" if key == "alpha" else "interaction β")
        ax.set_ylabel("utility (mean, 95 % CI; dots: replications)")
        ax.set_title(title)
        ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return coef


def scores_figure(results: StudyResults, rows: list[SceneRow], path: Path) -> None:
    """Fig. 7b: per scene, every trial's utility (small) and each replication's mean (large)."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(8, 4))
    for i, r in enumerate(rows, 1):
        trials = trials_of(results, r.scene)
        ax.scatter(np.full(len(trials), i - 0.12) + np.linspace(-0.06, 0.06, len(trials)), [t.outcome.utility for t in trials],
                   s=8, alpha=0.4, color="0.4")
        ax.scatter(np.full(len(r.scores), i + 0.12), r.scores, s=24, color="C0")
        m, lo, hi = _mean_ci(r.scores)
        if np.isfinite(m):
            ax.errorbar([i + 0.25], [m], yerr=[[m - lo], [hi - m]], marker="D", color="k", capsize=3)
    ax.set_xticks(range(1, len(rows) + 1), [r.scene for r in rows])
    ax.set_xlabel("scene")
    ax.set_ylabel("utility (rating stand-in)")
    ax.set_title("Utility by scene: trials (grey), replication means (blue), mean and 95 % CI (black)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def ablation_figure(rows: list[SceneRow], path: Path) -> None:
    """Each replication's score with the learned parts against the uninformed default alone, per scene."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(8, 4))
    for i, r in enumerate(rows, 1):
        if not r.fallback:
            continue
        for f, learned in zip(r.fallback, r.paired):
            ax.plot([i - 0.15, i + 0.15], [f, learned], color="0.6", lw=0.8)
        ax.scatter(np.full(len(r.fallback), i - 0.15), r.fallback, color="C1", s=16, label="default alone" if i == 1 else None)
        ax.scatter(np.full(len(r.paired), i + 0.15), r.paired, color="C0", s=16, label="as learned" if i == 1 else None)
    ax.set_xticks(range(1, len(rows) + 1), [r.scene for r in rows])
    ax.set_ylabel("utility (replication mean)")
    ax.set_title("Ablation: the uninformed default against the learned parts (lines pair replications)")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def ketf_figure(results: StudyResults, path: Path) -> None:
    """Every (replication, scene): its KETF over the parse graph against its mean utility."""
    plt = _plt()
    learned = scene_scores(results)
    fig, ax = plt.subplots(figsize=(6.5, 4))
    drawn = 0
    for k, s in enumerate(results.config.scenes):
        pts = [(m.ketf, learned[s][m.replication]) for m in results.models if m.scene == s and m.ketf is not None and s in learned]
        if pts:
            x, y = zip(*pts)
            ax.scatter(x, y, label=s, color=f"C{k}", s=20)
            drawn += 1
    if drawn:
        ax.set_xscale("log")
        ax.legend(fontsize=8, ncol=3)
    else:  # a study whose scenes learned no KETF (one without a parse graph): say so, not a blank plot
        ax.text(0.5, 0.5, "no model with a KETF and an outcome", ha="center", va="center", transform=ax.transAxes)
    ax.set_xlabel("KETF over the parse graph (nats, log scale)")
    ax.set_ylabel("utility (replication mean)")
    ax.set_title("KETF against the outcome (Eq. 10 predicts a falling trend)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def contact_sheet(results: StudyResults, out: Path, condition: str, path: Path) -> bool:
    """The final cloth of every trial of ``condition`` (rows: scenes; columns: replication and
    trial), each tile a top view rendered from pybullet with its utility. False if no trial
    left a picture."""
    plt = _plt()
    scenes = list(results.config.scenes)
    cols = [(r, i) for r in range(results.config.replications) for i in range(results.config.trials)]
    cells = {(t.scene, t.replication, t.trial): t for t in results.trials if t.condition == condition and t.kind == "scene"}
    if not any(t.image for t in cells.values()):
        return False
    fig, axes = plt.subplots(len(scenes), len(cols), figsize=(max(4.5, 1.35 * len(cols) + 0.4), 1.15 * len(scenes) + 0.6),
                             squeeze=False)
    for i, s in enumerate(scenes):
        for j, (r, k) in enumerate(cols):
            ax = axes[i][j]
            ax.set_xticks([])
            ax.set_yticks([])
            t = cells.get((s, r, k))
            if t is not None and t.image and (out / t.image).is_file():
                ax.imshow(plt.imread(out / t.image))
                ax.set_title(f"U {t.outcome.utility:.1f}", fontsize=6, pad=1.5)
            else:
                ax.text(0.5, 0.5, "no image" if t is None or t.outcome.ok else t.outcome.status, ha="center", va="center", fontsize=6)
            if j == 0:
                ax.set_ylabel(s, rotation=0, labelpad=10, fontsize=9)
            if i == len(scenes) - 1:
                ax.set_xlabel(f"r{r} t{k}", fontsize=6)
    fig.suptitle(f"Final cloth of every trial ({condition})\nblue: face up, magenta: folded over (face down)", fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return True


def fold_sequence_figure(gen: tuple[TrialResult, ...], path: Path) -> None:
    """Fig. 10a: the garment's projected area after each executed action, per garment."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(7, 3.8))
    for r in gen:
        if r.outcome.areas:
            ax.plot(range(len(r.outcome.areas)), list(r.outcome.areas), marker="o", label=r.garment)
    from matplotlib.ticker import MaxNLocator

    ax.xaxis.set_major_locator(MaxNLocator(integer=True))
    ax.set_xlabel("actions done")
    ax.set_ylabel("projected area (m²)")
    ax.set_title("Size after each action (cf. Fig. 10a)")
    if any(r.outcome.areas for r in gen):
        ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


# -- the claims ----------------------------------------------------------------------------


def _direction(row: stats.TestRow) -> str:
    """``higher``/``lower``/``none``: how the second group compares with the first, by the test."""
    if row.result.p >= SIGNIFICANCE:
        return "none"
    return "higher" if row.effect.estimate > 0 else "lower"


def _pair_text(row: stats.TestRow) -> str:
    a, b = row.result.groups
    exact = "" if row.p_exact is None else f", exact p = {row.p_exact:.3f}"
    return (f"{b} − {a} = {row.effect.text()} ({row.result.text()}{exact})")


def _mde_text(row: stats.TestRow, scores: dict[str, list[float]] | None) -> str:
    """The minimum detectable effect at 80 % power of a pair's test, from its paired SD."""
    if scores is None:
        return ""
    a, b = row.result.groups
    if a not in scores or b not in scores or len(scores[a]) < 2:
        return ""
    first, second = stats.complete_cases(scores[a], scores[b])
    d = second - first
    if len(d) < 2:
        return ""
    sd = float(np.std(d, ddof=1))
    return f"; paired SD {sd:.2f}, MDE (80 % power) {stats.mde_paired(sd, len(d)):.2f}"


def claim_verdicts(tests: list[stats.TestRow], correlation: stats.Correlation | None,
                   scores: dict[str, list[float]] | None = None) -> list[tuple[str, str, str]]:
    """The paper's claims, each as ``(claim, verdict, evidence)``: ``supported``, ``not
    supported`` (no significant difference where the paper found one), ``contradicted`` (a
    significant difference the other way, or one the paper did not find), ``untestable at
    this N`` (no outcome could reach p < .05 with so few replications) or ``untested``."""
    by = {r.result.groups: r for r in tests}
    out = []
    n = next((r.result.n for r in tests), 0)
    wilcoxon_power = min(stats.wilcoxon_min_p(n), 2.0 / 2**n if n else 1.0) < SIGNIFICANCE
    friedman_power = stats.friedman_min_p(n, 3) < SIGNIFICANCE if n else False
    for pair, alpha in ((("A", "D"), "α₁"), (("B", "E"), "α₂"), (("C", "F"), "α₃")):
        row = by.get(pair)
        claim = f"Interaction fidelity helps at {alpha}: {pair[1]} > {pair[0]} (paper: p < .05)"
        if row is None:
            out.append((claim, "untested", "scenes not in the study"))
            continue
        d = _direction(row)
        verdict = {"higher": "supported", "lower": "contradicted", "none": "not supported"}[d]
        out.append((claim, verdict if wilcoxon_power else "untestable at this N", _pair_text(row) + _mde_text(row, scores)))
    row = by.get(("A", "B", "C"))
    claim = "Physics fidelity does not matter at low interaction: A ≈ B ≈ C (paper: χ² = .571, p = .751)"
    if row is None:
        out.append((claim, "untested", "scenes not in the study"))
    else:
        verdict = "consistent (no difference found)" if row.result.p >= SIGNIFICANCE else "contradicted"
        out.append((claim, verdict if friedman_power else "untestable at this N", f"{row.result.text()}, Kendall's W = {row.effect.text()} (no difference found is not "
                                    "evidence of none: see the interval)"))
    row = by.get(("D", "E", "F"))
    pairs = [by[g] for g in (("D", "E"), ("E", "F"), ("D", "F")) if g in by]
    claim = "Physics fidelity helps at high interaction: D < E < F (paper: χ² = 24.571, p < .001, each pair p < .01)"
    if row is None:
        out.append((claim, "untested", "scenes not in the study"))
    else:
        up = [p for p in pairs if _direction(p) == "higher"]
        down = [p for p in pairs if _direction(p) == "lower"]
        if row.result.p < SIGNIFICANCE and len(up) == len(pairs) and pairs:
            verdict = "supported"
        elif down:
            verdict = "contradicted"
        else:
            verdict = "not supported"
        out.append((claim, verdict if friedman_power else "untestable at this N",
                    f"{row.result.text()}, W = {row.effect.text()}; " + "; ".join(_pair_text(p) + _mde_text(p, scores) for p in pairs)))
    claim = "Eq. 10: a lower KETF goes with a better transfer (a negative correlation)"
    if correlation is None:
        out.append((claim, "untested", "too few points with a KETF"))
    else:
        if correlation.high < 0:
            verdict = "supported"
        elif correlation.low > 0:
            verdict = "contradicted"
        else:
            verdict = "not supported"
        out.append((claim, verdict, f"Spearman over (replication, scene): {correlation.text()}"))
    return out


# -- the report ----------------------------------------------------------------------------


def _table(head: list[str], body: list[list]) -> list[str]:
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    lines += ["| " + " | ".join(str(c) for c in row) + " |" for row in body]
    return lines + [""]


def _cm(v) -> str:
    return "-" if v is None or not np.isfinite(v) else f"{100 * v:.1f} cm"


def _intro(results: StudyResults) -> list[str]:
    cfg, t, u, pert = results.config, results.timing, results.config.utility, results.config.perturb
    source = f"from {cfg.from_dir}" if cfg.from_dir else f"synthesized, study seed {cfg.seed}"
    n_exec = len(results.trials) + len(results.generalization)
    extra = [name for name, on in (("the uninformed default alone", cfg.ablation_trials), ("the mechanism swaps", cfg.mechanism),
                                   ("the oracle", cfg.oracle), ("the positive control", cfg.control)) if on]
    return [
        "# Study: the paper's six-scene experiment in simulation",
        "",
        "Zhang, Zhu et al. (IROS 2020), Section V, end to end, with information as the independent variable of "
        "interaction: per replication and physics level one set of full demonstrations by virtual humans folding a "
        "virtual cloth simulated at that level; each scene's knowledge learned from its level's set with the "
        "information its interaction level lacks deleted; executions on a simulated Baxter folding a pybullet cloth; "
        "the paper's tests on independent replications. How it is built and what it assumes: docs/study.md.",
        "",
        f"- {cfg.replications} independent replications ({source}): each its own subjects, virtual garment asset, "
        f"{cfg.demos} full demonstrations per physics level (the same subjects, garment draws and random numbers at "
        "every level) and learned knowledge" + (" (`--quick`)" if cfg.quick else ""),
        f"- {cfg.trials} robot trial(s) per scene and replication, nested in it: the physical t-shirt moved up to "
        f"±{100 * pert.xy_m:.0f} cm, turned up to ±{pert.yaw_deg:.0f}° and "
        + (f"scaled within ±{100 * pert.scale:.0f} %" if results.size_perturbed else "**not resized** (no `SimConfig.garment_scale`)")
        + ", and one parse graph of the task, fixed per trial for every scene and condition (seeded by replication "
        "and trial only); each scene's sequence correctness is scored apart",
        "- beside the scenes as learned: " + (", ".join(extra) if extra else "nothing"),
        f"- utility (the stand-in for the paper's ratings): U = {u.top:g} · q · max(0, R − {u.fold_error_per_m:g}/m · e), "
        "R the overall size reduction, e the mean fold error, q = 1 − (edit distance to the nearest valid sequence) / (its length); "
        "0 when the trial failed; a trial whose cloth blew up is re-run with a new seed and counted, never scored 0. "
        "**The unit of analysis is the replication** (N = "
        f"{cfg.replications}): a scene's score in a replication is its trials' mean utility",
        f"- wall time: {t.total_s:.0f} s before this report ({t.synth_s:.0f} s demonstrations, {t.learn_s:.0f} s learning, "
        f"{t.trials_s:.0f} s for {n_exec} robot executions, {t.trial_wall_s_mean} s each on average), {cfg.workers} workers; "
        f"load average {t.load[0]:.2f} at the start",
        "",
    ]


def _knowledge_section(results: StudyResults, rows: list[SceneRow]) -> list[str]:
    """Table I, the virtual world's record, the KETF, and the Fig. 5 grid."""
    lines = ["## Scenes, their virtual worlds and the knowledge learned (Table I, Fig. 5)", ""]
    body = []
    for r in rows:
        k = _mean_ci(r.ketf)
        body.append([r.scene, f"{r.physics} ({r.alpha})", f"{r.interaction} ({r.beta})", "✓" if r.features["grasp_point"] else "×",
                     r.features["trajectory"], _cm(r.landing_error_m), _cm(r.drag_m), r.blow_ups, _ci_text(*k),
                     "-" if not r.ketf_model else f"{np.mean(r.ketf_model):.1f}"])
    lines += _table(["scene", "physics α", "interaction β", "grasp point", "trajectory", "virtual landing error",
                     "virtual drag", "virtual blow-ups", "KETF over the parse graph (nats, 95 % CI)", "model.json KETF (mean)"], body)
    lines += ["*Virtual landing error*: how far from where the subjects meant it a grasped point came to rest in the scene's "
              "virtual cloth (the demonstrator's record; the learner never sees it). *Drag*: how far the part that should stay "
              "was pulled. The KETF is Eq. 7-10 over the T-AOG's parse graphs with the variance floor of `learner/ketf.py` "
              "(σ = 1 cm); `model.json`'s KETF is the unfloored per-model one.", ""]
    lines += ["Replication 0's knowledge per scene, laid out like Fig. 5 (rows: physics, high at the top; columns: interaction):", ""]
    grid = []
    for phys in ("high", "median", "low"):
        cells = []
        for inter in ("low", "high"):
            m = next((m for m in results.models if m.replication == 0 and m.physics == phys and m.interaction == inter), None)
            figs = m.figures if m else ()
            cells.append(" ".join(f"![{m.scene} {Path(f).stem}]({f})" for f in figs if "aog" in f or "grasp" in f) or "-")
        grid.append([phys, *cells])
    return lines + _table(["physics \\ interaction", "low (β₁)", "high (β₂)"], grid)


def _goal(t: TrialResult):
    return t.outcome.goal_error_m


def _transfer_section(results: StudyResults, rows: list[SceneRow]) -> list[str]:
    """Fig. 7b: the scores per scene, the default and the oracle beside them, and each
    scene's sequence correctness apart from its fold."""
    lines = ["## Transfer: utility per scene (Fig. 7b)", ""]
    body = []

    def row(name, alpha, beta, scores, trials, p_valid):
        ok = [t.outcome for t in trials if t.outcome.ok]
        goal = replication_scores(results, *trials_key[name], value=_goal) if name in trials_key else None
        body.append([name, alpha, beta, _ci_text(*_mean_ci(scores)) if scores else "-",
                     _scores_text(scores) if scores else "-",
                     f"{len(ok)}/{len(trials)}", sum(t.blow_ups for t in trials),
                     f"{np.mean([o.size_reduction for o in ok]):.3f}" if ok else "-",
                     _cm(np.mean([o.fold_error_m for o in ok if o.fold_error_m is not None])) if any(o.fold_error_m is not None for o in ok) else "-",
                     _ci_text(*_mean_ci(goal), digits=3) if goal else "-", p_valid])

    trials_key = {r.scene: (r.scene, "learned") for r in rows}
    trials_key.update({"default": ("-", "default"), "oracle": ("oracle", "scripted", None, "oracle")})
    for r in rows:
        pv = [m.p_valid for m in results.models if m.scene == r.scene and m.p_valid is not None]
        row(r.scene, r.alpha, r.beta, r.scores, trials_of(results, r.scene), _ci_text(*_mean_ci(pv), digits=3) if pv else "-")
    default = replication_scores(results, "-", "default")
    if trials_of(results, "-", "default"):
        row("default", "-", "-", default or [], trials_of(results, "-", "default"), "-")
    oracle = replication_scores(results, "oracle", "scripted", kind="oracle")
    if trials_of(results, "oracle", "scripted", kind="oracle"):
        row("oracle", "-", "-", oracle or [], trials_of(results, "oracle", "scripted", kind="oracle"), "-")
    lines += _table(["scene", "α", "β", "utility, mean of replications [95 % CI]", "per replication", "trials ok",
                     "blow-ups re-run", "R (mean)", "fold error (mean)", "goal error, m [95 % CI]",
                     "sequence correctness P(valid | T-AOG) [95 % CI]"], body)
    return lines + ["Every scene and condition of a trial executes the same parse graph (one sequence of the task, drawn "
                    "per replication and trial), so the utility measures the fold; *sequence correctness* is the "
                    "probability that a parse graph drawn from the scene's T-AOG is one the task produces, per replication. "
                    "*default*: the uninformed default alone (no knowledge: the same execution for every scene). *oracle*: "
                    "`teleop fold`'s scripted fold of the garment definition, an upper reference (a bound, never a fallback). "
                    "*Goal error*: how far the keypoints the folds move ended from where the task's folds put them. "
                    "*Blow-ups re-run*: executions whose cloth blew up and that were run again with a new perturbation "
                    "seed (a trial that blew up every time is left out of the scores). The CI is a BCa bootstrap over the "
                    "replications' scores.", "", "![per-scene utilities](figures/scene_scores.png)", ""]


def _claim_row(name: str, paper: str, c: stats.PairedClaim) -> list:
    """One paired claim: ours with its CI, test, MDE and the verdict the numbers give (N: the
    replications the claim's pairs have both sides of)."""
    n = c.test.n
    if c.test.p < SIGNIFICANCE:
        verdict = f"detected ({'higher' if c.effect.estimate > 0 else 'lower'})"
    elif min(stats.wilcoxon_min_p(n), 2.0 / 2**n if n else 1.0) >= SIGNIFICANCE:
        verdict = "untestable at this N (no Wilcoxon p can reach .05)"
    elif np.isfinite(c.mde):
        verdict = f"none detected; an effect of {c.mde:.2f} or more would be found 80 % of the time"
    else:
        verdict = "untestable at this N"
    need = "-" if c.n_for_target is None else str(c.n_for_target)
    return [name, paper, f"{c.effect.text()}", c.test.text(), "-" if not np.isfinite(c.sd) else f"{c.sd:.2f}",
            "-" if not np.isfinite(c.mde) else f"{c.mde:.2f}", need, verdict]


_CLAIM_HEAD = ["comparison", "paper", "ours: mean difference [95 % CI]", "Wilcoxon", "paired SD", "MDE (80 % power)",
               "replications for MDE ≤ 0.5", "what the numbers say"]


def _power_section(results: StudyResults) -> list[str]:
    """Per paired claim: the effect, the paired SD, the MDE at 80 % power and the N it needs."""
    scores = scene_scores(results)
    n = results.config.replications
    body = []
    for (a, b), paper in ((("A", "D"), "D > A, Z = 3.359"), (("B", "E"), "E > B, Z = 3.336"), (("C", "F"), "F > C, Z = 3.556"),
                          (("D", "E"), "E > D, p < .01"), (("E", "F"), "F > E, p < .01"), (("D", "F"), "F > D, p < .01"),
                          (("A", "B"), "A ≈ B"), (("B", "C"), "B ≈ C"), (("A", "C"), "A ≈ C")):
        if a in scores and b in scores:
            body.append(_claim_row(f"{b} − {a}", paper, stats.paired_claim(a, b, scores[a], scores[b])))
    if not body:
        return []
    lines = ["## Power: each claim's minimum detectable effect", "",
             f"From this run's own paired differences over its N = {n} replications (a replication without a score for one "
             "side, all its trials there blown up, leaves that comparison: its Wilcoxon N says how many it kept): the SD "
             "of the paired difference and the "
             "smallest true difference the two-sided paired t-test at α = .05 would detect with 80 % power (noncentral t; "
             "the Wilcoxon test needs about 5 % more for normal differences). A claim with no difference detected is "
             "only as strong as its MDE.", ""]
    return lines + _table(_CLAIM_HEAD, body)


def _mechanism_section(results: StudyResults) -> list[str]:
    """Each learned part of the mechanism scene swapped in alone against the default."""
    from teleop_aog.replay.plan import LEARNED_PARTS

    default = replication_scores(results, "-", "default")
    from teleop_aog.study.experiment import MECHANISM_SCENE

    parts = {p: replication_scores(results, MECHANISM_SCENE, p) for p in LEARNED_PARTS}
    parts["all"] = replication_scores(results, MECHANISM_SCENE, "learned")
    if default is None or not any(v is not None for k, v in parts.items() if k != "all"):
        return []
    body = [_claim_row(f"{part} alone − default" if part != "all" else "all learned − default", "-",
                       stats.paired_claim("default", part, default, v)) for part, v in parts.items() if v is not None]
    lines = ["## Mechanism: each learned part's contribution", "",
             f"Scene {MECHANISM_SCENE}'s knowledge with one learned part swapped in (grasp, landing, path, height) and the "
             "uninformed default for the rest, against the default alone, on the same trials; paired per replication.", ""]
    return lines + _table(_CLAIM_HEAD, body)


def _control_section(results: StudyResults) -> list[str]:
    """The positive control: a fold whose landing is not the mirror."""
    from teleop_aog.study.experiment import CONTROL_SCENE

    runs = [t for t in results.trials if t.kind == "control"]
    if not runs:
        return []
    learned = replication_scores(results, CONTROL_SCENE, "learned", kind="control", value=_goal)
    default = replication_scores(results, CONTROL_SCENE, "default", kind="control", value=_goal)
    head = ["## Positive control: a fold whose landing is not the mirror", ""]
    if learned is None or default is None:
        bad = [t for t in runs if t.outcome.goal_error_m is None]
        return head + [f"**No test**: {len(bad)} of {len(runs)} positive-control executions left no goal error "
                       "(every replication needs one per condition): "
                       + "; ".join(f"r{t.replication} {t.condition}: {t.outcome.status}"
                                   + (f" ({t.outcome.error})" if t.outcome.error else "") for t in bad) + ".", ""]
    n = results.config.replications
    c = stats.paired_claim("default", "learned", default, learned, target=0.05)
    lu = replication_scores(results, CONTROL_SCENE, "learned", kind="control")
    du = replication_scores(results, CONTROL_SCENE, "default", kind="control")
    cu = stats.paired_claim("default", "learned", du, lu)
    detected = c.test.p < SIGNIFICANCE and c.effect.high < 0
    lines = [*head,
             f"The towel's bottom-left corner laid on its centre (scene-{CONTROL_SCENE} knowledge from "
             f"{results.config.control_demos} demonstrations per replication, the same subjects and high-physics cloth). The "
             "uninformed default mirrors the grasp across the towel's centre line and lays the corner on the bottom-right "
             "corner instead, so a study that can see learned knowledge must find the learned landing's effect here. "
             "Goal error: the moved keypoints' distance from the task's landing (m, lower is better).", ""]
    lines += _table(["outcome", "default, mean [95 % CI]", "learned, mean [95 % CI]", "learned − default [95 % CI]", "Wilcoxon",
                     "paired SD", "MDE (80 % power)"],
                    [["goal error (m)", _ci_text(*_mean_ci(default), digits=3), _ci_text(*_mean_ci(learned), digits=3),
                      c.effect.text(3), c.test.text(), f"{c.sd:.3f}" if np.isfinite(c.sd) else "-",
                      f"{c.mde:.3f}" if np.isfinite(c.mde) else "-"],
                     ["utility", _ci_text(*_mean_ci(du)), _ci_text(*_mean_ci(lu)), cu.effect.text(), cu.test.text(),
                      f"{cu.sd:.2f}" if np.isfinite(cu.sd) else "-", f"{cu.mde:.2f}" if np.isfinite(cu.mde) else "-"]])
    verdict = ("**Detected**: the learned landing lowers the goal error significantly." if detected else
               f"**Not detected at p < .05** with N = {n}: the control's check of the study's sensitivity failed or lacked "
               "replications (see the CI).")
    return lines + [verdict, ""]


def _power_line(n: int) -> str:
    """What N allows: the smallest p each test can reach with this many replications."""
    w, f = stats.wilcoxon_min_p(n), stats.friedman_min_p(n, 3)
    exact = 2.0 / 2**n if n >= 1 else 1.0
    line = (f"With N = {n} replications the smallest p a Wilcoxon test can reach is {w:.3f} (normal approximation, the "
            f"paper's Z; exact: {exact:.3f}) and a 3-group Friedman test {f:.4f}.")
    if min(w, exact) >= SIGNIFICANCE:
        line += " **The Wilcoxon tests cannot reach p < .05 at this N: read their effect sizes, not their p.**"
    return line


def _statistics_section(tests: list[stats.TestRow], n: int) -> list[str]:
    """Section V-D-2's tests on the replications' scores, beside the paper's."""
    lines = ["## Statistics (Section V-D-2) on the replications, ours beside the paper's", "",
             "Each test pairs the scenes' scores by replication (N = replications). Wilcoxon signed-rank, two-sided, the "
             "normal approximation the paper's Z implies (no continuity correction, zero differences dropped, ties averaged), "
             "and the exact p beside it; Friedman with the tie correction (scipy.stats). Effect sizes with BCa bootstrap "
             "95 % CIs over the replications: the mean paired difference (second − first) and the rank-biserial r for a "
             "pair, Kendall's W for a triple. The paper's N = 14 were raters of one execution per scene; ours are "
             "independent replications of the whole pipeline.", ""]
    lines += _table(["test", "question", "ours", "exact p", "effect [95 % CI]", "rank-biserial r", "paper", "means"],
                    [[f"{r.result.test} {'-'.join(r.result.groups)}", r.question, r.result.text(),
                      "-" if r.p_exact is None else f"{r.p_exact:.3f}", f"{r.effect.kind} {r.effect.text()}",
                      "-" if r.rank_biserial is None else f"{r.rank_biserial:+.2f}", stats.PAPER[(r.result.test, r.result.groups)],
                      ", ".join(f"{g} {m:.2f}" for g, m in zip(r.result.groups, r.result.means))] for r in tests])
    notes = [f"- {r.result.test} {'-'.join(r.result.groups)}: {r.result.note or r.effect.note}" for r in tests
             if r.result.note or r.effect.note]
    return lines + [_power_line(n), ""] + (notes + [""] if notes else [])


def _claims_section(tests: list[stats.TestRow], correlation: stats.Correlation | None, rows: list[SceneRow],
                    n: int, scores: dict[str, list[float]] | None = None) -> list[str]:
    lines = ["## The paper's claims, checked", ""]
    lines += _table(["claim", "in this simulation", "evidence"],
                    [list(c) for c in claim_verdicts(tests, correlation, scores)])
    lines += ["*supported*: significant (p < .05) in the paper's direction; *not supported*: no significant difference "
              "where the paper found one (as strong as its MDE: the power section); *contradicted*: significant the other "
              "way (or a difference the paper did not find). The verdicts come from the tests alone.", ""]
    return lines + _why_lines(rows, n)


def _why_lines(rows: list[SceneRow], n: int) -> list[str]:
    """The numbers behind the verdicts, from this run alone: what each interaction level lets
    the robot take from its knowledge (the design), the paired differences against their
    spread, each physics level's virtual record, and what the default comparison measured."""
    by = {r.scene: r for r in rows}
    lines = ["### The numbers behind them", ""]
    pairs = [(lo, hi) for lo, hi in (("A", "D"), ("B", "E"), ("C", "F")) if lo in by and hi in by]
    if pairs:
        parts = "; ".join(f"{lo} uses {', '.join(parts_learned(by[lo].features)) or 'no learned part'}, "
                          f"{hi} adds {', '.join(p for p in parts_learned(by[hi].features) if p not in parts_learned(by[lo].features)) or 'nothing'}"
                          for lo, hi in pairs)
        lines.append(f"- **Interaction (β), by design.** What each scene's knowledge gives the robot (the rest from the "
                     f"uninformed default): {parts}.")
        spread = [(lo, hi, np.subtract(*stats.complete_cases(by[hi].scores, by[lo].scores))) for lo, hi in pairs
                  if by[lo].scores and len(by[lo].scores) == len(by[hi].scores)]
        if spread and len(spread[0][2]) > 1:
            lines.append("- **Effect against spread.** Paired differences over the replications, mean (SD): "
                         + ", ".join(f"{hi} − {lo} {d.mean():+.2f} ({d.std(ddof=1):.2f})" for lo, hi, d in spread) + ".")
    levels: dict[str, list[str]] = {}
    for r in rows:
        if r.landing_error_m is not None:
            levels.setdefault(r.physics, []).append(r.scene)
    if levels:
        first = {lv: by[v[0]] for lv, v in levels.items()}
        lines.append("- **Physics (α): each level's virtual record** (mean over replications; the scenes of a level share "
                     "their demonstrations): " + "; ".join(f"{lv} ({', '.join(levels[lv])}): landing error "
                                                           f"{_cm(r.landing_error_m)}, drag {_cm(r.drag_m)}, blow-ups {r.blow_ups}"
                                                           for lv, r in first.items()) + ".")
    ab = [r for r in rows if r.fallback and len(r.fallback) == len(r.paired)]
    if ab:
        lines.append("- **Learned − default alone** (mean over replications): "
                     + ", ".join(f"{r.scene} {np.nanmean(np.subtract(r.paired, r.fallback)):+.2f}" for r in ab) + ".")
    w, exact = stats.wilcoxon_min_p(n), (2.0 / 2**n if n >= 1 else 1.0)
    if min(w, exact) >= SIGNIFICANCE:
        lines.append(f"- **N.** With {n} replications no Wilcoxon test can reach p < .05 (smallest p {min(w, exact):.3f}): "
                     "a claim is then untestable here, not refuted.")
    return lines + [""]


def _ablation_section(results: StudyResults, rows: list[SceneRow]) -> list[str]:
    if not any(r.fallback for r in rows):
        return []
    lines = ["## Ablation: what was learned and what was assumed", "",
             "The first trial(s) of every replication also ran with the uninformed default alone (replay.plan: grasp the "
             "keypoint as perceived, land it mirrored across the perceived cloth's centre line, a half-ellipse carry): the "
             "same garment pose and parse graph. *As learned* takes from the knowledge what the scene recorded and the "
             "default for the rest; both columns are over those same trials, per replication.", ""]
    body = []
    for r in rows:
        learned = ", ".join(parts_learned(r.features))
        if r.fallback and len(r.fallback) == len(r.paired):
            fallback, paired = stats.complete_cases(r.fallback, r.paired)
            diff = stats.paired_difference(fallback, paired)
            w = stats.wilcoxon_signed_rank(fallback, paired, ("default", "learned"))
            diff_text, p_text = diff.text(), f"{w.text()}"
        else:
            diff_text, p_text = "-", "-"
        body.append([r.scene, learned or "nothing (procedure only)", _ci_text(*_mean_ci(r.paired)), _ci_text(*_mean_ci(r.fallback)),
                     diff_text, p_text])
    lines += _table(["scene", "learned parts used", "U as learned [95 % CI]", "U default alone [95 % CI]",
                     "learned − default [95 % CI]", "Wilcoxon"], body)
    check = []
    for scene, (n, gap) in same_as_default(results).items():
        check.append(f"Scene {scene} learns no part, so it executes as the default does: of its trials the study ran both "
                     f"ways ({n}), the largest |{scene} − default| in utility is {gap:.3f}"
                     + (" (identical, as they must be); its other trials are the default's executions." if gap == 0 else
                        " (**not identical: the executions are not deterministic**)."))
    return lines + check + ["", "![ablation](figures/ablation.png)", ""]


def same_as_default(results: StudyResults) -> dict[str, tuple[int, float]]:
    """Per scene of :func:`default_scenes`: how many of its trials ran both as the scene and as
    the default alone, and the largest utility difference between the two (0: deterministic)."""
    default = {(t.replication, t.trial): t.outcome.utility for t in results.trials
               if t.kind == "scene" and t.scene == "-" and t.condition == "default"}
    out = {}
    for scene in sorted(default_scenes(results)):
        gaps = [abs(t.outcome.utility - default[(t.replication, t.trial)]) for t in results.trials
                if t.kind == "scene" and t.scene == scene and t.condition == "learned" and (t.replication, t.trial) in default]
        if gaps:
            out[scene] = (len(gaps), float(max(gaps)))
    return out


def _ketf_section(correlation: stats.Correlation | None, rows: list[SceneRow]) -> list[str]:
    lines = ["## KETF against the outcome (Eq. 10)", ""]
    if correlation is None:
        return lines + ["Too few (replication, scene) points with a KETF to correlate.", ""]
    means = [(np.mean(r.ketf), np.nanmean(r.scores)) for r in rows if r.ketf and r.scores]
    by_scene = stats.spearman(*zip(*means)) if len(means) >= 3 else None
    lines += [f"- over every (replication, scene): {correlation.text()}",
              f"- over the scene means: {by_scene.text() if by_scene else 'too few scenes'}",
              "- Eq. 10 predicts lower KETF -> better transfer (ρ < 0).", "", "![KETF against utility](figures/ketf_vs_utility.png)", ""]
    return lines


def _landscape_section(coef: np.ndarray) -> list[str]:
    """Fig. 8: the fitted utility surface."""
    return ["## Utility landscape (Fig. 8)", "",
            f"Bilinear least-squares fit to the scene means: U = {coef[0]:.2f} + {coef[1]:.2f} α + {coef[2]:.2f} β + {coef[3]:.2f} αβ "
            "(the paper fits a mesh to its ratings; its Fig. 8b/c show utility rising with α only at high β and with β at every α). "
            "The slices show each scene's mean with its bootstrap 95 % CI and every replication's score.", "",
            "![utility landscape](figures/utility_landscape.png)", ""]


def _pictures_section(sheets: list[str]) -> list[str]:
    if not sheets:
        return []
    lines = ["## The final cloth of every trial", "",
             "Top views rendered from pybullet (its TinyRenderer) at the end of each trial; rows are scenes, columns "
             "replication and trial. Blue triangles face up, magenta ones were turned face-down by a fold.", ""]
    return lines + [f"![{Path(s).stem}]({s})" for s in sheets] + [""]


def _generalization_row(r: TrialResult) -> list:
    o = r.outcome
    return [r.garment, o.status if o.ok else f"{o.status}: {o.error}", " → ".join(o.executed) or "-",
            "yes" if o.valid else "no", "-" if o.edit_distance is None else o.edit_distance,
            "-" if o.size_reduction is None else f"{o.size_reduction:.3f}", _cm(o.fold_error_m),
            "-" if o.shrinks_every_step is None else ("yes" if o.shrinks_every_step else "no"),
            f"![{r.garment}]({r.image})" if r.image else "-"]


def _generalization_section(results: StudyResults) -> list[str]:
    """Fig. 9-10: the knowledge on the other garments."""
    if not results.generalization:
        return []
    lines = ["## Generalization to unseen garments (Fig. 9, 10)", "",
             f"Replication 0's scene-{results.config.generalize_scene} t-shirt knowledge executed once, unperturbed, its most "
             "probable parse graph, on each garment; actions map by keypoint role. Sequences are checked against each "
             "garment's own task (the t-shirt's `fixtures/task.json`, the others' default task: side folds, then the rest).", ""]
    lines += _table(["garment", "status", "executed sequence (Fig. 10b)", "valid", "edit distance", "R", "fold error",
                     "size shrinks every step (Fig. 10a)", "final cloth"], [_generalization_row(r) for r in results.generalization])
    return lines + ["The paper reports qualitatively (Fig. 9-10) that every garment's size shrinks as the sequence unfolds.", "",
                    "![size after each action](figures/fold_sequence.png)", ""]


def _trials_section(results: StudyResults) -> list[str]:
    """Every replication's scores per scene, then the failures."""
    lines = ["## Every replication", "", "Mean utility of each replication's trials (learned condition), per scene.", ""]
    scores = scene_scores(results)
    lines += _table(["replication", *scores], [[r, *[_scores_text([scores[s][r]]) for s in scores]]
                                               for r in range(results.config.replications)])
    bad = [r for r in results.trials + results.generalization if not r.outcome.ok]
    again = [r for r in results.trials + results.generalization if r.blow_ups]
    lines += ["## Blow-ups re-run", ""]
    lines += [f"- {r.kind} {r.scene} r{r.replication} #{r.trial} ({r.condition}): {r.blow_ups} blow-up(s), "
              f"{r.attempts} attempt(s), final status {r.outcome.status}" for r in again] or ["None."]
    lines += [""]
    lines += ["## Failed trials", ""]
    lines += [f"- {r.kind} {r.scene} r{r.replication} #{r.trial} ({r.condition}) on {r.garment}: {r.outcome.status}: "
              f"{r.outcome.error}" for r in bad] or ["None."]
    return lines + ["", "Raw data: `results.json` (every trial and action), `stats.json` (every test).", ""]


def correlation_points(results: StudyResults) -> tuple[list[float], list[float]]:
    """(KETF, replication score) of every (replication, scene) that has both."""
    scores = scene_scores(results)
    pts = [(m.ketf, scores[m.scene][m.replication]) for m in results.models
           if m.ketf is not None and m.scene in scores and np.isfinite(scores[m.scene][m.replication])]
    return [p[0] for p in pts], [p[1] for p in pts]


def write_report(results: StudyResults, out: str | Path) -> Path:
    """Write ``report.md``, ``stats.json`` and the study figures into ``out``; returns the report's path."""
    out = Path(out)
    fig_dir = out / "figures"
    fig_dir.mkdir(parents=True, exist_ok=True)
    rows = scene_rows(results)
    tests = stats.paper_tests(scene_scores(results), seed=results.config.seed)
    kx, ky = correlation_points(results)
    correlation = stats.spearman(kx, ky, seed=results.config.seed) if len(kx) >= 3 else None
    coef = landscape_figure(rows, fig_dir / "utility_landscape.png") if any(r.scores for r in rows) else None
    scores_figure(results, rows, fig_dir / "scene_scores.png")
    if any(r.fallback for r in rows):  # the ablation ran (its section shows the figure)
        ablation_figure(rows, fig_dir / "ablation.png")
    ketf_figure(results, fig_dir / "ketf_vs_utility.png")
    fold_sequence_figure(results.generalization, fig_dir / "fold_sequence.png")
    sheets = [f"figures/contact_sheet_{c}.png" for c in ("learned",)
              if contact_sheet(results, out, c, out / f"figures/contact_sheet_{c}.png")]
    (out / "stats.json").write_text(json.dumps({"tests": [r.to_json() for r in tests],
                                                "ketf_vs_utility": None if correlation is None else correlation.to_json()},
                                               indent=1) + "\n")
    scores = scene_scores(results)
    lines = [*_intro(results), *_knowledge_section(results, rows), *_transfer_section(results, rows),
             *_statistics_section(tests, results.config.replications),
             *_claims_section(tests, correlation, rows, results.config.replications, scores),
             *_power_section(results), *_mechanism_section(results), *_control_section(results),
             *_ablation_section(results, rows), *_ketf_section(correlation, rows)]
    if coef is not None:
        lines += _landscape_section(coef)
    lines += [*_pictures_section(sheets), *_generalization_section(results), *_trials_section(results)]
    path = out / "report.md"
    path.write_text("\n".join(lines))
    return path
