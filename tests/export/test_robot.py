"""The export of a replay's robot data (``teleop replay --robot-mcap``) read back by readers this
project did not write: pyarrow, Hugging Face ``datasets`` and PyAV (every video frame) for the
LeRobotDataset, rosbags' AnyReader and mcap-ros2-support for the bag. Every value is checked
against the robot data as mcap's own reader gives it (JSON, base64 JPEG), not as the export
reads it."""

from __future__ import annotations

import base64
import io
import json
from pathlib import Path

import av
import datasets
import numpy as np
import pandas as pd
import pyarrow.parquet as pq
import pytest
from helpers_robot import CAMERAS, LABEL, SIZE, robot_run
from mcap.reader import make_reader
from PIL import Image

from teleop_aog.cli import main
from teleop_aog.export.robot import IDLE, STATE_NAMES
from teleop_aog.fixtures import recordings

FPS = 10
NS = 1_000_000_000


@pytest.fixture(scope="module")
def robot_dir(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("robot") / "robot"
    for name in ("ep0", "ep1"):
        robot_run(root / f"{name}.mcap")
    return root


@pytest.fixture(scope="module")
def dataset(robot_dir, tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("lerobot") / "baxter"
    assert main(["export", str(robot_dir), "--format", "lerobot", "--out", str(out), "--fps", str(FPS), "--quiet"]) == 0
    return out


@pytest.fixture(scope="module")
def bags(robot_dir, tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("bags")
    assert main(["export", str(robot_dir), "--format", "rosbag2", "--out", str(out), "--quiet"]) == 0
    return out


def _source(path: Path) -> dict[str, list[tuple[int, dict]]]:
    """The robot data by topic, [(log time, JSON message)], read with mcap's reader."""
    out: dict[str, list] = {}
    with open(path, "rb") as f:
        for _, channel, message in make_reader(f).iter_messages(log_time_order=True):
            out.setdefault(channel.topic, []).append((message.log_time, json.loads(message.data)))
    return out


def _jpeg(message: dict) -> np.ndarray:
    return np.asarray(Image.open(io.BytesIO(base64.b64decode(message["data"]))).convert("RGB"))


def _interp(times, rows, at) -> np.ndarray:
    rows = np.asarray(rows, dtype=float)
    return np.column_stack([np.interp(at, times, rows[:, i]) for i in range(rows.shape[1])])


def _expected_frames(path: Path, fps: int) -> dict:
    """What each frame must hold, computed from the robot data (docs/export.md "From a replay")."""
    src = _source(path)
    states, commands = src["robot/joint_states"], src["robot/joint_commands"]
    t = np.array([lt for lt, _ in states])
    n = int((t[-1] - t[0]) * fps // NS) + 1
    at = t[0] + (np.arange(n) * NS) // fps
    names = states[0][1]["name"]
    q = _interp(t, [[m["position"][names.index(j)] for j in STATE_NAMES[:14]] for _, m in states], at)
    fingers = _interp(t, [[abs(m["position"][names.index(f)]) for f in
                           ("l_gripper_l_finger_joint", "l_gripper_r_finger_joint",
                            "r_gripper_l_finger_joint", "r_gripper_r_finger_joint")] for _, m in states], at)
    grips = [1 - fingers[:, :2].mean(1) / 0.020833, 1 - fingers[:, 2:].mean(1) / 0.020833]
    tc = np.array([lt for lt, _ in commands])
    nxt = np.minimum(at + NS // fps, t[-1])
    nxt[-1] = at[-1]
    action = _interp(tc, [m["position"] for _, m in commands], nxt)
    assert commands[0][1]["name"] == STATE_NAMES
    (segment,) = [m for _, m in src["robot/actions"]]
    start, end = (s["sec"] * NS + s["nsec"] for s in (segment["start"], segment["end"]))
    subtasks = [segment["label"] if start <= a <= end else IDLE for a in at]
    images = {}
    for camera in CAMERAS:
        frames = src[f"robot/cameras/{camera}/image"]
        ft = np.array([lt for lt, _ in frames])
        pick = np.clip(np.searchsorted(ft, at, side="right") - 1, 0, len(frames) - 1)
        images[camera] = np.stack([_jpeg(frames[i][1]) for i in pick])
    return {"n": n, "state": np.column_stack([q, np.clip(grips[0], 0, 1), np.clip(grips[1], 0, 1)]),
            "action": action, "subtasks": subtasks, "images": images}


def test_an_image_topic_names_its_camera():
    from teleop_aog.recorder.robot_format import calibration_topic, image_camera, image_topic

    assert [image_camera(image_topic(c)) for c in ("head", "left_wrist")] == ["head", "left_wrist"]
    assert image_camera(calibration_topic("head")) is None and image_camera("robot/cameras//image") is None


def test_the_dataset_holds_the_robots_joints_commands_and_subtasks(dataset, robot_dir):
    info = json.loads((dataset / "meta" / "info.json").read_text())
    assert info["codebase_version"] == "v3.0" and info["fps"] == FPS and info["total_episodes"] == 2
    ft = info["features"]
    assert ft["observation.state"]["names"] == ft["action"]["names"] == STATE_NAMES
    assert ft["observation.state"]["shape"] == [16] and ft["action"]["shape"] == [16]
    assert ft["observation.environment_state"]["shape"] == [18]  # the towel's 6 keypoints, x y z
    for camera in CAMERAS:
        assert ft[f"observation.images.{camera}"]["shape"] == [SIZE[1], SIZE[0], 3]
    table = pq.read_table(dataset / "data" / "chunk-000" / "file-000.parquet")
    subtasks = list(pd.read_parquet(dataset / "meta" / "subtasks.parquet").index)
    tasks = list(pd.read_parquet(dataset / "meta" / "tasks.parquet").index)
    assert tasks == ["fold the towel"] and set(subtasks) == {IDLE, LABEL}
    episodes = np.array(table["episode_index"].to_pylist())
    for e, name in enumerate(("ep0", "ep1")):
        want = _expected_frames(robot_dir / f"{name}.mcap", FPS)
        rows = np.flatnonzero(episodes == e)
        assert len(rows) == want["n"]
        state = np.array(table["observation.state"].to_pylist())[rows]
        action = np.array(table["action"].to_pylist())[rows]
        np.testing.assert_allclose(state, want["state"], atol=1e-5)  # float32 of the interpolated joints
        np.testing.assert_allclose(action, want["action"], atol=1e-5)
        got_sub = [subtasks[i] for i in np.array(table["subtask_index"].to_pylist())[rows]]
        assert got_sub == want["subtasks"] and LABEL in got_sub and got_sub[0] == IDLE
        assert state[:, 14].max() > 0.99 and state[:, 14].min() < 0.01  # the left gripper closed and opened


def test_every_video_frame_is_the_cameras_frame_of_its_time(dataset, robot_dir):
    info = json.loads((dataset / "meta" / "info.json").read_text())
    eps = datasets.Dataset.from_parquet(str(dataset / "meta" / "episodes" / "chunk-000" / "file-000.parquet"))
    wants = [_expected_frames(robot_dir / f"{name}.mcap", FPS) for name in ("ep0", "ep1")]
    for camera in CAMERAS:
        key = f"observation.images.{camera}"
        path = dataset / info["video_path"].format(video_key=key, chunk_index=0, file_index=0)
        with av.open(str(path)) as f:
            decoded = [fr.to_ndarray(format="rgb24") for fr in f.decode(video=0)]
        source = np.concatenate([w["images"][camera] for w in wants])
        assert len(decoded) == len(source) == sum(eps["length"])
        errors = [np.abs(d.astype(int) - s).mean() for d, s in zip(decoded, source)]
        assert max(errors) < 12, (camera, max(errors))  # JPEG, then H.264 at crf 30, of 64 x 48 pictures
        stats = json.loads((dataset / "meta" / "stats.json").read_text())[key]
        np.testing.assert_allclose(np.array(stats["mean"]).reshape(3), (source.reshape(-1, 3) / 255.0).mean(0))


def test_stats_equal_the_data(dataset):
    stats = json.loads((dataset / "meta" / "stats.json").read_text())
    table = pq.read_table(dataset / "data" / "chunk-000" / "file-000.parquet")
    for key in ("observation.state", "action", "observation.environment_state"):
        values = np.array(table[key].to_pylist(), dtype=np.float64)
        for name, fn in (("min", np.min), ("max", np.max), ("mean", np.mean), ("std", np.std)):
            np.testing.assert_allclose(stats[key][name], fn(values, axis=0), rtol=1e-9, atol=1e-12, err_msg=f"{key} {name}")
    ds = datasets.load_dataset("parquet", data_dir=str(dataset / "data"), split="train")
    assert len(ds) == len(table) and ds.features["observation.state"].length == 16


def _anyreader(bag: Path) -> dict[str, list]:
    from rosbags.highlevel import AnyReader

    out: dict[str, list] = {}
    with AnyReader([bag]) as reader:
        for c, t, raw in reader.messages():
            out.setdefault(c.topic, []).append((c.msgtype, t, reader.deserialize(raw, c.msgtype)))
    return out


def test_the_bag_decodes_every_message_equal_to_the_robot_data(bags, robot_dir):
    for name in ("ep0", "ep1"):
        src = _source(robot_dir / f"{name}.mcap")
        got = _anyreader(bags / name)
        for topic, ros in (("robot/joint_states", "/robot/joint_states"), ("robot/joint_commands", "/robot/joint_commands")):
            assert len(got[ros]) == len(src[topic])
            for (lt, m), (msgtype, t, msg) in zip(src[topic], got[ros]):
                assert msgtype == "sensor_msgs/msg/JointState" and t == lt
                assert list(msg.name) == m["name"] and msg.position.tolist() == m["position"]
                assert msg.velocity.tolist() == m["velocity"] and len(msg.effort) == 0
                assert msg.header.stamp.sec * NS + msg.header.stamp.nanosec == lt
        for camera in CAMERAS:
            images = got[f"/robot/cameras/{camera}/image/compressed"]
            want = src[f"robot/cameras/{camera}/image"]
            assert [(x[0], x[2].format) for x in images] == [("sensor_msgs/msg/CompressedImage", "jpeg")] * len(want)
            assert [bytes(x[2].data) for x in images] == [base64.b64decode(m["data"]) for _, m in want]
            assert [x[2].header.frame_id for x in images] == [f"{camera}_optical"] * len(want)
            info = got[f"/robot/cameras/{camera}/camera_info"]
            assert info[0][2].k.tolist() == src[f"robot/cameras/{camera}/calibration"][0][1]["K"]
        for arm in ("left", "right"):
            poses = got[f"/robot/{arm}/ee_pose"]
            want = src[f"robot/{arm}/ee_pose"]
            assert [(p[2].pose.position.x, p[2].pose.orientation.w, p[2].header.frame_id) for p in poses] == \
                [(m["pose"]["position"]["x"], m["pose"]["orientation"]["w"], "world") for _, m in want]
        clouds = got["/robot/cloth"]
        assert [bytes(c[2].data) for c in clouds] == [base64.b64decode(m["data"]) for _, m in src["robot/cloth"]]
        assert clouds[0][2].width * 12 == len(clouds[0][2].data) and [f.name for f in clouds[0][2].fields] == list("xyz")
        (static,) = got["/tf_static"]
        assert sorted(tr.child_frame_id for tr in static[2].transforms) == ["garment", "table"]
        assert len(got["/tf"]) == len(src["robot/tf"]) - 2
        (action,) = got["/robot/actions"]
        assert json.loads(action[2].data) == src["robot/actions"][0][1]


def test_mcap_ros2_support_decodes_every_message(bags, robot_dir):
    from mcap_ros2.decoder import DecoderFactory

    (storage,) = (bags / "ep0").glob("*.mcap")
    counts: dict[str, int] = {}
    with open(storage, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        for schema, channel, _, decoded in reader.iter_decoded_messages():
            assert schema.encoding == "ros2msg" and channel.message_encoding == "cdr" and decoded is not None
            counts[channel.topic] = counts.get(channel.topic, 0) + 1
    src = _source(robot_dir / "ep0.mcap")
    assert sum(counts.values()) == sum(len(v) for v in src.values()) - 1  # the two static transforms are one message


def test_bad_robot_data_input_is_one_line_exit_2(robot_dir, tmp_path, capsys):
    cut = tmp_path / "cut.mcap"
    cut.write_bytes((robot_dir / "ep0.mcap").read_bytes()[:5000])
    cases = [
        ([str(cut), "--format", "lerobot"], "truncated MCAP file"),
        ([str(robot_dir / "ep0.mcap"), str(recordings("towel")[0]), "--format", "lerobot"], "a dataset holds one or the other"),
        ([str(cut), "--format", "rosbag2"], "truncated MCAP file"),
    ]
    for args, message in cases:
        capsys.readouterr()
        assert main(["export", *args, "--out", str(tmp_path / "out")]) == 2, args
        err = capsys.readouterr().err
        assert message in err and len(err.strip().splitlines()) == 1, err
