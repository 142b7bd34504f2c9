"""The task grammar and the demonstrator's configuration checks: every error branch once."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from teleop_aog.fixtures.errors import FixturesError
from teleop_aog.fixtures.grammar import (
    default_task,
    load_task,
    packaged_task,
    parse_task,
    sample_sequence,
    sequence_probabilities,
)
from teleop_aog.fixtures.synth import SynthConfig, check_config
from teleop_aog.robot.garments import GARMENTS

SHIRT = GARMENTS["t-shirt"]


def test_packaged_task_is_the_documented_t_shirt_task():
    task = packaged_task(SHIRT)
    probs = sequence_probabilities(task)
    assert sum(probs.values()) == pytest.approx(1.0)
    assert probs[("left_sleeve", "right_sleeve", "left_hem+right_hem")] == pytest.approx(0.7 * 0.6)
    assert probs[("right_sleeve", "left_sleeve", "left_hem+right_hem", "left_chest")] == pytest.approx(0.3 * 0.4)
    assert task.labels <= {f.label for f in SHIRT.folds}


@pytest.mark.parametrize("name", sorted(set(GARMENTS) - {"t-shirt"}))
def test_other_garments_get_a_task_over_their_folds(name):
    garment = GARMENTS[name]
    task = packaged_task(garment)
    assert task.labels == {f.label for f in garment.folds}
    assert sum(sequence_probabilities(task).values()) == pytest.approx(1.0)
    rng = np.random.default_rng(0)
    draws = [sample_sequence(task, rng) for _ in range(2000)]
    assert all(sorted(d) == sorted(task.labels) for d in draws)


def test_sampling_matches_the_exact_probabilities():
    task = packaged_task(SHIRT)
    rng = np.random.default_rng(4)
    n = 4000
    draws = [sample_sequence(task, rng) for _ in range(n)]
    for seq, p in sequence_probabilities(task).items():
        assert abs(draws.count(seq) / n - p) < 4 * np.sqrt(p * (1 - p) / n)


def test_unordered_without_orders_is_uniform():
    doc = {"steps": [{"kind": "unordered", "labels": ["left_sleeve", "right_sleeve"]}]}
    probs = sequence_probabilities(parse_task(doc, SHIRT, source="t"))
    assert probs == {("left_sleeve", "right_sleeve"): 0.5, ("right_sleeve", "left_sleeve"): 0.5}
    assert default_task(GARMENTS["towel"]).steps[0].orders == ((("bottom_left+bottom_right",), 1.0),)


GOOD_UNORDERED = {"kind": "unordered", "labels": ["left_sleeve", "right_sleeve"]}


@pytest.mark.parametrize(
    ("doc", "needle"),
    [
        ([], "expected a JSON object, got list"),
        ({"garment": "towel", "steps": []}, "task is for garment 'towel'"),
        ({"steps": []}, "'steps' must be a non-empty list"),
        ({"steps": [3]}, "steps[0]: expected an object, got int"),
        ({"steps": [{"kind": "twist"}]}, "kind must be action, unordered or optional"),
        ({"steps": [{"kind": "action", "label": "collar"}]}, "'collar' is not a fold of the garment"),
        ({"steps": [{"kind": "optional", "label": "left_chest", "p": 1.5}]}, "probability must be a number in [0, 1]"),
        ({"steps": [{"kind": "optional", "label": "left_chest", "p": True}]}, "probability must be a number"),
        ({"steps": [{"kind": "unordered", "labels": ["left_sleeve"]}]}, "at least two fold labels"),
        ({"steps": [{"kind": "unordered", "labels": ["left_sleeve", "left_sleeve"]}]}, "a label is listed twice"),
        ({"steps": [{**GOOD_UNORDERED, "orders": []}]}, "'orders' must map"),
        ({"steps": [{**GOOD_UNORDERED, "orders": {"left_sleeve": 1.0}}]}, "is not a permutation of"),
        (
            {"steps": [{**GOOD_UNORDERED, "orders": {"left_sleeve right_sleeve": 0.5, "right_sleeve left_sleeve": 0.2}}]},
            "order probabilities sum to 0.7, expected 1",
        ),
    ],
)
def test_malformed_tasks_are_one_line_errors_naming_the_file(tmp_path, doc, needle):
    path = tmp_path / "task.json"
    path.write_text(json.dumps(doc))
    with pytest.raises(FixturesError) as err:
        load_task(path, SHIRT)
    text = str(err.value)
    assert text.startswith(str(path)) and needle in text and "\n" not in text


def test_unreadable_and_non_json_task_files(tmp_path):
    with pytest.raises(FixturesError, match="cannot read task file"):
        load_task(tmp_path / "missing.json", SHIRT)
    bad = tmp_path / "bad.json"
    bad.write_bytes(b"\xff\xfe not json")
    with pytest.raises(FixturesError, match="not valid JSON"):
        load_task(bad, SHIRT)


@pytest.mark.parametrize(
    ("changes", "needle"),
    [
        ({"scenes": ("A", "Q")}, "unknown scene Q"),
        ({"scenes": ()}, "unknown scene (none)"),
        ({"garment": "sock"}, "unknown garment 'sock'"),
        ({"demos": 0}, "--demos and --subjects must be at least 1"),
        ({"subjects": 0}, "--demos and --subjects must be at least 1"),
        ({"seed": -1}, "--seed must be >= 0"),
        ({"rate": 0.0}, "--rate must be > 0"),
        ({"start_ns": -5}, "--start-ns must be >= 0"),
        ({"rig": "a/b"}, "--rig 'a/b'"),
        ({"rig": ""}, "--rig ''"),
        ({"task": Path("/nonexistent/task.json")}, "/nonexistent/task.json: cannot read task file"),
    ],
)
def test_bad_configurations(changes, needle):
    with pytest.raises(FixturesError) as err:
        check_config(SynthConfig(**changes))
    assert needle in str(err.value)
