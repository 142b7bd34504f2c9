"""The learner on recordings it did not make: another tool's files in the documented format.

The builder here writes with ``mcap``'s own ``Writer`` (not the project's writer, not
``fixtures/``): the keys and JSON Schemas of docs/design.md ("Wire and record format", the schema
texts from ``recorder/schemas/``), its own garment and fold landings, its own frame math
(scipy's ``Rotation``), a rig name of its own. Its hand does what a live rig reports: poses and
grip at any rate, grasp/release events with or without ``data.point`` (or none at all), a
point-and-click aim ray in scenes B and C, slips (the cloth drops mid-carry, the hand re-grasps
it), quaternions a little off unit length. The tests run the real learner on these files, in
process and through ``python -m teleop_aog``.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import pytest
from mcap.writer import CompressionType, Writer
from scipy.spatial.transform import Rotation

from teleop_aog.learner.errors import LearnerError
from teleop_aog.learner.learn import LearnOptions, learn_episodes, load_episodes
from teleop_aog.learner.segment import SegmentConfig

SCHEMAS = Path(__file__).resolve().parents[2] / "recorder" / "schemas"

# A garment of this test's own (garment frame, m): keypoints and where each fold lays them.
KEYPOINTS = {
    "left_sleeve": (-0.30, 0.14), "right_sleeve": (0.30, 0.14),
    "left_hem": (-0.18, -0.32), "right_hem": (0.18, -0.32), "collar": (0.0, 0.30),
}
LANDING = {
    "left_sleeve": (-0.06, 0.06), "right_sleeve": (0.06, 0.06),
    "left_hem": (-0.18, 0.08), "right_hem": (0.18, 0.08), "collar": (0.0, -0.12),
}
ROLES = {"left_sleeve": "left_side", "right_sleeve": "right_side", "left_hem": "bottom", "right_hem": "bottom", "collar": "top"}
HAND_ABOVE = 0.04  # the controller's grip pose above the pinched cloth, m
FIDELITY = {  # scene: physics, interaction, features (docs/design.md, the paper's Table I)
    "A": ("low", "low", {"procedure": True, "grasp_point": False, "trajectory": "none"}),
    "B": ("median", "low", {"procedure": True, "grasp_point": True, "trajectory": "none"}),
    "C": ("high", "low", {"procedure": True, "grasp_point": True, "trajectory": "none"}),
    "D": ("low", "high", {"procedure": True, "grasp_point": True, "trajectory": "predefined"}),
    "E": ("median", "high", {"procedure": True, "grasp_point": True, "trajectory": "estimated"}),
    "F": ("high", "high", {"procedure": True, "grasp_point": True, "trajectory": "full"}),
}
LEVEL = {"low": 0.2, "median": 0.6, "high": 1.0}
TASK = ["left_sleeve", "right_sleeve", "left_hem+right_hem"]

# table in vr_world (z up -> +y up, yawed) and the garment on the table
VR_FROM_TABLE = Rotation.from_euler("y", 25, degrees=True) * Rotation.from_euler("x", -90, degrees=True)
TABLE_IN_VR = np.array([-0.2, 0.76, -0.65])
TABLE_FROM_GARMENT = Rotation.from_euler("z", -15, degrees=True)
GARMENT_IN_TABLE = np.array([0.55, 0.40, 0.0])
VR_FROM_GARMENT = VR_FROM_TABLE * TABLE_FROM_GARMENT


def vr_point(p) -> np.ndarray:
    """garment -> table -> vr_world."""
    return VR_FROM_TABLE.apply(TABLE_FROM_GARMENT.apply(np.asarray(p, float)) + GARMENT_IN_TABLE) + TABLE_IN_VR


@dataclass(frozen=True)
class Rig:
    """How the recording is made (the tests vary one thing at a time)."""

    name: str = "quest-lab-2"
    rate_hz: float = 90.0
    scene: str = "F"
    events: str = "points"  # "points": grasp/release with data.point; "bare": without; "none": no events
    scene_info: bool = True
    quaternion_error: float = 0.0  # quaternions scaled by 1 +- this, per message
    slips: tuple[int, ...] = ()  # actions whose grasp slips once mid-carry
    slip_gap_s: float = 0.5
    hand_null: bool = False  # events with "hand": null
    seed: int = 0
    episode: int = 0


def _stamp(t_ns: int) -> dict:
    return {"sec": t_ns // 1_000_000_000, "nsec": t_ns % 1_000_000_000}


def _pose(position, quat_xyzw) -> dict:
    return {"position": dict(zip("xyz", map(float, position))), "orientation": dict(zip("xyzw", map(float, quat_xyzw)))}


def scene_info(rig: Rig, t_ns: int, seq: int = 0) -> dict:
    """A teleop.SceneInfo as the schema says."""
    physics, interaction, features = FIDELITY[rig.scene]
    return {
        "timestamp": _stamp(t_ns), "seq": seq, "rig": rig.name, "scene": rig.scene,
        "physics": physics, "interaction": interaction, "alpha": LEVEL[physics], "beta": LEVEL[interaction],
        "features": features,
        "garment": {"type": "t-shirt-x", "size": [0.62, 0.66],
                    "pose": _pose(GARMENT_IN_TABLE, TABLE_FROM_GARMENT.as_quat()),
                    "keypoints": {k: list(v) for k, v in KEYPOINTS.items()}, "roles": ROLES,
                    "outline": [[-0.31, -0.33], [0.31, -0.33], [0.31, 0.33], [-0.31, 0.33]]},
        "calibration": {"table_in_vr_world": _pose(TABLE_IN_VR, VR_FROM_TABLE.as_quat())},
        "subject": "p07", "episode": rig.episode,
    }


def _smooth(s: float) -> float:
    s = min(max(s, 0.0), 1.0)
    return s * s * (3 - 2 * s)


class _Hand:
    """One hand's track: piecewise segments of position (garment frame), aim target and grip."""

    def __init__(self, rest) -> None:
        self.rest = np.asarray(rest, float)
        self.segments: list[tuple[float, float, callable]] = []  # (t0, t1, f(tau) -> (pos, aim_target|None, grip))

    def add(self, t0, t1, f) -> None:
        self.segments.append((t0, t1, f))

    def at(self, t):
        """Position, aim target and grip at ``t``; the grip ramps over 80 ms through 0.5 at each
        press and release (where an event is stamped), as an analog trigger does."""
        out = (self.rest, None, 0.0)
        for t0, t1, f in self.segments:
            if t0 <= t < t1:
                out = f((t - t0) / (t1 - t0))
        pos, target, grip = out
        for t0, t1, f in self.segments:
            held = f(0.5)[2]
            if held and abs(t - t0) < 0.04:
                grip = held * (t - t0 + 0.04) / 0.08
            elif held and abs(t - t1) < 0.04:
                grip = held * (t1 + 0.04 - t) / 0.08
        return pos, target, grip


