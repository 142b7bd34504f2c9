"""``teleop xr``'s parts without a browser: the clock estimate, the calibration, the bridge's
streams (every payload through the one decoder), and the server's guards, with a real
WebSocket client of our own (the ``websockets`` package) on loopback.
"""

from __future__ import annotations

import asyncio
import hashlib
import json
import re
import socket
import ssl
import threading
import time

import msgspec
import numpy as np
import pytest
from conftest import wait_until
from scipy.spatial.transform import RigidTransform, Rotation

from teleop_aog.recorder.messages import decode, parse_key
from teleop_aog.rig import calibration as cal
from teleop_aog.rig import protocol, tls
from teleop_aog.rig.bridge import Bridge, BridgeConfig, SceneSpec
from teleop_aog.rig.clock import SKEW_BOUND, ClockOffset, ClockSample
from teleop_aog.rig.errors import RigError
from teleop_aog.rig.server import HARD_LIMIT_BYTES, ServerOptions, XRServer

T0_NS = 1_800_000_000_000_000_000


# -- the clock -----------------------------------------------------------------------------


def test_the_offset_is_within_its_bound_whatever_the_delays():
    rng = np.random.default_rng(3)
    true_offset = 1_799_999_000_123_456_789  # host_ns - page_ms * 1e6
    clock = ClockOffset()
    for i in range(40):
        sent = T0_NS + i * 250_000_000
        up, down = rng.exponential(2e6), rng.exponential(0.3e6)  # asymmetric, queued delays
        page_ms = (sent + up - true_offset) / 1e6
        clock.add(ClockSample(sent, page_ms, int(sent + up + down)))
        now = int(sent + up + down)
        assert abs(clock.offset_ns - true_offset) <= clock.uncertainty_ns(now) + 1
    best = min(clock.samples, key=lambda s: s.bound_ns(now))
    assert clock.uncertainty_ns(now) == best.bound_ns(now)
    assert clock.to_host_ns(1000.0) == 1_000_000_000 + clock.offset_ns


def test_an_old_tight_sample_gives_way_as_its_bound_grows_and_leaves_the_window():
    clock = ClockOffset(window_s=10.0)
    clock.add(ClockSample(T0_NS, 0.0, T0_NS + 100_000))  # 0.1 ms round trip
    later = T0_NS + 5_000_000_000
    clock.add(ClockSample(later, 5000.0, later + 300_000))
    # the first one's bound: 50 us + 5 s x 50 ppm = 300 us > the second's 150 us
    assert clock.uncertainty_ns(later + 300_000) == pytest.approx(150_000)
    clock.add(ClockSample(T0_NS + 11_000_000_000, 11000.0, T0_NS + 11_000_400_000))
    assert all(s.host_received_ns >= T0_NS + 1_000_000_000 for s in clock.samples)
    assert SKEW_BOUND == 50e-6


def test_no_estimate_before_a_sample_and_a_negative_round_trip_is_ignored():
    clock = ClockOffset()
    with pytest.raises(ValueError):
        clock.offset_ns
    clock.add(ClockSample(T0_NS, 0.0, T0_NS - 5))
    assert not clock.ready
    clock.add(ClockSample(T0_NS, 0.0, T0_NS + 10))
    clock.reset()
    assert not clock.ready


# -- calibration ---------------------------------------------------------------------------


@pytest.mark.parametrize("seed", range(5))
def test_three_corners_give_the_table_frame_in_either_order(seed):
    rng = np.random.default_rng(seed)
    yaw = Rotation.from_euler("y", rng.uniform(-180, 180), degrees=True)
    tilt = Rotation.from_rotvec(rng.normal(size=3) / np.sqrt(3) * np.radians(rng.uniform(0, 5)))
    # a table frame in vr_world: its z is vr's +y, tilted a little and turned about the vertical
    level = Rotation.from_matrix(np.column_stack([[1, 0, 0], [0, 0, -1], [0, 1, 0]]))
    vr_from_table = RigidTransform.from_components(rng.uniform([-1, 0.6, -1.5], [1, 0.9, -0.3]), tilt * yaw * level)
    w, d = rng.uniform(0.5, 1.6), rng.uniform(0.4, 1.0)
    corners = vr_from_table.apply([[0, 0, 0], [w, 0, 0], [0, d, 0]])
    for order in ([0, 1, 2], [0, 2, 1]):  # the same frame whichever neighbour comes first
        got = cal.table_from_corners(corners[order])
        assert np.allclose(got.vr_from_table.as_matrix(), vr_from_table.as_matrix(), atol=1e-9)
        assert got.size == pytest.approx((w, d))


