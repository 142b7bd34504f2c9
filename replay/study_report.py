"""The study's ``report.md`` and figures, from its results alone (:class:`StudyResults`, as
:mod:`replay.study` returns them or reads them back from ``results.json``): numpy, scipy (via
:mod:`replay.stats`) and matplotlib (Agg); no pybullet, so a report can be rebuilt from a saved
table.

Figures (``figures/``): ``utility_landscape.png`` (Fig. 8a-c: the bilinear surface over
(alpha, beta) fitted to the scene means, and the two slices), ``scene_scores.png`` (Fig. 7b:
per-scene utilities), ``fold_sequence.png`` (Fig. 10a: the garment's area after each action,
per garment). The per-scene knowledge figures (Fig. 5) come from :mod:`learner.figures`.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from teleop_aog.replay import stats
from teleop_aog.replay.study_results import StudyResults, TrialResult

SIGNIFICANCE = 0.05


def utilities(results: StudyResults) -> dict[str, list[float]]:
    """``{scene: [utility of trial 0, 1, ...]}`` (trials in order, so they pair up)."""
    out: dict[str, list[float]] = {}
    for s in results.config.scenes:
        rows = sorted((r for r in results.trials if r.scene == s), key=lambda r: r.trial)
        out[s] = [float(r.outcome.utility) for r in rows]
    return out


def _mean_sd(values) -> str:
    v = np.asarray([x for x in values if x is not None], dtype=float)
    if len(v) == 0:
        return "-"
    return f"{v.mean():.3f} ± {v.std(ddof=1) if len(v) > 1 else 0.0:.3f}"


def _cm(v) -> str:
    return "-" if v is None else f"{100 * v:.1f} cm"


@dataclass(frozen=True)
class SceneScores:
    """One scene's trials, aggregated for the report: its fidelities and KETF, ``n`` trials of
    which ``ok`` ran through, every trial's ``utility``, the ``size_reduction`` R and
    ``fold_error_m`` of those that ran, how many of them executed a ``valid`` sequence, and
    their actions ``not_executed`` (refused) of those ``planned``."""

    scene: str
    alpha: float
    beta: float
    ketf: float | None
    n: int
    ok: int
    utility: list[float]
    size_reduction: list[float]
    fold_error_m: list[float]
    valid: int
    not_executed: int
    planned: int


def scene_rows(results: StudyResults) -> list[SceneScores]:
    """Per-scene aggregates: mean utility, R, fold error, valid sequences, failures."""
    out = []
    for s in results.config.scenes:
        rows = [r.outcome for r in results.trials if r.scene == s]
        ok = [r for r in rows if r.ok]
        summary = results.scenes[s]
        out.append(SceneScores(
            scene=s, alpha=summary.alpha, beta=summary.beta, ketf=summary.ketf, n=len(rows), ok=len(ok),
            utility=[r.utility for r in rows], size_reduction=[r.size_reduction for r in ok],
            fold_error_m=[r.fold_error_m for r in ok if r.fold_error_m is not None],
            valid=sum(1 for r in ok if r.valid),
            not_executed=sum(1 for r in ok for a in r.actions if a["skipped"] is not None or not a["ik_ok"]),
            planned=sum(len(r.actions) for r in ok),
        ))
    return out


# -- figures -------------------------------------------------------------------------------


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def landscape_figure(rows: list[SceneScores], path: Path) -> np.ndarray:
    """Fig. 8: (a) the fitted utility surface over (alpha, beta) with the scene means,
    (b) mean utility vs alpha at each beta, (c) vs beta at each alpha. Returns the fit."""
    plt = _plt()
    a = np.array([r.alpha for r in rows])
    b = np.array([r.beta for r in rows])
    u = np.array([np.mean(r.utility) for r in rows])
    coef = stats.fit_landscape(a, b, u)
    fig = plt.figure(figsize=(14, 4.2))
    ax = fig.add_subplot(1, 3, 1, projection="3d")
    ga, gb = np.meshgrid(np.linspace(0, 1, 21), np.linspace(0, 1, 21))
    ax.plot_surface(ga, gb, stats.landscape(coef, ga, gb), cmap="viridis", alpha=0.7)
    ax.scatter(a, b, u, color="k", s=25)
    for r, ui in zip(rows, u):
        ax.text(r.alpha, r.beta, ui, f" {r.scene}", fontsize=8)
    ax.set_xlabel("physics α")
    ax.set_ylabel("interaction β")
    ax.set_zlabel("mean utility")
    ax.set_title("(a) utility landscape (bilinear fit)")
    for k, (key, other, title) in enumerate((("alpha", "beta", "(b) fixing β"), ("beta", "alpha", "(c) fixing α"))):
        ax = fig.add_subplot(1, 3, 2 + k)
        for level in sorted({getattr(r, other) for r in rows}):
            sel = sorted((r for r in rows if getattr(r, other) == level), key=lambda r: getattr(r, key))
            xs = [getattr(r, key) for r in sel]
            ys = [np.mean(r.utility) for r in sel]
            sd = [np.std(r.utility, ddof=1) / np.sqrt(len(r.utility)) if len(r.utility) > 1 else 0 for r in sel]
            ax.errorbar(xs, ys, yerr=sd, marker="o", capsize=3, label=f"{'β' if other == 'beta' else 'α'} = {level}")
            for r, y in zip(sel, ys):
                ax.annotate(r.scene, (getattr(r, key), y), textcoords="offset points", xytext=(4, 4), fontsize=8)
        ax.set_xlabel("physics α" if key == "alpha" else "interaction β")
        ax.set_ylabel("mean utility (± s.e.)")
        ax.set_title(title)
        ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return coef


def scores_figure(rows: list[SceneScores], path: Path) -> None:
    """Fig. 7b: per-scene utility distributions over the trials."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(7, 3.8))
    ax.boxplot([r.utility for r in rows], tick_labels=[r.scene for r in rows])
    for i, r in enumerate(rows, 1):
        ax.scatter(np.full(len(r.utility), i) + np.linspace(-0.15, 0.15, len(r.utility)), r.utility, s=8, alpha=0.6)
    ax.set_xlabel("scene")
    ax.set_ylabel("utility (rating stand-in)")
    ax.set_title("Per-trial utility by scene (cf. Fig. 7b)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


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


# -- the report ----------------------------------------------------------------------------


def _table(head: list[str], body: list[list]) -> list[str]:
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    lines += ["| " + " | ".join(str(c) for c in row) + " |" for row in body]
    return lines + [""]


def _verdict(res: stats.StatResult) -> str:
    if res.p >= SIGNIFICANCE:
        return "no significant difference"
    best = res.groups[int(np.argmax(res.means))]
    return f"significant; {best} highest"


def findings(tests: list[tuple[stats.StatResult, str]]) -> list[str]:
    """The paper's three claims, each checked against our tests, in plain sentences."""
    by = {r.groups: r for r, _ in tests}
    lines = []
    beta = [by[g] for g in (("A", "D"), ("B", "E"), ("C", "F")) if g in by]
    if beta:
        helped = [r for r in beta if r.p < SIGNIFICANCE and r.means[1] > r.means[0]]
        lines.append(f"- **Interaction fidelity β helps at every α** (paper: yes, all three p < .05). "
                     f"Ours: high β significantly better in {len(helped)} of {len(beta)} pairs "
                     f"({', '.join(f'{r.groups[1]} vs {r.groups[0]}: {r.text()}' for r in beta)}).")
    if ("A", "B", "C") in by:
        r = by[("A", "B", "C")]
        lines.append(f"- **Physics fidelity α does not matter at low β** (paper: χ² = .571, p = .751). "
                     f"Ours: {r.text()} -> {'agrees' if r.p >= SIGNIFICANCE else 'disagrees: α mattered at low β'}.")
    if ("D", "E", "F") in by:
        r = by[("D", "E", "F")]
        pair = [by[g] for g in (("D", "E"), ("E", "F"), ("D", "F")) if g in by]
        up = [p for p in pair if p.p < SIGNIFICANCE and p.means[1] > p.means[0]]
        lines.append(f"- **Physics fidelity α helps at high β** (paper: χ² = 24.571, p < .001; D<E<F pairwise). "
                     f"Ours: {r.text()} ({_verdict(r)}); the higher-α scene significantly better in "
                     f"{len(up)} of {len(pair)} pairs.")
    return lines


def _power_line(n: int) -> str:
    """What N allows: the smallest p each test can reach with this many trials."""
    w, f = stats.wilcoxon_min_p(n), stats.friedman_min_p(n, 3)
    line = (f"With N = {n} trials the smallest p a Wilcoxon test can reach is {w:.3f} and a 3-group Friedman test "
            f"{f:.4f} (every trial ranking the groups the same way).")
    if w >= SIGNIFICANCE:
        line += " **The Wilcoxon tests cannot reach p < .05 at this N: read their Z as effect sizes, not as significance.**"
    return line


def _ketf_line(rows: list[SceneScores]) -> str:
    pts = [(r.ketf, np.mean(r.utility)) for r in rows if r.ketf is not None]
    if len(pts) < 3:
        return "Too few scenes with a KETF to correlate it with utility."
    from scipy.stats import spearmanr

    k, u = zip(*pts)
    res = spearmanr(k, u)
    rho = float(res.statistic)
    if not np.isfinite(rho):
        return "KETF or utility is constant across scenes: no correlation to compute."
    return (f"Spearman correlation of scene KETF with mean utility over {len(pts)} scenes: ρ = {rho:.3f} "
            f"(p = {float(res.pvalue):.3f}); the paper's Eq. 10 predicts lower KETF -> better transfer (ρ < 0).")


def _intro(results: StudyResults) -> list[str]:
    cfg, t, u, pert = results.config, results.timing, results.config.utility, results.config.perturb
    source = f" (from {cfg.from_dir})" if cfg.from_dir else f" (synthesized, seed {cfg.seed})"
    return [
        "# Study: the paper's six-scene experiment in simulation",
        "",
        "Zhang, Zhu et al. (IROS 2020), Section V, reproduced end to end: synthetic VR demonstrations -> "
        "learned AOG knowledge per scene -> executions on a simulated Baxter folding a pybullet cloth -> the paper's tests.",
        "",
        f"- demonstrations per scene: {cfg.demos}{source}; trials per scene N = {cfg.trials} (the paper: N = 14 raters, within-subject)",
        f"- between trials the physical t-shirt is moved up to ±{100 * pert.xy_m:.0f} cm, turned up to ±{pert.yaw_deg:.0f}° and "
        + (f"scaled within ±{100 * pert.scale:.0f} %" if results.size_perturbed
           else "**not resized** (the simulator has no `SimConfig.garment_scale`; pose only)")
        + "; trial i is the same in every scene, so trials pair up like the paper's subjects",
        f"- utility (the stand-in for the paper's 1-10 human ratings): U = {u.top:g} · q · max(0, R − {u.fold_error_per_m:g}/m · e), "
        "R the overall size reduction, e the mean fold error, q = 1 − (edit distance to the nearest valid sequence) / (its length); "
        "0 when the trial failed (nothing executed, or the simulation failed)",
        f"- wall time: {t.total_s:.0f} s ({t.prepare_s:.0f} s demonstrations + learning, {t.trials_s:.0f} s for "
        f"{len(results.trials) + len(results.generalization)} robot executions, {t.trial_wall_s_mean} s each on average, "
        f"{cfg.workers} workers)",
        "",
    ]


def _knowledge_section(results: StudyResults) -> list[str]:
    """Table I and the Fig. 5 grid of knowledge figures."""
    lines = ["## Scenes and learned knowledge (Table I, Fig. 5)", ""]
    lines += _table(
        ["scene", "physics α", "interaction β", "grasp point", "trajectory", "demos", "KETF (nats)", "most probable parse graph"],
        [[s, f"{v.physics} ({v.alpha})", f"{v.interaction} ({v.beta})", "✓" if v.features["grasp_point"] else "×",
          v.features["trajectory"], v.demos, "-" if v.ketf is None else f"{v.ketf:.2f}", " → ".join(v.parse)]
         for s, v in results.scenes.items()])
    lines += ["Knowledge per scene, laid out like Fig. 5 (rows: physics fidelity, high at the top; columns: interaction):", ""]
    grid = []
    for phys in ("high", "median", "low"):
        cells = []
        for inter in ("low", "high"):
            s = next((s for s, v in results.scenes.items() if v.physics == phys and v.interaction == inter), None)
            figs = results.scenes[s].figures if s else ()
            cells.append(" ".join(f"![{s} {Path(f).stem}]({f})" for f in figs if "aog" in f or "grasp" in f) or "-")
        grid.append([phys, *cells])
    return lines + _table(["physics \\ interaction", "low (β₁)", "high (β₂)"], grid)


def _transfer_section(rows: list[SceneScores]) -> list[str]:
    """Fig. 7b: the scores per scene."""
    lines = ["## Transfer: scores per scene (Fig. 7b)", ""]
    lines += _table(
        ["scene", "α", "β", "trials ok", "utility mean ± sd", "R mean ± sd", "fold error mean", "valid sequences",
         "actions not executed"],
        [[r.scene, r.alpha, r.beta, f"{r.ok}/{r.n}", _mean_sd(r.utility), _mean_sd(r.size_reduction),
          _cm(np.mean(r.fold_error_m)) if r.fold_error_m else "-", f"{r.valid}/{r.ok}",
          f"{r.not_executed}/{r.planned}"] for r in rows])
    return lines + ["An action is not executed when the robot refuses it (unreachable, or the motion failed); "
                    "the reasons are in `results.json` (`actions[].skipped`).", "",
                    "![per-scene utilities](figures/scene_scores.png)", ""]


def _statistics_section(tests: list[tuple[stats.StatResult, str]], trials: int, rows: list[SceneScores]) -> list[str]:
    """Section V-D-2's tests beside the paper's, and its claims checked."""
    lines = ["## Statistics (Section V-D-2), ours beside the paper's", "",
             "Wilcoxon signed-rank, two-sided, normal approximation without continuity correction, zero differences "
             "dropped, ties averaged (Z = (W⁺ − n(n+1)/4) / √(n(n+1)(2n+1)/24 − Σ(t³−t)/48), |Z| printed as the paper does); "
             "Friedman with the tie correction (scipy.stats). N = trials.", ""]
    lines += _table(["test", "question", "ours", "paper", "means", "ours: verdict", "note"],
                    [[f"{r.test} {'-'.join(r.groups)}", q, r.text(), stats.PAPER[(r.test, r.groups)],
                      ", ".join(f"{g} {m:.2f}" for g, m in zip(r.groups, r.means)), _verdict(r), r.note or ""] for r, q in tests])
    lines += [_power_line(trials), ""]
    return lines + ["### The paper's claims, checked", "", *findings(tests), "", _ketf_line(rows), ""]


def _landscape_section(coef: np.ndarray) -> list[str]:
    """Fig. 8: the fitted utility surface."""
    return ["## Utility landscape (Fig. 8)", "",
            f"Bilinear least-squares fit to the scene means: U = {coef[0]:.2f} + {coef[1]:.2f} α + {coef[2]:.2f} β + {coef[3]:.2f} αβ "
            "(the paper fits a mesh to its ratings; its Fig. 8b/c show utility rising with α only at high β and with β at every α).", "",
            "![utility landscape](figures/utility_landscape.png)", ""]


def _generalization_row(r: TrialResult) -> list:
    o = r.outcome
    return [r.garment, o.status if o.ok else f"{o.status}: {o.error}", " → ".join(o.executed) or "-",
            "yes" if o.valid else "no", "-" if o.edit_distance is None else o.edit_distance,
            "-" if o.size_reduction is None else f"{o.size_reduction:.3f}", _cm(o.fold_error_m),
            "-" if o.shrinks_every_step is None else ("yes" if o.shrinks_every_step else "no")]


def _generalization_section(results: StudyResults) -> list[str]:
    """Fig. 9-10: the knowledge on the other garments."""
    lines = ["## Generalization to unseen garments (Fig. 9, 10)", "",
             f"Scene {results.config.generalize_scene}'s t-shirt knowledge executed once, unperturbed, on each garment; "
             "actions map by keypoint role. Sequences are checked against each garment's own task (the t-shirt's "
             "`fixtures/task.json`, the others' default task: side folds, then the rest).", ""]
    lines += _table(["garment", "status", "executed sequence (Fig. 10b)", "valid", "edit distance", "R", "fold error",
                     "size shrinks every step (Fig. 10a)"], [_generalization_row(r) for r in results.generalization])
    return lines + ["The paper reports qualitatively (Fig. 9-10) that every garment's size shrinks as the sequence unfolds.", "",
                    "![size after each action](figures/fold_sequence.png)", ""]


def _trials_section(results: StudyResults) -> list[str]:
    """Every trial's utility beside its perturbation, then the failures."""
    lines = ["## Every trial", "", "Utility per trial (rows) and scene (columns); the perturbation is the same along a row.", ""]
    util = utilities(results)
    perts = {r.trial: r.perturbation.to_json() for r in results.trials}
    lines += _table(["trial", "dx, dy (cm)", "yaw (°)", "scale", *util],
                    [[i, f"{100 * perts[i]['dx_m']:.1f}, {100 * perts[i]['dy_m']:.1f}", perts[i]["yaw_deg"], perts[i]["scale"],
                      *[f"{util[s][i]:.2f}" if i < len(util[s]) else "-" for s in util]]
                     for i in range(results.config.trials) if i in perts])
    bad = [r for r in results.trials + results.generalization if not r.outcome.ok]
    lines += ["## Failed trials", ""]
    lines += [f"- {r.scene} #{r.trial} on {r.garment}: {r.outcome.status}: {r.outcome.error}" for r in bad] or ["None."]
    return lines + ["", "Raw data: `results.json` (every trial and action), `stats.json` (every test).", ""]


def write_report(results: StudyResults, out: str | Path) -> Path:
    """Write ``report.md``, ``stats.json`` and the study figures into ``out``; returns the report's path."""
    out = Path(out)
    fig_dir = out / "figures"
    fig_dir.mkdir(parents=True, exist_ok=True)
    rows = scene_rows(results)
    tests = stats.paper_tests(utilities(results))
    coef = landscape_figure(rows, fig_dir / "utility_landscape.png") if rows else None
    scores_figure(rows, fig_dir / "scene_scores.png")
    fold_sequence_figure(results.generalization, fig_dir / "fold_sequence.png")
    (out / "stats.json").write_text(json.dumps([{**r.to_json(), "question": q} for r, q in tests], indent=1) + "\n")
    lines = [*_intro(results), *_knowledge_section(results), *_transfer_section(rows),
             *_statistics_section(tests, results.config.trials, rows)]
    if coef is not None:
        lines += _landscape_section(coef)
    lines += [*_generalization_section(results), *_trials_section(results)]
    path = out / "report.md"
    path.write_text("\n".join(lines))
    return path
