"""The study's ``report.md`` and figures, from its results alone (:class:`StudyResults`, as
:mod:`study.experiment` returns them or reads them back from ``results.json``): numpy, scipy (via
:mod:`study.stats`) and matplotlib (Agg); no pybullet, so a report can be rebuilt from a saved
table.

The unit of analysis is the replication: a scene's score in a replication is the mean utility
of its trials there (:func:`scene_scores`), and the paper's tests, the effect sizes and their
bootstrap CIs run on those K paired scores (:func:`study.stats.paper_tests`).

Figures (``figures/``): ``utility_landscape.png`` (Fig. 8a-c: the bilinear surface fitted to the
scene means with every replication's score and the means' 95 % CIs), ``scene_scores.png``
(Fig. 7b), ``ablation.png`` (learned against fallback, per scene), ``ketf_vs_utility.png``,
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
              trials: int | None = None) -> list[TrialResult]:
    """The scene trials of ``scene`` in ``condition`` (of one replication, or all; the first
    ``trials`` of each, or all), by replication then trial."""
    rows = [t for t in results.trials if t.scene == scene and t.condition == condition
            and (replication is None or t.replication == replication) and (trials is None or t.trial < trials)]
    return sorted(rows, key=lambda t: (t.replication, t.trial))


def scene_scores(results: StudyResults, condition: str = "learned", trials: int | None = None) -> dict[str, list[float]]:
    """``{scene: [mean utility of replication 0's trials, 1's, ...]}``: the paired scores the
    tests run on (replications in order, so they pair up across scenes); ``trials`` keeps only
    each replication's first ones (the ablation's pairs)."""
    out: dict[str, list[float]] = {}
    for s in results.config.scenes:
        per = [[t.outcome.utility for t in trials_of(results, s, condition, r, trials)] for r in range(results.config.replications)]
        if all(per):
            out[s] = [float(np.mean(u)) for u in per]
    return out


def _mean_ci(values, seed: int = 0) -> tuple[float, float, float]:
    v = np.asarray(values, dtype=float)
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
    learned, fallback = scene_scores(results, "learned"), scene_scores(results, "fallback")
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
    u = np.array([np.mean(r.scores) for r in rows])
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
                ax.annotate(r.scene, (x, float(np.mean(r.scores))), textcoords="offset points", xytext=(-12, 4), fontsize=8)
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
    """Each replication's score with the learned parts against the fallback alone, per scene."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(8, 4))
    for i, r in enumerate(rows, 1):
        if not r.fallback:
            continue
        for f, learned in zip(r.fallback, r.paired):
            ax.plot([i - 0.15, i + 0.15], [f, learned], color="0.6", lw=0.8)
        ax.scatter(np.full(len(r.fallback), i - 0.15), r.fallback, color="C1", s=16, label="fallback alone" if i == 1 else None)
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
    for k, s in enumerate(results.config.scenes):
        pts = [(m.ketf, learned[s][m.replication]) for m in results.models if m.scene == s and m.ketf is not None and s in learned]
        if pts:
            x, y = zip(*pts)
            ax.scatter(x, y, label=s, color=f"C{k}", s=20)
    ax.set_xscale("log")
    ax.set_xlabel("KETF over the parse graph (nats, log scale)")
    ax.set_ylabel("utility (replication mean)")
    ax.set_title("KETF against the outcome (Eq. 10 predicts a falling trend)")
    ax.legend(fontsize=8, ncol=3)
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
    cells = {(t.scene, t.replication, t.trial): t for t in results.trials if t.condition == condition}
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


