"""The synthetic demonstrator: statistics of its demos, what each scene records, the files it
writes through the recorder's writer, and the ``teleop synth`` command."""

from __future__ import annotations

import json
import subprocess
import sys
from collections import Counter

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from teleop_aog.fixtures.demonstrator import HAND_ABOVE
from teleop_aog.fixtures.fidelity import SCENES
from teleop_aog.fixtures.grammar import packaged_task, sequence_probabilities
from teleop_aog.fixtures.synth import SynthConfig, check_config, seeded_start_ns, session_messages, write_episodes
from teleop_aog.recorder.messages import schema_name_for_key
from teleop_aog.recorder.reader import info, read_messages, read_metadata
from teleop_aog.recorder.schemas import validate
from teleop_aog.robot.garments import GARMENTS

RIG = "synth"


# -- helpers ---------------------------------------------------------------------------------
def sessions(scene: str, demos: int, garment: str = "t-shirt", seed: int = 0, subjects: int = 5):
    """[(demo, [decoded message dicts with key/time/obj])] of one scene's session, in memory."""
    cfg = SynthConfig(scenes=(scene,), demos=demos, subjects=subjects, garment=garment, seed=seed)
    g, task = check_config(cfg)
    out = []
    for demo, messages in session_messages(cfg, scene, g, task, seeded_start_ns(seed)):
        out.append((demo, messages))
    return out


def decoded(messages, *suffixes):
    """(key, time, payload dict) of the messages (only those on keys ending in ``suffixes``)."""
    return [(m.key, m.time_ns, json.loads(m.payload)) for m in messages if not suffixes or m.key.endswith(suffixes)]


def stream(msgs, suffix):
    return [(t, o) for k, t, o in msgs if k.endswith(suffix)]


def rigid(pose: dict) -> tuple[np.ndarray, np.ndarray]:
    p, q = pose["position"], pose["orientation"]
    return Rotation.from_quat([q["x"], q["y"], q["z"], q["w"]]).as_matrix(), np.array([p["x"], p["y"], p["z"]])


def vr_to_table(points: np.ndarray, scene_info: dict) -> np.ndarray:
    r, t = rigid(scene_info["calibration"]["table_in_vr_world"])
    return (np.asarray(points) - t) @ r


def vr_to_garment(points: np.ndarray, scene_info: dict) -> np.ndarray:
    r, t = rigid(scene_info["garment"]["pose"])
    return (vr_to_table(points, scene_info) - t) @ r


def positions(samples) -> np.ndarray:
    return np.array([[o["pose"]["position"][a] for a in "xyz"] for _, o in samples])


def events(msgs, kind=None):
    evs = [o for _, o in stream(msgs, "/events")]
    return [e for e in evs if kind is None or e["kind"] == kind]


def actions_of(msgs):
    """[(hand, grasp event, release event)] paired per hand, in grasp order."""
    open_, out = {}, []
    for e in events(msgs):
        if e["kind"] == "grasp":
            open_[e["hand"]] = e
        elif e["kind"] == "release":
            out.append((e["hand"], open_.pop(e["hand"]), e))
    return out


def ns(e) -> int:
    return e["timestamp"]["sec"] * 1_000_000_000 + e["timestamp"]["nsec"]


@pytest.fixture(scope="module")
def many_d():
    """240 demos of scene D by 6 subjects: the statistics' sample (messages not decoded). Scene
    D's tracked hand grasps with the subject's own precision, and its virtual cloth is the
    kinematic sheet, so a large sample costs no cloth simulation."""
    return sessions("D", 240, subjects=6, seed=3)


# -- statistics ------------------------------------------------------------------------------
def test_fold_orders_follow_the_task_grammar(many_d):
    task = packaged_task(GARMENTS["t-shirt"])
    expected = sequence_probabilities(task)
    counts = Counter(d.labels for d, _ in many_d)
    n = len(many_d)
    assert set(counts) <= set(expected)
    chi2 = sum((counts.get(seq, 0) - n * p) ** 2 / (n * p) for seq, p in expected.items())
    assert chi2 < 16.3, (chi2, counts)  # chi-square, 3 dof, p = 0.001
    left_first = sum(c for seq, c in counts.items() if seq[0] == "left_sleeve") / n
    assert abs(left_first - 0.7) < 0.1
    # and the recorded events say the same: the first grasp is by the hand of that sleeve
    for demo, m in many_d[:40]:
        first = actions_of(decoded(m, "/events"))[0][0]
        assert first == ("left" if demo.labels[0] == "left_sleeve" else "right")


