"""replay.study_report and the pure scoring of replay.study on results built here (no robot):
every table and figure is in the report, the statistics are the paper's plan, and the results
keep their JSON form (results.json) through a round trip."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import nltk
import numpy as np
import pytest

from teleop_aog.fixtures.grammar import packaged_task, sequence_probabilities
from teleop_aog.replay import stats
from teleop_aog.replay.errors import ReplayError
from teleop_aog.replay.plan import physical_description
from teleop_aog.replay.study import load_results, perturbations, score, sequence_correctness, utility
from teleop_aog.replay.study_report import utilities, write_report
from teleop_aog.replay.study_results import (
    Perturbation,
    SceneSummary,
    StudyConfig,
    StudyResults,
    StudyTiming,
    TrialOutcome,
    TrialResult,
    UtilityConfig,
)
from teleop_aog.robot.garments import garment

ALPHA = {"A": 0.2, "B": 0.6, "C": 0.95, "D": 0.2, "E": 0.6, "F": 0.95}
BETA = {"A": 0.2, "B": 0.2, "C": 0.2, "D": 0.9, "E": 0.9, "F": 0.9}
TSHIRT = ["left_sleeve", "right_sleeve", "left_hem+right_hem"]


PERTURBATION = Perturbation(0.01, -0.02, 0.03, 1.02)


def _trial(scene, i, u, kind="scene", g="t-shirt", status="ok") -> TrialResult:
    if status != "ok":
        outcome = TrialOutcome(status, error="RobotError: cloth simulation blew up", planned=tuple(TSHIRT), p_aog=0.7,
                               p_task=0.42, nearest=tuple(TSHIRT), utility=u, sim_s=30.0)
    else:
        outcome = TrialOutcome(status, size_reduction=0.5, fold_error_m=0.03, planned=tuple(TSHIRT), executed=tuple(TSHIRT),
                               p_aog=0.7, p_task=0.42, valid=True, nearest=tuple(TSHIRT), edit_distance=0,
                               shrinks_every_step=True, areas=(0.25, 0.2, 0.16, 0.12), utility=u, sim_s=30.0)
    return TrialResult(kind, scene, i, g, PERTURBATION, outcome, wall_s=12.0)


def _scene(s: str) -> SceneSummary:
    return SceneSummary(alpha=ALPHA[s], beta=BETA[s], physics={0.2: "low", 0.6: "median", 0.95: "high"}[ALPHA[s]],
                        interaction="low" if BETA[s] < 0.5 else "high",
                        features={"procedure": True, "grasp_point": s != "A", "trajectory": "none"}, demos=30,
                        actions=tuple(TSHIRT), parse=tuple(TSHIRT), parse_probability=0.7, ketf=10.0 - ord(s) + 65,
                        ketf_per_action={}, figures=(f"figures/knowledge/{s}_aog.png", f"figures/knowledge/{s}_grasp_points.png"))


def results_table(trials=14, seed=0, out=Path("study")) -> StudyResults:
    rng = np.random.default_rng(seed)
    mean = {"A": 2, "B": 2.1, "C": 2.0, "D": 4, "E": 5, "F": 6.5}
    rows = [_trial(s, i, float(max(0, rng.normal(mean[s], 0.8)))) for i in range(trials) for s in "ABCDEF"]
    failed = dataclasses.replace(rows[0].outcome, status="failed", utility=0.0, error="RobotError: unreachable")
    rows[0] = dataclasses.replace(rows[0], outcome=failed)
    gen = [_trial("F", 0, 3.0, "generalization", g) for g in ("t-shirt", "trousers", "shorts", "dress")]
    gen.append(_trial("F", 0, 0.0, "generalization", "towel", status="failed"))
    config = StudyConfig(out=out, demos=30, trials=trials, seed=0, workers=2)
    return StudyResults(config=config, size_perturbed=True, scenes={s: _scene(s) for s in "ABCDEF"}, trials=tuple(rows),
                        generalization=tuple(gen), timing=StudyTiming(prepare_s=60.0, trials_s=600.0, trial_wall_s_mean=12.0,
                                                                      total_s=660.0))


def test_report_has_every_table_and_figure(tmp_path):
    results = results_table()
    path = write_report(results, tmp_path)
    text = path.read_text()
    for heading in ("## Scenes and learned knowledge (Table I, Fig. 5)", "## Transfer: scores per scene (Fig. 7b)",
                    "## Statistics (Section V-D-2), ours beside the paper's", "### The paper's claims, checked",
                    "## Utility landscape (Fig. 8)", "## Generalization to unseen garments (Fig. 9, 10)",
                    "## Every trial", "## Failed trials"):
        assert heading in text
    for paper in stats.PAPER.values():  # the paper's numbers quoted beside ours
        assert paper in text
    for fig in ("utility_landscape.png", "scene_scores.png", "fold_sequence.png"):
        assert f"figures/{fig}" in text and (tmp_path / "figures" / fig).stat().st_size > 1000
    assert "figures/knowledge/F_aog.png" in text
    for g in ("trousers", "shorts", "dress", "towel"):
        assert f"| {g} |" in text
    assert "A #0 on t-shirt: failed: RobotError: unreachable" in text  # failures reported, not hidden
    saved = json.loads((tmp_path / "stats.json").read_text())
    assert [(s["test"], tuple(s["groups"])) for s in saved] == [(t, g) for t, g, _ in stats.PLAN]


def test_report_statistics_are_those_of_the_table(tmp_path):
    results = results_table()
    util = utilities(results)
    assert len(util["A"]) == 14 and util["A"][0] == 0.0  # trial order kept: trials pair up
    write_report(results, tmp_path)
    saved = {tuple(s["groups"]): s for s in json.loads((tmp_path / "stats.json").read_text())}
    ref = stats.wilcoxon_signed_rank(util["A"], util["D"])
    assert saved[("A", "D")]["text"] == ref.text()
    assert saved[("A", "D")]["text"] in (tmp_path / "report.md").read_text()


def test_report_says_when_size_was_not_perturbed(tmp_path):
    results = dataclasses.replace(results_table(trials=3), size_perturbed=False)
    text = write_report(results, tmp_path).read_text()
    assert "not resized" in text


def test_perturbations_are_seeded_and_bounded():
    a, b = perturbations(3, 14), perturbations(3, 14)
    assert a == b and perturbations(4, 14) != a
    assert all(abs(p.dx_m) <= 0.03 and abs(p.dy_m) <= 0.03 and abs(np.degrees(p.yaw_rad)) <= 5 and abs(p.scale - 1) <= 0.05 for p in a)
    assert perturbations(3, 5) == a[:5]  # trial i is the same whatever the number of trials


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


def test_score_of_a_replay_report():
    report = {"sequence": TSHIRT, "sequence_probability": 0.7, "area_initial": 0.25, "area_final": 0.12,
              "size_reduction": 0.52, "fold_error_m": 0.02, "shrinks_every_step": True, "sim_seconds": 20.0,
              "actions": [{"label": l, "target": l, "ik_ok": True, "skipped": None, "area_after": a}
                          for l, a in zip(TSHIRT, (0.2, 0.16, 0.12))]}
    valid = sequence_probabilities(packaged_task(garment("t-shirt")))
    row = score(report, valid)
    assert row.status == "ok" and row.executed == tuple(TSHIRT) and row.areas == (0.25, 0.2, 0.16, 0.12)
    assert row.utility == pytest.approx(10 * (0.52 - 0.1))
    report["actions"][1]["skipped"] = "IK: unreachable"
    row = score(report, valid)
    assert row.executed == (TSHIRT[0], TSHIRT[2]) and row.edit_distance == 1 and not row.valid
    report["actions"] = [dict(a, ik_ok=False) for a in report["actions"]]
    row = score(report, valid)  # nothing executed: a failed trial
    assert row.status == "failed" and row.utility == 0.0 and row.areas == (0.25,)


def test_physical_description_feeds_ketf():
    from teleop_aog.learner.ketf import physical_from_dict

    d = physical_description(garment("trousers"))
    json.dumps(d)  # plain data
    assert physical_from_dict(d).name == "trousers"


def test_results_json_keeps_its_form(tmp_path):
    # results.json as the study has always written it: one flat object per trial ("R" for the
    # size reduction), the options and size_perturbed under "config"
    results = results_table(trials=3, out=tmp_path)
    doc = json.loads(json.dumps(results.to_json()))
    assert list(doc) == ["format", "version", "config", "scenes", "trials", "generalization", "timing"]
    assert doc["format"] == "teleop-aog.study" and doc["version"] == 1
    assert doc["trials"][1] == {
        "kind": "scene", "scene": "B", "trial": 0, "garment": "t-shirt", "perturbation": PERTURBATION.to_json(),
        "status": "ok", "error": None, "R": 0.5, "fold_error_m": 0.03, "planned": TSHIRT, "executed": TSHIRT, "p_aog": 0.7,
        "p_task": 0.42, "valid": True, "nearest": TSHIRT, "edit_distance": 0, "shrinks_every_step": True,
        "areas": [0.25, 0.2, 0.16, 0.12], "utility": results.trials[1].outcome.utility, "actions": [], "sim_s": 30.0,
        "wall_s": 12.0}
    assert doc["generalization"][-1]["edit_distance"] is None and doc["generalization"][-1]["areas"] == []
    assert doc["config"] == {"demos": 30, "trials": 3, "seed": 0, "scenes": list("ABCDEF"), "from": None, "workers": 2,
                             "generalize_scene": "F", "garments": ["trousers", "shorts", "dress", "towel"],
                             "perturbation": {"xy_m": 0.03, "yaw_deg": 5.0, "scale": 0.05},
                             "utility": {"fold_error_per_m": 5.0, "top": 10.0},
                             "sim": {"nodes": 120, "hz": 120.0, "home_after": False}, "size_perturbed": True}
    assert list(doc["scenes"]["A"]) == ["alpha", "beta", "physics", "interaction", "features", "demos", "actions", "parse",
                                        "parse_probability", "ketf", "ketf_per_action", "figures"]
    assert doc["timing"] == {"prepare_s": 60.0, "trials_s": 600.0, "trial_wall_s_mean": 12.0, "total_s": 660.0}
    (tmp_path / "results.json").write_text(json.dumps(doc))
    loaded = load_results(tmp_path / "results.json")
    assert loaded.to_json() == doc  # the round trip through the file changes nothing
    assert loaded.config == results.config and loaded.scenes == results.scenes and loaded.timing == results.timing
    assert [t.outcome for t in loaded.trials] == [t.outcome for t in results.trials]


def test_results_older_than_the_sim_settings_load(tmp_path):
    doc = results_table(trials=3).to_json()
    del doc["config"]["sim"]  # the first results files: the robot's own cloth, the arms sent home
    (tmp_path / "results.json").write_text(json.dumps(doc))
    loaded = load_results(tmp_path / "results.json")
    assert (loaded.config.sim.nodes, loaded.config.sim.hz, loaded.config.sim.home_after) == (None, None, True)
    assert loaded.config.out == tmp_path
    assert "## Statistics (Section V-D-2)" in write_report(loaded, tmp_path).read_text()


def test_incomplete_results_are_a_replay_error(tmp_path):
    doc = results_table(trials=3).to_json()
    del doc["trials"][2]["utility"]
    (tmp_path / "results.json").write_text(json.dumps(doc))
    with pytest.raises(ReplayError, match="results.json: an incomplete study results file .*utility"):
        load_results(tmp_path / "results.json")