def claim_verdicts(tests: list[stats.TestRow], correlation: stats.Correlation | None) -> list[tuple[str, str, str]]:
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
        out.append((claim, verdict if wilcoxon_power else "untestable at this N", _pair_text(row)))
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
                    f"{row.result.text()}, W = {row.effect.text()}; " + "; ".join(_pair_text(p) for p in pairs)))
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
    return [
        "# Study: the paper's six-scene experiment in simulation",
        "",
        "Zhang, Zhu et al. (IROS 2020), Section V, end to end: virtual humans fold a virtual cloth simulated at each scene's "
        "physics fidelity -> learned AOG knowledge per scene -> executions on a simulated Baxter folding a pybullet cloth -> "
        "the paper's tests, on independent replications. How it is built and what it assumes: docs/study.md.",
        "",
        f"- {cfg.replications} independent replications ({source}): each its own subjects, virtual garment asset, "
        f"{cfg.demos} demonstrations per scene and learned knowledge"
        + (" (`--quick`)" if cfg.quick else ""),
        f"- {cfg.trials} robot trial(s) per scene and replication, nested in it: the physical t-shirt moved up to "
        f"±{100 * pert.xy_m:.0f} cm, turned up to ±{pert.yaw_deg:.0f}° and "
        + (f"scaled within ±{100 * pert.scale:.0f} %" if results.size_perturbed else "**not resized** (no `SimConfig.garment_scale`)")
        + ", the parse graph sampled from the scene's T-AOG; the same draws for every scene of a replication",
        "- conditions: **as learned** (the fallback only for what a scene's knowledge lacks)"
        + (f" and, for the first {cfg.ablation_trials} trial(s) of each replication, **fallback alone** (the ablation: the "
           "scene's procedure, executed with the uninformed default of replay.plan)" if cfg.ablation_trials else ""),
        f"- utility (the stand-in for the paper's ratings): U = {u.top:g} · q · max(0, R − {u.fold_error_per_m:g}/m · e), "
        "R the overall size reduction, e the mean fold error, q = 1 − (edit distance to the nearest valid sequence) / (its length); "
        "0 when the trial failed. **The unit of analysis is the replication** (N = "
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


def _transfer_section(rows: list[SceneRow]) -> list[str]:
    """Fig. 7b: the scores per scene."""
    lines = ["## Transfer: utility per scene (Fig. 7b)", ""]
    body = []
    for r in rows:
        body.append([r.scene, r.alpha, r.beta, _ci_text(*_mean_ci(r.scores)), " ".join(f"{s:.2f}" for s in r.scores),
                     f"{r.ok}/{r.n}", f"{np.mean(r.size_reduction):.3f}" if r.size_reduction else "-",
                     _cm(np.mean(r.fold_error_m)) if r.fold_error_m else "-", f"{r.valid}/{r.ok}", f"{r.not_executed}/{r.planned}"])
    lines += _table(["scene", "α", "β", "utility, mean of replications [95 % CI]", "per replication", "trials ok",
                     "R (mean)", "fold error (mean)", "valid sequences", "actions not executed"], body)
    return lines + ["The CI is a BCa bootstrap over the replications' scores. An action is not executed when the robot "
                    "refuses it (unreachable, or the motion failed); the reasons are in `results.json` (`actions[].skipped`).", "",
                    "![per-scene utilities](figures/scene_scores.png)", ""]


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
                    n: int) -> list[str]:
    lines = ["## The paper's claims, checked", ""]
    lines += _table(["claim", "in this simulation", "evidence"], [list(c) for c in claim_verdicts(tests, correlation)])
    lines += ["*supported*: significant (p < .05) in the paper's direction; *not supported*: no significant difference "
              "where the paper found one; *contradicted*: significant the other way (or a difference the paper did not find). "
              "Why a claim fares as it does is in the ablation below (what was learned and what the fallback supplied) and "
              "in the virtual-world record above (what each scene's virtual cloth did to the demonstrations); docs/study.md "
              "discusses it.", ""]
    return lines + _why_lines(rows, n)