def _hand_of(kp: str) -> str:
    return "left" if KEYPOINTS[kp][0] < 0 else "right"


def demo_messages(sequence: list[str], rig: Rig = Rig()) -> list[tuple[str, int, dict]]:
    """Every message of one demonstration of ``sequence`` (labels: keypoints, ``+``-joined for
    two hands), as ``(topic, log_time_ns, payload)``, in time order."""
    rng = np.random.default_rng([rig.seed, rig.episode])
    rest = {"left": np.array([-0.42, -0.62, 0.30]), "right": np.array([0.42, -0.62, 0.30])}
    hands = {h: _Hand(rest[h]) for h in rest}
    events: list[tuple[float, str, str, np.ndarray | None]] = []  # (t, kind, hand, point in garment frame)
    pointing = FIDELITY[rig.scene][1] == "low"
    t = 0.8
    for index, label in enumerate(sequence):
        kps = label.split("+")
        t_reach, t_carry = 0.9, 1.2
        end = t
        for kp in kps:
            h = _hand_of(kp)
            g = np.array([*KEYPOINTS[kp], 0.0]) + np.append(rng.normal(0, 0.008, 2), 0.0)
            land = np.array([*LANDING[kp], 0.0]) + np.append(rng.normal(0, 0.01, 2), 0.0)
            hand = hands[h]
            t_on, t_off = t + t_reach, t + t_reach + t_carry
            up = np.array([0.0, 0.0, HAND_ABOVE])
            if pointing:  # a point-and-click scene: the hand stays near the body and aims
                point_pose = np.array([0.5 * np.sign(g[0]), -0.58, 0.34])
                hand.add(t, t_on, lambda s, a=hand.rest, b=point_pose, g=g: (a + _smooth(s) * (b - a), g, 0.0))
                hand.add(t_on, t_off, lambda s, b=point_pose, g=g, l=land: (b, g + _smooth(s) * (l - g), 0.95))
                hand.add(t_off, t_off + 0.8, lambda s, a=hand.rest, b=point_pose, l=land: (b + _smooth(s) * (a - b), l, 0.0))
                events += [(t_on, "grasp", h, g), (t_off, "release", h, land)]
                end = max(end, t_off + 0.8)
                continue
            hover = g + up + np.array([0.0, 0.0, 0.08])
            hand.add(t, t_on, lambda s, a=hand.rest, b=hover, c=g + up: (a + _smooth(s / 0.8) * (b - a) if s < 0.8
                                                                            else b + _smooth((s - 0.8) / 0.2) * (c - b), None, 0.0))

            def arc(s, g=g, land=land):
                return g + s * (land - g) + up + np.array([0.0, 0.0, 0.12 * np.sin(np.pi * s)])

            if index in rig.slips:  # the cloth drops at 40 % of the carry; the hand goes down and re-grasps it
                t_slip = t_on + 0.4 * t_carry
                dropped = np.array([*arc(0.4)[:2], 0.0])
                t_re = t_slip + rig.slip_gap_s
                hand.add(t_on, t_slip, lambda s, arc=arc: (arc(0.4 * s), None, 0.95))
                hand.add(t_slip, t_re, lambda s, a=arc(0.4), b=dropped + up: (a + _smooth(s) * (b - a), None, 0.0))
                hand.add(t_re, t_re + 0.6 * t_carry, lambda s, a=dropped, land=land, up=up:
                         (a + s * (land - a) + up + np.array([0.0, 0.0, 0.1 * np.sin(np.pi * s)]), None, 0.95))
                events += [(t_on, "grasp", h, g), (t_slip, "release", h, arc(0.4) - up), (t_re, "grasp", h, dropped)]
                t_off = t_re + 0.6 * t_carry
            else:
                hand.add(t_on, t_off, lambda s, arc=arc: (arc(s), None, 0.95))
                events.append((t_on, "grasp", h, g))
            hand.add(t_off, t_off + 0.8, lambda s, a=land + up, b=hand.rest: (a + _smooth(s) * (b - a), None, 0.0))
            events.append((t_off, "release", h, land))
            end = max(end, t_off + 0.8)
        t = end + 0.3
    duration = t + 0.5
    return _messages(hands, events, duration, rig, rng)