def test_grasp_points_scatter_around_the_aim_with_subject_precision(many_d):
    residuals = []  # per axis, divided by the subject's precision
    nearest_ok = 0
    total = 0
    for demo, m in many_d:
        msgs = decoded(m, "/events", "/scene")
        info = stream(msgs, "/scene")[0][1]
        kp = {k: np.array(v) for k, v in info["garment"]["keypoints"].items()}
        # where each hand aimed: the keypoint, or the nearest cloth once its part was folded away
        truth = {(h, t): (k, aim) for a in demo.actions for h, t, k, aim in zip(a.hands, a.grasp_ns, a.keypoints, a.aimed)}
        for hand, grasp, _ in actions_of(msgs):
            point = np.array(grasp["data"]["point"])
            key, aim = truth[(hand, ns(grasp))]
            xy = vr_to_garment(point, info)[:2]
            residuals.append((xy - aim) / demo.spec.subject.precision)
            nearest = min(kp, key=lambda k: np.linalg.norm(kp[k] - xy))
            nearest_ok += nearest == key
            total += 1
    r = np.array(residuals)
    assert np.abs(r.mean(axis=0)).max() < 0.1
    assert np.all(np.abs(r.std(axis=0) - 1.0) < 0.1), r.std(axis=0)
    assert nearest_ok / total > 0.97  # the learner's nearest-keypoint labels are mostly right