@pytest.mark.parametrize("points, words", [
    ([[0, 0.7, 0], [0.05, 0.7, 0], [0, 0.7, -0.5]], "cm: touch corners"),
    ([[0, 0.7, 0], [0.5, 0.7, 0], [0.5, 0.7, -0.3]], "meet at"),
    ([[0, 0.7, 0], [0.5, 0.7, 0], [0, 1.2, -0.2]], "tilted"),
    ([[0, 0.7, 0], [0.5, 0.7, 0], [1.0, 0.7, 0]], "meet at"),
    ([[0, 0.7, 0], [0.5, 0.7, 0], [0, float("nan"), 0]], "finite"),
])
def test_touches_that_make_no_table_corner_are_refused(points, words):
    with pytest.raises(cal.CalibrationError, match=words):
        cal.table_from_corners(points)


def test_the_calibration_file_round_trips_and_bad_files_are_named(tmp_path):
    made = cal.table_from_corners([[-0.6, 0.75, -0.3], [0.6, 0.75, -0.3], [-0.6, 0.75, -1.1]])
    path = tmp_path / "sub" / "calibration.json"
    cal.save(made, path)
    back = cal.load(path)
    assert np.allclose(back.vr_from_table.as_matrix(), made.vr_from_table.as_matrix(), atol=1e-6)
    assert back.size == pytest.approx(made.size) and np.allclose(back.corners, made.corners)
    for text, words in (("{", "not a calibration file"), ('{"format": "x/1", "table_in_vr_world": {"position": '
                        '{"x": 0, "y": 0, "z": 0}, "orientation": {"x": 0, "y": 0, "z": 0, "w": 1}}, "size": [1, 1], '
                        '"corners": []}', "format 'x/1'")):
        path.write_text(text)
        with pytest.raises(RigError, match=words):
            cal.load(path)
    with pytest.raises(RigError, match="no such calibration file"):
        cal.load(tmp_path / "absent.json")


def test_a_reset_with_a_transform_moves_the_table_with_the_origin():
    made = cal.table_from_corners([[-0.6, 0.75, -0.3], [0.6, 0.75, -0.3], [-0.6, 0.75, -1.1]])
    old_from_new = RigidTransform.from_components([0.2, 0.0, -0.1], Rotation.from_euler("y", 30, degrees=True))
    moved = made.after_reset(old_from_new)
    # the same physical corner: old coordinates = old_from_new applied to the new ones
    assert np.allclose(old_from_new.apply(moved.vr_from_table.apply([0.3, 0.2, 0])), made.vr_from_table.apply([0.3, 0.2, 0]))
    assert np.allclose(old_from_new.apply(moved.corners), made.corners)


@pytest.mark.parametrize("text, xy_yaw", [("0.4,0.3", (0.4, 0.3, 0)), ("0.4,0.3,90", (0.4, 0.3, 90))])
def test_the_garment_pose_from_the_command_line(text, xy_yaw):
    got = cal.parse_garment_pose(text)
    t, r = got.as_components()
    assert np.allclose(t, [xy_yaw[0], xy_yaw[1], 0]) and r.as_euler("xyz", degrees=True)[2] == pytest.approx(xy_yaw[2])