def _why_lines(rows: list[SceneRow], n: int) -> list[str]:
    """Why the claims fare as they do, from this run's own numbers: what each interaction
    level lets the robot take from the knowledge, what each physics level's virtual cloth did
    to the demonstrations, what the ablation measured, and what N allows."""
    by = {r.scene: r for r in rows}
    lines = ["### Why", ""]
    pairs = [(lo, hi) for lo, hi in (("A", "D"), ("B", "E"), ("C", "F")) if lo in by and hi in by]
    if pairs:
        parts = "; ".join(f"{lo} uses {', '.join(parts_learned(by[lo].features)) or 'nothing low-level'}, "
                          f"{hi} adds {', '.join(p for p in parts_learned(by[hi].features) if p not in parts_learned(by[lo].features)) or 'nothing'}"
                          for lo, hi in pairs)
        lines.append(f"- **Interaction (β).** What a scene's knowledge gives the robot, the rest coming from the one fallback: {parts}. "
                     "D's and E's learned path is the straight line between their learned points, which is the fallback's path too, "
                     "so between B and E (and between A and D: D's landings are the animation's fixed ends, A has no points) what "
                     "differs is where the demonstrations put the points, not the carry.")
        spread = [(lo, hi, np.subtract(by[hi].scores, by[lo].scores)) for lo, hi in pairs
                  if by[lo].scores and len(by[lo].scores) == len(by[hi].scores)]
        if spread and len(spread[0][2]) > 1:
            lines.append("- **Effect against spread.** Paired differences over the replications, mean (SD): "
                         + ", ".join(f"{hi} − {lo} {d.mean():+.2f} ({d.std(ddof=1):.2f})" for lo, hi, d in spread)
                         + ". A difference smaller than its SD needs many more replications than this study has to be "
                         "told from none.")
    levels: dict[str, list[str]] = {lv: [] for lv in ("low", "median", "high")}
    for r in rows:
        if r.landing_error_m is not None:
            levels.setdefault(r.physics, []).append(f"{r.scene} {_cm(r.landing_error_m)} (drag {_cm(r.drag_m)})")
    levels = {lv: v for lv, v in levels.items() if v}
    if levels:
        lines.append("- **Physics (α).** How far from where the subjects meant it their virtual cloth laid a grasped point: "
                     + "; ".join(f"{lv}: {', '.join(v)}" for lv, v in levels.items())
                     + ". The low level's kinematic sheet lands every point exactly on its geometric mirror image, the "
                     "target the robot's scripted fold also aims at, so low-physics knowledge is the geometry; the simulated "
                     "cloths land points off it and the subjects correct their aim for what their cloth does, so their knowledge "
                     "carries those corrections, useful to the robot only as far as the virtual cloth behaves like the robot's "
                     "(the high level is the robot's own cloth model; the median one is coarser, stiffer and more slippery).")
    ab = [r for r in rows if r.fallback and len(r.fallback) == len(r.paired)]
    if ab:
        lines.append("- **What was learned** (learned − fallback alone, mean over replications): "
                     + ", ".join(f"{r.scene} {np.mean(np.subtract(r.paired, r.fallback)):+.2f}" for r in ab)
                     + ". A difference near 0 means the scene's knowledge added nothing the robot's own fold lacked.")
    w, exact = stats.wilcoxon_min_p(n), (2.0 / 2**n if n >= 1 else 1.0)
    if min(w, exact) >= SIGNIFICANCE:
        lines.append(f"- **N.** With {n} replications no Wilcoxon test can reach p < .05 (smallest p {min(w, exact):.3f}): "
                     "a claim is then untestable here, not refuted; read the effect sizes and their intervals.")
    return lines + [""]