def test_pose_streams_are_90_hz_y_up_with_head_above_hands(many_d):
    drops = samples = 0
    for demo, m in many_d[:12]:
        msgs = decoded(m)
        info = stream(msgs, "/scene")[0][1]
        head = stream(msgs, "head/pose")
        for suffix in ("head/pose", "left/pose", "right/pose", "left/input", "right/input"):
            s = stream(msgs, suffix)
            seq = np.array([o["seq"] for _, o in s])
            dt = np.diff([t for t, _ in s]) / 1e9
            assert np.median(dt) == pytest.approx(1 / 90, abs=1e-6)
            drops += int(seq[-1] - seq[0] + 1 - len(seq))
            samples += len(seq)
            assert all(o["timestamp"] == {"sec": t // 10**9, "nsec": t % 10**9} for t, o in s)
        hands = {}
        for h in ("left", "right"):
            s = stream(msgs, f"{h}/pose")
            hands[h] = {t: p for (t, _), p in zip(s, positions(s))}
        table_y = info["calibration"]["table_in_vr_world"]["position"]["y"]
        up_axis = rigid(info["calibration"]["table_in_vr_world"])[0][:, 2]
        assert up_axis @ [0, 1, 0] > 0.99  # the table's +z is vr_world's +y
        for (t, _), p in zip(head, positions(head)):
            for h in hands.values():
                if t in h:
                    assert p[1] > h[t][1] + 0.3  # head well above the hands
        for h in hands.values():
            ys = np.array(list(h.values()))[:, 1]
            assert ys.min() > table_y and ys.max() < 1.6  # above the floor and the table
        garment = np.array(list(hands["left"].values()))[:, 2]
        assert np.median(garment) < 0  # in front of the person (-z forward)
    # glitches: a few dropped samples in a few hundred thousand, as configured (1/4000)
    assert 0 < drops < samples / 1000


def test_head_looks_at_the_hand_in_use():
    for demo, m in sessions("F", 3):
        msgs = decoded(m)
        head = dict(stream(msgs, "head/pose"))
        for hand, grasp, release in actions_of(msgs):
            action = next(a for a in demo.actions if ns(grasp) in a.grasp_ns)
            if len(action.hands) != 1:
                continue  # one-hand actions only (with both, the head looks between them)
            hpose = dict(stream(msgs, f"{hand}/pose"))
            t_mid = (ns(grasp) + ns(release)) // 2
            t = min(head, key=lambda x: abs(x - t_mid))
            if t not in hpose:
                continue
            r, eye = rigid(head[t]["pose"])
            hand_p = rigid(hpose[t]["pose"])[1]
            view = -r[:, 2]
            to_hand = (hand_p - eye) / np.linalg.norm(hand_p - eye)
            assert view @ to_hand > np.cos(np.radians(25))


def test_every_message_validates_against_the_recorder_schemas():
    for scene in SCENES:
        for demo, messages in sessions(scene, 2, garment="dress" if scene == "B" else "t-shirt"):
            for m in messages:
                obj, reason = validate(schema_name_for_key(m.key), m.payload)
                assert reason is None, (m.key, reason)
            evs = [json.loads(m.payload) for m in messages if m.key.endswith("/events")]
            assert evs[0]["kind"] == "episode_start" and evs[-1]["kind"] == "episode_end"
            assert messages[0].key.endswith("/events") and messages[-1].key.endswith("/events")


def test_grip_is_held_exactly_from_grasp_to_release():
    for scene in "BDF":
        for demo, m in sessions(scene, 2):
            msgs = decoded(m)
            for hand in ("left", "right"):
                inputs = stream(msgs, f"{hand}/input")
                held = np.array([o["grip"] > 0.5 for _, o in inputs])
                times = np.array([t for t, _ in inputs])
                expect = np.zeros(len(times), dtype=bool)
                for h, g, r in actions_of(msgs):
                    if h == hand:
                        expect |= (times >= ns(g)) & (times < ns(r))
                assert (held == expect).all(), scene


# -- what each scene records -------------------------------------------------------------------
def test_scene_a_has_areas_and_no_grasp_points():
    task_labels = packaged_task(GARMENTS["t-shirt"]).labels
    for demo, m in sessions("A", 4):
        msgs = decoded(m)
        info = stream(msgs, "/scene")[0][1]
        assert info["features"] == {"procedure": True, "grasp_point": False, "trajectory": "none"}
        assert not events(msgs, "grasp") and not events(msgs, "release")
        acts = events(msgs, "action")
        starts = [e["data"]["area"] for e in acts if e["data"]["phase"] == "start"]
        assert starts == list(demo.labels) and set(starts) <= task_labels
        assert all(o["grip"] <= 0.5 for _, o in stream(msgs, "/input"))
        for h in ("left", "right"):  # hands idle at the body, far from the garment
            assert vr_to_table(positions(stream(msgs, f"{h}/pose")), info)[:, 2].min() > 0.15


def test_point_and_click_scenes_never_reach_the_garment():
    for scene in "BC":
        for demo, m in sessions(scene, 3):
            msgs = decoded(m)
            info = stream(msgs, "/scene")[0][1]
            assert info["features"] == {"procedure": True, "grasp_point": True, "trajectory": "none"}
            for h in ("left", "right"):
                assert vr_to_table(positions(stream(msgs, f"{h}/pose")), info)[:, 2].min() > 0.2
            for hand, grasp, release in actions_of(msgs):
                for e in (grasp, release):  # the controller's ray (-z) hits the table at data.point
                    pose = dict(stream(msgs, f"{hand}/pose")).get(ns(e))
                    if pose is None:
                        continue
                    r, p = rigid(pose["pose"])
                    d = -r[:, 2]
                    target = np.array(e["data"]["point"])
                    hit = p + d * (target[1] - p[1]) / d[1]
                    assert np.linalg.norm(hit - target) < 0.03


def _carry_paths(msgs):
    for hand, grasp, release in actions_of(msgs):
        s = [(t, o) for t, o in stream(msgs, f"{hand}/pose") if ns(grasp) <= t <= ns(release)]
        yield hand, grasp, release, positions(s)


def _off_line(path: np.ndarray) -> float:
    """Largest distance of the path from its end-to-end chord, ignoring one tracking jump."""
    a, b = path[0], path[-1]
    u = (b - a) / np.linalg.norm(b - a)
    rel = path - a
    dist = np.sort(np.linalg.norm(rel - np.outer(rel @ u, u), axis=1))
    return float(dist[-4])  # a glitch jump lasts 1-3 samples


def test_scene_d_carries_along_the_predefined_line_to_a_fixed_end():
    ends: dict[str, list] = {}
    for demo, m in sessions("D", 6):
        msgs = decoded(m)
        info = stream(msgs, "/scene")[0][1]
        assert info["features"]["trajectory"] == "predefined"
        for (hand, grasp, release, path), label in zip(_carry_paths(msgs), _hand_labels(demo)):
            assert _off_line(path) < 0.012  # straight, up to tremor, noise and a rare glitch
            ends.setdefault((label, hand), []).append(vr_to_garment(np.array(release["data"]["point"]), info)[:2])
    for label, pts in ends.items():
        assert np.ptp(np.array(pts), axis=0).max() < 1e-4, label  # whatever the grasp point was


def _hand_labels(demo):
    """The label of each (hand) carry in grasp order, as actions_of pairs them."""
    out = []
    for a in demo.actions:
        out.extend([a.label] * len(a.hands))
    return out


def test_scene_e_records_points_of_a_lifted_carry_that_scatter():
    # E's subject carries the simulated cloth as in F (a lift, carry-over and lay-down arc);
    # what the scene records for learning is only the grasp and release points: the learner
    # estimates the straight line between them (features.trajectory "estimated")
    ends: dict[str, list] = {}
    for demo, m in sessions("E", 6):
        msgs = decoded(m)
        info = stream(msgs, "/scene")[0][1]
        assert info["features"]["trajectory"] == "estimated"
        for (hand, grasp, release, path), label in zip(_carry_paths(msgs), _hand_labels(demo)):
            assert _off_line(path) > 0.03
            ends.setdefault((label, hand), []).append(vr_to_garment(np.array(release["data"]["point"]), info)[:2])
    assert max(np.std(np.array(p), axis=0).max() for p in ends.values()) > 0.005


def test_scene_f_records_the_lift_carry_and_lay_down_arc():
    for demo, m in sessions("F", 3):
        msgs = decoded(m)
        info = stream(msgs, "/scene")[0][1]
        assert info["features"] == {"procedure": True, "grasp_point": True, "trajectory": "full"}
        for hand, grasp, release, path in _carry_paths(msgs):
            lift = vr_to_table(path, info)[:, 2]
            laid = vr_to_table(np.array(release["data"]["point"]), info)[2]
            assert lift.max() - max(lift[0], lift[-1]) > 0.03  # lifted well off the cloth ...
            # ... and laid down again: the hand ends HAND_ABOVE the release point (the grasp may
            # start higher, on a layer an earlier fold left lying loose)
            assert abs(lift[-1] - laid - HAND_ABOVE) < 0.01
            assert _off_line(path) > 0.05


# -- the scene's fidelity (its virtual cloth: tests/test_synth_physics.py) -------------------------
def test_scene_info_carries_the_virtual_garment_and_fidelity():
    for scene in "AF":
        demo, m = sessions(scene, 1)[0]
        info = json.loads(next(x.payload for x in m if x.key.endswith("/scene")))
        s = SCENES[scene]
        assert (info["scene"], info["physics"], info["interaction"]) == (scene, s.physics, s.interaction)
        assert (info["alpha"], info["beta"]) == (s.alpha, s.beta)
        assert set(info["garment"]["keypoints"]) == set(GARMENTS["t-shirt"].keypoints)
        assert info["garment"]["roles"] == GARMENTS["t-shirt"].roles
        assert (info["rig"], info["subject"], info["episode"]) == (RIG, "S01", 0)


# -- files and the command -------------------------------------------------------------------------
def test_written_files_are_deterministic_and_read_back(tmp_path):
    cfg = SynthConfig(scenes=("A", "F"), demos=2, garment="towel", seed=5, out=tmp_path / "a", quiet=True)
    first = write_episodes(cfg)
    assert [p.name for p in first] == ["A_000.mcap", "A_001.mcap", "F_000.mcap", "F_001.mcap"]
    again = write_episodes(SynthConfig(**{**cfg.__dict__, "out": tmp_path / "b"}))
    assert [p.read_bytes() for p in first] == [p.read_bytes() for p in again]
    other = write_episodes(SynthConfig(**{**cfg.__dict__, "out": tmp_path / "c", "seed": 6}))
    assert first[0].read_bytes() != other[0].read_bytes()
    g, task = check_config(cfg)
    _, expected = next(session_messages(cfg, "F", g, task, seeded_start_ns(5) + 5 * 3600 * 10**9))
    got = list(read_messages(first[2]))
    assert [(m.topic, m.data, m.log_time_ns, m.publish_time_ns) for m in got] == [
        (e.key, e.payload, e.time_ns, e.time_ns) for e in expected
    ]
    meta = read_metadata(first[2])["teleop.session"]
    assert (meta["rig"], meta["scene"], meta["subject"], meta["episode"]) == (RIG, "F", "S01", "0")
    assert meta["start_time_ns"] == str(expected[0].time_ns)


def _teleop(*args, timeout=120):
    return subprocess.run([sys.executable, "-m", "teleop_aog", *args], capture_output=True, text=True, timeout=timeout)


def test_command_writes_episodes(tmp_path):
    out = tmp_path / "out"
    res = _teleop("synth", "--scene", "C", "--demos", "2", "--garment", "shorts", "--seed", "1", "--out", str(out))
    assert res.returncode == 0, res.stderr
    assert sorted(p.name for p in out.iterdir()) == ["C_000.mcap", "C_001.mcap"]
    assert "wrote 2 episode(s)" in res.stdout


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        (["--scene", "G"], "--scene G: unknown scene"),
        (["--garment", "sock"], "unknown garment 'sock'"),
        (["--demos", "0"], "--demos and --subjects must be at least 1"),
        (["--task", "TASKFILE"], "not valid JSON"),
    ],
)
def test_bad_arguments_exit_2_with_one_line(tmp_path, args, needle):
    bad = tmp_path / "task.json"
    bad.write_text('{"steps": [ {"kind": "action", ')
    args = [str(bad) if a == "TASKFILE" else a for a in args]
    res = _teleop("synth", *args, "--out", str(tmp_path / "o"))
    assert res.returncode == 2
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and needle in lines[0], res.stderr
    if "TASKFILE" in args or str(bad) in args:
        assert str(bad) in lines[0]