def test_the_garment_pose_from_a_file_and_its_errors(tmp_path):
    planar = tmp_path / "g.json"
    planar.write_text('{"x": 0.5, "y": 0.2, "yaw_deg": -90}')
    assert np.allclose(cal.parse_garment_pose(str(planar)).apply([1, 0, 0]), [0.5, -0.8, 0])
    pose = tmp_path / "p.json"
    pose.write_text('{"position": {"x": 0.1, "y": 0.2, "z": 0}, "orientation": {"x": 0, "y": 0, "z": 0, "w": 1}}')
    assert np.allclose(cal.parse_garment_pose(str(pose)).apply([0, 0, 0]), [0.1, 0.2, 0])
    for bad, words in (("1,2,3,4", "expected X,Y"), ("a,b", "expected X,Y"), (str(tmp_path / "none.json"), "no such file")):
        with pytest.raises(RigError, match=words):
            cal.parse_garment_pose(bad)
    planar.write_text('{"x": "left"}')
    with pytest.raises(RigError, match="expected"):
        cal.parse_garment_pose(str(planar))


# -- the bridge ----------------------------------------------------------------------------


def _spec() -> SceneSpec:
    from teleop_aog.recorder.messages import Features, GarmentInfo, Pose

    identity = Pose.from_transform(RigidTransform.identity())
    garment = GarmentInfo(type="towel", size=(0.5, 0.3), pose=identity, keypoints={"corner": (0.25, 0.15)},
                          roles={"corner": "top_right"}, outline=[(-0.25, -0.15), (0.25, -0.15), (0.25, 0.15), (-0.25, 0.15)])
    return SceneSpec(scene="F", physics="high", interaction="high", alpha=0.95, beta=0.9,
                     features=Features(procedure=True, grasp_point=True, trajectory="full"), garment=garment, subject="s1")


class Rig:
    """A bridge whose puts land in a list, a clock synced at offset 0, and helpers to send frames."""

    def __init__(self, calibrated: bool = True, path=None, now_ns=None) -> None:
        self.sent: list[tuple[str, bytes]] = []
        calibration = cal.table_from_corners([[-0.6, 0.75, -0.3], [0.6, 0.75, -0.3], [-0.6, 0.75, -1.1]]) if calibrated else None
        self.now = T0_NS
        self.bridge = Bridge(BridgeConfig(rig="r", scene=_spec(), calibration_path=path), lambda k, p: self.sent.append((k, p)),
                             calibration=calibration, now_ns=now_ns or (lambda: self.now))
        self.bridge.connect()
        ping = self.bridge.ping()
        self.bridge.on_pong(ping, T0_NS / 1e6, T0_NS)  # page clock = host clock
        self.n, self.t_ms = 0, T0_NS / 1e6

    def frame(self, right=None, left=None, head=(0, 1.6, 0, 0, 0, 0, 1), dt_ms=11.0, **extra) -> None:
        self.n += 1
        self.t_ms += dt_ms
        message = {"type": "frame", "n": self.n, "t": self.t_ms, "head": head, **extra}
        if right is not None:
            message["right"] = right
        if left is not None:
            message["left"] = left
        self.bridge.on_frame(protocol.decode(json.dumps(message)), int(self.t_ms * 1e6))

    def decoded(self):
        out = []
        for key, payload in self.sent:
            schema = parse_key(key).schema_name
            out.append((key.split("/", 2)[2], decode(schema, payload)))  # raises if a payload fails its schema
        return out


def controller(buttons=(0, 0, 0, 0, 0, 0, 0), axes=(0, 0, 0, 0), grip=(0.1, 0.9, -0.4, 0, 0, 0, 1), aim=None) -> dict:
    return {"kind": "controller", "grip": list(grip), "aim": list(aim or grip), "buttons": list(buttons), "axes": list(axes)}


A = (0, 0, 0, 0, 1, 0, 0)
B = (0, 0, 0, 0, 0, 1, 0)


