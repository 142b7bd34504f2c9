"""recorder.messages, the one decoder: keys, typed decoding judged by the JSON Schemas, encoding.

The typed decoders (msgspec structs mirroring the schemas) are the per-message path of the
recorder and of every reader. They must be *sound*: a payload they accept is valid against its
JSON Schema and decodes to what ``json.loads`` reads. And :func:`decode` must be *complete*:
every payload the schema accepts decodes (through the lenient path where the typed decoder
refuses it), except numbers that overflow a float64. Seeded random mutations of valid payloads
and hand-picked traps hunt for counterexamples on every schema.
"""

import json
import random

import msgspec
import numpy as np
import pytest
from helpers_mcap import (
    T0_NS,
    encode,
    event_payload,
    input_payload,
    pose_payload,
    scene_payload,
    small_episode,
    tf_payload,
    write_recording,
)
from scipy.spatial.transform import RigidTransform, Rotation

from teleop_aog.recorder import messages, reader, schemas
from teleop_aog.recorder.errors import RecorderError
from teleop_aog.recorder.messages import FAST_DECODE, MESSAGE_TYPES, InvalidMessage, decode, parse_key
from teleop_aog.recorder.writer import EpisodeWriter, WriterConfig

POSE, INPUT, TF, EVENT, SCENE, GAP, IMAGE = ("foxglove.PoseInFrame", "teleop.ControllerInput", "foxglove.FrameTransform",
                                             "teleop.Event", "teleop.SceneInfo", "teleop.Gap", "foxglove.CompressedImage")
FIXTURE = "fixtures/recordings/towel/F_000.mcap"

SEEDS = {
    POSE: [
        pose_payload(7, T0_NS + 123, position=(0.1234567, -1.2345678, 1e-05), orientation=(0.0, 0.7071067, -0.0, 0.7071067)),
        b'{"timestamp":{"sec":1603634400,"nsec":0},"frame_id":"vr_world","pose":{"position":{"x":-0.0916,"y":1.6384,'
        b'"z":0.0792},"orientation":{"x":-0.5147,"y":-0.0796,"z":-0.0481,"w":0.8523}},"seq":0}',
        b'{"timestamp":{"sec":0,"nsec":999999999},"frame_id":"","pose":{"position":{"x":1,"y":2E+3,"z":-3.5e-2},'
        b'"orientation":{"x":0,"y":0,"z":0,"w":1}}}',  # no seq: optional in Foxglove's schema
        b'{"timestamp":{},"frame_id":"x","pose":{"position":{"x":1,"y":2,"z":3},"orientation":{"x":0,"y":0,"z":0,"w":1}}}',
    ],
    INPUT: [
        input_payload(3, T0_NS, hand="right", grip=0.75, trigger=1.0),
        b'{"timestamp":{"sec":1603634400,"nsec":11111111},"hand":"left","seq":12,"trigger":0.0000,"grip":1.0000,'
        b'"buttons":{"a":false,"b":true,"x":false,"y":false,"thumbstick":false,"menu":true},"thumbstick":{"x":-0.000,"y":1.000}}',
    ],
    TF: [tf_payload(2, T0_NS + 5)],
    EVENT: [
        event_payload(4, T0_NS, "grasp", hand="left", data={"point": [0.1, 0.8, -0.5]}),
        event_payload(5, T0_NS, "episode_end", episode=3),
    ],
    SCENE: [scene_payload(0, T0_NS)],
    GAP: [encode({"timestamp": {"sec": 1700000020, "nsec": 5}, "stream": "teleop/rig0/head/pose", "first_seq": 901,
                  "last_seq": 2250, "count": 1350, "start": {"sec": 1700000005, "nsec": 0},
                  "end": {"sec": 1700000020, "nsec": 1}, "seq": 0})],
    IMAGE: [
        b'{"timestamp":{"sec":1700000000,"nsec":33333333},"frame_id":"head_optical","data":"/9j/4AAQSkZJRgABAQ==",'
        b'"format":"jpeg","seq":3}',
        b'{"timestamp":{"sec":0,"nsec":0},"frame_id":"","data":"","format":"png"}',  # no seq: optional
    ],
}