def _messages(hands: dict[str, _Hand], events, duration: float, rig: Rig, rng) -> list[tuple[str, int, dict]]:
    t0_ns = 1_712_000_000_000_000_000 + rig.episode * 600_000_000_000
    dt = 1.0 / rig.rate_hz
    key = f"teleop/{rig.name}"
    out: list[tuple[str, int, dict]] = []

    def quat(q):
        return np.asarray(q) * (1.0 + rng.uniform(-rig.quaternion_error, rig.quaternion_error))

    if rig.scene_info:
        for i in range(int(duration) + 1):
            when = t0_ns + i * 1_000_000_000
            info = scene_info(rig, when, seq=i)
            info["garment"]["pose"]["orientation"] = dict(zip("xyzw", quat(TABLE_FROM_GARMENT.as_quat())))
            info["calibration"]["table_in_vr_world"]["orientation"] = dict(zip("xyzw", quat(VR_FROM_TABLE.as_quat())))
            out.append((f"{key}/scene", when, info))
    n = int(duration * rig.rate_hz)
    times = t0_ns + np.round(np.arange(n) * dt * 1e9).astype(np.int64)
    heads = np.repeat(vr_point([0.0, -0.9, 0.62])[None, :], n, axis=0)
    head_q = VR_FROM_GARMENT.as_quat()
    samples = {}
    for h, hand in hands.items():
        states = [hand.at(i * dt) for i in range(n)]
        pos = np.array([p for p, _, _ in states], dtype=float) + rng.normal(0, 0.001, (n, 3))  # tracking noise
        aim = np.tile([0.0, 0.0, -1.0], (n, 1))  # pointing down unless aiming at a target
        for i, (_, target, _) in enumerate(states):
            if target is not None:
                aim[i] = np.asarray(target) - pos[i]
        # the rotation taking the controller's -z to the aim (axis-angle), in the garment frame
        u = aim / np.linalg.norm(aim, axis=1, keepdims=True)
        axis = np.cross([0.0, 0.0, -1.0], u)
        angle = np.arccos(np.clip(-u[:, 2], -1.0, 1.0))
        rot = Rotation.from_rotvec(axis * (angle / np.maximum(np.linalg.norm(axis, axis=1), 1e-12))[:, None])
        grips = np.array([g for _, _, g in states])
        grips = np.where(grips > 0.05, np.clip(grips + rng.normal(0, 0.01, n), 0.0, 1.0), grips)
        samples[h] = (vr_point(pos), (VR_FROM_GARMENT * rot).as_quat(), grips)
    for i in range(n):
        when = int(times[i])
        out.append((f"{key}/head/pose", when, {"timestamp": _stamp(when), "frame_id": "vr_world", "seq": i,
                                              "pose": _pose(heads[i], quat(head_q))}))
        for h, (pos, quats, grips) in samples.items():
            out.append((f"{key}/{h}/pose", when + 1000, {"timestamp": _stamp(when), "frame_id": "vr_world", "seq": i,
                                                        "pose": _pose(pos[i], quat(quats[i]))}))
            out.append((f"{key}/{h}/input", when + 2000, {
                "timestamp": _stamp(when), "hand": h, "seq": i, "trigger": 0.0, "grip": float(grips[i]),
                "buttons": dict.fromkeys(["a", "b", "x", "y", "thumbstick", "menu"], False), "thumbstick": {"x": 0.0, "y": 0.0}}))
    if rig.events != "none":
        all_events = [(0.0, "episode_start", None, None)] + sorted(events, key=lambda e: e[0]) + [(duration - dt, "episode_end", None, None)]
        for seq, (t, kind, hand, point) in enumerate(all_events):
            when = t0_ns + round(t * 1e9)
            data = {"point": vr_point(point).tolist()} if point is not None and rig.events == "points" else {}
            out.append((f"{key}/events", when, {"timestamp": _stamp(when), "kind": kind, "episode": rig.episode,
                                                "hand": None if rig.hand_null else hand, "data": data, "seq": seq}))
    out.sort(key=lambda m: m[1])
    return out


