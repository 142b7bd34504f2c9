"""A replay's robot data (``--robot-mcap``) read back by readers this project did not write:
mcap's reader for the records, jsonschema for every message against the schema its file
carries, Pillow for the JPEG frames; the values against the driver's own states. Then the
command line: a model replay, a live run, and bad input."""

from __future__ import annotations

import base64
import io
import json
from collections import Counter
from pathlib import Path

import jsonschema
import numpy as np
import pytest
from helpers_rerun import blueprint_views, read_rrd
from helpers_robot import CAMERA_HZ, CAMERAS, HZ, LABEL, SIZE, robot_run
from mcap.reader import make_reader
from PIL import Image

from teleop_aog.fixtures import recordings
from teleop_aog.recorder.session import loopback_endpoint
from teleop_aog.utils.ports import free_port

TOWEL = recordings("towel")[0]


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    return robot_run(tmp_path_factory.mktemp("robot") / "robot.mcap")


def _read(path: Path) -> tuple[dict, list[tuple[str, str, int, dict]], dict]:
    """(schemas by name, [(topic, schema name, log time, message)], metadata) with mcap's reader."""
    schemas, rows = {}, []
    with open(path, "rb") as f:
        reader = make_reader(f)
        for schema, channel, message in reader.iter_messages(log_time_order=True):
            assert schema.encoding == "jsonschema" and channel.message_encoding == "json"
            schemas[schema.name] = json.loads(schema.data)
            rows.append((channel.topic, schema.name, message.log_time, json.loads(message.data)))
        metadata = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
    return schemas, rows, metadata


def _ns(stamp: dict) -> int:
    return stamp["sec"] * 1_000_000_000 + stamp["nsec"]


def test_every_message_is_valid_in_the_schema_its_file_carries(run):
    schemas, rows, metadata = _read(run.path)
    topics = {topic: name for topic, name, _, _ in rows}
    assert topics == {
        "robot/joint_states": "teleop.JointState", "robot/joint_commands": "teleop.JointState",
        "robot/left/ee_pose": "foxglove.PoseInFrame", "robot/right/ee_pose": "foxglove.PoseInFrame",
        "robot/tf": "foxglove.FrameTransform", "robot/cloth": "foxglove.PointCloud", "robot/actions": "teleop.ActionSegment",
        **{f"robot/cameras/{c}/image": "foxglove.CompressedImage" for c in CAMERAS},
        **{f"robot/cameras/{c}/calibration": "foxglove.CameraCalibration" for c in CAMERAS},
    }
    validators = {name: jsonschema.Draft202012Validator(s) for name, s in schemas.items()}
    for topic, name, log_time, message in rows:
        validators[name].validate(message)
        stamp = message.get("timestamp")
        assert stamp is not None and _ns(stamp) == log_time, topic
    meta = metadata["teleop.robot"]
    assert meta["kind"] == "robot" and meta["cameras"] == ",".join(CAMERAS) and meta["camera_size"] == "%dx%d" % SIZE
    assert meta["task"] == "fold the towel" and set(json.loads(meta["cloth_keypoints"])) >= {"bottom_left", "top_right"}
    assert Counter(t for t, *_ in rows) == {k: v for k, v in run.summary.topics.items()}


def test_joint_states_commands_and_poses_are_the_drivers(run):
    _, rows, _ = _read(run.path)
    states = [m for t, _, _, m in rows if t == "robot/joint_states"]
    commands = [m for t, _, _, m in rows if t == "robot/joint_commands"]
    assert len(states) == len(commands) == len(run.states)
    t0 = _ns(states[0]["timestamp"])
    for got, want, cmd in zip(states, run.states, commands):
        # sampled at the same control cycles as the driver's own observer, on its clock
        assert (_ns(got["timestamp"]) - t0) / 1e9 == pytest.approx(want.time_s - run.states[0].time_s, abs=1e-6)
        assert got["name"] == list(want.joint_names)
        np.testing.assert_allclose(got["position"], want.joint_positions, atol=1e-12)
        # kinematic control: the joints are placed at their commands (with their commanded
        # velocities) each cycle, and the physics step after that moves them a little (within
        # 0.1 degree); the recorded states are the simulation's, not the commands
        at = dict(zip(got["name"], got["position"]))
        np.testing.assert_allclose(cmd["position"][:14], [at[n] for n in cmd["name"][:14]], atol=2e-3)
        assert cmd["name"][14:] == ["left_gripper", "right_gripper"]
        assert cmd["position"][14] == pytest.approx(1.0 if want.grasped["left"] else 0.0, abs=1e-3)
    poses = {arm: [m for t, _, _, m in rows if t == f"robot/{arm}/ee_pose"] for arm in ("left", "right")}
    for arm, rows_ in poses.items():
        got = np.array([[m["pose"]["position"][k] for k in "xyz"] for m in rows_])
        want = np.array([s.tips[arm] for s in run.states])
        np.testing.assert_allclose(got, want, atol=1e-9)  # the fingertip link, in the world
        assert {m["frame_id"] for m in rows_} == {"world"}
    tf = [m for t, _, _, m in rows if t == "robot/tf"]
    children = Counter(m["child_frame_id"] for m in tf)
    assert children["table"] == children["garment"] == 1
    assert children["left_gripper"] == len(states) == children["head_optical"]
    left_tf = [m for m in tf if m["child_frame_id"] == "left_gripper"]
    assert [m["translation"] for m in left_tf] == [m["pose"]["position"] for m in poses["left"]]