def test_frames_become_the_documented_streams_in_the_synthetic_rigs_order():
    rig = Rig()
    rig.frame(right=controller(), left=controller())
    rig.frame(right=controller(A), left=controller())  # A: episode 0 starts at this frame
    rig.frame(right=controller(buttons=(0.3, 0.8, 0, 0, 0, 0, 0), axes=(0, 0, 0.5, -1.0)), left=controller())
    rig.frame(right=controller(), left=controller())  # released
    rig.frame(right=controller(A), left=controller())  # A again: it ends after this frame's samples
    got = rig.decoded()
    names = [name for name, _ in got]
    first = names.index("events")
    assert names[first:first + 3] == ["events", "scene", "tf"]
    frame = ["head/pose", "left/pose", "right/pose", "left/input", "right/input"]
    assert names[first + 3:first + 8] == frame
    assert names[-6:] == [*frame, "events"]
    kinds = [(m.kind, m.hand) for name, m in got if name == "events"]
    assert kinds == [("episode_start", None), ("grasp", "right"), ("release", "right"), ("episode_end", None)]
    end = [m for name, m in got if name == "events"][-1]
    assert end.data == {"complete": True, "frames": 4, "late": 0, "skipped": 0}
    inputs = [m for name, m in got if name == "right/input"]
    assert inputs[2].grip == 0.8 and inputs[2].trigger == 0.3
    assert (inputs[2].thumbstick.x, inputs[2].thumbstick.y) == (0.5, 1.0)  # +y: pushed forward
    assert inputs[1].buttons.a and not inputs[1].buttons.x
    for key in {name for name in names}:
        seqs = [m.seq for name, m in got if name == key]
        assert seqs == list(range(len(seqs))), key
    scene = next(m for name, m in got if name == "scene")
    assert scene.rig == "r" and scene.episode == 0 and scene.garment.type == "towel"
    assert np.allclose(scene.garment.pose.transform().apply([0, 0, 0]), [0.6, 0.4, 0], atol=1e-6)
    # during an episode SceneInfo says where it began: each stream's first seq in it, by key (before: nothing)
    in_episode = got[first:]
    started = next(m for name, m in in_episode if name == "scene").episode_start
    assert scene.episode_start is msgspec.UNSET or scene is in_episode[1][1]
    assert started.timestamp == in_episode[0][1].timestamp
    assert started.first_seq == {f"teleop/r/{key}": next(m.seq for name, m in in_episode if name == key)
                                             for key in {name for name, _ in in_episode}}


def test_scene_and_tf_go_out_once_a_second():
    rig = Rig()
    for _ in range(300):  # 3.3 s at 11 ms
        rig.frame(right=controller())
    stamps = [m.timestamp.ns for name, m in rig.decoded() if name == "scene"]
    assert len(stamps) == 4 and all(1e9 <= b - a < 1.011e9 for a, b in zip(stamps, stamps[1:]))
    assert len([1 for name, _ in rig.decoded() if name == "tf"]) == 4


def test_late_and_unsynced_frames_are_counted_never_published():
    rig = Rig()
    rig.frame(right=controller())
    before = len(rig.sent)
    rig.frame(right=controller(), dt_ms=-5.0)  # earlier than the last published: late
    rig.frame(right=controller(), dt_ms=5.0)  # still not later than it
    assert len(rig.sent) == before and rig.bridge.counts.late == 2
    rig.frame(right=controller(), dt_ms=11.0)
    assert len(rig.sent) > before
    rig.bridge.connect()  # a new page: no clock yet
    rig.frame(right=controller())
    assert rig.bridge.counts.unsynced == 1


def test_bad_poses_and_skipped_frames_are_counted():
    rig = Rig()
    rig.frame(right=controller(grip=(0, 1, 0, 0, 0, 0, 0)))  # zero quaternion
    rig.frame(left=controller(grip=(0, 1, 0, 0, 0, 0, 1e-7)))  # as good as zero
    assert rig.bridge.counts.bad == 2 and not rig.sent
    rig.frame(right=controller(), skipped=3)
    assert rig.bridge.counts.skipped == 3 and rig.bridge.counts.published == 1


