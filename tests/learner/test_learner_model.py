"""The learning pipeline on built episodes, and model.json round trip and validation."""

from __future__ import annotations

import dataclasses
import json
import random

import jsonschema
import matplotlib.image
import numpy as np
import pytest
from test_learner_episodes import SEQ, build_episode, landing

from teleop_aog.learner.errors import LearnerError
from teleop_aog.learner.figures import write_figures
from teleop_aog.learner.learn import LearnOptions, learn_from_episodes
from teleop_aog.learner.model import (
    ModelKetf,
    SceneConditions,
    SceneFeatures,
    VirtualGarment,
    load_model,
    model_to_json,
    save_model,
    schema,
)
from teleop_aog.learner.pcfg import predict_next
from teleop_aog.robot.garments import TSHIRT

PHYSICAL = {
    "name": TSHIRT.name,
    "keypoints": {k: list(v) for k, v in TSHIRT.keypoints.items()},
    "roles": dict(TSHIRT.roles),
    "folds": [{"grasp": list(f.grasp), "line": [list(f.line[0]), list(f.line[1])]} for f in TSHIRT.folds],
}


def _episodes(scene, n=8):
    orders = [SEQ, [SEQ[1], SEQ[0], SEQ[2]]]
    return [build_episode(orders[i % 2], scene=scene, seed=i, episode=i) for i in range(n)]


@pytest.fixture(scope="module")
def model_f():
    return learn_from_episodes(_episodes("F"), LearnOptions(physical=PHYSICAL, physical_source="tshirt.json"))


def test_scene_f_knowledge(model_f):
    m = model_f
    assert m.scene == "F" and sorted(m.actions) == sorted(set(SEQ))
    sleeve = m.actions["left_sleeve"].parts["left_sleeve"]
    np.testing.assert_allclose(sleeve.start.mean, TSHIRT.keypoints["left_sleeve"], atol=0.01)
    np.testing.assert_allclose(sleeve.end.mean, landing("left_sleeve", "left_sleeve"), atol=0.01)
    assert sleeve.trajectory_kind == "weighted_mean" and sleeve.n_trajectories == 8
    assert sleeve.trajectory[:, 2].max() == pytest.approx(0.1, abs=0.005)  # the demos' lift
    assert m.actions["left_hem+right_hem"].parts.keys() == {"left_hem", "right_hem"}
    assert m.caog["left_hem+right_hem"].preconditions == ("left_sleeve", "right_sleeve")
    p = predict_next(m.aog, [])
    assert p.next == {"left_sleeve": pytest.approx(0.5), "right_sleeve": pytest.approx(0.5)}
    # the demos grasp the physical keypoints within 1 cm: a small KETF, one term per point
    assert set(m.ketf.terms["left_sleeve"]) == {"left_sleeve.start", "left_sleeve.end"}
    assert 0 < m.ketf.total < 200


@pytest.mark.parametrize("scene,kind", [("A", "none"), ("B", "default_carry"), ("D", "straight"), ("E", "straight")])
def test_each_scene_uses_only_its_features(scene, kind):
    m = learn_from_episodes(_episodes(scene, n=4), LearnOptions(physical=PHYSICAL))
    part = m.actions["left_sleeve"].parts["left_sleeve"]
    assert part.trajectory_kind == kind
    if scene == "A":
        assert part.start is None and part.trajectory is None
        assert m.actions["left_sleeve"].features_used == ["procedure"]
    else:
        assert part.n_trajectories == 0 and len(part.trajectory) == 21
        np.testing.assert_allclose(part.trajectory[0, :2], part.start.mean)
        np.testing.assert_allclose(part.trajectory[-1, :2], part.end.mean)


def test_scene_a_ketf_is_larger_than_scene_f(model_f):
    a = learn_from_episodes(_episodes("A"), LearnOptions(physical=PHYSICAL))
    assert a.ketf.total > model_f.ketf.total


def test_round_trip(model_f, tmp_path):
    path = save_model(model_f, tmp_path / "m.json")
    back = load_model(path)
    assert model_to_json(back) == json.loads(path.read_text())
    assert back.aog == model_f.aog
    assert predict_next(back.aog, ["left_sleeve"]).next == predict_next(model_f.aog, ["left_sleeve"]).next
    g0, g1 = model_f.actions["left_sleeve"].parts["left_sleeve"].start, back.actions["left_sleeve"].parts["left_sleeve"].start
    np.testing.assert_allclose(g0.cov, g1.cov)
    # the segmented demonstrations come back too: labels, points and hand paths (to 1 um)
    assert [d.labels for d in back.demos] == [d.labels for d in model_f.demos] == [SEQ, [SEQ[1], SEQ[0], SEQ[2]]] * 4
    p0, p1 = model_f.demos[0].actions[0].parts[0], back.demos[0].actions[0].parts[0]
    assert p1.keypoint == p0.keypoint == "left_sleeve" and p1.hand == p0.hand
    np.testing.assert_allclose(p1.start, p0.start, atol=1e-6)
    np.testing.assert_allclose(p1.path, p0.path, atol=1e-6)
    assert len(p1.path) > 60