# tokens a mutation puts in place of a number, a literal or a string
TRAPS = [
    b"NaN", b"Infinity", b"-Infinity", b"1e999", b"-1e999", b"1E400", b"9" * 400 + b".5", b"1" * 5000,
    b"01", b"-0", b"-", b"1.", b".5", b"1e", b"1e+", b"0x10", b"+1", b"1_000", b"2", b"-1", b"1.0000001",
    b"-1.0000001", b"0.99999999999999999", b"1e-400", b"1.5", b"1e2", b"-2e-1", b"1000000000", b"999999999",
    b"10000000000000000000", b"1.0", b"0.0", b'"1"', b"true", b"false", b"null", b"[]", b"{}", b'"left"', b'"right"',
    b'"middle"', b'"grasp"', b'"A"', b'"vr\\u005fworld"', '"w\u00f6rld"'.encode(), b'"a\\"b"', b'"\x01"', b'"\xff"',
    b"\xef\xbb\xbf", b"", b"[1,2]", b"[1,2,3]", b'{"a":1}',
]
ALPHABET = b' \t\n\r\f\x0b{}[]:,"\\-+.eE0123456789aflnrstux\x00\x7f\x80\xff'


def _mutate(payload: bytes, rng: random.Random) -> bytes:
    """One to three random edits: bytes, tokens, slices, whitespace."""
    out = bytearray(payload)
    for _ in range(rng.randint(1, 3)):
        i = rng.randrange(len(out) + 1)
        j = min(len(out), i + rng.randint(1, 12))
        op = rng.randrange(7)
        if op == 0:  # replace a byte
            out[i:i + 1] = bytes([rng.choice(ALPHABET)])
        elif op == 1:  # insert a byte
            out[i:i] = bytes([rng.choice(ALPHABET)])
        elif op == 2:  # delete a run
            del out[i:j]
        elif op == 3:  # replace a run with a trap token
            out[i:j] = rng.choice(TRAPS)
        elif op == 4:  # duplicate a run (duplicate keys, doubled digits)
            out[i:i] = out[i:j]
        elif op == 5:  # JSON whitespace, which is valid anywhere between tokens
            out[i:i] = rng.choice([b" ", b"\n", b"\t", b"\r\n  "])
        else:  # a value replaced by a trap, keeping the structure
            value_start = payload.find(b":", rng.randrange(len(payload))) + 1
            if value_start > 0:
                end = value_start
                while end < len(out) and out[end:end + 1] not in (b",", b"}"):
                    end += 1
                out[value_start:end] = rng.choice(TRAPS)
    return bytes(out)


def _typed(name: str, payload: bytes):
    """The typed decoder's message, or None where it refuses."""
    try:
        return FAST_DECODE[name](payload)
    except (msgspec.DecodeError, UnicodeDecodeError):
        return None


def _same_values(decoded, parsed) -> bool:
    """The decoded members equal the parsed JSON's (numerically: 1 == 1.0), members the
    message does not know left aside."""
    if isinstance(decoded, dict):
        return isinstance(parsed, dict) and all(k in parsed and _same_values(v, parsed[k]) for k, v in decoded.items())
    if isinstance(decoded, (list, tuple)):
        return isinstance(parsed, list) and len(decoded) == len(parsed) and all(map(_same_values, decoded, parsed))
    return decoded == parsed and type(decoded) is not bool or decoded is parsed


def _check(name: str, payload: bytes) -> tuple[bool, bool]:
    """Soundness and completeness for one payload; returns (typed accepted, schema accepted)."""
    typed = _typed(name, payload)
    obj, reason = schemas.validate(name, payload, explain=False)
    if typed is not None:
        assert reason is None, f"typed decoder accepted what the schema rejects ({reason}): {payload!r}"
        assert typed == msgspec.convert(obj, MESSAGE_TYPES[name]), payload  # reads what json.loads reads
    if reason is None:
        decoded = decode(name, payload)  # complete: anything valid decodes, to the values json.loads reads
        assert (decoded == typed) if typed is not None else _same_values(msgspec.to_builtins(decoded), obj), payload
    else:
        with pytest.raises(InvalidMessage):
            decode(name, payload)
    return typed is not None, reason is None


@pytest.mark.parametrize("name", sorted(SEEDS))
def test_seed_payloads_decode_compact_and_spaced(name):
    for payload in SEEDS[name]:
        assert _check(name, payload) == (True, True)
        spaced = json.dumps(json.loads(payload), indent=2).encode()
        assert _check(name, spaced) == (True, True)


@pytest.mark.parametrize("name", sorted(SEEDS))
def test_random_mutations_are_sound_and_complete(name):
    rng = random.Random(f"decoder {name}")
    typed = valid_refused = 0
    for _ in range(20000):
        accepted, valid = _check(name, _mutate(rng.choice(SEEDS[name]), rng))
        typed += accepted
        valid_refused += valid and not accepted
    # the search reaches both sides of the boundary, so it could have found a false positive
    assert typed > 200, typed
    assert valid_refused > 0, "no valid payload took the lenient path: the search is too narrow"


