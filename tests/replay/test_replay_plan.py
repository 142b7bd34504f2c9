"""Replay planning: parse-graph choice, the one executor's mapping of learned knowledge onto a
physical garment (Eq. 12, 16; role mapping for generalization) and its one uninformed default
for what the knowledge lacks, built from perception alone. Pure: no pybullet."""

from __future__ import annotations

from collections import Counter

import numpy as np
import pytest

from teleop_aog.learner.aog import induce
from teleop_aog.learner.atomic import Gaussian2, straight_trajectory
from teleop_aog.learner.model import ActionKnowledge, Model, PartKnowledge, SceneConditions, SceneFeatures, VirtualGarment
from teleop_aog.replay.errors import ReplayError
from teleop_aog.replay.physical import physical_description
from teleop_aog.replay.plan import (
    DEFAULT_LIFT_RATIO,
    LEARNED_PARTS,
    PerceivedGarment,
    PlanConfig,
    anchored,
    choose_parse_graph,
    counterpart,
    default_heights,
    default_landings,
    implied_fold,
    part_theta,
    parts_learned,
    plan,
    plan_action,
    polygon_centroid,
)
from teleop_aog.robot.garments import TOWEL, TROUSERS, TSHIRT, scaled


def _arm(xy) -> str:
    return "left" if xy[0] < 0 else "right"


def _part(keypoint: str, role: str, start, end, hand: str) -> PartKnowledge:
    cov = np.eye(2) * 1e-4
    traj = straight_trajectory(np.array([*start, 0.0]), np.array([*end, 0.0]))
    traj[:, 2] = 0.05 * np.sin(np.linspace(0, np.pi, len(traj)))
    return PartKnowledge(
        keypoint=keypoint, role=role, hands={hand: 10},
        start=Gaussian2(np.array(start), cov, 10), end=Gaussian2(np.array(end), cov, 10),
        trajectory=traj, trajectory_kind="weighted_mean", n_trajectories=10,
        virtual_scale=np.array([end[0] - start[0], end[1] - start[1], 0.0]),
    )


def _model(sequences, parts: dict[str, ActionKnowledge], virtual=TSHIRT) -> Model:
    return Model(
        scene="F", scene_info=SceneConditions("high", "high", 1.0, 1.0, SceneFeatures(True, True, "full")),
        garment=VirtualGarment(virtual.name, virtual.size, dict(virtual.keypoints), dict(virtual.roles), tuple(virtual.outline)),
        aog=induce(sequences), pcfg="",
        caog={}, actions=parts, demos=[],
    )


def _sleeve_model(virtual_factor: float = 1.0) -> Model:
    """Knowledge of a t-shirt folded by the sleeves, demonstrated on a garment
    ``virtual_factor`` times the physical size (a physics-fidelity distortion)."""
    v = scaled(TSHIRT, virtual_factor)
    actions = {}
    for name in ("left_sleeve", "right_sleeve"):
        kp = v.keypoints[name]
        end = v.fold_for(name).landing(kp)
        actions[name] = ActionKnowledge(name, 10, 1.0, {name: _part(name, TSHIRT.roles[name], kp, end, _arm(kp))}, [])
    seqs = [["left_sleeve", "right_sleeve"]] * 7 + [["right_sleeve", "left_sleeve"]] * 3
    return _model(seqs, actions, v)


def test_most_probable_parse_graph_and_sampling_follow_the_branch_probabilities():
    model = _sleeve_model()
    assert choose_parse_graph(model.aog) == ["left_sleeve", "right_sleeve"]
    firsts = Counter(choose_parse_graph(model.aog, sample=True, seed=s)[0] for s in range(2000))
    assert abs(firsts["left_sleeve"] / 2000 - 0.7) < 0.04
    assert choose_parse_graph(model.aog, sample=True, seed=5) == choose_parse_graph(model.aog, sample=True, seed=5)