def write_mcap(path: Path, messages: list[tuple[str, int, dict]], compression: CompressionType = CompressionType.ZSTD) -> Path:
    """Write ``messages`` with mcap's own Writer: one jsonschema schema per teleop/foxglove type,
    one json channel per key."""
    kinds = {"pose": "foxglove.PoseInFrame", "input": "teleop.ControllerInput", "events": "teleop.Event", "scene": "teleop.SceneInfo"}
    with open(path, "wb") as f:
        writer = Writer(f, compression=compression)
        writer.start(profile="", library="another-tool 0.1")
        schema_ids: dict[str, int] = {}
        channels: dict[str, int] = {}
        for i, (topic, when, payload) in enumerate(messages):
            if topic not in channels:
                name = kinds[topic.rsplit("/", 1)[1]]
                if name not in schema_ids:
                    schema_ids[name] = writer.register_schema(name=name, encoding="jsonschema", data=(SCHEMAS / f"{name}.json").read_bytes())
                channels[topic] = writer.register_channel(topic=topic, message_encoding="json", schema_id=schema_ids[name])
            writer.add_message(channels[topic], log_time=when, data=json.dumps(payload).encode(), publish_time=when, sequence=i)
        writer.finish()
    return path


def record(tmp: Path, name: str, sequence: list[str], rig: Rig = Rig(), **kw) -> Path:
    return write_mcap(tmp / name, demo_messages(sequence, replace(rig, **kw)))


def learned(files, **options):
    return learn_episodes(load_episodes(files, workers=1), LearnOptions(**options))


# ---- tests ----------------------------------------------------------------------------------

SEQS = [TASK, ["right_sleeve", "left_sleeve", "left_hem+right_hem", "collar"], ["left_sleeve", "collar"]]


@pytest.fixture(scope="module")
def with_points(tmp_path_factory):
    """Per scene, what the learner makes of SEQS when every event carries its point."""
    tmp = tmp_path_factory.mktemp("points")
    return {scene: learned([record(tmp, f"{scene}_{i}.mcap", s, scene=scene, events="points", episode=i) for i, s in enumerate(SEQS)])
            for scene in "FB"}