def test_published_session_recorded_by_teleop_record_equals_the_written_one(tmp_path):
    from teleop_aog.recorder.bridge import free_port

    endpoint = f"tcp/127.0.0.1:{free_port()}"
    start = seeded_start_ns(2)
    common = ["--scene", "F", "--garment", "towel", "--demos", "2", "--seed", "2", "--rig", "rig7"]
    recorder = subprocess.Popen(
        [sys.executable, "-m", "teleop_aog", "record", "--out", str(tmp_path / "rec"), "--episodes", "2", "--quiet", "--listen", endpoint],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )
    try:
        pub = _teleop("synth", *common, "--publish", "--rate", "4", "--start-ns", str(start), "--connect", endpoint, timeout=90)
        assert pub.returncode == 0, pub.stderr
        _, err = recorder.communicate(timeout=60)
        assert recorder.returncode == 0, err
    finally:
        recorder.kill()
    direct = write_episodes(SynthConfig(scenes=("F",), demos=2, garment="towel", seed=2, rig="rig7", out=tmp_path / "direct", start_ns=start, quiet=True))
    recorded = sorted((tmp_path / "rec").glob("*.mcap"))
    assert [p.name for p in recorded] == [p.name for p in direct] == ["F_000.mcap", "F_001.mcap"]
    for rec, dir_ in zip(recorded, direct):
        got = [(m.topic, m.schema_name, m.publish_time_ns, m.sequence, m.data) for m in read_messages(rec)
               if not m.topic.startswith("teleop/_recorder/")]
        want = [(m.topic, m.schema_name, m.publish_time_ns, m.sequence, m.data) for m in read_messages(dir_)]
        assert len(got) == len(want) and got == want
        # the demonstrator's own dropped tracking samples are seq gaps: the live recorder writes each down
        gaps = [m.decode() for m in read_messages(rec) if m.topic == "teleop/_recorder/gaps"]
        assert sum(g.count for g in gaps) == info(dir_).drops and all(g.count >= 1 for g in gaps)
        meta_rec, meta_dir = read_metadata(rec)["teleop.session"], read_metadata(dir_)["teleop.session"]
        assert {k: v for k, v in meta_rec.items() if k != "start_time_ns"} == {k: v for k, v in meta_dir.items() if k != "start_time_ns"}