def test_camera_frames_are_jpeg_at_their_rate_and_see_the_cloth(run):
    _, rows, _ = _read(run.path)
    duration = run.states[-1].time_s - run.states[0].time_s
    for camera in CAMERAS:
        frames = [m for t, _, _, m in rows if t == f"robot/cameras/{camera}/image"]
        assert abs(len(frames) - duration * CAMERA_HZ) <= 2, (camera, len(frames))
        assert {m["format"] for m in frames} == {"jpeg"} and {m["frame_id"] for m in frames} == {f"{camera}_optical"}
        images = [np.asarray(Image.open(io.BytesIO(base64.b64decode(m["data"]))).convert("RGB")) for m in frames]
        assert {im.shape for im in images} == {(SIZE[1], SIZE[0], 3)}
        # the cloth's face-up blue (robot.render.FACE_UP), shaded: blue well above red and green
        cloth = [float(((im[..., 2].astype(int) - im[..., 0] > 60) & (im[..., 2].astype(int) - im[..., 1] > 30)).mean())
                 for im in images]
        # the head camera looks at the table and sees the towel throughout; the wrist camera
        # sees it when the gripper is over it (at the grasp)
        assert min(cloth) > 0.02 if camera == "head" else max(cloth) > 0.3, (camera, cloth)
        calibration = [m for t, _, _, m in rows if t == f"robot/cameras/{camera}/calibration"]
        assert len(calibration) == len(frames) and calibration[0]["width"] == SIZE[0]
        k = np.array(calibration[0]["K"]).reshape(3, 3)
        assert k[0, 2] == SIZE[0] / 2 and k[1, 2] == SIZE[1] / 2


def test_the_cloth_at_its_low_rate_and_the_action_segment(run):
    _, rows, metadata = _read(run.path)
    clouds = [m for t, _, _, m in rows if t == "robot/cloth"]
    duration = run.states[-1].time_s - run.states[0].time_s
    assert abs(len(clouds) - duration * 2.0) <= 2
    first = np.frombuffer(base64.b64decode(clouds[0]["data"]), dtype="<f4").reshape(-1, 3)
    np.testing.assert_allclose(first, run.states[0].cloth_vertices, atol=1e-6)  # float32 of the driver's nodes
    triangles = np.array(json.loads(metadata["teleop.robot"]["cloth_triangles"]))
    assert triangles.max() == len(first) - 1
    (action,) = [m for t, _, _, m in rows if t == "robot/actions"]
    t0 = _ns(next(m for t, _, _, m in rows if t == "robot/joint_states")["timestamp"]) - round(run.states[0].time_s * 1e9)
    assert action["label"] == LABEL
    assert (_ns(action["start"]) - t0) / 1e9 == pytest.approx(run.action[0], abs=1e-6)
    assert (_ns(action["end"]) - t0) / 1e9 == pytest.approx(run.action[1], abs=1e-6)


def test_joint_rate_is_the_first_cycle_past_each_period(run):
    _, rows, _ = _read(run.path)
    times = np.array([lt for t, _, lt, _ in rows if t == "robot/joint_states"]) / 1e9
    steps = np.diff(times)[:-1]  # the last is the closing sample
    assert steps.min() >= 1.0 / HZ - 1e-6 and steps.max() < 1.0 / HZ + 1.0 / 160 + 1e-6


