"""The schemas' fast path is sound: it accepts only what the full validation accepts.

``recorder.schemas.fast_reader`` judges pose, input and tf payloads by one grammar each, run by
the C matcher (``recorder._grammar``) or by regular expressions, and reads ``timestamp`` and
``seq`` off the match. A miss only sends the payload to the full
:func:`recorder.schemas.validate`; a match of a payload the full path rejects, or a read that
disagrees with ``json.loads``, would record bad data as good. These tests hunt for both with
seeded random mutations of valid payloads and with hand-picked traps, on both engines, and
check that the two engines give the same answer for every mutant.
"""

import json
import random
import shutil
import sysconfig
from pathlib import Path

import pytest
from helpers_mcap import T0_NS, encode, input_payload, pose_payload, small_episode, tf_payload, write_recording

from teleop_aog.recorder import chunk_writer, reader, schemas
from teleop_aog.recorder.writer import EpisodeWriter, WriterConfig

POSE, INPUT, TF = "foxglove.PoseInFrame", "teleop.ControllerInput", "foxglove.FrameTransform"
FIXTURE = "fixtures/recordings/towel/F_000.mcap"

# what json.dumps and the fixture encoder write for the same messages, plus 7-digit numbers
SEEDS = {
    POSE: [
        pose_payload(7, T0_NS + 123, position=(0.1234567, -1.2345678, 1e-05), orientation=(0.0, 0.7071067, -0.0, 0.7071067)),
        b'{"timestamp":{"sec":1603634400,"nsec":0},"frame_id":"vr_world","pose":{"position":{"x":-0.0916,"y":1.6384,'
        b'"z":0.0792},"orientation":{"x":-0.5147,"y":-0.0796,"z":-0.0481,"w":0.8523}},"seq":0}',
        b'{"timestamp":{"sec":0,"nsec":999999999},"frame_id":"","pose":{"position":{"x":1,"y":2E+3,"z":-3.5e-2},'
        b'"orientation":{"x":0,"y":0,"z":0,"w":1}}}',  # no seq: optional in Foxglove's schema
    ],
    INPUT: [
        input_payload(3, T0_NS, hand="right", grip=0.75, trigger=1.0),
        b'{"timestamp":{"sec":1603634400,"nsec":11111111},"hand":"left","seq":12,"trigger":0.0000,"grip":1.0000,'
        b'"buttons":{"a":false,"b":true,"x":false,"y":false,"thumbstick":false,"menu":true},"thumbstick":{"x":-0.000,"y":1.000}}',
    ],
    TF: [tf_payload(2, T0_NS + 5)],
}

