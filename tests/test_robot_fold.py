"""Scripted folds end to end on the simulated Baxter (real pybullet, real ruckig), through
the ``teleop fold`` verb as a real subprocess; the t-shirt and other garments are slow."""

import json
import subprocess
import sys

import numpy as np
import pytest

from teleop_aog.robot.fold import ArmStroke, FoldAction, FoldConfig, carry_arc, execute, fold_garment, scripted_action
from teleop_aog.robot.garments import GARMENTS
from teleop_aog.robot.sim import PybulletBaxter, SimConfig


def _teleop(*args, timeout=600):
    return subprocess.run([sys.executable, "-m", "teleop_aog", *args], capture_output=True, text=True, timeout=timeout)


def test_towel_half_fold_via_the_verb():
    run = _teleop("fold", "towel", "--json", "--quiet")
    assert run.returncode == 0, run.stderr
    out = json.loads(run.stdout)
    (action,) = out["actions"]
    assert action["label"] == "bottom_left+bottom_right"
    assert action["grasped"]["left"] > 0 and action["grasped"]["right"] > 0
    assert out["reduction"] >= 0.4
    assert action["fold_error"] < 0.03
    assert action["max_deviation"] < 0.005


def test_unknown_garment_is_exit_2_with_one_line():
    run = _teleop("fold", "sock")
    assert run.returncode == 2
    assert run.stderr.strip().count("\n") == 0 and "unknown garment 'sock'" in run.stderr


def test_carry_arc_is_a_flat_half_ellipse():
    arc = carry_arc((0.0, -0.2), (0.0, 0.2), 0.5, 41)
    assert arc[:, 2].max() == pytest.approx(0.1, abs=1e-3)  # 0.5 x the fold radius 0.2
    assert np.allclose(arc[20, :2], [0.0, 0.0], atol=1e-9)
    assert (np.diff(arc[:, 1]) > 0).all()


@pytest.mark.slow
def test_tshirt_sleeves_and_bottom_up_fold():
    g = GARMENTS["t-shirt"]
    with PybulletBaxter(SimConfig(garment="t-shirt")) as driver:
        result = fold_garment(driver, g, labels=["left_sleeve", "right_sleeve", "left_hem+right_hem"])
    assert [a.label for a in result.actions] == ["left_sleeve", "right_sleeve", "left_hem+right_hem"]
    assert all(a.reduction > 0.05 for a in result.actions)
    assert result.reduction >= 0.5


@pytest.mark.slow
@pytest.mark.parametrize("name", ["trousers", "shorts", "dress"])
def test_other_garments_fold(name):
    with PybulletBaxter(SimConfig(garment=name)) as driver:
        result = fold_garment(driver, GARMENTS[name])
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
