"""Episode decoding (frames) and segmentation on built episodes with realistic noise.

The builder here (``episode_messages``) writes the messages docs/design.md fixes, from a label
sequence, with its own frame math (scipy's Rotation, independent of learner.episode); the
other learner tests import it.
"""

from __future__ import annotations

import json
from dataclasses import dataclass

import msgspec
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from teleop_aog.learner.episode import Track, decode_messages
from teleop_aog.learner.errors import LearnerError
from teleop_aog.learner.segment import SegmentConfig, grip_intervals, segment
from teleop_aog.robot.garments import TSHIRT
from teleop_aog.utils.hysteresis import Hysteresis

RATE_HZ = 90
FEATURES = {
    "A": {"procedure": True, "grasp_point": False, "trajectory": "none"},
    "B": {"procedure": True, "grasp_point": True, "trajectory": "none"},
    "D": {"procedure": True, "grasp_point": True, "trajectory": "predefined"},
    "E": {"procedure": True, "grasp_point": True, "trajectory": "estimated"},
    "F": {"procedure": True, "grasp_point": True, "trajectory": "full"},
}


@dataclass(frozen=True)
class Msg:
    topic: str
    log_time_ns: int
    data: bytes


def _pose_json(pos, quat_xyzw):
    return {
        "position": dict(zip("xyz", map(float, pos))),
        "orientation": dict(zip("xyzw", map(float, quat_xyzw))),
    }


