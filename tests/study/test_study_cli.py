"""``teleop study`` as a real subprocess: a small replicated study end to end (slow: real
virtual cloth and pybullet trials), the report rebuilt from a results table, the options
``--quick`` sets, and the bad-input cases (exit 2, one line)."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import pytest
from test_study_report import results_table


@pytest.mark.slow
def test_small_study_end_to_end(tmp_path, teleop):
    out = tmp_path / "study"
    done = teleop("study", "--scenes", "A,F", "--replications", "2", "--demos", "3", "--trials", "1", "--ablation-trials", "1",
                  "--no-mechanism", "--no-control", "--garments", "towel", "--seed", "1", "--out", out,
                  timeout=1500)  # 10 robot executions: 8 min at load 4, past 10 at load 8
    assert done.returncode == 0, done.stderr[-2000:]
    assert "wilcoxon A-D" not in done.stdout  # scenes B-E absent: only what can be tested
    results = json.loads((out / "results.json").read_text())
    assert [(r["replication"], r["kind"], r["condition"], r["scene"]) for r in results["trials"]] == [
        (rep, kind, c, s) for rep in (0, 1) for kind, c, s in (("scene", "learned", "A"), ("scene", "learned", "F"),
                                                               ("scene", "default", "-"), ("oracle", "scripted", "oracle"))]
    assert [r["garment"] for r in results["generalization"]] == ["t-shirt", "towel"]
    first, second = results["trials"][0], results["trials"][4]
    assert first["perturbation"] == results["trials"][1]["perturbation"]  # paired: same trial, same garment pose
    assert first["planned"] == results["trials"][1]["planned"] == results["trials"][3]["planned"]  # one parse graph
    assert first["perturbation"] != second["perturbation"]  # replications draw their own
    a, default = results["trials"][0], results["trials"][2]
    if a["status"] == default["status"] == "ok" and not (a["blow_ups"] or default["blow_ups"]):
        assert a["utility"] == default["utility"]  # A learns no part: its execution is the default's
    for row in results["trials"] + results["generalization"]:
        assert row["status"] in ("ok", "failed", "error", "blew_up")
        if row["status"] == "ok":
            assert 0.0 <= row["utility"] <= 10.0 and row["executed"] and len(row["areas"]) == len(row["executed"]) + 1
            assert row["image"] and (out / row["image"]).stat().st_size > 500  # the final cloth, rendered
    assert any(r["status"] == "ok" for r in results["trials"])  # the robot folded at least once
    assert all(m["ketf"] > 0 for m in results["models"])  # KETF against the physical t-shirt
    virtual_f = [m["virtual"] for m in results["models"] if m["scene"] == "F"]
    assert all(v["actions"] >= 3 * 3 and v["landing_error_m"] is not None for v in virtual_f)  # the cloth was simulated
    report = (out / "report.md").read_text()
    assert "## Generalization to unseen garments" in report and "| towel |" in report
    assert "## The paper's claims, checked" in report and "## Ablation" in report
    assert (out / "figures" / "contact_sheet_learned.png").stat().st_size > 5000
    assert (out / "figures" / "utility_landscape.png").exists() and (out / "stats.json").exists()
    assert sorted(p.name for p in (out / "models" / "rep1").iterdir()) == ["model_A.json", "model_F.json"]
    assert len(list((out / "demos" / "rep0").glob("*.mcap"))) == 6  # 3 full demonstrations at the low and high levels
    assert "study: 10/10" in done.stderr  # the progress line reached the end


def _config(*argv):
    from teleop_aog.verbs import study as verb

    parser = argparse.ArgumentParser()
    verb.add_arguments(parser)
    return verb.config_from_args(parser.parse_args([*argv, "--out", "o"]))


def test_quick_sets_the_small_sizes():
    default, quick = _config(), _config("--quick")
    assert (default.replications, default.demos, default.trials, default.ablation_trials) == (10, 30, 1, 1)
    assert default.mechanism and default.oracle and default.control and default.control_demos == 5
    assert default.garments == ("trousers", "shorts", "dress", "towel") and default.generalize_scene == "F"
    assert (quick.replications, quick.demos, quick.trials, quick.ablation_trials, quick.quick) == (2, 5, 1, 1, True)
    assert quick.mechanism and quick.oracle and quick.control and quick.control_demos == 3
    off = _config("--no-mechanism", "--no-oracle", "--no-control")
    assert not (off.mechanism or off.oracle or off.control)
    assert quick.garments == () and quick.generalize_scene == ""  # no generalization runs
    assert quick.scenes == default.scenes == tuple("ABCDEF")
    # the robot's cloth is the high-fidelity virtual cloth's unless asked otherwise; 0 keeps robot.sim's own
    assert (default.sim.nodes, default.sim.hz) == (120, 120.0)
    assert (_config("--nodes", "0", "--sim-hz", "0").sim.nodes, _config("--nodes", "0").sim.hz) == (None, 120.0)


def test_the_quick_preset_is_the_quick_flag():
    from teleop_aog.study.experiment import validate_study_config
    from teleop_aog.study.results import StudyConfig

    quick = StudyConfig.quick_preset("o")
    assert quick == _config("--quick") == _config("--quick", "--replications", "9", "--demos", "40")  # the preset's sizes win
    assert quick.out == Path("o") and StudyConfig.quick_preset("o", workers=1, scenes=("A",)).scenes == ("A",)
    validate_study_config(quick)  # a study that runs
    assert StudyConfig.from_json(quick.to_json(), "o") == quick and quick.to_json()["quick"] is True
    # the full study's sizes are the dataclass's defaults, as the flags' are
    assert _config() == StudyConfig(out=Path("o"))


def test_report_only_rebuilds_the_report(tmp_path, teleop):
    (tmp_path / "results.json").write_text(json.dumps(results_table(replications=3).to_json()))
    done = teleop.main("study", "--report-only", "--out", tmp_path)
    assert done.returncode == 0, done.stderr
    text = (tmp_path / "report.md").read_text()
    assert "## Statistics (Section V-D-2)" in text and (tmp_path / "figures" / "utility_landscape.png").exists()


@pytest.mark.parametrize("args, message", [
    (["--scenes", "A,G"], "--scenes: unknown scene G"),
    (["--replications", "1"], "--replications must be at least 2"),
    (["--ablation-trials", "3"], "--ablation-trials must be between 0 and --trials (1), got 3"),
    (["--garments", "hat"], "--garments: unknown garment hat"),
    (["--from", "/nonexistent/dir"], "--from is not a directory"),
    (["--report-only"], "results.json: no such file"),
])
def test_bad_input_is_exit_2_one_line(tmp_path, args, message, teleop):
    done = teleop.main("study", *args, "--out", tmp_path / "o")
    assert done.returncode == 2, done.stderr
    assert message in done.stderr and len(done.stderr.strip().splitlines()) == 1


def test_from_dir_without_the_scene_is_exit_2(tmp_path, teleop):
    from teleop_aog.fixtures import recordings

    src = tmp_path / "demos"
    for r in range(2):
        (src / f"rep{r}").mkdir(parents=True)
        for p in recordings("t-shirt")[:1]:  # one scene-A file only
            (src / f"rep{r}" / p.name).write_bytes(p.read_bytes())
    done = teleop.main("study", "--from", src, "--replications", "2", "--scenes", "A,F", "--out", tmp_path / "o", "--quiet")
    assert done.returncode == 2 and "no full demonstrations at physics low (scene D files)" in done.stderr, done.stderr
    missing = teleop.main("study", "--from", src, "--replications", "3", "--out", tmp_path / "o", "--quiet")
    assert missing.returncode == 2 and "--from has no rep2" in missing.stderr, missing.stderr


def test_results_file_that_is_not_one_is_exit_2(tmp_path, teleop):
    (tmp_path / "results.json").write_text('{"format": "other"}')
    done = teleop.main("study", "--report-only", "--out", tmp_path)
    assert done.returncode == 2 and "not a teleop study results file" in done.stderr