def test_no_episode_before_calibration_then_three_touches_calibrate(tmp_path):
    rig = Rig(calibrated=False, path=tmp_path / "cal.json")
    rig.frame(right=controller(A))  # held as the page connected: no press
    assert rig.bridge.notice == ""
    rig.frame(right=controller())
    rig.frame(right=controller(A))
    assert rig.bridge.episode is None and "calibrate first" in rig.bridge.notice
    assert not [1 for name, _ in rig.decoded() if name in ("scene", "tf", "events")]
    for corner in ([-0.6, 0.75, -0.3], [0.6, 0.75, -0.3], [-0.6, 0.75, -1.1]):
        tip = (*corner, 0, 0, 0, 1)
        rig.frame(right=controller(buttons=(1, 0, 0, 0, 0, 0, 0), aim=tip))
        rig.frame(right=controller(aim=tip))
    assert rig.bridge.calibration is not None and rig.bridge.calibration.size == pytest.approx((1.2, 0.8))
    assert (tmp_path / "cal.json").is_file()
    rig.frame(right=controller())
    assert any(name == "scene" for name, _ in rig.decoded())
    rig.frame(right=controller(A))
    assert rig.bridge.episode == 0


def test_a_bad_calibration_says_why_and_starts_again():
    rig = Rig(calibrated=False)
    for corner in ([0, 0.75, 0], [0.02, 0.75, 0], [0, 0.75, -0.5]):
        tip = (*corner, 0, 0, 0, 1)
        rig.frame(right=controller(buttons=(1, 0, 0, 0, 0, 0, 0), aim=tip))
        rig.frame(right=controller(aim=tip))
    assert rig.bridge.calibration is None and "start again" in rig.bridge.notice and rig.bridge.corners == []


def test_b_records_the_episode_again_and_a_disconnect_ends_it_incomplete():
    rig = Rig()
    rig.frame(right=controller())
    rig.frame(right=controller(A))
    rig.frame(right=controller())
    rig.frame(right=controller(B))
    rig.frame(right=controller())
    rig.bridge.disconnect("the page disconnected")
    events = [(m.kind, m.episode, m.data.get("complete"), m.data.get("reason"), m.data.get("attempt"))
              for name, m in rig.decoded() if name == "events"]
    assert events == [("episode_start", 0, None, None, 0), ("episode_end", 0, False, "re-recorded", None),
                      ("episode_start", 0, None, None, 1), ("episode_end", 0, False, "the page disconnected", None)]
    assert rig.bridge.counts.incomplete == 2 and rig.bridge.next_episode == 1


def test_a_held_grip_is_a_grasp_from_the_start_and_a_release_at_the_end():
    rig = Rig()
    rig.frame(right=controller(buttons=(0, 1, 0, 0, 0, 0, 0)))
    rig.frame(right=controller(buttons=(0, 1, 0, 0, 1, 0, 0)))
    rig.frame(right=controller(buttons=(0, 1, 0, 0, 0, 0, 0)))
    rig.frame(right=controller(buttons=(0, 1, 0, 0, 1, 0, 0)))
    kinds = [(m.kind, m.hand) for name, m in rig.decoded() if name == "events"]
    assert kinds == [("episode_start", None), ("grasp", "right"), ("release", "right"), ("episode_end", None)]


def test_the_grip_has_hysteresis():
    rig = Rig()
    rig.frame(right=controller())
    rig.frame(right=controller(A))
    for grip in (0.55, 0.65, 0.45, 0.62, 0.41, 0.39, 0.58, 0.61):
        rig.frame(right=controller(buttons=(0, grip, 0, 0, 0, 0, 0)))
    kinds = [m.kind for name, m in rig.decoded() if name == "events" and m.kind in ("grasp", "release")]
    assert kinds == ["grasp", "release", "grasp"]


def test_a_tracked_hand_sends_its_wrist_and_pinches_to_grip():
    rig = Rig()
    wrist = [0.1, 1.0, -0.3, 0, 0, 0, 1]
    for pinch in (0.08, 0.05, 0.0325, 0.01):
        rig.frame(right={"kind": "hand", "wrist": wrist, "aim": wrist, "pinch": pinch})
    inputs = [m for name, m in rig.decoded() if name == "right/input"]
    assert [m.grip for m in inputs] == [0.0, 0.0, 0.5, 1.0] and [m.trigger for m in inputs] == [0.0, 0.0, 0.5, 1.0]
    poses = [m for name, m in rig.decoded() if name == "right/pose"]
    assert np.allclose(poses[0].pose.position.array(), wrist[:3])


