"""``teleop export --format rosbag2`` read back by readers this project did not write: rosbags'
AnyReader and mcap-ros2-support's decoder through mcap's reader. Every message must decode and
equal its source (read with recorder.reader): positions, orientations, stamps, frames, buttons."""

from __future__ import annotations

import base64
import json
from pathlib import Path

import numpy as np
import pytest
import yaml
from helpers_mcap import RIG, T0_NS, event_payload, scene_payload, small_episode, tf_payload, write_recording

from teleop_aog.cli import main
from teleop_aog.export.rosbag2 import JOY_AXES, JOY_BUTTONS, ros_name, write_bag
from teleop_aog.fixtures import recordings
from teleop_aog.recorder.messages import parse_key
from teleop_aog.recorder.reader import read_messages

FIXTURE = recordings("t-shirt")[-3]  # F_000: 10537 messages, 23 s


def _expected(path: Path) -> dict[str, list[tuple]]:
    """What each topic of the bag must hold, from the recording: (log time, fields...)."""
    out: dict[str, list[tuple]] = {}
    tf = []
    for m in read_messages(path):
        key = parse_key(m.topic)
        if key is None:
            continue
        d = m.decode()
        if key.kind == "pose":
            p, q = d.pose.position, d.pose.orientation
            out.setdefault(f"/{m.topic}", []).append(
                (m.log_time_ns, d.timestamp.ns, d.frame_id, (p.x, p.y, p.z), (q.x, q.y, q.z, q.w)))
        elif key.kind == "input":
            b = d.buttons
            axes = tuple(np.float32([d.trigger, d.grip, d.thumbstick.x, d.thumbstick.y]).tolist())
            buttons = (int(b.a), int(b.b), int(b.x), int(b.y), int(b.thumbstick), int(b.menu))
            out.setdefault(f"/teleop/{key.rig}/{key.part}/joy", []).append(
                (m.log_time_ns, d.timestamp.ns, d.hand, axes, buttons))
        elif key.kind == "tf":
            t, r = d.translation, d.rotation
            tf.append((m.log_time_ns, d.timestamp.ns, d.parent_frame_id, d.child_frame_id,
                       (t.x, t.y, t.z), (r.x, r.y, r.z, r.w)))
        else:
            out.setdefault(f"/{m.topic}", []).append((m.log_time_ns, m.data.decode()))
    if len({row[2:] for row in tf}) == 1:
        out["/tf_static"] = [(tf[0][0], [tf[0][1:]])]
    else:
        out["/tf"] = [(row[0], [row[1:]]) for row in tf]
    return out


def _ns(stamp) -> int:
    return stamp.sec * 1_000_000_000 + (stamp.nanosec if hasattr(stamp, "nanosec") else stamp.nsec)


def _row(topic: str, log_time_ns: int, msg) -> tuple:
    """A decoded bag message as the tuple :func:`_expected` builds (either reader's objects)."""
    if topic.endswith("/pose"):
        p, q = msg.pose.position, msg.pose.orientation
        return (log_time_ns, _ns(msg.header.stamp), msg.header.frame_id, (p.x, p.y, p.z), (q.x, q.y, q.z, q.w))
    if topic.endswith("/joy"):
        return (log_time_ns, _ns(msg.header.stamp), msg.header.frame_id,
                tuple(np.float32(msg.axes).tolist()), tuple(int(b) for b in msg.buttons))
    if topic in ("/tf", "/tf_static"):
        return (log_time_ns, [(_ns(t.header.stamp), t.header.frame_id, t.child_frame_id,
                               (t.transform.translation.x, t.transform.translation.y, t.transform.translation.z),
                               (t.transform.rotation.x, t.transform.rotation.y, t.transform.rotation.z,
                                t.transform.rotation.w)) for t in msg.transforms])
    return (log_time_ns, msg.data)


def _read_anyreader(bag: Path) -> tuple[dict[str, list[tuple]], dict[str, str]]:
    from rosbags.highlevel import AnyReader

    got: dict[str, list[tuple]] = {}
    with AnyReader([bag]) as reader:
        types = {c.topic: c.msgtype for c in reader.connections}
        for conn, t, raw in reader.messages():
            got.setdefault(conn.topic, []).append(_row(conn.topic, t, reader.deserialize(raw, conn.msgtype)))
    return got, types


