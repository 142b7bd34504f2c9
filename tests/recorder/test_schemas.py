"""Schemas: key -> schema mapping, schema files, validation verdicts and reasons."""

import json

import pytest
from helpers_mcap import T0_NS, event_payload, input_payload, pose_payload, scene_payload, tf_payload

from teleop_aog.recorder import schemas
from teleop_aog.recorder.errors import RecorderError


def test_schema_files_are_json_schemas_with_their_titles():
    for name in schemas.SCHEMA_NAMES:
        doc = json.loads(schemas.schema_bytes(name))
        assert doc["title"] == name
        assert doc["type"] == "object"


def test_foxglove_schemas_carry_foxglove_fields_and_allow_seq():
    pose = json.loads(schemas.schema_bytes("foxglove.PoseInFrame"))
    assert set(pose["properties"]) >= {"timestamp", "frame_id", "pose"}
    assert pose["properties"]["pose"]["properties"]["orientation"]["required"] == ["x", "y", "z", "w"]
    tf = json.loads(schemas.schema_bytes("foxglove.FrameTransform"))
    assert set(tf["required"]) == {"timestamp", "parent_frame_id", "child_frame_id", "translation", "rotation"}
    assert pose.get("additionalProperties", True) is not False  # seq and future fields pass


def test_unknown_schema_name_is_a_recorder_error():
    with pytest.raises(RecorderError, match="unknown schema"):
        schemas.schema_bytes("teleop.Nope")


@pytest.mark.parametrize(
    ("name", "payload"),
    [
        ("foxglove.PoseInFrame", pose_payload(3, T0_NS)),
        ("teleop.ControllerInput", input_payload(3, T0_NS, hand="right", grip=0.7)),
        ("teleop.Event", event_payload(0, T0_NS, "grasp", hand="left", data={"point": [0, 1, 2]})),
        ("teleop.Event", event_payload(1, T0_NS, "episode_start")),
        ("teleop.SceneInfo", scene_payload(0, T0_NS)),
        ("foxglove.FrameTransform", tf_payload(0, T0_NS)),
    ],
)
def test_valid_messages_pass(name, payload):
    obj, reason = schemas.validate(name, payload)
    assert reason is None
    assert obj == json.loads(payload)


def _pose_with(**changes):
    obj = json.loads(pose_payload(0, T0_NS))
    for path, value in changes.items():
        *parents, leaf = path.split("__")
        node = obj
        for p in parents:
            node = node[p]
        if value is ...:
            del node[leaf]
        else:
            node[leaf] = value
    return json.dumps(obj).encode()


@pytest.mark.parametrize(
    ("payload", "expected"),
    [
        (b"{not json", "not JSON"),
        (b'{"timestamp": {"sec": 1, "nsec": 2}, "frame_id": "a", "pose": {"position": {"x": NaN, "y": 0, "z": 0}, "orientation": {"x": 0, "y": 0, "z": 0, "w": 1}}}', "NaN"),
        (b'{"x": Infinity}', "Infinity"),
        (_pose_with(pose__position__x="a"), "pose.position.x"),
        (_pose_with(pose__orientation=...), "orientation"),
        (_pose_with(timestamp__nsec=2_000_000_000), "timestamp.nsec"),
        (_pose_with(frame_id=3), "frame_id"),
        (b"[1, 2, 3]", "not of type 'object'"),
        (b"\xff\xfe junk", "not JSON"),
        (b"x" * 1_000_000, "not JSON"),
        (b"[" * 1_000_000, "nested too deeply"),
    ],
)
def test_invalid_poses_fail_with_a_short_reason(payload, expected):
    obj, reason = schemas.validate("foxglove.PoseInFrame", payload)
    assert obj is None
    assert expected in reason
    assert "\n" not in reason and len(reason) <= 160


def test_controller_input_ranges_and_event_kinds_are_enforced():
    inp = json.loads(input_payload(0, T0_NS))
    inp["grip"] = 1.5
    assert "grip" in schemas.validate("teleop.ControllerInput", json.dumps(inp).encode())[1]
    inp["grip"], inp["hand"] = 0.5, "middle"
    assert "hand" in schemas.validate("teleop.ControllerInput", json.dumps(inp).encode())[1]
    ev = json.loads(event_payload(0, T0_NS, "grasp"))
    ev["kind"] = "explode"
    assert "kind" in schemas.validate("teleop.Event", json.dumps(ev).encode())[1]
    scene = json.loads(scene_payload(0, T0_NS))
    scene["features"]["trajectory"] = "teleported"
    assert "features.trajectory" in schemas.validate("teleop.SceneInfo", json.dumps(scene).encode())[1]
    del scene["garment"]
    assert "garment" in schemas.validate("teleop.SceneInfo", json.dumps(scene).encode())[1]


def test_explain_false_gives_the_fast_validators_reason():
    obj, reason = schemas.validate("teleop.Event", b'{"kind": 3}', explain=False)
    assert obj is None and "must contain" in reason and "timestamp" in reason