@pytest.mark.parametrize("scene", ["F", "B"])
@pytest.mark.parametrize("events", ["bare", "none"])
def test_grasps_without_points_are_located_from_the_tracked_hand(tmp_path, with_points, scene, events):
    """Events without data.point (a live rig), or no events at all: the labels and grasp points
    come from the hand (its position in F, its aim ray on the table in point-and-click B)."""
    files = [record(tmp_path, f"{scene}_{i}.mcap", s, scene=scene, events=events, episode=i) for i, s in enumerate(SEQS)]
    truth = with_points[scene]
    result = learned(files)
    assert [list(result.report.labels[str(f)]) for f in files] == SEQS
    model = result.model
    for label in ("left_sleeve", "right_sleeve", "collar"):
        part, ref = model.actions[label].parts[label], truth.model.actions[label].parts[label]
        # the hand's own estimate of the grasp and landing points: within 2 cm of the events' points
        np.testing.assert_allclose(part.start.mean, ref.start.mean, atol=0.02)
        np.testing.assert_allclose(part.end.mean, ref.end.mean, atol=0.02)
        np.testing.assert_allclose(part.start.mean, KEYPOINTS[label], atol=0.03)
    hem = model.actions["left_hem+right_hem"]
    assert set(hem.parts) == {"left_hem", "right_hem"} and hem.parts["left_hem"].hands == {"left": 2}


def test_live_rig_recordings_learn_and_predict_from_the_cli(tmp_path, teleop):
    files = [record(tmp_path, f"live_{i}.mcap", s, events="bare", episode=i) for i, s in enumerate(SEQS)]
    model = tmp_path / "model.json"
    out = teleop("learn", *files, "--out", model, check=0).stdout
    assert "actions found: collar (2), left_hem+right_hem (2), left_sleeve (3), right_sleeve (2)" in out
    after = json.loads(teleop("predict", model, "left_sleeve", "--json", check=0).stdout)
    assert set(after) == {"next", "end"} and set(after["next"]) == {"right_sleeve", "collar"}
    assert sum(after["next"].values()) + after["end"] == pytest.approx(1.0)
    assert set(_predict(model)["next"]) == {"left_sleeve", "right_sleeve"}
    assert "?" not in json.loads(model.read_text())["actions"]


@pytest.mark.parametrize("events", ["points", "bare", "none"])
def test_a_slip_and_its_regrasp_are_one_action(tmp_path, events):
    files = [record(tmp_path, "slips.mcap", TASK, events=events, slips=(0, 2)), record(tmp_path, "clean.mcap", TASK, events=events, episode=1)]
    result = learned(files)
    assert [list(result.report.labels[str(f)]) for f in files] == [TASK, TASK]
    assert result.report.slips == {str(files[0]): 3}  # one for the sleeve, one per hand of the hem
    # the merged action spans the first grasp to the last release and keeps both held paths
    sleeve = result.model.demos[0].actions[0]
    assert sleeve.end_ns - sleeve.start_ns > 1.5e9  # 0.48 s held, 0.5 s gap, 0.72 s held
    # the path is the fingertips': the hand's offset from an event's grasp point is taken off
    # (without points the grasp is located from the hand itself, so nothing is)
    part = sleeve.parts[0]
    low = part.start[2] if events == "points" else HAND_ABOVE
    assert part.path is not None and part.path[:, 2].min() == pytest.approx(low, abs=0.005)
    # thresholds are the user's: no slip gap, no merge (the re-grasps become actions of their own)
    strict = learned(files, segment=SegmentConfig(slip_gap_ns=0))
    assert strict.report.slips == {} and len(strict.report.labels[str(files[0])]) > len(TASK)