def _name(rng: random.Random) -> str:
    return "".join(rng.choice("abcdefghij_") for _ in range(rng.randint(1, 8)))


def _point(rng: random.Random) -> tuple[float, float]:
    return (rng.uniform(-1.0, 1.0), rng.uniform(-1.0, 1.0))


def _typed_parts(rng: random.Random) -> tuple[SceneConditions, VirtualGarment, ModelKetf | None]:
    """Random scene conditions, virtual garment and KETF, as wide as the schema allows."""
    levels = ("low", "median", "high")
    scene = SceneConditions(rng.choice(levels), rng.choice(levels), rng.random(), rng.random(),
                            SceneFeatures(rng.random() < 0.5, rng.random() < 0.5,
                                          rng.choice(("none", "predefined", "estimated", "full"))))
    keypoints = {_name(rng): _point(rng) for _ in range(rng.randint(0, 6))}
    garment = VirtualGarment(_name(rng), (rng.uniform(0.01, 2.0), rng.uniform(0.01, 2.0)), keypoints,
                             {k: _name(rng) for k in keypoints if rng.random() < 0.7},
                             None if rng.random() < 0.3 else tuple(_point(rng) for _ in range(rng.randint(0, 8))))
    if rng.random() < 0.2:
        return scene, garment, None
    labels = [_name(rng) for _ in range(rng.randint(0, 4))]
    ketf = ModelKetf(_name(rng), _name(rng), rng.uniform(1e-4, 0.1), {a: rng.uniform(0.0, 50.0) for a in labels},
                     {a: {f"{_name(rng)}.start": rng.uniform(0.0, 9.0)} for a in labels},
                     {a: tuple(_name(rng) for _ in range(rng.randint(1, 3))) for a in labels if rng.random() < 0.5},
                     rng.uniform(0.0, 200.0))
    return scene, garment, ketf


def test_typed_parts_round_trip(model_f, tmp_path):
    """Property: random scene conditions, garment and KETF -> save -> load -> equal, and saving
    what was loaded writes the same file (seeded)."""
    rng = random.Random(23)
    for i in range(30):
        scene, garment, ketf = _typed_parts(rng)
        # no S-AOG: its parts name keypoints of the learned garment, not of a random one
        model = dataclasses.replace(model_f, scene_info=scene, garment=garment, ketf=ketf, saog=None, demos=model_f.demos[:1])
        path = save_model(model, tmp_path / f"m{i}.json")
        back = load_model(path)
        assert (back.scene_info, back.garment, back.ketf) == (scene, garment, ketf), i
        assert model_to_json(back) == model_to_json(model) == json.loads(path.read_text())
        assert save_model(back, tmp_path / f"again{i}.json").read_text() == path.read_text()


def test_the_typed_parts_are_frozen_and_read_as_attributes(model_f):
    info, g, k = model_f.scene_info, model_f.garment, model_f.ketf
    assert (info.features.grasp_point, info.features.trajectory) == (True, "full")
    assert g.type == "t-shirt" and g.keypoints["left_sleeve"] == pytest.approx(TSHIRT.keypoints["left_sleeve"])
    assert k.physical == TSHIRT.name and k.source == "tshirt.json" and k.total == pytest.approx(sum(
        k.per_action[a] * model_f.actions[a].mean_count for a in k.per_action))
    for part in (info, info.features, g, k):
        with pytest.raises(dataclasses.FrozenInstanceError):
            part.type = "x"  # any field: none can be set


def test_the_schema_is_draft_2020_12_and_accepts_what_is_written(model_f):
    jsonschema.Draft202012Validator.check_schema(schema())
    jsonschema.validate(model_to_json(model_f), schema(), cls=jsonschema.Draft202012Validator)
    assert schema()["properties"]["version"]["const"] == model_to_json(model_f)["version"] == 3


def _pixels(paths):
    return {p.name: matplotlib.image.imread(p) for p in paths}


def test_figures_are_the_same_from_a_learned_and_a_loaded_model(model_f, tmp_path):
    fresh = _pixels(write_figures(model_f, tmp_path / "fresh"))
    loaded = _pixels(write_figures(load_model(save_model(model_f, tmp_path / "m.json")), tmp_path / "loaded"))
    assert sorted(fresh) == sorted(loaded) == ["F_aog.png", "F_grasp_points.png", "F_trajectories.png"]
    for name, image in fresh.items():
        assert image.size > 0 and image.shape == loaded[name].shape
    np.testing.assert_array_equal(fresh["F_aog.png"], loaded["F_aog.png"])
    # the raw points and paths drawn are the demos': without them the figures lose them; the
    # saved coordinates are rounded to 1 um, which only moves a few anti-aliased pixels
    bare = _pixels(write_figures(dataclasses.replace(model_f, demos=[]), tmp_path / "bare"))
    for name in ("F_grasp_points.png", "F_trajectories.png"):
        lost = np.abs(fresh[name] - bare[name]).mean()
        assert lost > 0 and np.abs(fresh[name] - loaded[name]).mean() < 0.01 * lost, name


