"""`teleop replay` end to end, as a user runs it: learned knowledge and a teleop recording on
the simulated Baxter (real pybullet and ruckig), the rerun recordings read back."""

from __future__ import annotations

import json
from collections import Counter
from pathlib import Path

import numpy as np
import pytest
import rerun as rr
from helpers_rerun import blueprint_views, read_blueprint, read_rrd

from teleop_aog.fixtures import recordings
from teleop_aog.viewer.rerun_log import SIM_TIME, VIEW_ABOVE, VIEW_AOG, VIEW_OPERATOR

TOWEL = recordings("towel")[0]


def rrd_rows(path: Path) -> Counter:
    """Timed rows per entity path in an .rrd file (static data, such as the cloth's triangle
    indices or the robot's meshes, counts once as ``static:<path>``)."""
    rows: Counter = Counter()
    for chunk in rr.chunk.RrdReader(str(path)).stream():
        rows[("static:" if chunk.is_static else "") + chunk.entity_path] += chunk.num_rows
    return rows


def test_replay_of_learned_knowledge_runs_closed_loop_by_default(towel_model, tmp_path, teleop):
    rrd = tmp_path / "closed.rrd"
    done = teleop("replay", str(towel_model), "--json", "--rrd", str(rrd))
    assert done.returncode == 0, done.stderr
    report = json.loads(done.stdout)
    assert report["mode"] == "closed-loop" and report["sequence"] == ["bottom_left+bottom_right"]
    step = report["actions"][0]
    assert step["predicted"] == {"bottom_left+bottom_right": 1.0} and step["achieved"]
    assert report["completed"] and report["retries"] == 0 and report["stopped"].startswith("P(end)")
    assert set(report["final_keypoints"]) == {"bottom_left", "bottom_right", "left_edge", "right_edge", "top_left", "top_right"}
    assert report["size_reduction"] >= 0.4 and report["fold_error_m"] < 0.06
    rows = rrd_rows(rrd)
    assert rows["/world/cloth"] >= 100
    assert {e for e in rows if e.startswith("/plots/fluents/")} == {f"/plots/fluents/{k}" for k in (
        "bottom_left", "bottom_right", "left_edge", "right_edge", "top_left", "top_right")}
    check_replay_layout(rrd, fluents=True)


@pytest.mark.slow  # 26 s; the default (closed-loop) replay is above, open loop also runs in test_closed_loop's slip test
def test_open_loop_replay_of_learned_knowledge_folds_the_towel_and_logs_it(towel_model, tmp_path, teleop):
    rrd = tmp_path / "replay.rrd"
    done = teleop("replay", str(towel_model), "--open-loop", "--json", "--rrd", str(rrd))
    assert done.returncode == 0, done.stderr
    report = json.loads(done.stdout)
    assert [a["label"] for a in report["actions"]] == ["bottom_left+bottom_right"]
    action = report["actions"][0]
    assert action["ik_ok"] and action["skipped"] is None
    assert action["size_reduction"] == pytest.approx(report["size_reduction"], abs=1e-3)
    assert report["size_reduction"] >= 0.4  # a half fold of the towel
    assert report["fold_error_m"] < 0.06
    assert report["sequence_probability"] == pytest.approx(1.0)
    assert report["rrd"] == str(rrd) and report["mode"] == "open-loop"
    # the half fold laid the bottom corners on the top ones (the same report shape as closed loop)
    ends = report["final_keypoints"]
    for corner, onto in (("bottom_left", "top_left"), ("bottom_right", "top_right")):
        assert np.linalg.norm(np.subtract(ends[corner][:2], ends[onto][:2])) < 0.06

    rows = rrd_rows(rrd)
    assert rows["/world/cloth"] >= 100  # 20 Hz over the ~25 s replay
    assert rows["/world/robot/joints/left_s0"] == rows["/world/cloth"]
    assert rows["/world/robot/tip_paths/left/now"] == rows["/world/cloth"]
    assert rows["static:/world/knowledge/grasp_gaussians/start"] == rows["static:/world/knowledge/grasp_gaussians/end"] == 1
    assert rows["static:/world/knowledge/grasp_moves"] == 1
    assert rows["/aog"] >= 3  # the graph, the action highlighted, the end
    assert rows["/actions"] == 1
    assert any(e.startswith("static:/world/robot/baxter/") for e in rows)  # the robot's meshes
    check_replay_layout(rrd)


