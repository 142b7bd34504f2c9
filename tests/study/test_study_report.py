"""replay.study_report and the pure scoring of replay.study on results built here (no robot):
every table and figure is in the report, the statistics run on the replications' means, the
claims are judged from them, and the results keep their JSON form (results.json) through a
round trip."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import nltk
import numpy as np
import pytest

from teleop_aog.fixtures.grammar import packaged_task, sequence_probabilities
from teleop_aog.replay.physical import physical_description
from teleop_aog.robot.garments import garment
from teleop_aog.study import stats
from teleop_aog.study.errors import StudyError
from teleop_aog.study.experiment import (
    load_results,
    parse_seeds,
    perturbations,
    replication_seed,
    score,
    sequence_correctness,
    utility,
    virtual_stats,
)
from teleop_aog.study.report import (
    _ablation_section,
    claim_verdicts,
    correlation_points,
    default_scenes,
    same_as_default,
    scene_rows,
    scene_scores,
    trials_of,
    write_report,
)
from teleop_aog.study.results import (
    ModelSummary,
    Perturbation,
    StudyConfig,
    StudyResults,
    StudyTiming,
    TrialOutcome,
    TrialResult,
    UtilityConfig,
    VirtualStats,
)

ALPHA = {"A": 0.2, "B": 0.6, "C": 0.95, "D": 0.2, "E": 0.6, "F": 0.95}
BETA = {"A": 0.2, "B": 0.2, "C": 0.2, "D": 0.9, "E": 0.9, "F": 0.9}
TRAJECTORY = {"A": "none", "B": "none", "C": "none", "D": "predefined", "E": "estimated", "F": "full"}
TSHIRT = ["left_sleeve", "right_sleeve", "left_hem+right_hem"]
PERTURBATION = Perturbation(0.01, -0.02, 0.03, 1.02)


def _outcome(u: float, status: str = "ok") -> TrialOutcome:
    if status != "ok":
        return TrialOutcome(status, error="RobotError: cloth simulation blew up", planned=tuple(TSHIRT), p_aog=0.7,
                            p_task=0.42, nearest=tuple(TSHIRT), utility=u, sim_s=30.0)
    return TrialOutcome(status, size_reduction=0.5, fold_error_m=0.03, planned=tuple(TSHIRT), executed=tuple(TSHIRT),
                        p_aog=0.7, p_task=0.42, valid=True, nearest=tuple(TSHIRT), edit_distance=0,
                        shrinks_every_step=True, areas=(0.25, 0.2, 0.16, 0.12), utility=u, sim_s=30.0)


def _trial(scene, r, i, u, condition="learned", kind="scene", g="t-shirt", status="ok", goal=None) -> TrialResult:
    outcome = dataclasses.replace(_outcome(u, status), goal_error_m=goal)
    return TrialResult(kind, condition, scene, r, i, g, PERTURBATION, 123 if kind == "scene" else None, outcome,
                       wall_s=12.0, image=None)


def _model(r: int, s: str, ketf: float) -> ModelSummary:
    return ModelSummary(replication=r, scene=s, alpha=ALPHA[s], beta=BETA[s],
                        physics={0.2: "low", 0.6: "median", 0.95: "high"}[ALPHA[s]],
                        interaction="low" if BETA[s] < 0.5 else "high",
                        features={"procedure": True, "grasp_point": s != "A", "trajectory": TRAJECTORY[s]}, demos=30,
                        actions=tuple(sorted(TSHIRT)), parse=tuple(TSHIRT), parse_probability=0.7, ketf=ketf,
                        ketf_per_action={a: ketf / 3 for a in TSHIRT}, ketf_model=2 * ketf,
                        virtual=VirtualStats(actions=90, landing_error_m=0.02, drag_m=0.004, lift=1.1, blow_ups=0),
                        figures=(f"figures/knowledge/{s}_aog.png", f"figures/knowledge/{s}_grasp_points.png") if r == 0 else (),
                        p_valid=0.9)


MEAN = {"A": 2.0, "B": 2.1, "C": 2.0, "D": 4.0, "E": 5.0, "F": 6.5}


def results_table(replications=6, trials=2, ablation=1, seed=0, out=Path("study")) -> StudyResults:
    """A study's results as the study writes them: replications x trials x scenes, the default
    once per trial (scene ``-``, 1 below A; scene A itself on those trials only at r0#0), scene
    F's parts alone, the oracle and the positive control, with utilities drawn around
    :data:`MEAN` and KETFs falling with it."""
    rng = np.random.default_rng(seed)
    rows = []
    for r in range(replications):
        for i in range(trials):
            for s in "ABCDEF":
                if s == "A" and i < ablation and (r, i) != (0, 0):
                    continue  # A executes as the default: the study runs it as itself on r0#0 only
                rows.append(_trial(s, r, i, float(max(0.0, rng.normal(MEAN[s], 0.8)))))
            if i < ablation:
                rows.append(_trial("-", r, i, float(max(0.0, rng.normal(MEAN["A"] - 1, 0.8))), "default"))
            for part in ("grasp", "landing", "path", "height"):
                rows.append(_trial("F", r, i, float(max(0.0, rng.normal(MEAN["A"] + (part == "landing"), 0.8))), part))
            rows.append(_trial("oracle", r, i, 7.0, "scripted", kind="oracle"))
            rows.append(_trial("F", r, i, 4.0, "learned", kind="control", goal=float(0.03 + rng.normal(0, 0.005))))
            rows.append(_trial("F", r, i, 4.0, "default", kind="control", goal=float(0.30 + rng.normal(0, 0.005))))
    failed = dataclasses.replace(rows[0].outcome, status="failed", utility=0.0, error="RobotError: unreachable")
    rows[0] = dataclasses.replace(rows[0], outcome=failed)
    gen = [_trial("F", 0, 0, 3.0, kind="generalization", g=g) for g in ("t-shirt", "trousers", "shorts", "dress")]
    gen.append(_trial("F", 0, 0, 0.0, kind="generalization", g="towel", status="failed"))
    models = tuple(_model(r, s, float(20.0 - 2 * MEAN[s] + rng.normal(0, 0.5))) for r in range(replications) for s in "ABCDEF")
    config = StudyConfig(out=out, demos=30, trials=trials, replications=replications, seed=seed, workers=2, ablation_trials=ablation)
    return StudyResults(config=config, size_perturbed=True, models=models, trials=tuple(rows), generalization=tuple(gen),
                        timing=StudyTiming(synth_s=600.0, learn_s=60.0, trials_s=1800.0, trial_wall_s_mean=40.0,
                                           report_s=5.0, total_s=2465.0, load=(1.5, 2.0)))


def test_report_has_every_table_and_figure(tmp_path):
    results = results_table()
    path = write_report(results, tmp_path)
    text = path.read_text()
    for heading in ("## Scenes, their virtual worlds and the knowledge learned (Table I, Fig. 5)",
                    "## Transfer: utility per scene (Fig. 7b)", "## Statistics (Section V-D-2) on the replications",
                    "## The paper's claims, checked", "## Ablation: what was learned and what was assumed",
                    "## KETF against the outcome (Eq. 10)", "## Utility landscape (Fig. 8)",
                    "## Generalization to unseen garments (Fig. 9, 10)", "## Every replication", "## Failed trials",
                    "### The numbers behind them", "- **Effect against spread.**", "- **Learned − default alone**",
                    "## Power: each claim's minimum detectable effect", "## Mechanism: each learned part's contribution",
                    "## Positive control: a fold whose landing is not the mirror", "**Detected**", "| oracle |",
                    "| default |", "## Blow-ups re-run"):
        assert heading in text, heading
    for paper in stats.PAPER.values():  # the paper's numbers quoted beside ours
        assert paper in text
    for fig in ("utility_landscape.png", "scene_scores.png", "ablation.png", "ketf_vs_utility.png", "fold_sequence.png"):
        assert f"figures/{fig}" in text and (tmp_path / "figures" / fig).stat().st_size > 1000
    assert "contact_sheet" not in text  # no trial left a picture: no sheet is claimed
    assert "figures/knowledge/F_aog.png" in text
    for g in ("trousers", "shorts", "dress", "towel"):
        assert f"| {g} |" in text
    assert "scene A r0 #0 (learned) on t-shirt: failed: RobotError: unreachable" in text  # failures reported, not hidden
    saved = json.loads((tmp_path / "stats.json").read_text())
    assert [(s["test"], tuple(s["groups"])) for s in saved["tests"]] == [(t, g) for t, g, _ in stats.PLAN]
    assert saved["ketf_vs_utility"]["n"] == 36


def test_statistics_run_on_the_replication_means(tmp_path):
    results = results_table()
    scores = scene_scores(results)
    assert set(scores) == set("ABCDEF") and all(len(v) == 6 for v in scores.values())  # one score per replication
    a0 = [t.outcome.utility for t in results.trials if t.scene == "A" and t.replication == 0 and t.condition == "learned"]
    assert len(a0) == 2 and a0[0] == 0.0 and scores["A"][0] == pytest.approx(np.mean(a0))
    paired = scene_scores(results, "learned", trials=1)  # the trials the default ran too
    default = scene_scores(results, "default")
    assert paired["A"][0] == 0.0 and default["A"] != paired["A"]
    assert default["A"] == default["F"]  # the default is one execution for every scene
    write_report(results, tmp_path)
    saved = {tuple(s["groups"]): s for s in json.loads((tmp_path / "stats.json").read_text())["tests"]}
    ref = stats.wilcoxon_signed_rank(scores["A"], scores["D"], ("A", "D"))
    assert saved[("A", "D")]["text"] == ref.text() and saved[("A", "D")]["n"] == 6
    assert saved[("A", "D")]["effect"]["estimate"] == pytest.approx(np.mean(np.subtract(scores["D"], scores["A"])), abs=1e-6)
    assert ref.text() in (tmp_path / "report.md").read_text()


def test_scene_rows_carry_the_ablation_and_the_virtual_record():
    results = results_table()
    rows = {r.scene: r for r in scene_rows(results)}
    f = rows["F"]
    assert len(f.scores) == len(f.fallback) == len(f.paired) == 6 and f.n == 12
    assert f.ketf == [m.ketf for m in results.models if m.scene == "F"]
    assert f.landing_error_m == pytest.approx(0.02) and f.blow_ups == 0
    assert rows["A"].ok == 11  # the one failed trial is counted, not dropped
    x, y = correlation_points(results)
    assert len(x) == len(y) == 36


def test_claims_are_judged_from_the_tests():
    results = results_table()
    kx, ky = correlation_points(results)
    verdicts = {c.split(":")[0]: v for c, v, _ in claim_verdicts(stats.paper_tests(scene_scores(results)), stats.spearman(kx, ky))}
    # the table was drawn with D, E, F well above A, B, C and KETF falling as utility rises
    assert verdicts["Interaction fidelity helps at α₁"] == "supported"
    assert verdicts["Eq. 10"] == "supported"
    # with 2 replications no Wilcoxon test can reach p < .05: the claims are untestable, not refuted
    small = results_table(replications=2)
    kx, ky = correlation_points(small)
    verdicts = [v for _, v, _ in claim_verdicts(stats.paper_tests(scene_scores(small)), stats.spearman(kx, ky))]
    assert verdicts[:5] == ["untestable at this N"] * 5
    # the same scores reversed: higher interaction worse
    flipped = {s: list(-np.asarray(v)) for s, v in scene_scores(results).items()}
    verdict = claim_verdicts(stats.paper_tests(flipped), None)[0]
    assert verdict[1] == "contradicted" and claim_verdicts([], None)[0][1] == "untested"


@pytest.mark.slow  # 14 s: a variant of the report test above
def test_report_says_when_size_was_not_perturbed(tmp_path):
    results = dataclasses.replace(results_table(replications=3), size_perturbed=False)
    text = write_report(results, tmp_path).read_text()
    assert "not resized" in text


def test_seeds_of_replications_and_trials():
    assert replication_seed(0, 0) != replication_seed(0, 1) and replication_seed(0, 1) == replication_seed(0, 1)
    assert all(0 <= replication_seed(s, r) < 2**31 for s in range(3) for r in range(4))
    a, b = perturbations(3, 1, 14), perturbations(3, 1, 14)
    assert a == b and perturbations(3, 2, 14) != a and perturbations(4, 1, 14) != a
    assert all(abs(p.dx_m) <= 0.03 and abs(p.dy_m) <= 0.03 and abs(np.degrees(p.yaw_rad)) <= 5 and abs(p.scale - 1) <= 0.05 for p in a)
    assert perturbations(3, 1, 5) == a[:5]  # trial i is the same whatever the number of trials
    assert parse_seeds(3, 1, 5) == parse_seeds(3, 1, 14)[:5] and parse_seeds(3, 1, 5) != parse_seeds(3, 0, 5)


def test_virtual_stats_of_demonstrations():
    from types import SimpleNamespace

    def act(landed, target, drag, lift, blew_up=None):
        return SimpleNamespace(landed=landed, target=target, drag=drag, lift=lift, blew_up=blew_up)

    demos = [SimpleNamespace(actions=[act((np.array([0.0, 0.0]),), (np.array([0.03, 0.04]),), 0.01, 1.2),
                                      act((), (np.array([0.0, 0.0]),), 0.0, 1.0, "blew up")]),
             SimpleNamespace(actions=[act((np.array([0.1, 0.0]), np.array([0.0, 0.0])), (np.array([0.1, 0.0]),) * 2, 0.03, 0.8)])]
    v = virtual_stats(demos)
    assert v.actions == 3 and v.blow_ups == 1
    assert v.landing_error_m == pytest.approx((0.05 + 0.0 + 0.1) / 3)  # per grasped point; the lost fold has none
    assert v.drag_m == pytest.approx(0.02) and v.lift == pytest.approx(1.0)


def test_edit_distance_and_sequence_correctness():
    # nltk's Levenshtein distance over label sequences: whole labels are the symbols, lists and
    # tuples alike, and a swap costs 2 (no transpositions)
    assert nltk.edit_distance([], ("a", "b")) == 2
    assert nltk.edit_distance(["a", "b", "c"], ("a", "c")) == 1
    assert nltk.edit_distance(["a", "b"], ["b", "a"]) == 2
    assert nltk.edit_distance(["left_sleeve"], ["left_hem"]) == 1
    valid = sequence_probabilities(packaged_task(garment("t-shirt")))
    good = sequence_correctness(TSHIRT, valid)
    assert good.valid and good.edit_distance == 0 and good.p_task == pytest.approx(0.7 * 0.6) and good.nearest == tuple(TSHIRT)
    bad = sequence_correctness(["left_sleeve", "left_hem+right_hem"], valid)
    assert not bad.valid and bad.p_task == 0.0 and bad.edit_distance == 1
    reverse = sequence_correctness(TSHIRT[::-1], valid)  # two substitutions from two sequences: the more probable
    assert reverse.edit_distance == 2 and reverse.nearest == tuple(TSHIRT) and reverse.p_task == 0.0


def test_utility():
    cfg = UtilityConfig(fold_error_per_m=5.0, top=10.0)
    assert utility(0.6, 0.02, 0, 3, True, cfg) == pytest.approx(10 * (0.6 - 0.1))
    assert utility(0.6, 0.02, 1, 3, True, cfg) == pytest.approx(10 * (2 / 3) * 0.5)
    assert utility(0.6, 0.5, 0, 3, True, cfg) == 0.0  # never negative
    assert utility(0.6, 0.02, 0, 3, False, cfg) == 0.0  # a failed trial
    assert utility(1.7, None, 0, 3, True, cfg) == 10.0  # R clipped to 1


def _replay_report(areas=(0.2, 0.16, 0.12)):
    from teleop_aog.replay.execute import ActionOutcome, ReplayReport

    actions, before = [], 0.25
    for label, after in zip(TSHIRT, areas):
        actions.append(ActionOutcome(label, label, True, None, duration_s=5.0, area_before=before, area_after=after,
                                     size_reduction=1 - after / before, fold_error_m=0.02, theta={"left": 1.0}))
        before = after
    return ReplayReport(scene="F", garment="t-shirt", labels=list(TSHIRT), sequence_probability=0.7, actions=actions,
                        area_initial=0.25, area_final=areas[-1], sim_seconds=20.0, wall_seconds=3.0)


def test_score_of_a_replay_report():
    report = _replay_report()
    valid = sequence_probabilities(packaged_task(garment("t-shirt")))
    row = score(report, valid)
    assert row.status == "ok" and row.executed == tuple(TSHIRT) and row.areas == (0.25, 0.2, 0.16, 0.12)
    assert row.size_reduction == pytest.approx(0.52) and row.fold_error_m == pytest.approx(0.02)
    assert row.utility == pytest.approx(10 * (0.52 - 0.1))
    assert row.planned == tuple(TSHIRT) and row.p_aog == 0.7 and row.shrinks_every_step and row.sim_s == 20.0
    # the rows are kept as results.json keeps them
    assert row.actions == tuple(a.to_json() for a in report.actions) and json.dumps(row.to_json())
    report.actions[1].skipped = "IK: unreachable"
    row = score(report, valid)
    assert row.executed == (TSHIRT[0], TSHIRT[2]) and row.edit_distance == 1 and not row.valid
    for a in report.actions:
        a.ik_ok = False
    row = score(report, valid)  # nothing executed: a failed trial
    assert row.status == "failed" and row.utility == 0.0 and row.areas == (0.25,)


def test_score_keeps_the_figures_of_the_reports_json_form():
    """The outcome of a report is what the report's JSON form (rounded) says: the same R, fold
    error, areas, probability and time as results.json keeps them."""
    report = _replay_report(areas=(0.2000004, 0.1612345678, 0.1234567891))
    report.sequence_probability, report.sim_seconds = 0.123456789, 20.00049
    row = score(report, sequence_probabilities(packaged_task(garment("t-shirt"))))
    doc = report.to_json()
    assert (row.size_reduction, row.fold_error_m, row.p_aog, row.sim_s) == (
        doc["size_reduction"], doc["fold_error_m"], doc["sequence_probability"], doc["sim_seconds"])
    assert row.areas == (doc["area_initial"], *(a["area_after"] for a in doc["actions"]))


def test_physical_description_feeds_ketf():
    from teleop_aog.learner.ketf import physical_from_dict

    d = physical_description(garment("trousers"))
    json.dumps(d)  # plain data
    phys = physical_from_dict(d)
    assert phys.name == "trousers" and phys.outline is not None and len(phys.outline) == len(garment("trousers").outline)


def test_results_json_keeps_its_form(tmp_path):
    # results.json: one flat object per trial ("R" for the size reduction), the options and
    # size_perturbed under "config", one summary per replication and scene under "models"
    results = results_table(replications=2, out=tmp_path)
    doc = json.loads(json.dumps(results.to_json()))
    assert list(doc) == ["format", "version", "config", "models", "trials", "generalization", "timing"]
    assert doc["format"] == "teleop-aog.study" and doc["version"] == 3
    assert doc["trials"][1] == {
        "kind": "scene", "condition": "learned", "scene": "B", "replication": 0, "trial": 0, "garment": "t-shirt",
        "perturbation": PERTURBATION.to_json(), "parse_seed": 123,
        "status": "ok", "error": None, "R": 0.5, "fold_error_m": 0.03, "planned": TSHIRT, "executed": TSHIRT, "p_aog": 0.7,
        "p_task": 0.42, "valid": True, "nearest": TSHIRT, "edit_distance": 0, "shrinks_every_step": True,
        "areas": [0.25, 0.2, 0.16, 0.12], "utility": results.trials[1].outcome.utility, "actions": [], "sim_s": 30.0,
        "goal_error_m": None, "wall_s": 12.0, "image": None, "attempts": 1, "blow_ups": 0, "blank": []}
    assert doc["generalization"][-1]["edit_distance"] is None and doc["generalization"][-1]["areas"] == []
    assert doc["config"] == {"demos": 30, "trials": 2, "replications": 2, "seed": 0, "scenes": list("ABCDEF"), "from": None,
                             "workers": 2, "generalize_scene": "F", "garments": ["trousers", "shorts", "dress", "towel"],
                             "ablation_trials": 1, "mechanism": True, "oracle": True, "control": True, "control_demos": 5,
                             "perturbation": {"xy_m": 0.03, "yaw_deg": 5.0, "scale": 0.05},
                             "utility": {"fold_error_per_m": 5.0, "top": 10.0},
                             "sim": {"nodes": 120, "hz": 120.0, "home_after": False}, "quick": False, "size_perturbed": True}
    assert list(doc["models"][0]) == ["p_valid", "replication", "scene", "alpha", "beta", "physics", "interaction", "features", "demos",
                                      "actions", "parse", "parse_probability", "ketf", "ketf_per_action", "ketf_model",
                                      "virtual", "figures"]
    assert doc["timing"] == {"synth_s": 600.0, "learn_s": 60.0, "trials_s": 1800.0, "trial_wall_s_mean": 40.0,
                             "report_s": 5.0, "total_s": 2465.0, "load": [1.5, 2.0]}
    (tmp_path / "results.json").write_text(json.dumps(doc))
    loaded = load_results(tmp_path / "results.json")
    assert loaded.to_json() == doc  # the round trip through the file changes nothing
    assert loaded.config == results.config and loaded.models == results.models and loaded.timing == results.timing
    assert [t.outcome for t in loaded.trials] == [t.outcome for t in results.trials]


def test_results_of_the_first_version_are_refused(tmp_path):
    doc = results_table(replications=2).to_json()
    for old in (1, 2):  # one replication; scenes demonstrated apart with sampled parse graphs
        doc["version"] = old
        (tmp_path / "results.json").write_text(json.dumps(doc))
        with pytest.raises(StudyError, match=f"study results version {old}, this teleop reads version 3"):
            load_results(tmp_path / "results.json")


def test_incomplete_results_are_a_replay_error(tmp_path):
    doc = results_table(replications=2).to_json()
    del doc["trials"][2]["utility"]
    (tmp_path / "results.json").write_text(json.dumps(doc))
    with pytest.raises(StudyError, match="results.json: an incomplete study results file .*utility"):
        load_results(tmp_path / "results.json")


def test_a_scene_that_learns_nothing_takes_the_defaults_executions_and_is_checked_against_them():
    results = results_table(replications=3, trials=2, ablation=1)
    a = trials_of(results, "A")
    assert [(t.replication, t.trial, t.scene) for t in a] == [(0, 0, "A"), (0, 1, "A"), (1, 0, "-"), (1, 1, "A"),
                                                            (2, 0, "-"), (2, 1, "A")]
    assert default_scenes(results) == {"A"}  # B-F have learned parts: never aliased
    assert [t.scene for t in trials_of(results, "F")] == ["F"] * 6
    default00 = next(t for t in results.trials if t.scene == "-" and (t.replication, t.trial) == (0, 0))
    assert same_as_default(results) == {"A": (1, pytest.approx(default00.outcome.utility))}  # r0#0 of A failed: 0
    same = dataclasses.replace(results, trials=tuple(
        dataclasses.replace(t, outcome=default00.outcome) if t.scene == "A" and (t.replication, t.trial) == (0, 0) else t
        for t in results.trials))
    assert same_as_default(same) == {"A": (1, 0.0)}
    text_same, text_differs = (_ablation_section(r, scene_rows(r)) for r in (same, results))
    assert any("(identical, as they must be)" in line for line in text_same)
    assert any("not identical" in line for line in text_differs)


def test_a_replication_whose_trials_all_blew_up_leaves_only_the_tests_it_is_in(tmp_path):
    results = results_table(replications=6, trials=1, ablation=1)
    blown = dataclasses.replace(next(t.outcome for t in results.trials), status="blew_up", utility=0.0)
    results = dataclasses.replace(results, trials=tuple(
        dataclasses.replace(t, outcome=blown) if t.scene == "-" and t.replication == 4 else t for t in results.trials))
    scores = scene_scores(results)
    assert np.isnan(scores["A"][4]) and np.isfinite(scores["A"]).sum() == 5  # A's r4 was the default's execution
    assert np.isfinite(scores["B"]).all()
    tests = {row.result.groups: row.result for row in stats.paper_tests(scores)}
    assert tests[("A", "D")].n == 5 and tests[("A", "B", "C")].n == 5 and tests[("B", "E")].n == 6
    text = write_report(results, tmp_path).read_text()
    assert "## Mechanism: each learned part's contribution" in text and "## Ablation" in text  # the default's rest still pairs
    assert "| A | 0.2 | 0.2 |" in text and " - " in text.split("| A | 0.2 | 0.2 |")[1].split("\n")[0]  # r4 shown as -