def test_learn_reports_the_slips_it_merged(tmp_path, teleop):
    files = [record(tmp_path, f"s{i}.mcap", TASK, events="none", slips=(1,) if i == 0 else (), episode=i) for i in range(2)]
    out = teleop("learn", *files, "--out", tmp_path / "m.json", "--slip-gap", "0.8", check=0).stdout
    assert f"1 slip re-grasp(s) merged ({files[0]}: 1)" in out and "right_sleeve (2)" in out
    from teleop_aog.learner.report import learn_report_lines

    strict = learned(files, segment=SegmentConfig(slip_distance_m=0.0))
    assert "no slips merged" in learn_report_lines(strict.report)[0] and strict.model.actions["right_sleeve"].count == 3
    # the re-grasp comes about 0.5 s after the slip: a 0.4 s gap no longer merges it
    assert "no slips merged" in teleop("learn", *files, "--out", tmp_path / "m.json", "--slip-gap", "0.4", check=0).stdout


@pytest.mark.parametrize("rig", [Rig(name="vive-7", rate_hz=72.0), Rig(name="lab", rate_hz=120.0, quaternion_error=0.03),
                                 Rig(rate_hz=90.0, quaternion_error=0.03, scene="C", events="bare")])
def test_any_rig_rate_and_almost_unit_quaternions(tmp_path, rig):
    files = [record(tmp_path, f"r{i}.mcap", s, rig, episode=i) for i, s in enumerate(SEQS)]
    ref = learned([record(tmp_path, f"ref{i}.mcap", s, Rig(scene=rig.scene), episode=i) for i, s in enumerate(SEQS)])
    result = learned(files)
    assert [list(result.report.labels[str(f)]) for f in files] == SEQS
    for label in ("left_sleeve", "collar"):
        got, want = result.model.actions[label].parts[label], ref.model.actions[label].parts[label]
        np.testing.assert_allclose(got.start.mean, want.start.mean, atol=0.01)
    assert {ep.rig for ep in load_episodes(files, workers=1)} == {rig.name}


def test_hand_less_events_are_given_the_holding_hand(tmp_path):
    files = [record(tmp_path, f"n{i}.mcap", s, events="bare", hand_null=True, episode=i) for i, s in enumerate(SEQS)]
    result = learned(files)
    assert [list(result.report.labels[str(f)]) for f in files] == SEQS
    assert result.model.actions["right_sleeve"].parts["right_sleeve"].hands == {"right": 2}


def test_no_scene_info_is_exit_2_naming_the_file_and_scene_info(tmp_path, teleop):
    bare = record(tmp_path, "no_scene.mcap", TASK, scene_info=False, events="bare")
    proc = teleop.main("learn", bare, "--out", tmp_path / "m.json", check=2)
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and str(bare) in lines[0] and "--scene-info FILE" in lines[0] and "Traceback" not in proc.stderr
    assert not (tmp_path / "m.json").exists()
    info = tmp_path / "scene.json"
    info.write_text(json.dumps(scene_info(Rig(), 0)))
    out = teleop("learn", bare, "--out", tmp_path / "m.json", "--scene-info", info, check=0).stdout
    assert "left_hem+right_hem (1), left_sleeve (1), right_sleeve (1)" in out
    # a recording's own SceneInfo wins over the file
    from teleop_aog.learner.episode import load_scene_info

    other = json.loads(info.read_text())
    other["scene"] = "D"
    info.write_text(json.dumps(other))
    own = record(tmp_path, "own.mcap", TASK)
    given = load_scene_info(info)
    assert [ep.scene.scene for ep in load_episodes([own, bare], workers=1, scene=given)] == ["F", "D"]


def test_bad_scene_info_file_is_exit_2(tmp_path, teleop):
    from teleop_aog.learner.episode import load_scene_info
    from teleop_aog.learner.errors import LearnerError

    bare = record(tmp_path, "no_scene.mcap", TASK, scene_info=False)
    info = tmp_path / "scene.json"
    info.write_text('{"scene": "F"}')
    proc = teleop.main("learn", bare, "--out", tmp_path / "m.json", "--scene-info", info, check=2)
    assert proc.stderr.count("\n") == 1 and f"{info}: not a valid teleop.SceneInfo" in proc.stderr
    for content, problem in ((None, "no such file"), ("{", "not a valid teleop.SceneInfo"), ("[]", "not a valid teleop.SceneInfo")):
        path = tmp_path / f"bad{len(problem)}{content is None}.json"
        if content is not None:
            path.write_text(content)
        with pytest.raises(LearnerError, match=f"{path}: {problem}"):
            load_scene_info(path)