def _ablation_section(rows: list[SceneRow]) -> list[str]:
    if not any(r.fallback for r in rows):
        return []
    lines = ["## Ablation: what was learned and what was assumed", "",
             "The first trial(s) of every replication also ran with the fallback alone: the same garment pose and parse-graph "
             "draw, each action executed by the robot's scripted fold (grasp at the physical keypoint, land it mirrored about "
             "the fold line, the scripted half-ellipse carry). *As learned* takes from the knowledge what the scene recorded "
             "and the fallback for the rest; both columns are over those same trials, per replication.", ""]
    body = []
    for r in rows:
        learned = ", ".join(parts_learned(r.features))
        if r.fallback and len(r.fallback) == len(r.paired):
            diff = stats.paired_difference(r.fallback, r.paired)
            w = stats.wilcoxon_signed_rank(r.fallback, r.paired, ("fallback", "learned"))
            diff_text, p_text = diff.text(), f"{w.text()}"
        else:
            diff_text, p_text = "-", "-"
        body.append([r.scene, learned or "nothing (procedure only)", _ci_text(*_mean_ci(r.paired)), _ci_text(*_mean_ci(r.fallback)),
                     diff_text, p_text])
    lines += _table(["scene", "learned parts used", "U as learned [95 % CI]", "U fallback alone [95 % CI]",
                     "learned − fallback [95 % CI]", "Wilcoxon"], body)
    return lines + ["Scene A has nothing low-level to learn, so its two conditions are the same executions (a check: they "
                    "must agree). D's and E's learned path is the straight line between their learned points, which is "
                    "also the fallback's path; only F's recorded heights differ from the fallback's carry.", "",
                    "![ablation](figures/ablation.png)", ""]


def _ketf_section(correlation: stats.Correlation | None, rows: list[SceneRow]) -> list[str]:
    lines = ["## KETF against the outcome (Eq. 10)", ""]
    if correlation is None:
        return lines + ["Too few (replication, scene) points with a KETF to correlate.", ""]
    means = [(np.mean(r.ketf), np.mean(r.scores)) for r in rows if r.ketf and r.scores]
    by_scene = stats.spearman(*zip(*means)) if len(means) >= 3 else None
    lines += [f"- over every (replication, scene): {correlation.text()}",
              f"- over the scene means: {by_scene.text() if by_scene else 'too few scenes'}",
              "- Eq. 10 predicts lower KETF -> better transfer (ρ < 0). The KETF compares the learned grasp and landing "
              "Gaussians with the physical garment's geometry (its keypoints after the earlier folds of the parse graph and "
              "their mirror images), so it rewards knowledge that lands points on the geometric mirror, whatever the cloth "
              "does with them.", "", "![KETF against utility](figures/ketf_vs_utility.png)", ""]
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
    lines += _table(["replication", *scores], [[r, *[f"{scores[s][r]:.2f}" for s in scores]]
                                               for r in range(results.config.replications)])
    bad = [r for r in results.trials + results.generalization if not r.outcome.ok]
    lines += ["## Failed trials", ""]
    lines += [f"- {r.scene} r{r.replication} #{r.trial} ({r.condition}) on {r.garment}: {r.outcome.status}: {r.outcome.error}"
              for r in bad] or ["None."]
    return lines + ["", "Raw data: `results.json` (every trial and action), `stats.json` (every test).", ""]


def correlation_points(results: StudyResults) -> tuple[list[float], list[float]]:
    """(KETF, replication score) of every (replication, scene) that has both."""
    scores = scene_scores(results)
    pts = [(m.ketf, scores[m.scene][m.replication]) for m in results.models if m.ketf is not None and m.scene in scores]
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
    sheets = [f"figures/contact_sheet_{c}.png" for c in ("learned", "fallback")
              if contact_sheet(results, out, c, out / f"figures/contact_sheet_{c}.png")]
    (out / "stats.json").write_text(json.dumps({"tests": [r.to_json() for r in tests],
                                                "ketf_vs_utility": None if correlation is None else correlation.to_json()},
                                               indent=1) + "\n")
    lines = [*_intro(results), *_knowledge_section(results, rows), *_transfer_section(rows),
             *_statistics_section(tests, results.config.replications), *_claims_section(tests, correlation, rows, results.config.replications),
             *_ablation_section(rows), *_ketf_section(correlation, rows)]
    if coef is not None:
        lines += _landscape_section(coef)
    lines += [*_pictures_section(sheets), *_generalization_section(results), *_trials_section(results)]
    path = out / "report.md"
    path.write_text("\n".join(lines))
    return path