def test_same_garment_maps_by_eq16_and_theta_undoes_a_virtual_scale_error():
    # Demonstrated on a garment 20 % too large: theta = L^P / L^V = 1 / 1.2 brings the learned
    # grasp and landing points back onto the physical keypoint and its fold landing.
    model = _sleeve_model(virtual_factor=1.2)
    step = plan_action(model, model.actions["left_sleeve"], TSHIRT, _arm)
    assert step.skipped is None and step.mapping == {"left_sleeve": "left_sleeve"}
    assert step.theta["left_sleeve"] == pytest.approx(1 / 1.2)
    stroke = step.action.strokes[0]
    kp = TSHIRT.keypoints["left_sleeve"]
    np.testing.assert_allclose(stroke.grasp, kp, atol=1e-9)
    np.testing.assert_allclose(stroke.release, TSHIRT.fold_for("left_sleeve").landing(kp), atol=1e-9)
    assert stroke.arm == "left"
    # the fold line the carry implies: the bisector of grasp and landing, here x = -0.10
    line = np.array(step.action.fold.line)
    np.testing.assert_allclose(line[:, 0], -0.10, atol=1e-9)
    # the carry keeps its lift, scaled by theta, and never dips under the grasp height
    assert stroke.waypoints[:, 2].max() == pytest.approx(0.05 / 1.2, rel=0.02)
    assert stroke.waypoints[:, 2].min() >= 0.012


def test_another_garment_acts_on_the_keypoint_with_the_same_role():
    model = _sleeve_model()
    step = plan_action(model, model.actions["left_sleeve"], TROUSERS, _arm)
    assert step.mapping == {"left_sleeve": "left_leg"}
    kp = TROUSERS.keypoints["left_leg"]
    landing = TROUSERS.fold_for("left_leg").landing(kp)
    stroke = step.action.strokes[0]
    np.testing.assert_allclose(stroke.grasp, kp, atol=1e-9)
    # Eq. 12: theta is the trousers' extent over the t-shirt's along the carry (x), never a fold line
    xs = lambda g: np.ptp(np.asarray(g.outline)[:, 0])  # noqa: E731
    assert step.theta["left_sleeve"] == pytest.approx(xs(TROUSERS) / xs(TSHIRT))
    part = model.actions["left_sleeve"].parts["left_sleeve"]
    np.testing.assert_allclose(stroke.release, kp + step.theta["left_sleeve"] * (part.end.mean - part.start.mean), atol=1e-9)
    assert not np.allclose(stroke.release, landing, atol=0.01)  # the trousers' own scripted fold is not read


def test_an_action_without_counterpart_is_skipped_with_the_reason():
    knowledge = ActionKnowledge("left_chest", 4, 0.4, {"left_chest": _part("left_chest", "middle_left", (-0.09, 0.12), (0.09, 0.12), "left")}, [])
    model = _model([["left_chest"]], {"left_chest": knowledge})
    step = plan_action(model, knowledge, TROUSERS, _arm)
    assert step.action is None and "middle_left" in step.skipped