def test_a_model_replay_writes_its_robot_data_with_the_executed_actions(towel_model, tmp_path, teleop):
    out, rrd = tmp_path / "robot", tmp_path / "replay.rrd"
    done = teleop("replay", str(towel_model), "--open-loop", "--nodes", "40", "--rrd", str(rrd), "--json",
                  "--robot-mcap", str(out), "--cameras", "right_wrist", "--camera-hz", "1", "--camera-size", "32x24",
                  timeout=600)
    assert done.returncode == 0, done.stderr
    report = json.loads(done.stdout)
    path = out / "towel.mcap"
    assert report["robot_mcap"]["path"] == str(path) and report["robot_mcap"]["camera_frames"]["right_wrist"] > 0
    assert report["robot_mcap"]["renderer"] == "tiny" and report["robot_mcap"]["render_ms_per_image"] > 0
    _, rows, metadata = _read(path)
    actions = [m["label"] for t, _, _, m in rows if t == "robot/actions"]
    assert actions == [a["label"] for a in report["actions"] if not a["skipped"]] == report["sequence"]
    assert metadata["teleop.robot"]["mode"] == "open-loop" and metadata["teleop.robot"]["task"] == "fold the towel"
    # the same frames in the rerun recording, as encoded images at their sim times
    jpegs = [base64.b64decode(m["data"]) for t, _, _, m in rows if t == "robot/cameras/right_wrist/image"]
    logged = read_rrd(rrd, {"/cameras/right_wrist"})["/cameras/right_wrist"]
    assert [bytes(bytearray(blob[0])) for blob in logged["EncodedImage:blob"]] == jpegs
    views = blueprint_views(rrd)  # each camera in a view of its own
    assert views["right_wrist"]["class"] == "2D" and views["right_wrist"]["origin"] == "/cameras/right_wrist", views
    again = teleop("replay", str(towel_model), "--open-loop", "--no-rrd", "--robot-mcap", str(out))
    assert again.returncode == 2 and "already exists" in again.stderr and len(again.stderr.strip().splitlines()) == 1


def test_a_live_run_writes_its_robot_data(tmp_path, teleop):
    out = tmp_path / "robot"
    done = teleop("replay", "--live", "--listen", loopback_endpoint(free_port()), "--duration", "1", "--nodes", "40",
                  "--robot-mcap", str(out), "--robot-hz", "20", "--json", "--quiet", timeout=300)
    assert done.returncode == 0, done.stderr
    report = json.loads(done.stdout)
    (path,) = out.glob("live-*.mcap")
    assert report["robot_mcap"]["path"] == str(path)
    _, rows, metadata = _read(path)
    counts = Counter(t for t, *_ in rows)
    assert 15 <= counts["robot/joint_states"] <= 25 and "robot/actions" not in counts  # 1 s at 20 Hz; no segments live
    assert metadata["teleop.robot"]["mode"] == "live"


@pytest.mark.parametrize("args, message", [
    (["--cameras", "belly"], "unknown camera 'belly'"),
    (["--cameras", "head"], "give --robot-mcap DIR too"),
    (["--robot-mcap", "X", "--cameras", "head", "--camera-size", "65x48"], "expected even numbers of pixels"),
    (["--robot-mcap", "X", "--camera-size", "big"], "expected WIDTHxHEIGHT"),
    (["--robot-mcap", "X", "--camera-hz", "0", "--cameras", "head"], "camera rate must be positive"),
    (["--robot-mcap", "X", "--robot-hz", "-1"], "robot data rates must be positive"),
    (["--nodes", "5"], "--nodes 5: expected 20..2000 cloth nodes"),
])
def test_bad_robot_data_options_are_one_line_and_exit_2(args, message, tmp_path, teleop):
    res = teleop.main("replay", str(TOWEL), "--no-rrd", *[str(tmp_path / a) if a == "X" else a for a in args])
    assert res.returncode == 2, res.stderr
    assert message in res.stderr and len(res.stderr.strip().splitlines()) == 1, res.stderr


@pytest.mark.slow
def test_a_directory_of_recordings_writes_one_file_each_with_the_learned_segments(tmp_path, teleop):
    import shutil

    from teleop_aog.learner.episode import load_episode
    from teleop_aog.learner.segment import segment

    src = tmp_path / "session"
    src.mkdir()
    shutil.copy(TOWEL, src / TOWEL.name)
    out = tmp_path / "robot"
    done = teleop("replay", str(src), "--nodes", "40", "--rate", "4", "--no-rrd", "--json", "--robot-mcap", str(out),
                  "--robot-hz", "20", timeout=900)
    assert done.returncode == 0, done.stderr
    (report,) = json.loads(done.stdout)  # a directory: a list, one report a recording
    path = out / TOWEL.with_suffix(".mcap").name
    assert report["robot_mcap"]["path"] == str(path)
    _, rows, metadata = _read(path)
    assert metadata["teleop.robot"]["mode"] == "recording" and metadata["teleop.robot"]["source"] == str(src / TOWEL.name)
    actions = [m for t, _, _, m in rows if t == "robot/actions"]
    assert [a["label"] for a in actions] == [a.label for a in segment(load_episode(TOWEL))] == ["bottom_left+bottom_right"]
    # the segment spans the grasp on the playback: both grippers are closed at its middle, open before it
    start, end = _ns(actions[0]["start"]), _ns(actions[0]["end"])
    commands = [(lt, m) for t, _, lt, m in rows if t == "robot/joint_commands"]
    middle = min(commands, key=lambda c: abs(c[0] - (start + end) / 2))[1]
    assert middle["position"][14:] == [1.0, 1.0]
    assert commands[0][1]["position"][14:] == [0.0, 0.0] and commands[0][0] < start