def test_every_fixture_message_takes_the_typed_decoder():
    seen = dict.fromkeys(set(MESSAGE_TYPES) - {GAP, IMAGE}, 0)  # only a live recorder writes gaps; no camera
    for m in reader.read_messages(FIXTURE):
        if m.schema_name is not None:
            assert _typed(m.schema_name, m.data) is not None, m.data
            seen[m.schema_name] += 1
    assert all(n > 0 for n in seen.values()), seen


def _pose_text(**parts: bytes) -> bytes:
    """A compact pose with some of its values (sec, nsec, frame, x, seq) replaced verbatim."""
    values = {"sec": b"1700000000", "nsec": b"5", "frame": b'"vr_world"', "x": b"0.5", "seq": b"3", **parts}
    text = (b'{"timestamp":{"sec":<sec>,"nsec":<nsec>},"frame_id":<frame>,"pose":{"position":{"x":<x>,"y":0,"z":0},'
            b'"orientation":{"x":0,"y":0,"z":0,"w":1}},"seq":<seq>}')
    for name, value in values.items():
        text = text.replace(b"<" + name.encode() + b">", value)
    return text


GOOD = _pose_text()


@pytest.mark.parametrize(
    ("payload", "reason"),
    [
        (_pose_text(x=b"NaN"), "NaN"),
        (_pose_text(x=b"-Infinity"), "Infinity"),
        (_pose_text(x=b"1e999"), "out of range"),  # Python's json would give inf
        (_pose_text(x=b"-1E400"), "out of range"),
        (_pose_text(x=b"9" * 400 + b".0"), "out of range"),
        (_pose_text(sec=b"1" * 5000), "not JSON"),  # past Python's int-parsing limit
        (_pose_text(sec=b'"1700000000"'), "timestamp.sec"),
        (_pose_text(sec=b"-1"), "timestamp.sec"),
        (_pose_text(nsec=b"1000000000"), "timestamp.nsec"),
        (_pose_text(seq=b"-3"), "seq"),
        (_pose_text(seq=b"3.5"), "seq"),
        (_pose_text(seq=b"null"), "seq"),
        (_pose_text(frame=b"3"), "frame_id"),
        (_pose_text(x=b'"0.5"'), "pose.position.x"),
        (_pose_text(x=b"true"), "pose.position.x"),
        (_pose_text(x=b"null"), "pose.position.x"),
        (_pose_text(frame=b'"a\x01b"'), "not JSON"),  # a raw control character
        (_pose_text(frame=b'"\xff"'), "not JSON"),  # not UTF-8
        (GOOD + b"x", "not JSON"),
        (GOOD + b"}", "not JSON"),
        (GOOD[:-1], "not JSON"),
        (b"\xef\xbb\xbf" + GOOD, "not JSON"),
        (GOOD.replace(b",", b"\x0c,", 1), "not JSON"),  # form feed is no JSON whitespace
        (GOOD.replace(b"0.5", b"01"), "not JSON"),
        (b"[]", "(message)"),
    ],
)
def test_traps_are_refused_with_a_reason_naming_the_field(payload, reason):
    assert _typed(POSE, payload) is None
    with pytest.raises(InvalidMessage) as info:
        decode(POSE, payload)
    assert reason in info.value.reason and "\n" not in info.value.reason


@pytest.mark.parametrize(
    "payload",
    [
        _pose_text(frame=b'"vr\\u005fworld"'),  # a unicode escape
        _pose_text(frame='"w\u00f6rld"'.encode()),  # raw UTF-8
        GOOD.replace(b'"frame_id"', b'"extra":1,"frame_id"'),  # an unknown member
        GOOD.replace(b'"sec":1700000000,"nsec":5', b'"nsec":5,"sec":1700000000'),  # another member order
        _pose_text(x=b"1e100").replace(b'"y":0', b'"y":1e-400'),
    ],
)
def test_valid_payloads_in_other_shapes_take_the_typed_decoder(payload):
    assert _check(POSE, payload) == (True, True)


def test_integral_floats_are_integers_by_the_schema_and_decode_leniently():
    payload = _pose_text(sec=b"1700000000.0", seq=b"3.0")  # 2020-12: an integral number is an integer
    assert _check(POSE, payload) == (False, True)
    message = decode(POSE, payload)
    assert message.timestamp.sec == 1700000000 and type(message.timestamp.sec) is int and message.seq == 3