def test_a_garment_without_keypoints_is_bad_input(tmp_path, teleop):
    msgs = [(t, w, dict(p, garment=dict(p["garment"], keypoints={}, roles={}))) if t.endswith("/scene") else (t, w, p)
            for t, w, p in demo_messages(TASK)]
    path = write_mcap(tmp_path / "nokp.mcap", msgs)
    proc = teleop.main("learn", path, "--out", tmp_path / "m.json", check=2)
    assert proc.stderr.count("\n") == 1 and f"{path}: SceneInfo garment.keypoints is empty" in proc.stderr


def test_two_rigs_in_one_file_is_bad_input(tmp_path):
    a = demo_messages(TASK, Rig(name="a"))
    b = demo_messages(TASK, Rig(name="b", episode=1))
    both = write_mcap(tmp_path / "both.mcap", sorted(a + b, key=lambda m: m[1]), compression=CompressionType.NONE)
    from teleop_aog.learner.errors import LearnerError

    with pytest.raises(LearnerError, match=f"{both}: streams of several rigs with a SceneInfo \\(a, b\\)"):
        load_episodes([both], workers=1)


def _task_demos(n: int, seed: int = 0) -> list[list[str]]:
    """``n`` demos of the task: sleeves in either order (2:1), the hem, sometimes the collar."""
    rng = np.random.default_rng(seed)
    out = []
    for i in range(n):
        sleeves = ["left_sleeve", "right_sleeve"] if i % 3 else ["right_sleeve", "left_sleeve"]
        out.append(sleeves + ["left_hem+right_hem"] + (["collar"] if rng.random() < 0.5 else []))
    return out


@pytest.fixture(scope="module")
def thirty(tmp_path_factory):
    """29 demos of the task and, last, one that folds the hem between the sleeves."""
    tmp = tmp_path_factory.mktemp("thirty")
    seqs = _task_demos(29) + [["left_sleeve", "left_hem+right_hem", "right_sleeve"]]
    return [record(tmp, f"F_{i:03d}.mcap", s, events="bare", rate_hz=45.0, episode=i) for i, s in enumerate(seqs)], seqs


def _predict(model: Path, *prefix: str) -> dict:
    from teleop_aog.learner.model import load_model
    from teleop_aog.learner.pcfg import predict_next

    p = predict_next(load_model(model).aog, list(prefix))
    return {"next": p.next, "end": p.end}


def test_a_rare_deviating_demo_is_a_low_probability_branch_or_set_aside(thirty, tmp_path, teleop):
    files, _ = thirty
    model = tmp_path / "model.json"
    out = teleop("learn", *files, "--out", model, check=0).stdout
    assert "deviations: 1 demo(s) outside the dominant structure" in out and f"{files[-1]}: left_sleeve left_hem+right_hem right_sleeve" in out
    # the dominant structure stays: after both sleeves the hem is all but certain, the deviation rare
    after = json.loads(teleop("predict", model, "left_sleeve", "right_sleeve", "--json", check=0).stdout)
    assert after["next"] == {"left_hem+right_hem": pytest.approx(1.0)}
    assert _predict(model, "left_sleeve")["next"]["left_hem+right_hem"] == pytest.approx(1 / 20, abs=1e-9)  # 1 of 20 starting left
    out = teleop("learn", *files, "--out", model, "--min-support", "0.05", check=0).stdout
    assert "set aside (deviating, below the minimum support): 1 demo(s)" in out and str(files[-1]) in out
    obj = json.loads(model.read_text())
    assert len(obj["demos"]) == 29 and str(files[-1]) not in {d["file"] for d in obj["demos"]}
    assert _predict(model, "left_sleeve")["next"] == {"right_sleeve": pytest.approx(1.0)}


def test_holdout_reports_the_grammar_against_the_memorising_baseline(thirty, tmp_path, teleop):
    files = thirty[0][:16]
    model = tmp_path / "model.json"
    out = teleop("learn", *files, "--out", model, "--holdout", "0.25", "--seed", "4", check=0).stdout
    from teleop_aog.learner.report import learn_report_lines

    again = learned(files, holdout=0.25, seed=4)  # the same seed holds out the same demos, same figures
    assert "\n".join(learn_report_lines(again.report)).replace(f"{files[0].parent}/", "") in out.replace(f"{files[0].parent}/", "")
    assert "holdout (seed 4): 4 of 16 demos held out, learned on 12" in out
    model_line = next(line for line in out.splitlines() if "T-AOG:" in line and "mean log-likelihood" in line)
    memo_line = next(line for line in out.splitlines() if "memorising baseline:" in line)
    ll = [float(line.split("mean log-likelihood")[1].split()[0]) for line in (model_line, memo_line)]
    assert ll[0] >= ll[1] and "accepts 4/4" in model_line
    assert len(json.loads(model.read_text())["demos"]) == 12
    proc = teleop.main("learn", *files, "--out", model, "--holdout", "1.5", check=2)
    assert "--holdout" in proc.stderr and "between 0 and 1" in proc.stderr