def test_a_reset_without_a_transform_asks_to_check_the_table():
    rig = Rig()
    rig.bridge.on_reset(None)
    assert "check the outline" in rig.bridge.status(T0_NS)["calibration"]
    before = rig.bridge.calibration.vr_from_table.as_matrix()
    rig.bridge.on_reset((0.1, 0, 0, 0, 0, 0, 1))
    assert np.allclose(rig.bridge.calibration.vr_from_table.as_matrix()[:3, 3], before[:3, 3] - [0.1, 0, 0])


def test_the_geometry_is_the_table_and_garment_outlines_in_vr_world():
    lines = Rig().bridge.geometry()
    table = np.array(lines[0]["points"])
    assert np.allclose(table, [[-0.6, 0.75, -0.3], [0.6, 0.75, -0.3], [0.6, 0.75, -1.1], [-0.6, 0.75, -1.1]], atol=1e-4)
    garment = np.array(lines[1]["points"])  # the towel in the table's middle, 2 mm above it
    assert np.allclose(garment.mean(axis=0), [0.0, 0.752, -0.7], atol=1e-4)


# -- the page's messages -------------------------------------------------------------------


@pytest.mark.parametrize("text, words", [
    ("{", "truncated"),
    ('{"type": "frame"}', "missing required field"),
    ('{"type": "nope"}', "Invalid value 'nope'"),
    ('{"type": "frame", "n": 1, "t": 1, "right": {"kind": "controller", "buttons": [2]}}', "<= 1.0"),
    ('{"type": "frame", "n": -1, "t": 1}', ">= 0"),
    ('{"type": "pong", "id": 1, "t": NaN}', "invalid"),
    ('{"type": "frame", "n": 1, "t": 1, "head": [0, 1e999, 0, 0, 0, 0, 1]}', "out of range"),
    ('{"type": "frame", "n": 1, "t": 1, "head": [0, 1, 0, 0, 0, 1]}', "length 7"),
])
def test_malformed_page_messages_say_why(text, words):
    with pytest.raises(protocol.BadMessage, match=words):
        protocol.decode(text)


# -- the server ----------------------------------------------------------------------------


class Served:
    """An XRServer on a free loopback port, in a thread, over a list-sink bridge."""

    def __init__(self, options: ServerOptions | None = None) -> None:
        self.rig = Rig(now_ns=time.time_ns)
        self.lines: list[str] = []
        self.server = XRServer(options or ServerOptions(port=0, token="secret-token"), self.rig.bridge,
                               report=self.lines.append)
        self.stop = threading.Event()
        ready = threading.Event()
        self.error = None
        self.thread = threading.Thread(target=self._run, args=(ready,), daemon=True)
        self.thread.start()
        assert ready.wait(10), self.error

    def _run(self, ready) -> None:
        try:
            asyncio.run(self.server.serve(self.stop, lambda s: ready.set()))
        except BaseException as exc:
            self.error = exc
            ready.set()

    def ws(self, token="secret-token", **kwargs):
        from websockets.sync.client import connect

        return connect(f"ws://localhost:{self.server.port}/ws?token={token}", open_timeout=5, **kwargs)

    def close(self) -> None:
        self.stop.set()
        self.thread.join(10)


@pytest.fixture
def served():
    s = Served()
    yield s
    s.close()


def _frame(n: int) -> str:
    return json.dumps({"type": "frame", "n": n, "t": time.time_ns() / 1e6 + n, "head": [0, 1.6, 0, 0, 0, 0, 1]})


def test_bad_messages_are_counted_and_shown_and_the_socket_goes_on(served):
    bridge = served.rig.bridge
    with served.ws(max_size=None) as ws:
        ws.send("{not json")
        ws.send(b"\x00binary")
        ws.send("x" * (64 * 1024 + 1))
        ws.send(_frame(1))
        wait_until(lambda: bridge.counts.frames == 1)
        assert (bridge.counts.bad, bridge.counts.oversize) == (2, 1)
        deadline = time.monotonic() + 5
        while True:  # the headset's status shows them
            message = json.loads(ws.recv(timeout=5))
            if message["type"] == "status" and message["counts"]["oversize"] == 1 or time.monotonic() > deadline:
                break
        assert message["counts"]["bad"] == 2 and "bytes" in message["bad_reason"]