@pytest.mark.parametrize(
    ("change", "field"),
    [
        ({"trigger": 1.5}, "trigger"),
        ({"grip": -0.25}, "grip"),
        ({"grip": 1.0001}, "grip"),
        ({"thumbstick": {"x": -1.5, "y": 0.0}}, "thumbstick.x"),
        ({"hand": "middle"}, "hand"),
        ({"buttons": {"a": "true", "b": False, "x": False, "y": False, "thumbstick": False, "menu": False}}, "buttons.a"),
        ({"seq": None}, "seq"),
    ],
)
def test_controller_input_ranges(change, field):
    payload = encode({**json.loads(input_payload(1, T0_NS)), **change})
    assert _check(INPUT, payload) == (False, False)
    with pytest.raises(InvalidMessage, match=field.replace(".", r"\.")):
        decode(INPUT, payload)


def test_teleop_times_require_both_members_foxglove_times_neither():
    no_stamp_input = encode({**json.loads(input_payload(1, T0_NS)), "timestamp": {"sec": 5}})
    with pytest.raises(InvalidMessage, match="nsec"):
        decode(INPUT, no_stamp_input)
    pose = decode(POSE, _pose_text().replace(b'"sec":1700000000,"nsec":5', b""))
    assert pose.timestamp.ns is None and pose.seq == 3