def check_replay_layout(rrd: Path, fluents: bool = False) -> None:
    """What a person sees on opening a knowledge replay (issue 19), read back from the file;
    a closed-loop run adds the S-AOG's fluents over time."""
    views = blueprint_views(rrd)
    assert {n: v["class"] for n, v in views.items()} == {
        VIEW_OPERATOR: "3D", VIEW_ABOVE: "3D", VIEW_AOG: "Graph", "metrics": "TimeSeries",
        "joints position": "TimeSeries", "joints velocity": "TimeSeries", "actions": "TextLog", "replay": "TextDocument",
        **({"fluents": "TimeSeries"} if fluents else {})}
    op, above = views[VIEW_OPERATOR], views[VIEW_ABOVE]
    assert op["position"][0] > 1.0 and op["position"][2] > op["look_target"][2]  # beyond the table's far edge, above it
    np.testing.assert_allclose(above["look_target"][:2], [0.60, 0.0], atol=1e-3)  # the table (the garment, the hands on it)
    np.testing.assert_allclose(above["position"][:2], above["look_target"][:2], atol=1e-6)  # straight down on it
    assert not any(f for f in views[VIEW_AOG]["forces"].values())  # fixed positions, no force layout
    assert read_blueprint(rrd)["/time_panel"]["TimePanelBlueprint:timeline"] == [SIM_TIME]

    data = read_rrd(rrd, {"/aog", "/world/cloth", "/world/knowledge/grasp_gaussians/start", "/plots/metrics/size_reduction"})
    aog = data["/aog"]
    positions = aog["GraphNodes:positions"]
    assert len(positions[0]) == len(aog["GraphNodes:node_ids"][0]) and all(p == positions[0] for p in positions)
    assert [label for label in aog["GraphNodes:labels"][1] if label.startswith("> ")] == ["> bottom_left+bottom_right"]
    assert len(set(aog["GraphNodes:colors"][-1])) == 1 != len(set(aog["GraphNodes:colors"][0]))  # at the end all done
    assert len(set(data["/world/cloth"]["Mesh3D:vertex_colors"][0])) == 6  # every part of the towel: 6 keypoints
    assert data["/world/knowledge/grasp_gaussians/start"]["LineStrips3D:show_labels"] == [[False]]
    times = np.array(data["/plots/metrics/size_reduction"]["sim_time"]) / 1e9
    steps = np.array(data["/plots/metrics/size_reduction"]["step"])
    np.testing.assert_array_equal(steps, np.round(times * 240))  # seconds and steps side by side


def test_replay_of_a_teleop_recording_drives_both_arms(tmp_path, teleop):
    rrd = tmp_path / "teleop.rrd"
    done = teleop("replay", str(TOWEL), "--rate", "2", "--json", "--rrd", str(rrd))
    assert done.returncode == 0, done.stderr
    report = json.loads(done.stdout)
    assert report["grasps"] == {"left": 1, "right": 1}  # the two-hand half fold
    assert report["size_reduction"] > 0.2
    assert report["tracking_mm"]["p50"] < 30  # the follower keeps the fingertips on the hands
    assert all(v <= 1.0 + 1e-6 for k, v in report["limit_use"].items() if k != "jerk")
    assert report["limit_use"]["jerk"] <= 1.0 + 1e-3  # ruckig's output: never past a limit
    assert report["recording_s"] == pytest.approx(7.21, abs=0.05)
    # at twice the person's pace Baxter's limits bind: the slower stretches are listed, and
    # together with the waits they account for the whole playback time
    slow = [s for s in report["slowdowns"] if s["why"] in ("velocity", "acceleration", "jerk", "tracking")]
    assert slow and report["time_ratio"] > 1.0
    on_time = report["recording_s"] - sum(s["t1_s"] - s["t0_s"] for s in slow)
    accounted = on_time / 2.0 + sum(s["sim_s"] for s in report["slowdowns"] if s["why"] != "start")
    assert accounted == pytest.approx(report["playback_s"], rel=0.05)
    rows = rrd_rows(rrd)
    assert rows["static:/world/hand_targets/left"] == 1 and rows["/world/cloth"] > 50
    assert {VIEW_OPERATOR, VIEW_ABOVE, "metrics", "replay"} <= set(blueprint_views(rrd))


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
def test_bad_replay_input_is_one_line_and_exit_2(args, message, tmp_path, teleop):
    done = teleop.main("replay", *args, "--rrd", str(tmp_path / "x.rrd"))
    assert done.returncode == 2
    assert message in done.stderr and len(done.stderr.strip().splitlines()) == 1
    assert not (tmp_path / "x.rrd").exists()


def test_a_corrupt_model_is_bad_input(tmp_path, teleop):
    bad = tmp_path / "model.json"
    bad.write_text('{"format": "teleop-aog.model", "version": 1')
    done = teleop.main("replay", str(bad))
    assert done.returncode == 2 and str(bad) in done.stderr