def _stamp(t_ns):
    return {"sec": t_ns // 1_000_000_000, "nsec": t_ns % 1_000_000_000}


# table in vr_world: table z-up becomes vr y-up (rotation -90 deg about x), 1 m ahead, 0.8 m up
TABLE_Q = Rotation.from_euler("x", -90, degrees=True)
TABLE_T = np.array([0.1, 0.8, -0.9])
GARMENT_Q = Rotation.from_euler("z", 20, degrees=True)
GARMENT_T = np.array([0.45, 0.35, 0.0])


def vr_from_garment(p):
    """garment -> table -> vr_world with scipy (independent of learner.episode)."""
    table = GARMENT_Q.apply(np.asarray(p, float)) + GARMENT_T
    return TABLE_Q.apply(table) + TABLE_T


def landing(label, kp):
    fold = TSHIRT.fold_for(label)
    return np.array(fold.landing(TSHIRT.keypoints[kp]))


def episode_messages(sequence, scene="F", seed=0, flicker=True, events=True, noise_m=0.01, episode=0):
    """The messages of one demonstration of ``sequence`` (labels of TSHIRT folds)."""
    rng = np.random.default_rng(seed)
    dt = 1_000_000_000 // RATE_HZ
    t = 1_700_000_000_000_000_000 + episode * 100_000_000_000
    out: list[Msg] = []
    seq = {"left": 0, "right": 0, "ev": 0}
    rest = {"left": np.array([-0.35, -0.45, 0.3]), "right": np.array([0.35, -0.45, 0.3])}

    def put(topic, obj, when):
        out.append(Msg(topic, when, json.dumps(obj).encode()))

    def event(kind, when, hand=None, data=None):
        put("teleop/rig/events", {"timestamp": _stamp(when), "kind": kind, "episode": episode, "hand": hand, "data": data or {}, "seq": seq["ev"]}, when)
        seq["ev"] += 1

    def frame(when, hand_pos, grips):
        for hand in ("left", "right"):
            p = vr_from_garment(hand_pos[hand])
            put(f"teleop/rig/{hand}/pose", {"timestamp": _stamp(when), "frame_id": "vr_world", "pose": _pose_json(p, [0, 0, 0, 1]), "seq": seq[hand]}, when)
            put(
                f"teleop/rig/{hand}/input",
                {"timestamp": _stamp(when), "hand": hand, "seq": seq[hand], "trigger": 0.0, "grip": grips[hand],
                 "buttons": dict.fromkeys(["a", "b", "x", "y", "thumbstick", "menu"], False), "thumbstick": {"x": 0.0, "y": 0.0}},
                when,
            )
            seq[hand] += 1

    scene_obj = {
        "timestamp": _stamp(t), "seq": 0, "rig": "rig", "scene": scene, "physics": "high", "interaction": "high",
        "alpha": 1.0, "beta": 1.0, "features": FEATURES[scene],
        "garment": {"type": TSHIRT.name, "size": list(TSHIRT.size),
                    "pose": _pose_json(GARMENT_T, GARMENT_Q.as_quat()),
                    "keypoints": {k: list(v) for k, v in TSHIRT.keypoints.items()}, "roles": dict(TSHIRT.roles),
                    "outline": [list(p) for p in TSHIRT.outline]},
        "calibration": {"table_in_vr_world": _pose_json(TABLE_T, TABLE_Q.as_quat())},
        "subject": "s0", "episode": episode,
    }
    put("teleop/rig/scene", scene_obj, t)
    event("episode_start", t)
    for label in sequence:
        kps = label.split("+")
        hands = {kp: ("left" if TSHIRT.keypoints[kp][0] < 0 else "right") for kp in kps}
        if len(kps) == 2:
            hands = dict(zip(sorted(kps, key=lambda k: TSHIRT.keypoints[k][0]), ("left", "right")))
        starts = {kp: np.append(np.array(TSHIRT.keypoints[kp]) + rng.normal(0, noise_m, 2), 0.0) for kp in kps}
        ends = {kp: np.append(landing(label, kp) + rng.normal(0, noise_m, 2), 0.0) for kp in kps}
        for _ in range(20):  # idle
            frame(t, rest, {"left": 0.0, "right": 0.0})
            t += dt
        if scene == "A":
            event("action", t, None, {"area": label, "phase": "start"})
        n = RATE_HZ  # one second of carry
        for i in range(n + 1):
            s = i / n
            pos = dict(rest)
            grips = {"left": 0.0, "right": 0.0}
            for kp in kps:
                h = hands[kp]
                pos[h] = (1 - s) * starts[kp] + s * ends[kp] + np.array([0, 0, 0.1 * np.sin(np.pi * s)])
                grips[h] = 0.95
                if flicker and n // 2 <= i < n // 2 + 3:
                    grips[h] = 0.1  # a 3-frame grip flicker mid-carry
            if i == 0 and events and scene != "A":
                for kp in kps:
                    event("grasp", t, hands[kp], {"point": vr_from_garment(starts[kp]).tolist()})
            frame(t, pos, grips)
            if i == n and events and scene != "A":
                for kp in kps:
                    event("release", t, hands[kp], {"point": vr_from_garment(ends[kp]).tolist()})
            t += dt
        if scene == "A":
            event("action", t, None, {"area": label, "phase": "end"})
    for _ in range(20):
        frame(t, rest, {"left": 0.0, "right": 0.0})
        t += dt
    event("episode_end", t)
    return out


def build_episode(sequence, **kw):
    return decode_messages(episode_messages(sequence, **kw), "built")


SEQ = ["left_sleeve", "right_sleeve", "left_hem+right_hem", "left_chest"]


@pytest.mark.parametrize("events", [True, False])
def test_segmentation_with_flicker_labels_each_fold(events):
    ep = build_episode(SEQ, scene="F", events=events, flicker=True)
    actions = segment(ep)
    assert [a.label for a in actions] == SEQ
    hem = actions[2]
    assert [p.keypoint for p in hem.parts] == ["left_hem", "right_hem"]
    assert {p.hand for p in hem.parts} == {"left", "right"}
    for a in actions:
        for p in a.parts:
            assert p.path is not None and len(p.path) > 60  # F keeps the full path, unsplit


def test_event_points_are_in_the_garment_frame():
    ep = build_episode(["left_sleeve"], scene="F", noise_m=0.0)
    (action,) = segment(ep)
    (part,) = action.parts
    np.testing.assert_allclose(part.start, [*TSHIRT.keypoints["left_sleeve"], 0.0], atol=1e-9)
    np.testing.assert_allclose(part.end[:2], landing("left_sleeve", "left_sleeve"), atol=1e-9)
    # the hand path, decoded through both poses, rises 0.1 m above the table mid-carry
    assert part.path[:, 2].max() == pytest.approx(0.1, abs=1e-3)


def test_flicker_splits_without_debounce():
    ep = build_episode(["left_sleeve"], scene="F", events=False, flicker=True)
    raw = SegmentConfig(merge_gap_ns=0, min_duration_ns=0)
    assert len(grip_intervals(ep.grips["left"], raw)) == 2  # the flicker is real in the signal
    assert len(grip_intervals(ep.grips["left"], SegmentConfig())) == 1


def test_short_blips_are_dropped_and_hysteresis_holds():
    t = np.arange(60, dtype=np.int64) * 11_111_111
    g = np.zeros(60)
    g[2:4] = 0.9  # a 2-frame accidental squeeze, well before the grasp
    g[20:50] = 0.9
    g[35] = 0.45  # between the thresholds: still holding
    assert grip_intervals(Track(t, g), SegmentConfig()) == [(t[20], t[50])]


@pytest.mark.parametrize("seed", range(10))
def test_grip_intervals_are_the_hysteresis_state_machines_closures(seed):
    """Each raw closure runs from the sample that closes the hand to the one that opens it (or
    the last sample), as :class:`utils.hysteresis.Hysteresis` steps through the grip."""
    rng = np.random.default_rng(seed)
    n = int(rng.integers(1, 300))
    t = np.cumsum(rng.integers(5_000_000, 20_000_000, n)).astype(np.int64)
    g = np.clip(0.5 + np.cumsum(rng.normal(0, 0.08, n)) * rng.choice([1, -1]), 0, 1)
    g[rng.random(n) < 0.05] = rng.choice([0.4, 0.6])
    expected, machine = [], Hysteresis()
    for k, value in enumerate(g.tolist()):
        was = machine.state
        if machine.update(value) and not was:
            expected.append((int(t[k]), int(t[k])))
        elif was:
            expected[-1] = (expected[-1][0], int(t[k]))
    raw = SegmentConfig(merge_gap_ns=0, min_duration_ns=0)
    assert grip_intervals(Track(t, g), raw) == expected


def test_scene_a_uses_action_events_and_no_points():
    ep = build_episode(SEQ, scene="A")
    actions = segment(ep)
    assert [a.label for a in actions] == SEQ
    assert all(a.parts == () for a in actions)


def test_scenes_without_trajectory_keep_points_only():
    actions = segment(build_episode(SEQ[:2], scene="B"))
    assert [a.label for a in actions] == SEQ[:2]
    assert all(p.path is None and p.start is not None for a in actions for p in a.parts)


def test_no_scene_info_is_bad_input():
    msgs = [m for m in episode_messages(["left_sleeve"]) if not m.topic.endswith("/scene")]
    with pytest.raises(LearnerError, match="built: no teleop.SceneInfo"):
        decode_messages(msgs, "built")


def test_malformed_scene_info_is_bad_input():
    msgs = episode_messages(["left_sleeve"])
    bad = [Msg(m.topic, m.log_time_ns, b'{"scene": "F"}') if m.topic.endswith("/scene") else m for m in msgs]
    with pytest.raises(LearnerError, match="malformed SceneInfo"):
        decode_messages(bad, "built")


def test_typed_decoder_and_schema_fallback_decode_the_same_episode():
    """Compact payloads take the typed decoder; the same messages re-encoded with spaces, in
    another member order and with integral floats for the integers (``"sec": 1.0e9``: valid
    JSON Schema integers, which the typed decoder refuses) take the JSON Schema's path and a
    lenient conversion: the Episodes must be equal."""
    from teleop_aog.recorder.messages import FAST_DECODE

    msgs = episode_messages(SEQ[:3])

    def reorder(m):
        if not m.topic.endswith(("/pose", "/input")):
            return m
        obj = json.loads(m.data)
        obj["timestamp"] = {k: float(v) for k, v in obj["timestamp"].items()}
        return Msg(m.topic, m.log_time_ns, json.dumps(dict(reversed(list(obj.items()))), indent=1).encode())

    slow = [reorder(m) for m in msgs]
    poses = [m.data for m in slow if m.topic.endswith("/pose") and "/head/" not in m.topic]
    for payload in poses[:3]:
        with pytest.raises(msgspec.ValidationError, match="Expected `int`, got `float`"):
            FAST_DECODE["foxglove.PoseInFrame"](payload)
    fast_ep, slow_ep = decode_messages(msgs, "built"), decode_messages(slow, "built")
    assert fast_ep.positions.keys() == slow_ep.positions.keys() and fast_ep.grips.keys() == slow_ep.grips.keys()
    for hand in fast_ep.positions:
        np.testing.assert_array_equal(fast_ep.positions[hand].times_ns, slow_ep.positions[hand].times_ns)
        np.testing.assert_array_equal(fast_ep.positions[hand].values, slow_ep.positions[hand].values)
    for hand in fast_ep.grips:
        np.testing.assert_array_equal(fast_ep.grips[hand].values, slow_ep.grips[hand].values)