def test_mixed_scenes_are_refused():
    with pytest.raises(LearnerError, match="mix scenes A, F"):
        learn_from_episodes(_episodes("F", 2) + _episodes("A", 2))


def _corrupt(tmp_path, model_f, edit):
    obj = model_to_json(model_f)
    edit(obj)
    path = tmp_path / "bad.json"
    path.write_text(json.dumps(obj))
    return path


def _sleeve(o):
    return o["actions"]["left_sleeve"]["parts"]["left_sleeve"]


def _or_node(o):
    return next(n for n in o["taog"]["nodes"] if n["kind"] == "or")


@pytest.mark.parametrize(
    "edit,message",
    [
        (lambda o: o.update(version=99), "model version 99 is not supported"),
        (lambda o: o.update(version=2), "model version 2 is not supported .expected 3."),
        (lambda o: o.update(format="x"), "not a teleop-aog model"),
        (lambda o: o["taog"]["nodes"][0]["children"].append("NOPE"), "taog: node 'S' has unknown child 'NOPE'"),
        (lambda o: o["taog"].update(root="ZZ"), "taog.root: root 'ZZ' is not a node"),
        (lambda o: o["actions"].pop("left_chest"), "differ from the knowledge"),
        (lambda o: _sleeve(o)["start"].update(cov=[[1, 0], [0, -1]]), "parts.left_sleeve.start.cov: covariance is not positive definite"),
        (lambda o: _or_node(o)["counts"].append(1), r"taog.nodes\[\d+\]: an Or-node needs one count per child"),
        (lambda o: o["taog"]["nodes"].append(o["taog"]["nodes"][-1]), r"taog.nodes\[\d+\]: duplicate node id"),
        (lambda o: o["demos"][1]["actions"][0].update(label="fold_in_three"), r"demos\[1\].actions\[0\].label: 'fold_in_three' is not an action"),
        # what the schema catches
        (lambda o: o.pop("scene"), "'scene' is a required property"),
        (lambda o: _sleeve(o)["start"].update(cov=[[1, 0]]), r"parts.left_sleeve.start.cov: \[\[1, 0\]\] is too short"),
        (lambda o: _sleeve(o)["trajectory"].update(kind="full"), "parts.left_sleeve.trajectory.kind: 'full' is not one of"),
        (lambda o: _sleeve(o)["trajectory"].update(kind="none"), "parts.left_sleeve.trajectory.points: expected null, got array"),
        (lambda o: _or_node(o)["counts"].__setitem__(0, 0), r"taog.nodes\[\d+\].counts\[0\]: 0 is less than the minimum of 1"),
        (lambda o: o["actions"]["left_chest"].update(count="4"), "actions.left_chest.count: expected integer, got string"),
        (lambda o: o["demos"][0]["actions"][0]["parts"][0]["path"][3].append(1.0), r"demos\[0\].actions\[0\].parts\[0\].path\[3\]: .* is too long"),
    ],
)
def test_bad_models_are_refused(tmp_path, model_f, edit, message):
    path = _corrupt(tmp_path, model_f, edit)
    with pytest.raises(LearnerError, match=message) as caught:
        load_model(path)
    text = str(caught.value)
    assert text.startswith(f"{path}: ") and "\n" not in text and len(text) < 300, text


def test_cyclic_graph_is_refused(tmp_path, model_f):
    def cycle(o):
        child = next(n for n in o["taog"]["nodes"] if n["kind"] == "or")
        child["children"].append("S")
        child["counts"].append(1)

    with pytest.raises(LearnerError, match="cycle"):
        load_model(_corrupt(tmp_path, model_f, cycle))


def test_unreadable_model_files(tmp_path):
    with pytest.raises(LearnerError, match="no such file"):
        load_model(tmp_path / "missing.json")
    (tmp_path / "empty.json").write_text("")
    with pytest.raises(LearnerError, match="empty file"):
        load_model(tmp_path / "empty.json")
    (tmp_path / "junk.json").write_text("{not json")
    with pytest.raises(LearnerError, match="not JSON"):
        load_model(tmp_path / "junk.json")
    (tmp_path / "nan.json").write_text('{"format": "teleop-aog.model", "version": 2, "x": NaN}')
    with pytest.raises(LearnerError, match="not JSON .NaN is not a JSON value"):
        load_model(tmp_path / "nan.json")