def test_scene_a_knowledge_without_grasp_points_gets_the_uninformed_default():
    # procedure only: every part comes from the one default, built from the perceived garment
    knowledge = ActionKnowledge("left_sleeve", 10, 1.0, {"left_sleeve": PartKnowledge("left_sleeve", "left_side", {"left": 10})}, [])
    model = _model([["left_sleeve"]], {"left_sleeve": knowledge})
    step = plan_action(model, knowledge, TSHIRT, _arm)
    stroke = step.action.strokes[0]
    assert step.source == {"left_sleeve": dict.fromkeys(LEARNED_PARTS, "default")} and step.theta == {}
    kp = np.array(TSHIRT.keypoints["left_sleeve"])
    np.testing.assert_allclose(stroke.grasp, kp)
    # mirrored across the perceived centre line x = 0 (the sleeve lies farther out in x than in y)
    np.testing.assert_allclose(stroke.release, [-kp[0], kp[1]], atol=1e-12)
    span = 2 * abs(kp[0])
    assert stroke.waypoints[:, 2].max() == pytest.approx(0.012 + DEFAULT_LIFT_RATIO * span / 2, rel=0.01)
    np.testing.assert_allclose(stroke.waypoints[:, 1], kp[1], atol=1e-12)  # straight over the table
    # perceived elsewhere (a cloth pushed 5 cm right, its keypoint seen there): the default follows perception
    seen = PerceivedGarment({k: np.asarray(v) + [0.05, 0.0] for k, v in TSHIRT.keypoints.items()},
                            polygon_centroid(np.asarray(TSHIRT.outline)) + [0.05, 0.0], np.asarray(TSHIRT.outline))
    moved = plan_action(model, knowledge, TSHIRT, _arm, perceived=seen).action.strokes[0]
    np.testing.assert_allclose(moved.grasp, kp + [0.05, 0.0], atol=1e-12)
    np.testing.assert_allclose(moved.release, [-kp[0] + 0.05, kp[1]], atol=1e-12)


def test_default_pieces_by_hand():
    # a side onto the other side; a corner onto the corner beside it along the longer offset;
    # both grasps of a two-arm action the same way
    c = (0.0, 0.0)
    np.testing.assert_allclose(default_landings([[-0.24, 0.0]], c), [[0.24, 0.0]])
    np.testing.assert_allclose(default_landings([[-0.24, -0.19]], c), [[0.24, -0.19]])
    np.testing.assert_allclose(default_landings([[-0.24, -0.19], [0.24, -0.19]], c), [[-0.24, 0.19], [0.24, 0.19]])
    np.testing.assert_allclose(default_landings([[0.1, 0.3]], (0.0, 0.1)), [[0.1, -0.1]])
    np.testing.assert_allclose(polygon_centroid(np.asarray(TOWEL.outline)), [0.0, 0.0], atol=1e-12)
    h = default_heights(np.array([0.0, 0.5, 1.0]), span=0.4, ratio=0.5, base=0.012)
    np.testing.assert_allclose(h, [0.012, 0.012 + 0.5 * 0.2, 0.012])
    fold = implied_fold(("a",), np.array([[-0.2, -0.1]]), np.array([[0.2, 0.1]]))
    assert abs(fold.side((-0.2, -0.1))) > 0 and np.sign(fold.side((-0.2, -0.1))) != np.sign(fold.side((0.2, 0.1)))
    np.testing.assert_allclose(fold.landing((-0.2, -0.1)), (0.2, 0.1), atol=1e-12)
    # Eq. 12 along the carry: a towel 1.2 x the virtual one is 1.2 x as wide along any direction
    part = _part("bottom_left", "bottom_left", (-0.24, -0.19), (0.24, 0.19), "left")
    assert part_theta(part, np.asarray(TOWEL.outline), np.asarray(scaled(TOWEL, 1.2).outline)) == pytest.approx(1.2)
    # a learned path bent onto other end points; unchanged when they already match
    path = np.column_stack([np.linspace(0, 1, 11), np.zeros(11)])
    np.testing.assert_allclose(anchored(path, (0, 0), (1, 0)), path)
    bent = anchored(path, (0, 0.1), (1, -0.1))
    np.testing.assert_allclose(bent[[0, 5, -1]], [[0, 0.1], [0.5, 0.0], [1, -0.1]], atol=1e-12)


def test_what_each_scene_can_learn():
    assert parts_learned({"grasp_point": False, "trajectory": "none"}) == ()
    assert parts_learned({"grasp_point": True, "trajectory": "none"}) == ("grasp", "landing")
    assert parts_learned({"grasp_point": True, "trajectory": "predefined"}) == ("grasp", "landing", "path")
    assert parts_learned({"grasp_point": True, "trajectory": "estimated"}) == ("grasp", "landing", "path")
    assert parts_learned({"grasp_point": True, "trajectory": "full"}) == LEARNED_PARTS


