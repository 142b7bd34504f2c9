"""The S-AOG and the C-AOG on its fluents (learner.saog, learner.causal), learned from the
virtual garment's state before and after each demonstrated action, kept in model.json; and the
robot's perception of the cloth they are checked on (robot.perception)."""

from __future__ import annotations

import json

import numpy as np
import pytest
from scipy.spatial.transform import RigidTransform, Rotation

from teleop_aog.fixtures import recordings
from teleop_aog.learner.causal import induce_fluent_causes
from teleop_aog.learner.errors import LearnerError
from teleop_aog.learner.learn import learn
from teleop_aog.learner.model import load_model, model_to_json, save_model
from teleop_aog.learner.saog import FLAT, build_saog, fluents, grid_points, states_of, virtual_fold
from teleop_aog.robot.garments import garment
from teleop_aog.robot.perception import fold_line, kabsch_2d, node_weights, register

TSHIRT = garment("t-shirt")


@pytest.fixture(scope="module")
def shirt():
    outline = np.asarray(TSHIRT.outline)
    return build_saog(TSHIRT.name, TSHIRT.keypoints, TSHIRT.roles, outline), outline


def test_the_garment_decomposes_into_a_part_per_keypoint_with_its_neighbours(shirt):
    saog, outline = shirt
    assert set(saog.parts) == set(TSHIRT.keypoints)
    assert sum(p.area for p in saog.parts.values()) == pytest.approx(TSHIRT.area(), rel=0.03)
    adjacent = {frozenset((r.a, r.b)) for r in saog.relations if r.kind == "adjacent"}
    assert frozenset(("left_sleeve", "left_chest")) in adjacent and frozenset(("left_hem", "right_hem")) in adjacent
    assert frozenset(("left_sleeve", "right_sleeve")) not in adjacent
    assert ("left_of", "left_sleeve", "left_chest") in {(r.kind, r.a, r.b) for r in saog.relations}
    assert ("below", "left_hem", "left_chest") in {(r.kind, r.a, r.b) for r in saog.relations}
    assert saog.parts["left_sleeve"].role == "left_side"


def test_a_fold_turns_the_grasped_part_onto_the_part_beneath_and_leaves_the_rest_flat(shirt):
    saog, outline = shirt
    rest = grid_points(outline, 0.02)
    now = np.column_stack([rest, np.zeros(len(rest))])
    assert set(states_of(fluents(saog, rest, now)).values()) == {FLAT}
    sleeve = np.array(TSHIRT.keypoints["left_sleeve"])
    landing = np.array(TSHIRT.fold_for("left_sleeve").landing(tuple(sleeve)))
    folded = virtual_fold(now, [(sleeve, landing)])
    after = fluents(saog, rest, folded)
    assert after["left_sleeve"].value.startswith("on:") and after["left_sleeve"].share > 0.9
    assert after["left_sleeve"].value in ("on:left_chest", "on:right_chest")
    assert after["right_sleeve"].value == after["collar"].value == after["left_hem"].value == FLAT
    # the same garment pushed across the table, unfolded: its points are displaced from their
    # rest places, so a perceiver must register it first (robot.perception.register); folded
    # layers that lie at one height still find the flat part under them
    flat = folded.copy()
    flat[:, 2] = 0.0
    assert fluents(saog, rest, flat)["left_sleeve"].value == after["left_sleeve"].value


def test_fluent_causes_keep_what_held_every_time_and_on_relevant_parts():
    flat = {"a": FLAT, "b": FLAT, "c": FLAT}
    demo1 = [("a", ("a",), flat, {**flat, "a": "on:c"}),
             ("b", ("b",), {**flat, "a": "on:c"}, {"a": "on:c", "b": "on:c", "c": FLAT})]
    demo2 = [("b", ("b",), flat, {**flat, "b": "on:c", "c": FLAT}),
             ("a", ("a",), {**flat, "b": "on:c"}, {"a": "on:b", "b": "on:c", "c": FLAT})]
    demo3 = [("a", ("a",), flat, {**flat, "a": "on:c"}),
             ("b", ("b",), {**flat, "a": "on:c"}, {"a": "on:c", "b": "on:a", "c": FLAT})]
    causes = induce_fluent_causes([demo1, demo2, demo3])
    # a was folded before b twice, after it once: not a precondition of b; b's own part must be flat
    assert causes["b"].pre == (("b", FLAT),)
    assert causes["a"].pre == (("a", FLAT),)
    assert causes["b"].principal == (("b", "on:c", pytest.approx(2 / 3)),)
    assert causes["a"].effect == (("a", "on:c", pytest.approx(2 / 3)),)
    # always in that order: the earlier action's effect becomes a precondition
    ordered = induce_fluent_causes([demo1, demo3])
    assert ordered["b"].pre == (("a", "on:c"), ("b", FLAT))
    assert ordered["b"].broken({"a": FLAT, "b": FLAT}) == ["a: wants on:c, is flat"]
    assert ordered["b"].broken({"a": "on:b", "b": FLAT}) == []  # folded onto another part still counts


