"""Scripted folds end to end on the simulated Baxter (real pybullet, real ruckig), through
the ``teleop fold`` verb as a real subprocess; the t-shirt and other garments are slow."""

import json

import numpy as np
import pytest

from teleop_aog.robot.errors import RobotError
from teleop_aog.robot.fold import (
    ActionResult,
    ArmStroke,
    FoldAction,
    FoldConfig,
    FoldReport,
    carry_arc,
    execute,
    fold_garment,
    grasp_height,
    scripted_action,
)
from teleop_aog.robot.garments import GARMENTS
from teleop_aog.robot.sim import PybulletBaxter, SimConfig

#: The keys ``teleop fold --json`` prints, in order (FoldReport.to_json).
JSON_KEYS = ["garment", "world", "nodes", "area_initial", "area_final", "reduction", "actions",
             "sim_seconds", "wall_seconds", "real_time_factor"]


def test_towel_half_fold_via_the_verb(teleop):
    run = teleop("fold", "towel", "--json", "--quiet")
    assert run.returncode == 0, run.stderr
    out = json.loads(run.stdout)
    assert list(out) == JSON_KEYS
    assert out["world"] == "deformable" and out["nodes"] > 200
    assert out["sim_seconds"] > 0 and out["wall_seconds"] > 0 and out["real_time_factor"] > 0
    (action,) = out["actions"]
    assert action["label"] == "bottom_left+bottom_right"
    assert action["grasped"]["left"] > 0 and action["grasped"]["right"] > 0
    assert out["reduction"] >= 0.4
    assert action["fold_error"] < 0.03
    assert action["max_deviation"] < 0.005


def test_unknown_garment_is_exit_2_with_one_line(teleop):
    run = teleop.main("fold", "sock")
    assert run.returncode == 2
    assert run.stderr.strip().count("\n") == 0 and "unknown garment 'sock'" in run.stderr


def test_unknown_fold_label_is_refused_before_connecting():
    driver = PybulletBaxter(SimConfig(garment="towel"))
    with pytest.raises(RobotError, match=r"towel: unknown fold labels \['left_sleeve'\]"):
        fold_garment(driver, labels=["left_sleeve"])
    assert not driver.connected


def test_fold_report_json_rounds_and_derives_r_and_the_real_time_factor():
    action = ActionResult("a", 0.2, 0.1, 0.5, None, {"left": 3}, 1.0, 2.0, 0.001)
    report = FoldReport("towel", "deformable", 252, 0.2, 0.1, [action], sim_seconds=3.0, wall_seconds=4.12345,
                        connect_seconds=1.0, stepping_seconds=2.0)
    out = report.to_json()
    assert list(out) == JSON_KEYS
    assert out["reduction"] == 0.5 and out["real_time_factor"] == 1.5 and out["wall_seconds"] == 4.123
    assert out["actions"] == [action.to_json()]
    assert FoldReport("towel", "deformable", 252, 0.2).to_json()["real_time_factor"] is None


def test_a_grasp_closes_over_the_highest_cloth_near_its_point_and_at_the_grasp_height_on_flat_cloth():
    """robot.fold.grasp_height, on the perceived cloth (garment frame): flat cloth 2 mm over
    the table -> FoldConfig.grasp_height; a node standing 6 cm up within the radius -> 6 cm +
    the clearance; the same node just outside the radius -> no change."""
    config = FoldConfig()
    stroke = ArmStroke("left", (0.1, 0.05), np.zeros((0, 3)), (0.1, -0.05))
    xy = np.array([[0.1, 0.05], [0.12, 0.05], [0.1, 0.08], [0.3, 0.3]])
    heights = np.full(len(xy), 0.002)

    def cloth(h):  # the nodes (x, y, height above the table)
        return np.column_stack([xy, h])

    assert grasp_height(stroke, cloth(heights), 0.03, config) == config.grasp_height
    standing = heights.copy()
    standing[1] = 0.06  # 2 cm from the grasp point
    assert grasp_height(stroke, cloth(standing), 0.03, config) == pytest.approx(0.06 + config.grasp_clearance)
    assert grasp_height(stroke, cloth(standing), 0.015, config) == config.grasp_height
    far = heights.copy()
    far[3] = 0.2
    assert grasp_height(stroke, cloth(far), 0.03, config) == config.grasp_height


def test_carry_arc_is_a_flat_half_ellipse():
    arc = carry_arc((0.0, -0.2), (0.0, 0.2), 0.5, 41)
    assert arc[:, 2].max() == pytest.approx(0.1, abs=1e-3)  # 0.5 x the fold radius 0.2
    assert np.allclose(arc[20, :2], [0.0, 0.0], atol=1e-9)
    assert (np.diff(arc[:, 1]) > 0).all()


@pytest.mark.slow
def test_tshirt_sleeves_and_bottom_up_fold():
    labels = ["left_sleeve", "right_sleeve", "left_hem+right_hem"]
    result = fold_garment(PybulletBaxter(SimConfig(garment="t-shirt")), labels=labels)
    assert [a.label for a in result.actions] == labels
    assert all(a.reduction > 0.05 for a in result.actions)
    assert result.reduction >= 0.5


@pytest.mark.slow
@pytest.mark.parametrize("name", ["trousers", "shorts", "dress"])
def test_other_garments_fold(name):
    result = fold_garment(PybulletBaxter(SimConfig(garment=name)))
    assert result.reduction >= 0.4


@pytest.mark.slow
def test_a_learned_style_stroke_uses_the_same_primitive():
    """Replay's path: garment-frame strokes (grasp, waypoints, release) through execute()."""
    g = GARMENTS["towel"]
    with PybulletBaxter(SimConfig(garment="towel")) as driver:
        fold = g.folds[0]
        strokes = tuple(
            ArmStroke(arm, g.keypoints[k], carry_arc(g.keypoints[k], fold.landing(g.keypoints[k]), 0.5, 15),
                      fold.landing(g.keypoints[k]))
            for arm, k in (("left", "bottom_left"), ("right", "bottom_right"))
        )
        result = execute(driver, FoldAction(fold.label, strokes, fold), FoldConfig())
        scripted = scripted_action(driver, g, fold)
    assert {s.arm for s in scripted.strokes} == {"left", "right"}
    assert result.reduction >= 0.4
