"""`teleop replay` end to end, as a user runs it: learned knowledge and a teleop recording on
the simulated Baxter (real pybullet and ruckig), the rerun recordings read back."""

from __future__ import annotations

import json
import subprocess
import sys
from collections import Counter
from pathlib import Path

import pytest
import rerun as rr

from teleop_aog.fixtures import recordings

TOWEL = recordings("towel")[0]


def teleop(*args: str, timeout: float = 600) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "teleop_aog", *args], capture_output=True, text=True, timeout=timeout)


def rrd_rows(path: Path) -> Counter:
    """Timed rows per entity path in an .rrd file (static data, such as the cloth's triangle
    indices or the robot's meshes, counts once as ``static:<path>``)."""
    rows: Counter = Counter()
    for chunk in rr.chunk.RrdReader(str(path)).stream():
        rows[("static:" if chunk.is_static else "") + chunk.entity_path] += chunk.num_rows
    return rows


@pytest.fixture(scope="module")
def towel_model(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("model") / "towel.json"
    done = teleop("learn", str(TOWEL), "--out", str(out), "--quiet")
    assert done.returncode == 0, done.stderr
    return out


def test_replay_of_learned_knowledge_folds_the_towel_and_logs_it(towel_model, tmp_path):
    rrd = tmp_path / "replay.rrd"
    done = teleop("replay", str(towel_model), "--json", "--rrd", str(rrd))
    assert done.returncode == 0, done.stderr
    report = json.loads(done.stdout)
    assert [a["label"] for a in report["actions"]] == ["bottom_left+bottom_right"]
    action = report["actions"][0]
    assert action["ik_ok"] and action["skipped"] is None
    assert action["size_reduction"] == pytest.approx(report["size_reduction"], abs=1e-3)
    assert report["size_reduction"] >= 0.4  # a half fold of the towel
    assert report["fold_error_m"] < 0.06
    assert report["sequence_probability"] == pytest.approx(1.0)
    assert report["rrd"] == str(rrd)

    rows = rrd_rows(rrd)
    assert rows["/world/cloth"] >= 100  # 20 Hz over the ~25 s replay
    assert rows["/world/robot/joints/left_s0"] == rows["/world/cloth"]
    assert rows["/world/robot/tip_paths/left/now"] == rows["/world/cloth"]
    assert rows["static:/world/knowledge/grasp_gaussians"] == 1
    assert rows["/aog"] >= 3  # the graph, the action highlighted, the end
    assert rows["/actions"] == 1
    assert any(e.startswith("static:/world/robot/baxter/") for e in rows)  # the robot's meshes


def test_replay_of_a_teleop_recording_drives_both_arms(tmp_path):
    rrd = tmp_path / "teleop.rrd"
    done = teleop("replay", str(TOWEL), "--rate", "2", "--json", "--rrd", str(rrd))
    assert done.returncode == 0, done.stderr
    report = json.loads(done.stdout)
    assert report["grasps"] == {"left": 1, "right": 1}  # the two-hand half fold
    assert report["skipped"] == []
    assert report["max_deviation_m"] < 0.01  # ruckig tracks the hand targets closely
    assert report["size_reduction"] > 0.2
    rows = rrd_rows(rrd)
    assert rows["static:/world/hand_targets/left"] == 1 and rows["/world/cloth"] > 50


@pytest.mark.parametrize(
    "args, message",
    [
        (["missing.json"], "missing.json: no such file"),
        (["README.md"], "expected a model.json or a .mcap recording"),
        ([str(TOWEL), "--sample"], "go with a model.json"),
        ([str(TOWEL), "--rate", "0"], "--rate must be positive"),
        ([str(TOWEL), "--garment", "sock"], "unknown garment 'sock'"),
    ],
)
def test_bad_replay_input_is_one_line_and_exit_2(args, message, tmp_path):
    done = teleop("replay", *args, "--rrd", str(tmp_path / "x.rrd"))
    assert done.returncode == 2
    assert message in done.stderr and len(done.stderr.strip().splitlines()) == 1
    assert not (tmp_path / "x.rrd").exists()


def test_a_corrupt_model_is_bad_input(tmp_path):
    bad = tmp_path / "model.json"
    bad.write_text('{"format": "teleop-aog.model", "version": 1')
    done = teleop("replay", str(bad))
    assert done.returncode == 2 and str(bad) in done.stderr