# tokens a mutation puts in place of a number, a literal or a string
TRAPS = [
    b"NaN", b"Infinity", b"-Infinity", b"1e999", b"-1e999", b"1E400", b"9" * 400 + b".5", b"1" * 5000,
    b"01", b"-0", b"-", b"1.", b".5", b"1e", b"1e+", b"0x10", b"+1", b"1_000", b"2", b"-1", b"1.0000001",
    b"-1.0000001", b"0.99999999999999999", b"1e-400", b"1.5", b"1e2", b"-2e-1", b"1000000000", b"999999999",
    b"10000000000000000000", b'"1"', b"true", b"false", b"null", b"[]", b"{}", b'"left"', b'"right"', b'"middle"',
    b'"vr\\u005fworld"', '"w\u00f6rld"'.encode(), b'"a\\"b"', b'"\x01"', b'"\xff"', b"\xef\xbb\xbf", b"",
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


def _json_fields(obj: dict) -> tuple[int, int, int | None]:
    return obj["timestamp"]["sec"], obj["timestamp"]["nsec"], obj.get("seq")


ENGINES = [
    "regex",
    pytest.param("c", marks=pytest.mark.skipif(schemas._grammar is None, reason="recorder._grammar is not built")),
]


def _assert_sound(name: str, payload: bytes, engine: str = schemas.FAST_ENGINE) -> bool:
    """If the fast path accepts ``payload``, the full path does and both read the same."""
    fields = schemas.fast_reader(name, engine)(payload)
    if fields is None:
        return False
    obj, reason = schemas.validate(name, payload)
    assert reason is None, f"fast path accepted what the full path rejects ({reason}): {payload!r}"
    assert fields == _json_fields(json.loads(payload)), payload
    for value in fields:
        assert value is None or type(value) is int
    return True


@pytest.mark.parametrize("engine", ENGINES)
@pytest.mark.parametrize("name", sorted(SEEDS))
def test_seed_payloads_take_the_fast_path_and_read_as_json_does(name, engine):
    for payload in SEEDS[name]:
        assert schemas.validate(name, payload)[1] is None
        assert _assert_sound(name, payload, engine)
        spaced = json.dumps(json.loads(payload), indent=2).encode()  # ", " and ": " and newlines
        assert _assert_sound(name, spaced, engine)


@pytest.mark.parametrize("engine", ENGINES)
@pytest.mark.parametrize("name", sorted(SEEDS))
def test_random_mutations_never_pass_the_fast_path_unless_valid(name, engine):
    rng = random.Random(f"fast-path {name}")
    accepted = rejected_valid = 0
    for i in range(20000):
        mutant = _mutate(rng.choice(SEEDS[name]), rng)
        if _assert_sound(name, mutant, engine):
            accepted += 1
        elif i % 10 == 0 and schemas.validate(name, mutant, explain=False)[1] is None:
            rejected_valid += 1  # a miss: only costs time
    # the search reaches both sides of the boundary, so it could have found a false positive
    assert accepted > 500, accepted
    assert rejected_valid > 0


@pytest.mark.skipif(schemas._grammar is None, reason="recorder._grammar is not built")
@pytest.mark.parametrize("name", sorted(SEEDS))
def test_the_c_matcher_and_the_regular_expressions_agree_on_every_mutant(name):
    """Same verdict and same fields for 60,000 mutants (twice mutated: further from the seeds),
    buffers other than bytes included."""
    c, regex = schemas.fast_reader(name, "c"), schemas.fast_reader(name, "regex")
    rng = random.Random(f"engines {name}")
    matched = 0
    for i in range(60000):
        mutant = _mutate(rng.choice(SEEDS[name]), rng)
        if i % 2:
            mutant = _mutate(mutant, rng)
        expected = regex(mutant)
        assert c(mutant) == expected, mutant
        matched += expected is not None
        if i % 1000 == 0:
            assert c(bytearray(mutant)) == c(memoryview(mutant)) == expected
    assert matched > 500, matched


def test_the_c_fast_path_is_built_where_there_is_a_compiler():
    """setup.py builds both C parts as optional; on a machine with cc and Python's headers (this
    project's machines) an install without them would quietly be ~2 us a message slower."""
    headers = Path(sysconfig.get_paths()["include"], "Python.h")
    if shutil.which("cc") is None or not headers.exists():
        pytest.skip("no C compiler or no Python headers here: the pure-Python parts are the ones in use")
    assert schemas._grammar is not None, "pip install -e . did not build recorder._grammar (see its build log)"
    assert schemas.FAST_ENGINE == "c"
    assert chunk_writer.ChunkBuffer is not chunk_writer._PyChunkBuffer, "recorder._chunk was not built"


@pytest.mark.skipif(schemas._grammar is None, reason="recorder._grammar is not built")
def test_the_c_matcher_refuses_malformed_programs_and_payloads():
    grammar = schemas._grammar.Grammar
    good = schemas._program(schemas._FAST_GRAMMARS[POSE])
    for bad in (good[:-1], good[:5], b"\x09", b"\x02\x63\x00", b"\x04\xff\xff" + good, b"\x01\x05ab"):
        with pytest.raises(ValueError, match="malformed grammar program"):
            grammar(bad)
    with pytest.raises(TypeError):
        grammar("text")
    read = grammar(good).read
    with pytest.raises(TypeError):
        read("a str is no payload")
    assert read(b"") is None and read(GOOD[:40]) is None
    assert read(GOOD) == (1700000000, 5, 3)


def test_every_fixture_pose_input_and_tf_takes_the_fast_path():
    by_suffix = {"pose": POSE, "input": INPUT, "tf": TF}
    seen = dict.fromkeys(by_suffix.values(), 0)
    for m in reader.read_messages(FIXTURE):
        name = by_suffix.get(m.topic.rsplit("/", 1)[-1])
        if name is not None:
            assert _assert_sound(name, m.data), m.data
            seen[name] += 1
    assert all(n > 0 for n in seen.values()), seen


def _pose_text(**parts: bytes) -> bytes:
    """A compact pose with some of its values (sec, nsec, frame, x, seq) replaced verbatim."""
    values = {"sec": b"1700000000", "nsec": b"5", "frame": b'"vr_world"', "x": b"0.5", "seq": b"3", **parts}
    return (b'{"timestamp":{"sec":<sec>,"nsec":<nsec>},"frame_id":<frame>,"pose":{"position":{"x":<x>,"y":0,"z":0},'
            b'"orientation":{"x":0,"y":0,"z":0,"w":1}},"seq":<seq>}').replace(b"<sec>", values["sec"]).replace(
        b"<nsec>", values["nsec"]).replace(b"<frame>", values["frame"]).replace(b"<x>", values["x"]).replace(
        b"<seq>", values["seq"])


GOOD = _pose_text()


@pytest.mark.parametrize(
    ("payload", "full_verdict"),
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
        (_pose_text(frame=b"3"), "frame_id"),
        (_pose_text(x=b'"0.5"'), "pose.position.x"),
        (_pose_text(x=b"true"), "pose.position.x"),
        (_pose_text(x=b"null"), "pose.position.x"),
        (_pose_text(frame=b'"a\x01b"'), "not JSON"),  # a raw control character
        (_pose_text(frame=b'"\xff"'), "not JSON"),  # not UTF-8
        (GOOD + b"x", "not JSON"),
        (GOOD + b"}", "not JSON"),
        (GOOD + b"\x00", "not JSON"),
        (GOOD[:-1], "not JSON"),
        (b"\xef\xbb\xbf" + GOOD, "not JSON"),
        (GOOD.replace(b",", b"\x0c,", 1), "not JSON"),  # form feed is no JSON whitespace
        (GOOD.replace(b"0.5", b"01"), "not JSON"),
        (GOOD.replace(b"0.5", b".5"), "not JSON"),
    ],
)
@pytest.mark.parametrize("engine", ENGINES)
def test_traps_are_missed_by_the_fast_path_and_rejected_by_the_full_one(payload, full_verdict, engine):
    assert schemas.fast_reader(POSE, engine)(payload) is None
    obj, reason = schemas.validate(POSE, payload)
    assert obj is None and full_verdict in reason