def test_malformed_messages_are_counted_and_reported_not_fatal(tmp_path, teleop):
    """A grasp point that is no [x, y, z] is located from the hand instead; a pose that fails its
    schema is not used; both are counted and printed, and the labels are right."""
    out, broken_point, broken_pose = [], 0, 0
    for topic, when, payload in demo_messages(TASK, Rig(events="points")):
        if topic.endswith("/events") and payload["kind"] == "grasp" and not broken_point:
            payload, broken_point = dict(payload, data={"point": {"x": 0.1, "y": 0.2, "z": 0.3}}), 1
        elif topic.endswith("/left/pose") and broken_pose < 3:
            payload, broken_pose = dict(payload, frame_id=7), broken_pose + 1  # not a string
        out.append((topic, when, payload))
    path = write_mcap(tmp_path / "odd.mcap", out)
    printed = teleop("learn", path, "--out", tmp_path / "m.json", check=0).stdout
    assert f"events whose data.point is not [x, y, z], located from the hand instead: 1 ({path}: 1)" in printed
    assert f"payloads that fail their schema, not used: 3 ({path}: 3)" in printed
    assert "left_hem+right_hem (1), left_sleeve (1), right_sleeve (1)" in printed


def test_a_file_of_several_episodes_is_learned_as_its_episodes(tmp_path):
    """``teleop record --split none`` (or another tool) may put a whole session in one file:
    each episode_start .. episode_end is one demonstration, with its own SceneInfo."""
    seqs = SEQS + [TASK]
    session = sorted((m for i, s in enumerate(seqs) for m in demo_messages(s, Rig(episode=i, events="bare"))), key=lambda m: m[1])
    path = write_mcap(tmp_path / "session.mcap", session)
    result = learned([path])
    assert result.report.labels == {f"{path}#{i}": tuple(s) for i, s in enumerate(seqs)}
    assert [d.episode for d in result.model.demos] == [0, 1, 2, 3]
    # a single-episode file is still one demonstration named by the file
    single = record(tmp_path, "one.mcap", TASK)
    assert list(learned([single]).report.labels) == [str(single)]


def test_incomplete_episodes_are_reported_and_not_learned_from(tmp_path, teleop):
    """An episode that started but never ended (the publisher vanished), or whose episode_end
    says ``complete: false`` (``teleop xr``'s re-recorded try, a lost page), is no whole
    demonstration: set aside and named."""
    whole = [record(tmp_path, f"F_{i}.mcap", s, episode=i) for i, s in enumerate(SEQS)]

    def ended(messages, data):
        out = []
        for topic, t, payload in messages:
            if topic.endswith("/events") and payload["kind"] == "episode_end":
                if data is None:
                    continue
                payload = {**payload, "data": data}
            out.append((topic, t, payload))
        return out

    retried = write_mcap(tmp_path / "F_3.mcap", ended(demo_messages(TASK, Rig(episode=3)), {"complete": False, "reason": "re-recorded"}))
    vanished = write_mcap(tmp_path / "F_4.mcap", ended(demo_messages(TASK, Rig(episode=4)), None))
    result = learned([*whole, retried, vanished])
    assert result.report.incomplete == {str(retried): "re-recorded",
                                        str(vanished): "no episode_end (the publisher stopped or vanished mid-episode)"}
    assert [d.file for d in result.model.demos] == [str(p) for p in whole] and result.report.demos == 3
    with pytest.raises(LearnerError, match="no whole demonstration to learn from"):
        learned([retried])
    shown = teleop("learn", *whole, retried, "--out", tmp_path / "m.json", check=0).stdout
    assert f"incomplete: 1 episode(s) that are no whole demonstration, not learned from:\n  {retried}: re-recorded" in shown
