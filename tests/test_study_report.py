"""replay.study_report and the pure scoring of replay.study on a results table built here (no
robot): every table and figure is in the report, the statistics are the paper's plan."""

from __future__ import annotations

import json

import numpy as np
import pytest

from teleop_aog.fixtures.grammar import packaged_task, sequence_probabilities
from teleop_aog.replay import stats
from teleop_aog.replay.plan import physical_description
from teleop_aog.replay.study import (
    Perturbation,
    UtilityConfig,
    edit_distance,
    perturbations,
    score,
    sequence_correctness,
    utility,
)
from teleop_aog.replay.study_report import utilities, write_report
from teleop_aog.robot.garments import garment

ALPHA = {"A": 0.2, "B": 0.6, "C": 0.95, "D": 0.2, "E": 0.6, "F": 0.95}
BETA = {"A": 0.2, "B": 0.2, "C": 0.2, "D": 0.9, "E": 0.9, "F": 0.9}
TSHIRT = ["left_sleeve", "right_sleeve", "left_hem+right_hem"]


def _trial(scene, i, u, kind="scene", g="t-shirt", status="ok"):
    ok = status == "ok"
    return {"kind": kind, "scene": scene, "trial": i, "garment": g, "perturbation": Perturbation(0.01, -0.02, 0.03, 1.02).to_json(),
            "status": status, "error": None if ok else "RobotError: cloth simulation blew up", "R": 0.5 if ok else None,
            "fold_error_m": 0.03 if ok else None, "planned": TSHIRT, "executed": TSHIRT if ok else [], "p_aog": 0.7,
            "p_task": 0.42, "valid": ok, "nearest": TSHIRT, "edit_distance": 0 if ok else None,
            "shrinks_every_step": ok or None, "areas": [0.25, 0.2, 0.16, 0.12] if ok else [], "utility": u,
            "actions": [], "sim_s": 30.0, "wall_s": 12.0}


def results_table(trials=14, seed=0) -> dict:
    rng = np.random.default_rng(seed)
    mean = {"A": 2, "B": 2.1, "C": 2.0, "D": 4, "E": 5, "F": 6.5}
    rows = [_trial(s, i, float(max(0, rng.normal(mean[s], 0.8)))) for i in range(trials) for s in "ABCDEF"]
    rows[0]["status"], rows[0]["utility"], rows[0]["error"] = "failed", 0.0, "RobotError: unreachable"
    gen = [_trial("F", 0, 3.0, "generalization", g) for g in ("t-shirt", "trousers", "shorts", "dress")]
    gen.append(_trial("F", 0, 0.0, "generalization", "towel", status="failed"))
    scenes = {s: {"alpha": ALPHA[s], "beta": BETA[s], "physics": {0.2: "low", 0.6: "median", 0.95: "high"}[ALPHA[s]],
                  "interaction": "low" if BETA[s] < 0.5 else "high",
                  "features": {"procedure": True, "grasp_point": s != "A", "trajectory": "none"}, "demos": 30,
                  "actions": TSHIRT, "parse": TSHIRT, "parse_probability": 0.7, "ketf": 10.0 - ord(s) + 65,
                  "ketf_per_action": {}, "figures": [f"figures/knowledge/{s}_aog.png", f"figures/knowledge/{s}_grasp_points.png"]}
              for s in "ABCDEF"}
    return {"format": "teleop-aog.study", "version": 1,
            "config": {"demos": 30, "trials": trials, "seed": 0, "scenes": list("ABCDEF"), "from": None, "workers": 2,
                       "generalize_scene": "F", "garments": ["trousers", "shorts", "dress", "towel"],
                       "perturbation": {"xy_m": 0.03, "yaw_deg": 5.0, "scale": 0.05},
                       "utility": {"fold_error_per_m": 5.0, "top": 10.0}, "size_perturbed": True},
            "scenes": scenes, "trials": rows, "generalization": gen,
            "timing": {"prepare_s": 60.0, "trials_s": 600.0, "trial_wall_s_mean": 12.0, "total_s": 660.0}}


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
    results = results_table(trials=3)
    results["config"]["size_perturbed"] = False
    text = write_report(results, tmp_path).read_text()
    assert "not resized" in text


def test_perturbations_are_seeded_and_bounded():
    a, b = perturbations(3, 14), perturbations(3, 14)
    assert a == b and perturbations(4, 14) != a
    assert all(abs(p.dx_m) <= 0.03 and abs(p.dy_m) <= 0.03 and abs(np.degrees(p.yaw_rad)) <= 5 and abs(p.scale - 1) <= 0.05 for p in a)
    assert perturbations(3, 5) == a[:5]  # trial i is the same whatever the number of trials


def test_edit_distance_and_sequence_correctness():
    assert edit_distance([], ["a", "b"]) == 2
    assert edit_distance(["a", "b", "c"], ["a", "c"]) == 1
    assert edit_distance(["a", "b"], ["b", "a"]) == 2
    valid = sequence_probabilities(packaged_task(garment("t-shirt")))
    good = sequence_correctness(TSHIRT, valid)
    assert good["valid"] and good["edit_distance"] == 0 and good["p_task"] == pytest.approx(0.7 * 0.6)
    bad = sequence_correctness(["left_sleeve", "left_hem+right_hem"], valid)
    assert not bad["valid"] and bad["p_task"] == 0.0 and bad["edit_distance"] == 1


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
    assert row["status"] == "ok" and row["executed"] == TSHIRT and row["areas"] == [0.25, 0.2, 0.16, 0.12]
    assert row["utility"] == pytest.approx(10 * (0.52 - 0.1))
    report["actions"][1]["skipped"] = "IK: unreachable"
    row = score(report, valid)
    assert row["executed"] == [TSHIRT[0], TSHIRT[2]] and row["edit_distance"] == 1 and not row["valid"]


def test_physical_description_feeds_ketf():
    from teleop_aog.learner.ketf import physical_from_dict

    d = physical_description(garment("trousers"))
    json.dumps(d)  # plain data
    assert physical_from_dict(d).name == "trousers"