@pytest.mark.parametrize(
    "payload",
    [
        # valid, but not in the publishers' shape: the full path decides (and accepts)
        _pose_text(frame=b'"vr\\u005fworld"'),  # a unicode escape
        _pose_text(frame='"w\u00f6rld"'.encode()),  # raw UTF-8
        _pose_text(frame=b'"a\\"b"'),
        GOOD.replace(b'"frame_id"', b'"extra":1,"frame_id"'),  # an extra key
        GOOD.replace(b'"seq":3', b'"seq":3,"seq":4'),  # a duplicate key: json keeps the last
        GOOD.replace(b'{"timestamp":{"sec":1700000000,"nsec":5},', b'{"timestamp":{"sec":1,"nsec":1},"timestamp":{"sec":1700000000,"nsec":5},'),
        GOOD.replace(b'"sec":1700000000,"nsec":5', b'"nsec":5,"sec":1700000000'),  # another key order
        _pose_text(x=b"1e100").replace(b'"y":0', b'"y":1e-400'),
        _pose_text(sec=b"1700000000.0"),  # 2020-12: an integral number is an integer
    ],
)
@pytest.mark.parametrize("engine", ENGINES)
def test_valid_payloads_outside_the_grammar_go_to_the_full_path(payload, engine):
    assert schemas.fast_reader(POSE, engine)(payload) is None
    assert schemas.validate(POSE, payload)[1] is None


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
def test_controller_input_ranges_hold_on_the_fast_path(change, field):
    payload = encode({**json.loads(input_payload(1, T0_NS)), **change})
    assert schemas.fast_reader(INPUT)(payload) is None
    assert field in schemas.validate(INPUT, payload)[1]


def test_input_without_seq_is_invalid_and_missed():
    obj = json.loads(input_payload(1, T0_NS))
    del obj["seq"]
    assert schemas.fast_reader(INPUT)(encode(obj)) is None
    assert "seq" in schemas.validate(INPUT, encode(obj))[1]


def test_schemas_without_a_fast_path():
    assert set(schemas.FAST_SCHEMAS) == {POSE, INPUT, TF}
    assert schemas.fast_reader("teleop.Event") is None and schemas.fast_reader("teleop.SceneInfo") is None
    assert schemas.fast_reader(None) is None


def test_writer_records_the_same_through_either_path(tmp_path):
    """Compact payloads take the fast path, escaped ones the full path: same publish times,
    same drop count, and the overflowing one is kept on _invalid/."""
    key = "teleop/r/head/pose"
    fast = [pose_payload(i, T0_NS + i * 10) for i in (0, 1, 4)]
    slow = [p.replace(b'"vr_world"', b'"vr\\u005fworld"') for p in fast]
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
    sequences: dict[str, list[int]] = {}
    for m in got:
        sequences.setdefault(m.topic, []).append(m.sequence)
    assert all(seqs == list(range(len(seqs))) for seqs in sequences.values())


def test_timestamps_past_mcap_times_fall_back_to_the_arrival_time(tmp_path):
    """A valid pose may carry sec = 10**17 (schema: any integer >= 0), an invalid one sec = -5;
    neither fits MCAP's uint64 ns, so both are written with publish time = log time."""
    key = "teleop/r/head/pose"
    huge, negative = _pose_text(sec=b"100000000000000000"), _pose_text(sec=b"-5")
    assert schemas.fast_reader(POSE)(huge) is None  # past the fast path's 10-digit seconds
    assert schemas.fast_reader(POSE)(_pose_text(sec=b"9999999999", nsec=b"999999999")) is not None
    stats = write_recording(tmp_path / "t.mcap", [(key, huge, T0_NS), (key, negative, T0_NS + 1)])
    assert stats.counts == {key: 1, f"_invalid/{key}": 1}
    assert [m.publish_time_ns for m in reader.read_messages(tmp_path / "t.mcap")] == [T0_NS, T0_NS + 1]