def _read_mcap_ros2(bag: Path) -> tuple[dict[str, list[tuple]], set[tuple[str, str]]]:
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    got: dict[str, list[tuple]] = {}
    encodings = set()
    (storage,) = bag.glob("*.mcap")
    with open(storage, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        for schema, channel, message, decoded in reader.iter_decoded_messages(log_time_order=True):
            encodings.add((schema.encoding, channel.message_encoding))
            got.setdefault(channel.topic, []).append(_row(channel.topic, message.log_time, decoded))
    return got, encodings


@pytest.fixture(scope="module")
def fixture_bag(tmp_path_factory) -> Path:
    bag = tmp_path_factory.mktemp("bags") / "F_000"
    write_bag(FIXTURE, bag)
    return bag


def test_the_bag_is_a_rosbag2_directory_with_mcap_storage(fixture_bag):
    meta = yaml.safe_load((fixture_bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert meta["version"] == 9 and meta["storage_identifier"] == "mcap"
    assert meta["relative_file_paths"] == ["F_000.mcap"] and (fixture_bag / "F_000.mcap").is_file()
    assert not list(fixture_bag.parent.glob(".*")), "no scratch folder is left behind"
    assert meta["message_count"] == sum(len(v) for v in _expected(FIXTURE).values())
    static = [t["topic_metadata"] for t in meta["topics_with_message_count"] if t["topic_metadata"]["name"] == "/tf_static"]
    assert static[0]["offered_qos_profiles"][0]["durability"] == "transient_local"


def test_rosbags_reads_every_message_equal_to_the_recording(fixture_bag):
    got, types = _read_anyreader(fixture_bag)
    expected = _expected(FIXTURE)
    assert set(got) == set(expected)
    for topic, rows in expected.items():
        assert got[topic] == rows, topic
    assert types == {
        "/tf_static": "tf2_msgs/msg/TFMessage",
        **{f"/teleop/synth/{p}/pose": "geometry_msgs/msg/PoseStamped" for p in ("head", "left", "right")},
        **{f"/teleop/synth/{h}/joy": "sensor_msgs/msg/Joy" for h in ("left", "right")},
        "/teleop/synth/events": "std_msgs/msg/String", "/teleop/synth/scene": "std_msgs/msg/String",
    }
    (static,) = got["/tf_static"]
    assert [(t[1], t[2]) for t in static[1]] == [("vr_world", "table")]
    assert any(b for row in got["/teleop/synth/left/joy"] for b in row[4]) or \
        any(row[3][1] > 0.5 for row in got["/teleop/synth/left/joy"]), "the grips and buttons carry something"


def test_mcap_ros2_support_decodes_every_message_equal_to_the_recording(fixture_bag):
    got, encodings = _read_mcap_ros2(fixture_bag)
    assert encodings == {("ros2msg", "cdr")}
    expected = _expected(FIXTURE)
    assert set(got) == set(expected)
    for topic, rows in expected.items():
        assert got[topic] == rows, topic
    scene = json.loads(got["/teleop/synth/scene"][0][1])
    assert scene["garment"]["type"] == "t-shirt"


def test_joy_layout_is_documented_in_order():
    assert JOY_AXES == ("trigger", "grip", "thumbstick.x", "thumbstick.y")
    assert JOY_BUTTONS == ("a", "b", "x", "y", "thumbstick", "menu")


def test_ros_names_of_keys():
    assert ros_name("teleop/rig0/head/pose") == "/teleop/rig0/head/pose"
    assert ros_name("teleop/my-rig.2/left/input") == "/teleop/my_rig_2/left/input"
    assert ros_name("teleop/7rig/events") == "/teleop/_7rig/events"


def test_a_moving_transform_goes_on_tf_message_by_message(tmp_path):
    msgs = [m for m in small_episode(1.0) if not m[0].endswith("/tf")]
    msgs += [(f"teleop/{RIG}/tf", tf_payload(i, T0_NS + i * 100_000_000, translation=(0.1 * i, 0.8, -0.5)),
              T0_NS + i * 100_000_000 + 5) for i in range(5)]
    write_recording(tmp_path / "moving.mcap", sorted(msgs, key=lambda m: m[2]))
    write_bag(tmp_path / "moving.mcap", tmp_path / "bag")
    got, _ = _read_anyreader(tmp_path / "bag")
    expected = _expected(tmp_path / "moving.mcap")
    assert "/tf_static" not in got and len(got["/tf"]) == 5
    assert got == expected


def test_a_camera_goes_in_as_compressed_images_byte_for_byte(tmp_path):
    from teleop_aog.utils.jpeg import encode_jpeg

    key = f"teleop/{RIG}/camera/head/image"
    jpegs = [encode_jpeg(np.full((24, 32, 3), 40 * i, np.uint8), 80) for i in range(5)]
    msgs = small_episode(1.0) + [
        (key, {"timestamp": {"sec": T0_NS // 10**9, "nsec": i * 100_000_000}, "frame_id": "head_optical",
               "data": base64.b64encode(j).decode(), "format": "jpeg", "seq": i}, T0_NS + i * 100_000_000 + 7)
        for i, j in enumerate(jpegs)]
    write_recording(tmp_path / "camera.mcap", sorted(msgs, key=lambda m: m[2]))
    write_bag(tmp_path / "camera.mcap", tmp_path / "bag")
    from rosbags.highlevel import AnyReader

    with AnyReader([tmp_path / "bag"]) as reader:
        (conn,) = [c for c in reader.connections if c.topic == f"/{key}"]
        assert conn.msgtype == "sensor_msgs/msg/CompressedImage"
        got = [(t, reader.deserialize(raw, conn.msgtype)) for _, t, raw in reader.messages(connections=[conn])]
    assert [bytes(m.data) for _, m in got] == jpegs
    assert [(t, _ns(m.header.stamp), m.header.frame_id, m.format) for t, m in got] == [
        (T0_NS + i * 100_000_000 + 7, T0_NS // 10**9 * 10**9 + i * 100_000_000, "head_optical", "jpeg") for i in range(5)]


def test_a_directory_keeps_its_tree_one_bag_per_file(tmp_path, capsys):
    src = tmp_path / "session"
    write_recording(src / "a" / "F_000.mcap", small_episode(0.5))
    write_recording(src / "F_001.mcap", small_episode(0.5, episode=1))
    assert main(["export", str(src), str(src / "F_001.mcap"), "--format", "rosbag2", "--out", str(tmp_path / "out")]) == 0
    out = capsys.readouterr()
    assert "wrote 2 bags" in out.out and "[2/2]" in out.err
    assert sorted(p.parent.relative_to(tmp_path / "out").as_posix() for p in (tmp_path / "out").rglob("metadata.yaml")) \
        == ["F_001", "a/F_000"]
    got, _ = _read_anyreader(tmp_path / "out" / "a" / "F_000")
    assert got == _expected(src / "a" / "F_000.mcap")


def _one_error_line(capsys, *needles: str) -> None:
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("teleop export: "), err
    for needle in needles:
        assert needle in err[0], err[0]


def test_a_non_recording_is_one_line_exit_2(tmp_path, capsys):
    bad = tmp_path / "notes.mcap"
    bad.write_text("not a recording")
    assert main(["export", str(bad), "--format", "rosbag2", "--out", str(tmp_path / "out"), "--quiet"]) == 2
    _one_error_line(capsys, str(bad), "not an MCAP file")
    assert not (tmp_path / "out" / "notes").exists()


def test_an_episode_without_poses_is_one_line_exit_2(tmp_path, capsys):
    path = tmp_path / "F_000.mcap"
    write_recording(path, [(f"teleop/{RIG}/scene", scene_payload(0, T0_NS, rig=RIG), T0_NS),
                           (f"teleop/{RIG}/events", event_payload(0, T0_NS, "episode_start"), T0_NS)])
    assert main(["export", str(path), "--format", "rosbag2", "--out", str(tmp_path / "out"), "--quiet"]) == 2
    _one_error_line(capsys, str(path), "no pose messages")
    assert not (tmp_path / "out").exists() or not any((tmp_path / "out").iterdir())


def test_a_bad_file_in_a_directory_does_not_stop_the_good_ones(tmp_path, capsys):
    write_recording(tmp_path / "in" / "F_000.mcap", small_episode(0.3))
    (tmp_path / "in" / "F_001.mcap").write_bytes(b"")
    assert main(["export", str(tmp_path / "in"), "--format", "rosbag2", "--out", str(tmp_path / "out"), "--quiet"]) == 2
    captured = capsys.readouterr()
    assert "wrote 1 bag" in captured.out
    assert captured.err.strip().splitlines() == [f"teleop export: {tmp_path / 'in' / 'F_001.mcap'}: empty file"]
    assert (tmp_path / "out" / "F_000" / "metadata.yaml").is_file() and not (tmp_path / "out" / "F_001").exists()


def test_an_existing_bag_is_refused(tmp_path, capsys):
    (tmp_path / "out" / "F_000").mkdir(parents=True)
    assert main(["export", str(FIXTURE), "--format", "rosbag2", "--out", str(tmp_path / "out"), "--quiet"]) == 2
    _one_error_line(capsys, "already exists")


def test_teleop_export_runs_as_a_command(tmp_path, teleop):
    """One run of the installed entry point on a committed fixture."""
    fixture = recordings("towel")[0]
    out = teleop("export", fixture, "--format", "rosbag2", "--out", tmp_path, timeout=120, check=0)
    assert out.stdout.startswith("wrote 1 bag (") and "teleop export: [1/1]" in out.stderr
    got, _ = _read_anyreader(tmp_path / "F_000")
    assert got == _expected(fixture)


def test_a_long_write_says_how_far_it_got(tmp_path, monkeypatch):
    from teleop_aog.export import rosbag2

    monkeypatch.setattr(rosbag2, "PROGRESS_S", -1.0)
    lines = []
    write_recording(tmp_path / "a.mcap", small_episode(0.2))
    summary = write_bag(tmp_path / "a.mcap", tmp_path / "bag", progress=lines.append)
    counts = [int(line.removeprefix(f"{tmp_path / 'a.mcap'}: ").split()[0]) for line in lines]
    assert len(counts) > 10 and counts == sorted(counts) and counts[-1] < summary.messages
    assert lines[-1].endswith(" messages written")