def test_stamps_in_ns_and_past_mcap_times():
    assert decode(POSE, GOOD).timestamp.ns == 1_700_000_000_000_000_005
    assert decode(POSE, _pose_text(sec=b"100000000000000000")).timestamp.ns is None  # past uint64 ns
    assert messages.Time.from_ns(T0_NS + 7) == messages.Time(sec=T0_NS // 10**9, nsec=7)


@pytest.mark.parametrize(
    ("key", "parsed", "schema"),
    [
        ("teleop/rig0/head/pose", ("rig0", "head", "pose"), POSE),
        ("teleop/rig0/left/input", ("rig0", "left", "input"), INPUT),
        ("teleop/rig0/events", ("rig0", None, "events"), EVENT),
        ("teleop/rig0/scene", ("rig0", None, "scene"), SCENE),
        ("teleop/rig0/tf", ("rig0", None, "tf"), TF),
        ("teleop/rig0/camera/head/image", ("rig0", "camera/head", "image"), IMAGE),
        ("teleop/rig0/camera/depth", ("rig0", "camera", "depth"), None),
        ("other/rig0/head/pose", None, None),
        ("_invalid/teleop/rig0/head/pose", None, None),
        ("teleop//head/pose", None, None),
        ("teleop/rig0", None, None),
    ],
)
def test_keys(key, parsed, schema):
    got = parse_key(key)
    assert (tuple(got) if got else None) == parsed
    assert messages.schema_name_for_key(key) == schema
    if parsed is not None:
        assert messages.stream_key(parsed[0], parsed[2], parsed[1]) == key
    assert messages.key_of_invalid(messages.invalid_topic(key)) == key


def test_hand_of_a_key():
    assert parse_key("teleop/r/left/pose").hand == "left" and parse_key("teleop/r/head/pose").hand is None


def test_camera_of_a_key():
    assert parse_key(messages.camera_key("r", "wrist")).camera == "wrist"
    assert parse_key("teleop/r/camera/depth").camera is None and parse_key("teleop/r/head/pose").camera is None


@pytest.mark.parametrize("name", sorted(SEEDS))
def test_encode_round_trips(name):
    for payload in SEEDS[name]:
        message = decode(name, payload)
        assert decode(name, messages.encode(message)) == message
        assert json.loads(messages.encode(message)) == json.loads(payload)  # the same members and values


def test_encode_takes_numpy_scalars():
    vector = messages.Vector3(x=np.float64(0.25), y=np.float32(1.5), z=np.int64(2))
    assert messages.encode(vector) == b'{"x":0.25,"y":1.5,"z":2}'


def test_seq_of_any_payload():
    assert messages.seq_of(GOOD) == 3
    assert messages.seq_of(_pose_text(x=b"NaN", seq=b"9")) == 9  # rejected, but its seq still counts drops
    assert messages.seq_of(b'{"seq": "3"}') is None and messages.seq_of(b"[3]") is None and messages.seq_of(b"\xff") is None


def test_poses_as_rigid_transforms():
    rotation = Rotation.from_euler("xyz", [10, -20, 30], degrees=True)
    parent_from_child = RigidTransform.from_components([0.1, 0.2, 0.3], rotation)
    pose = messages.Pose.from_transform(parent_from_child)
    assert pose.orientation.w >= 0
    np.testing.assert_allclose(pose.transform().as_matrix(), parent_from_child.as_matrix(), atol=1e-12)
    np.testing.assert_allclose(pose.transform().apply([1.0, 0.0, 0.0]), rotation.apply([1.0, 0.0, 0.0]) + [0.1, 0.2, 0.3])
    rounded = messages.Pose.from_transform(parent_from_child, decimals=3)
    assert rounded.position == messages.Vector3(x=0.1, y=0.2, z=0.3)
    zero = messages.Pose(position=messages.Vector3(x=0, y=0, z=0), orientation=messages.Quaternion(x=0, y=0, z=0, w=0))
    with pytest.raises(RecorderError, match="zero quaternion"):
        zero.transform()


def test_scene_garment_from_vr_composes_calibration_and_garment_pose():
    """A point placed by hand: the garment 0.3 m along the table's x, the table +z = vr +y."""
    scene = decode(SCENE, scene_payload(0, T0_NS))
    # scene_payload: table at (0, 0.8, -0.5) in vr_world, turned -90 deg about x; garment at (0.3, 0.2, 0) on it
    garment_origin_in_vr = np.array([0.3, 0.8, -0.5 - 0.2])
    np.testing.assert_allclose(scene.garment_from_vr().apply(garment_origin_in_vr), [0, 0, 0], atol=1e-6)
    above = garment_origin_in_vr + [0.0, 0.1, 0.0]  # 10 cm up in vr_world is +z of the garment
    np.testing.assert_allclose(scene.garment_from_vr().apply(above), [0, 0, 0.1], atol=1e-6)


def test_writer_records_the_same_through_either_path(tmp_path):
    """Compact payloads take the typed decoder, integral-float ones the schema's path: same
    publish times, same drop count, and the overflowing one is kept on _invalid/."""
    key = "teleop/r/head/pose"
    fast = [pose_payload(i, T0_NS + i * 10) for i in (0, 1, 4)]
    slow = [encode({**json.loads(p), "seq": float(json.loads(p)["seq"])}) for p in fast]
    assert all(_typed(POSE, p) is None for p in slow)
    overflow = _pose_text(x=b"1e999", seq=b"5")
    stats = {}
    for label, payloads in (("fast", fast), ("slow", slow)):
        path = tmp_path / f"{label}.mcap"
        msgs = [(key, p, T0_NS + 1000 + i) for i, p in enumerate([*payloads, overflow])]
        stats[label] = write_recording(path, msgs)
        got = list(reader.read_messages(path))
        assert [m.publish_time_ns for m in got[:3]] == [T0_NS, T0_NS + 10, T0_NS + 40]
        assert [m.data for m in got] == [m[1] for m in msgs]
        assert got[3].topic == f"_invalid/{key}"
    for s in stats.values():
        assert s.drops == {key: 2} and s.invalid == {key: 1} and "out of range" in s.invalid_reasons[key]


def test_a_whole_episode_through_the_writer_matches_json(tmp_path):
    msgs = small_episode(seconds=0.5)
    path = tmp_path / "ep.mcap"
    with EpisodeWriter(path, metadata={"rig": "rig0"}, config=WriterConfig(flush_interval_s=0)) as w:
        for key, payload, t in msgs:
            w.write(key, payload, t)
    got = list(reader.read_messages(path))
    assert w.stats.total_invalid == 0 and w.stats.total_drops == 0
    for m in got:
        ts = json.loads(m.data)["timestamp"]
        assert m.publish_time_ns == ts["sec"] * 1_000_000_000 + ts["nsec"]
        assert m.decode() == decode(m.schema_name, m.data)
    sequences: dict[str, list[int]] = {}
    for m in got:
        sequences.setdefault(m.topic, []).append(m.sequence)
    assert all(seqs == list(range(len(seqs))) for seqs in sequences.values())


def test_timestamps_past_mcap_times_fall_back_to_the_arrival_time(tmp_path):
    """A valid pose may carry sec = 10**17 (schema: any integer >= 0), an invalid one sec = -5;
    neither fits MCAP's uint64 ns, so both are written with publish time = log time."""
    key = "teleop/r/head/pose"
    huge, negative = _pose_text(sec=b"100000000000000000"), _pose_text(sec=b"-5")
    stats = write_recording(tmp_path / "t.mcap", [(key, huge, T0_NS), (key, negative, T0_NS + 1)])
    assert stats.counts == {key: 1, f"_invalid/{key}": 1}
    assert [m.publish_time_ns for m in reader.read_messages(tmp_path / "t.mcap")] == [T0_NS, T0_NS + 1]