def test_a_message_past_the_hard_limit_closes_the_socket_and_a_new_one_works(served):
    from websockets.exceptions import ConnectionClosed

    with served.ws(max_size=None) as ws:
        ws.send("x" * (HARD_LIMIT_BYTES + 1))
        with pytest.raises(ConnectionClosed) as closed:
            while True:
                ws.recv(timeout=5)
        assert closed.value.rcvd.code == 1009
    wait_until(lambda: served.rig.bridge.counts.oversize == 1)
    with served.ws() as ws:
        ws.send(_frame(2))
        wait_until(lambda: served.rig.bridge.counts.frames == 1)


def test_pings_are_answered_and_give_the_clock(served):
    bridge = served.rig.bridge
    bridge.clock.reset()
    with served.ws() as ws:
        answered = 0
        while answered < 3:
            message = json.loads(ws.recv(timeout=5))
            if message["type"] == "ping":
                ws.send(json.dumps({"type": "pong", "id": message["id"], "t": time.time_ns() / 1e6}))
                answered += 1
        wait_until(lambda: len(bridge.clock.samples) == 3)
        assert abs(bridge.clock.offset_ns) < 5e6  # the same host clock
        assert bridge.clock.uncertainty_ns(time.time_ns()) < 5e6


def test_a_new_page_takes_over_and_the_old_one_is_told(served):
    from websockets.exceptions import ConnectionClosed

    with served.ws() as first:
        wait_until(lambda: served.server._active is not None)
        with served.ws() as second:
            with pytest.raises(ConnectionClosed) as closed:
                while True:
                    first.recv(timeout=5)
            assert closed.value.rcvd.code == 4000
            second.send(_frame(1))
            wait_until(lambda: served.rig.bridge.counts.frames == 1)


def test_the_page_and_its_files_are_served_with_their_types(served):
    import urllib.error
    import urllib.request

    base = f"http://127.0.0.1:{served.server.port}"
    for path, kind in (("/", "text/html"), ("/main.js", "text/javascript"), ("/xr.css", "text/css"),
                       ("/render.js", "text/javascript")):
        with urllib.request.urlopen(base + path, timeout=5) as reply:
            assert reply.headers["Content-Type"].startswith(kind) and reply.headers["Cache-Control"] == "no-store"
            assert "'self'" in reply.headers["Content-Security-Policy"]
            assert reply.read()
    with pytest.raises(urllib.error.HTTPError) as missing:
        urllib.request.urlopen(base + "/../pyproject.toml", timeout=5)
    assert missing.value.code == 404


def test_the_page_loads_nothing_from_another_origin():
    from importlib import resources

    for entry in resources.files("teleop_aog.rig").joinpath("static").iterdir():
        text = entry.read_text()
        assert not re.findall(r"(?:https?:)?//[\w-]+\.[\w.-]+", text), entry.name  # no address of another host
        if entry.name.endswith(".js"):
            imports = [line for line in text.splitlines() if line.startswith("import ")]
            assert all("from './" in line for line in imports), imports


