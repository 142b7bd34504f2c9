"""``teleop study`` as a real subprocess: a small study end to end (slow: real pybullet trials),
the report rebuilt from a results table, and the bad-input cases (exit 2, one line)."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest
from test_study_report import results_table


def teleop(*args, timeout=900):
    return subprocess.run([sys.executable, "-m", "teleop_aog", *map(str, args)], capture_output=True, text=True, timeout=timeout)


@pytest.mark.slow
def test_small_study_end_to_end(tmp_path):
    out = tmp_path / "study"
    done = teleop("study", "--scenes", "A,F", "--demos", "3", "--trials", "2", "--garments", "towel",
                  "--nodes", "80", "--sim-hz", "100", "--seed", "1", "--out", out)
    assert done.returncode == 0, done.stderr[-2000:]
    assert "wilcoxon A-D" not in done.stdout  # scenes B-E absent: only what can be tested
    results = json.loads((out / "results.json").read_text())
    assert [(r["scene"], r["trial"]) for r in results["trials"]] == [("A", 0), ("F", 0), ("A", 1), ("F", 1)]
    assert [r["garment"] for r in results["generalization"]] == ["t-shirt", "towel"]
    assert results["trials"][0]["perturbation"] == results["trials"][1]["perturbation"]  # paired: same trial, same garment pose
    assert results["trials"][0]["perturbation"] != results["trials"][2]["perturbation"]
    for row in results["trials"] + results["generalization"]:
        assert row["status"] in ("ok", "failed", "error")
        if row["status"] == "ok":
            assert 0.0 <= row["utility"] <= 10.0 and row["executed"] and len(row["areas"]) == len(row["executed"]) + 1
    assert any(r["status"] == "ok" for r in results["trials"])  # the robot folded at least once
    assert all(results["scenes"][s]["ketf"] > 0 for s in "AF")  # KETF against the physical t-shirt
    report = (out / "report.md").read_text()
    assert "## Generalization to unseen garments" in report and "| towel |" in report
    assert sorted(p.name for p in (out / "models").iterdir()) == ["model_A.json", "model_F.json"]
    assert len(list((out / "demos").glob("*.mcap"))) == 6
    assert "study: 6/6" in done.stderr  # the progress line reached the end


def test_report_only_rebuilds_the_report(tmp_path):
    (tmp_path / "results.json").write_text(json.dumps(results_table().to_json()))
    done = teleop("study", "--report-only", "--out", tmp_path)
    assert done.returncode == 0, done.stderr
    text = (tmp_path / "report.md").read_text()
    assert "## Statistics (Section V-D-2)" in text and (tmp_path / "figures" / "utility_landscape.png").exists()


@pytest.mark.parametrize("args, message", [
    (["--scenes", "A,G"], "--scenes: unknown scene G"),
    (["--trials", "1"], "--trials must be at least 2"),
    (["--garments", "hat"], "--garments: unknown garment hat"),
    (["--from", "/nonexistent/dir"], "--from is not a directory"),
    (["--report-only"], "results.json: no such file"),
])
def test_bad_input_is_exit_2_one_line(tmp_path, args, message):
    done = teleop("study", *args, "--out", tmp_path / "o")
    assert done.returncode == 2, done.stderr
    assert message in done.stderr and len(done.stderr.strip().splitlines()) == 1


def test_from_dir_without_the_scene_is_exit_2(tmp_path):
    from teleop_aog.fixtures import recordings

    src = tmp_path / "demos"
    src.mkdir()
    for p in recordings("t-shirt")[:1]:  # one scene-A file only
        (src / p.name).write_bytes(p.read_bytes())
    done = teleop("study", "--from", src, "--scenes", "A,F", "--out", tmp_path / "o", "--quiet")
    assert done.returncode == 2 and "no demonstrations of scene(s) F" in done.stderr, done.stderr


def test_results_file_that_is_not_one_is_exit_2(tmp_path):
    (tmp_path / "results.json").write_text('{"format": "other"}')
    done = teleop("study", "--report-only", "--out", tmp_path)
    assert done.returncode == 2 and "not a teleop study results file" in done.stderr