@pytest.fixture(scope="module")
def model_f(tmp_path_factory):
    files = [p for p in recordings("t-shirt") if p.name.startswith("F_")]
    return learn(files)


def test_model_json_holds_the_s_aog_and_the_fluent_c_aog(model_f, tmp_path):
    saog = model_f.saog
    assert set(saog.parts) == set(model_f.garment.keypoints)
    assert {"left_sleeve", "right_sleeve", "left_hem", "right_hem"} <= set(saog.goal)
    hem = model_f.caog["left_hem+right_hem"].fluents
    assert set(hem.parts) == {"left_hem", "right_hem"}
    # the sleeves were folded first in every demonstration; the right sleeve's fold line moved
    # part of the right hem in two of them, so its state before the hem fold is no precondition
    assert {p for p, _ in hem.pre} == {"left_hem", "left_sleeve", "right_sleeve"}
    assert dict(hem.pre)["left_hem"] == FLAT and dict(hem.pre)["left_sleeve"] != FLAT != dict(hem.pre)["right_sleeve"]
    back = load_model(save_model(model_f, tmp_path / "m.json"))
    assert back.saog.goal == saog.goal and back.saog.relations == saog.relations and back.saog.fluent == saog.fluent
    assert back.caog["left_hem+right_hem"].fluents.pre == hem.pre
    obj = model_to_json(model_f)
    assert obj["version"] == 3 and obj["saog"]["parts"]["left_sleeve"]["keypoint"] == "left_sleeve"
    obj["saog"]["goal"]["elbow"] = "flat"
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps(obj))
    with pytest.raises(LearnerError, match="saog.goal: 'elbow' is not a part"):
        load_model(bad)
    obj["saog"]["goal"].pop("elbow")
    obj["saog"]["goal"]["left_sleeve"] = "folded"
    bad.write_text(json.dumps(obj))
    with pytest.raises(LearnerError, match="saog.goal.left_sleeve"):
        load_model(bad)


def test_registration_finds_a_pushed_garment_and_ignores_the_folded_part():
    rest = grid_points(np.asarray(TSHIRT.outline), 0.03)
    weights = np.full(len(rest), 1.0 / len(rest))
    moved = RigidTransform.from_components([0.04, -0.03, 0.0], Rotation.from_euler("z", 7, degrees=True))
    now = moved.apply(np.column_stack([rest, np.zeros(len(rest))]))[:, :2]
    folded = rest[:, 0] < -0.20  # a sleeve folded over x = -0.15: each node 10 cm or more from its place
    mirrored = [-1.0, 1.0] * rest[folded] + [-0.30, 0.0]
    now[folded] = moved.apply(np.column_stack([mirrored, np.zeros(folded.sum())]))[:, :2]
    found, inliers = register(rest, now, weights)
    t, r = found.as_components()
    np.testing.assert_allclose(t[:2], [0.04, -0.03], atol=1e-9)
    assert r.as_euler("xyz", degrees=True)[2] == pytest.approx(7.0, abs=1e-6)
    assert not inliers[folded].any() and inliers[~folded].all()
    angle, shift = kabsch_2d(rest, rest + [0.1, 0.0])
    assert angle == pytest.approx(0.0, abs=1e-12) and shift == pytest.approx([0.1, 0.0])


def test_the_fold_line_of_mirrored_nodes_is_the_mirror():
    rest = grid_points(np.asarray(TSHIRT.outline), 0.03)
    line_x = -0.10
    moved = rest[:, 0] < line_x
    now = rest.copy()
    now[moved, 0] = 2 * line_x - rest[moved, 0]
    (x0, y0), (x1, y1) = fold_line(rest, now, moved, np.ones(len(rest)))
    assert x0 == pytest.approx(line_x) and x1 == pytest.approx(line_x) and abs(y1 - y0) > 1.0
    assert fold_line(rest, rest, np.zeros(len(rest), dtype=bool), np.ones(len(rest))) is None


def test_node_weights_share_the_mesh_area():
    from teleop_aog.robot.mesh import triangulate

    mesh = triangulate(TSHIRT, 0.04)
    w = node_weights(mesh.vertices, mesh.triangles)
    assert w.sum() == pytest.approx(1.0) and (w > 0).all()