def test_https_off_loopback_serves_the_kept_certificate(tmp_path):
    certificate = tls.server_certificate(tmp_path, hosts=("127.0.0.2",))
    assert certificate.made and (tmp_path / "https.key").stat().st_mode & 0o777 == 0o600
    again = tls.server_certificate(tmp_path)
    assert not again.made and again.fingerprint == certificate.fingerprint
    served = Served(ServerOptions(host="127.0.0.2", port=0, token="secret-token", certificate=certificate))
    try:
        context = ssl.create_default_context(cafile=str(certificate.certificate))
        with socket.create_connection(("127.0.0.2", served.server.port), timeout=5) as raw:
            with context.wrap_socket(raw, server_hostname="127.0.0.2") as tls_sock:
                der = tls_sock.getpeercert(binary_form=True)
        digest = hashlib.sha256(der).hexdigest().upper()
        assert certificate.fingerprint == ":".join(digest[i:i + 2] for i in range(0, 64, 2))
        assert served.server.url_for("127.0.0.2").startswith("https://127.0.0.2:")
        from websockets.sync.client import connect

        with connect(f"wss://127.0.0.2:{served.server.port}/ws?token=secret-token", ssl=context,
                     origin=f"https://127.0.0.2:{served.server.port}", open_timeout=5) as ws:
            ws.send(_frame(1))
            wait_until(lambda: served.rig.bridge.counts.frames == 1)
    finally:
        served.close()


def test_the_headset_certificate_is_self_signed_for_its_names_and_a_damaged_one_is_named(tmp_path, monkeypatch):
    from cryptography import x509
    from cryptography.x509.oid import ExtendedKeyUsageOID

    monkeypatch.setenv("XDG_CONFIG_HOME", str(tmp_path / "config"))
    assert tls.default_dir() == tmp_path / "config" / "teleop-aog" / "xr"
    made = tls.server_certificate(hosts=("10.1.2.3", "lab-host.local"))
    assert made.made and made.certificate == tmp_path / "config" / "teleop-aog" / "xr" / "https.pem"
    cert = x509.load_pem_x509_certificate(made.certificate.read_bytes())
    assert cert.issuer == cert.subject and cert.subject.rfc4514_string() == f"CN=teleop xr on {socket.gethostname()},O=teleop-aog"
    cert.verify_directly_issued_by(cert)
    assert not cert.extensions.get_extension_for_class(x509.BasicConstraints).value.ca
    assert list(cert.extensions.get_extension_for_class(x509.ExtendedKeyUsage).value) == [ExtendedKeyUsageOID.SERVER_AUTH]
    names = cert.extensions.get_extension_for_class(x509.SubjectAlternativeName).value
    assert [str(ip) for ip in names.get_values_for_type(x509.IPAddress)] == ["10.1.2.3", "127.0.0.1"]
    assert set(names.get_values_for_type(x509.DNSName)) == {"localhost", "lab-host.local", socket.gethostname()}
    assert (cert.not_valid_after_utc - cert.not_valid_before_utc).days == 825
    made.certificate.write_text("not a certificate")
    with pytest.raises(RigError, match=r"https.pem: not a PEM certificate .*; delete it and https.key to make new ones"):
        tls.server_certificate()


# -- the command ---------------------------------------------------------------------------


@pytest.mark.parametrize("args, words", [
    (["--scene", "Z"], "--scene Z: expected one of A, B, C, D, E, F"),
    (["--garment", "sock"], "--garment sock: unknown garment"),
    (["--garment-pose", "1,2,3,4"], "--garment-pose 1,2,3,4: expected X,Y"),
    (["--port", "70000"], "--port 70000: expected 0-65535"),
    (["--token", "short"], "--token: expected at least 8"),
])
def test_bad_arguments_are_one_line_and_exit_2(tmp_path, args, words, teleop):
    res = teleop.main("xr", "--calibration", tmp_path / "c.json", *args)
    assert res.returncode == 2 and res.stderr.strip().count("\n") == 0 and words in res.stderr, res.stderr


def test_a_broken_calibration_file_is_one_line(tmp_path, teleop):
    path = tmp_path / "c.json"
    path.write_text("[]")
    res = teleop.main("xr", "--calibration", path)
    assert res.returncode == 2 and f"{path}: not a calibration file" in res.stderr, res.stderr


def test_a_taken_port_is_one_line(tmp_path, teleop):
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        res = teleop("xr", "--port", port, "--calibration", tmp_path / "c.json", "--connect", "tcp/127.0.0.1:9", timeout=60)
    assert res.returncode == 2 and "cannot serve the page" in res.stderr, res.stderr


def test_struct_names_match_the_protocol():
    assert msgspec.json.decode(protocol.ping(3)) == {"type": "ping", "id": 3}