def test_the_ablation_switches_learned_parts_off():
    model = _sleeve_model(virtual_factor=1.0)
    knowledge = model.actions["left_sleeve"]
    # demonstrated landing 3 cm past the mirror: used as learned, ignored by the default
    part = knowledge.parts["left_sleeve"]
    part.end = Gaussian2(part.end.mean + np.array([0.03, 0.0]), part.end.cov, 10)
    part.virtual_scale = np.array([*(part.end.mean - part.start.mean), 0.0])
    learned = plan_action(model, knowledge, TSHIRT, _arm).action.strokes[0]
    default = plan_action(model, knowledge, TSHIRT, _arm, PlanConfig(learned=())).action.strokes[0]
    landing_only = plan_action(model, knowledge, TSHIRT, _arm, PlanConfig(learned=("grasp", "landing")))
    np.testing.assert_allclose(learned.release, part.end.mean, atol=1e-9)  # Eq. 16, theta 1 (same size)
    kp = TSHIRT.keypoints["left_sleeve"]
    np.testing.assert_allclose(default.release, (-kp[0], kp[1]), atol=1e-9)
    assert landing_only.source["left_sleeve"] == {"grasp": "learned", "landing": "learned", "path": "default", "height": "default"}
    with pytest.raises(ReplayError, match="unknown part"):
        PlanConfig(learned=("grasp", "lift"))


def test_two_hands_on_one_side_cannot_be_planned():
    parts = {name: _part(name, TSHIRT.roles[name], TSHIRT.keypoints[name], (0.0, 0.2), "left")
             for name in ("left_hem", "right_hem")}
    knowledge = ActionKnowledge("left_hem+right_hem", 5, 1.0, parts, [])
    model = _model([["left_hem+right_hem"]], {"left_hem+right_hem": knowledge})
    step = plan_action(model, knowledge, TSHIRT, lambda xy: "left")
    assert step.action is None and "left arm" in step.skipped


def test_plan_rejects_a_label_the_model_has_no_knowledge_of():
    with pytest.raises(ReplayError, match="no knowledge"):
        plan(_sleeve_model(), ["collar"], TSHIRT, _arm)


def test_counterpart_and_physical_description():
    model = _sleeve_model()
    assert counterpart(model, TSHIRT, "left_sleeve", "left_side") == ("left_sleeve", True)
    assert counterpart(model, TROUSERS, "left_sleeve", "left_side") == ("left_leg", False)
    d = physical_description(TSHIRT)
    assert d["name"] == "t-shirt" and d["keypoints"]["left_sleeve"] == list(TSHIRT.keypoints["left_sleeve"])
    assert d["folds"][0] == {"grasp": ["left_sleeve"], "line": [[-0.10, -1.0], [-0.10, 1.0]]}


def test_smoothing_removes_tremor_but_keeps_the_end_points_and_the_lift():
    from teleop_aog.replay.plan import smooth_path

    rng = np.random.default_rng(0)
    s = np.linspace(0, 1, 160)
    clean = np.column_stack([-0.3 + 0.4 * s, 0.16 + 0.0 * s, 0.15 * np.sin(np.pi * s)])
    noisy = clean + rng.normal(0, 0.002, clean.shape)  # ~2 mm tracking noise and tremor
    noisy[0], noisy[-1] = clean[0], clean[-1]
    out = smooth_path(noisy, 0.02, 21)
    assert out.shape == (21, 3)
    np.testing.assert_allclose(out[0], clean[0], atol=1e-9)
    np.testing.assert_allclose(out[-1], clean[-1], atol=1e-9)
    assert out[:, 2].max() == pytest.approx(0.15, abs=0.01)
    # the filtered points lie much closer to the clean path than the noisy ones do
    from teleop_aog.robot.driver import polyline_distance

    assert polyline_distance(out, clean).mean() < 0.5 * polyline_distance(noisy, clean).mean()
