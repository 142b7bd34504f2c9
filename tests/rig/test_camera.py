"""``teleop camera`` end to end: a video made here with PyAV (a square moving 4 px a frame),
``teleop record`` and ``teleop camera`` as real subprocesses on a free loopback port, and the
MCAP file they leave read back: every ``seq``, every picture decoded by Pillow, the stamps,
the schema. Then the MJPEG passthrough, ``--size``/``--fps``, the sources that cannot open, and
the recorder's crash bound with a 30 Hz camera beside a rig's 90 Hz streams.

No V4L2 device is needed: the V4L2 path is taken as far as FFmpeg's v4l2 demuxer refusing a
device that is none (``/dev/null``).
"""

from __future__ import annotations

import base64
import io
import json
import signal
import threading
import time
from fractions import Fraction
from pathlib import Path

import av
import numpy as np
import pytest
from conftest import wait_until
from helpers_mcap import pose_payload
from mcap.reader import make_reader
from PIL import Image

from teleop_aog.recorder.reader import read_messages
from teleop_aog.recorder.schemas import schema_bytes
from teleop_aog.recorder.session import loopback_endpoint
from teleop_aog.utils.ports import free_port

TIMEOUT = 60
W, H, FPS, SECONDS, STEP = 320, 240, 30, 2, 4
KEY = "teleop/rig0/camera/head/image"


def _frames(n: int = FPS * SECONDS) -> list[np.ndarray]:
    """Dark blue pictures with a yellow 40 x 40 square moving STEP px right a frame."""
    out = []
    for i in range(n):
        img = np.zeros((H, W, 3), np.uint8)
        img[:, :, 2] = 60
        x = 20 + i * STEP
        img[100:140, x:x + 40] = (255, 200, 0)
        out.append(img)
    return out


def _video(path: Path, codec: str, pix_fmt: str) -> Path:
    with av.open(str(path), "w") as container:
        stream = container.add_stream(codec, rate=FPS)
        stream.width, stream.height, stream.pix_fmt = W, H, pix_fmt
        for img in _frames():
            for packet in stream.encode(av.VideoFrame.from_ndarray(img, format="rgb24")):
                container.mux(packet)
        for packet in stream.encode():
            container.mux(packet)
    return path


@pytest.fixture(scope="module")
def clip(tmp_path_factory) -> Path:
    """2 s of H.264 (B-frames: the decoder holds frames back until the end flushes them)."""
    return _video(tmp_path_factory.mktemp("clip") / "clip.mp4", "libx264", "yuv420p")


class _Recorder:
    """``teleop record`` listening on a free loopback port, stopped by SIGINT."""

    def __init__(self, teleop, out: Path) -> None:
        self.endpoint = loopback_endpoint(free_port())
        self.out = out
        self.proc = teleop.popen("record", "--out", out, "--listen", self.endpoint, "--quiet")

    def stop(self) -> Path:
        self.proc.send_signal(signal.SIGINT)
        _, stderr = self.proc.communicate(timeout=TIMEOUT)
        assert self.proc.returncode == 0, stderr
        (path,) = self.out.glob("*.mcap")
        return path

    def kill(self) -> None:
        self.proc.kill()


def _camera(teleop, recorder: _Recorder, source, *args):
    done = teleop("camera", source, "--rig", "rig0", "--connect", recorder.endpoint, "--wait", TIMEOUT, *args,
                  timeout=TIMEOUT)
    assert done.returncode == 0, done.stderr
    assert "Traceback" not in done.stderr
    return done


def _images(path: Path, key: str = KEY) -> list[tuple[object, dict]]:
    return [(m, json.loads(m.data)) for m in read_messages(path) if m.topic == key]


def _picture(message: dict) -> np.ndarray:
    assert message["format"] == "jpeg"
    with Image.open(io.BytesIO(base64.b64decode(message["data"]))) as img:
        assert img.format == "JPEG"
        return np.asarray(img.convert("RGB"))


def _square_x(img: np.ndarray) -> float:
    """The yellow square's left edge (px), from its pixels' mean column."""
    yellow = (img[:, :, 0] > 180) & (img[:, :, 1] > 140) & (img[:, :, 2] < 120)
    assert yellow.sum() > 800, "no square in the picture"
    return float(np.nonzero(yellow)[1].mean()) - 19.5


def _stamp_ns(message: dict) -> int:
    return message["timestamp"]["sec"] * 1_000_000_000 + message["timestamp"]["nsec"]


def test_a_video_file_is_recorded_frame_for_frame_on_the_rigs_clock(tmp_path, clip, teleop):
    recorder = _Recorder(teleop, tmp_path / "out")
    try:
        started_ns = time.time_ns()
        done = _camera(teleop, recorder, clip)
        path = recorder.stop()
    finally:
        recorder.kill()
    assert f"{KEY}: published 60 frames ({W}x{H} JPEG at quality 80)" in done.stdout, done.stdout
    assert "dropped 0: 0 by the camera, 0 with the encoder behind, 0 not a picture; skipped 0" in done.stdout
    assert "all received by 1 recorder(s)" in done.stdout

    images = _images(path)
    assert [m["seq"] for _, m in images] == list(range(FPS * SECONDS))
    assert {rec.schema_name for rec, _ in images} == {"foxglove.CompressedImage"}
    assert {m["frame_id"] for _, m in images} == {"head_optical"}
    pictures = [_picture(m) for _, m in images]
    assert {p.shape for p in pictures} == {(H, W, 3)}
    moves = np.diff([_square_x(p) for p in pictures])
    assert np.all(np.abs(moves - STEP) < 1.0), moves  # the video's frames, in order, none twice

    stamps = np.array([_stamp_ns(m) for _, m in images])
    gaps = np.diff(stamps) / 1e9
    assert np.all(np.abs(gaps - 1 / FPS) < 1e-6), gaps  # at the file's own timing
    # the rig's clock: the host's wall clock (what the recorder's arrival times are on)
    assert started_ns < stamps[0] < stamps[-1] < time.time_ns()
    lag = np.array([rec.log_time_ns for rec, _ in images]) - stamps
    assert np.all(np.abs(lag) < 500_000_000), lag
    assert np.all(np.array([rec.publish_time_ns for rec, _ in images]) == stamps)

    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
    (schema,) = [s for s in summary.schemas.values() if s.name == "foxglove.CompressedImage"]
    assert schema.encoding == "jsonschema" and schema.data == schema_bytes("foxglove.CompressedImage")
    shown = json.loads(teleop("info", path, "--json", check=0).stdout)
    (topic,) = [t for t in shown["files"][0]["topics"] if t["topic"] == KEY]
    assert topic["schema_name"] == "foxglove.CompressedImage" and topic["count"] == 60 and topic["drops"] == 0


def test_a_sources_own_jpeg_goes_out_byte_for_byte(tmp_path, teleop):
    mjpeg = _video(tmp_path / "clip.mkv", "mjpeg", "yuvj420p")
    with av.open(str(mjpeg)) as container:
        packets = [bytes(p) for p in container.demux(video=0) if p.size]
    recorder = _Recorder(teleop, tmp_path / "out")
    try:
        done = _camera(teleop, recorder, mjpeg)
        path = recorder.stop()
    finally:
        recorder.kill()
    assert "published 60 frames (320x240 JPEG as the source gave it)" in done.stdout, done.stdout
    assert [base64.b64decode(m["data"]) for _, m in _images(path)] == packets


def test_size_and_fps_scale_and_thin_the_frames(tmp_path, clip, teleop):
    recorder = _Recorder(teleop, tmp_path / "out")
    try:
        done = _camera(teleop, recorder, clip, "--size", "160x120", "--fps", "15", "--name", "small", "--quality", "60")
        path = recorder.stop()
    finally:
        recorder.kill()
    assert "published 30 frames (160x120 JPEG at quality 60)" in done.stdout, done.stdout
    assert "skipped 30 above --fps" in done.stdout
    images = _images(path, "teleop/rig0/camera/small/image")
    assert [m["seq"] for _, m in images] == list(range(30))
    pictures = [_picture(m) for _, m in images]
    assert {p.shape for p in pictures} == {(120, 160, 3)}
    gaps = np.diff([_stamp_ns(m) for _, m in images]) / 1e9
    assert np.all(np.abs(gaps - 2 / FPS) < 1e-6), gaps  # every other frame


def test_frames_the_source_skipped_are_counted_as_the_cameras_drops(tmp_path, teleop):
    gap = tmp_path / "gap.mkv"
    with av.open(str(gap), "w") as container:  # frames 10-14 of 30 missing
        stream = container.add_stream("mjpeg", rate=FPS)
        stream.width, stream.height, stream.pix_fmt = 64, 48, "yuvj420p"
        stream.codec_context.time_base = Fraction(1, FPS)
        for i in [*range(10), *range(15, 30)]:
            frame = av.VideoFrame.from_ndarray(np.full((48, 64, 3), 8 * i, np.uint8), format="rgb24")
            frame.pts, frame.time_base = i, Fraction(1, FPS)
            for packet in stream.encode(frame):
                container.mux(packet)
        for packet in stream.encode():
            container.mux(packet)
    recorder = _Recorder(teleop, tmp_path / "out")
    try:
        done = _camera(teleop, recorder, gap, "--name", "gap")
        path = recorder.stop()
    finally:
        recorder.kill()
    assert "published 25 frames" in done.stdout and "dropped 5: 5 by the camera, 0 with the encoder behind" in done.stdout, done.stdout
    images = _images(path, "teleop/rig0/camera/gap/image")
    assert [m["seq"] for _, m in images] == list(range(25))  # the stream itself lost nothing
    gaps = np.round(np.diff([_stamp_ns(m) for _, m in images]) / 1e9 * FPS).astype(int)
    assert gaps.tolist() == [1] * 9 + [6] + [1] * 14  # the source's timing kept


def test_an_encoder_or_link_behind_drops_the_oldest_frames_and_counts_them(zenoh_session, zenoh_endpoint):
    """The engine in this process, its publisher slowed to 10 frames a second (``on_frame``
    sleeps): the generated source's 30 a second overflow the queue, and each frame is either
    published or counted as dropped."""
    from teleop_aog.recorder.session import ZenohOptions
    from teleop_aog.rig.camera import QUEUE_FRAMES, CameraOptions, run

    got = []
    sub = zenoh_session.declare_subscriber("teleop/**", lambda s: got.append(json.loads(s.payload.to_bytes())["seq"]))
    stop = threading.Event()
    options = CameraOptions(source="testsrc2=size=160x120:rate=30", input_format="lavfi", rig="rig0",
                            match_timeout_s=TIMEOUT, zenoh=ZenohOptions(connect=(zenoh_endpoint,)))
    started = []

    def slow(result):
        if not started:
            started.append(time.monotonic())
            threading.Timer(2.0, stop.set).start()
        time.sleep(0.1)

    try:
        result = run(options, stop=stop, on_frame=slow)
        wait_until(lambda: len(got) >= result.published, TIMEOUT, "the published frames")
    finally:
        sub.undeclare()
    assert got == list(range(result.published))  # what went out is whole: seq counts published frames
    assert 10 <= result.published <= 20 + QUEUE_FRAMES + 2 and result.dropped_encoder >= 20, result.summary()
    produced = result.published + result.dropped_encoder  # ~2 s of the source at 30 a second
    assert 40 <= produced <= 60 + QUEUE_FRAMES + 4, result.summary()
    assert result.dropped_camera == result.bad == result.skipped == 0


def _one_line(done, *words: str) -> None:
    assert done.returncode == 2, (done.returncode, done.stderr)
    assert done.stderr.startswith("teleop camera: ") and done.stderr.count("\n") == 1, done.stderr
    assert all(w in done.stderr for w in words), done.stderr


def test_a_missing_or_wrong_device_is_one_line_and_exit_2(teleop):
    if not Path("/dev/video0").exists():  # the default device, where there is none (here, in CI)
        _one_line(teleop("camera", "--wait", "1", timeout=TIMEOUT), "/dev/video0: cannot open", "No such file or directory")
    # FFmpeg's v4l2 demuxer, with the options the camera asks for, refuses what is no camera
    _one_line(teleop("camera", "/dev/null", "--size", "640x480", "--wait", "1", timeout=TIMEOUT),
              "/dev/null: cannot open as a camera or video", "Inappropriate ioctl for device")


@pytest.mark.parametrize(("args", "words"), [
    (("missing.mp4",), "missing.mp4: cannot open as a camera or video (No such file or directory)"),
    (("notes.txt",), "notes.txt: cannot open as a camera or video (Invalid data found"),
    (("x", "--format", "nosuch"), "--format nosuch: FFmpeg has no such input format"),
    (("nosuchfilter", "--format", "lavfi"), "nosuchfilter: cannot open as a camera or video (Filter not found)"),
    (("clip.mp4", "--size", "640"), "--size 640: expected WIDTHxHEIGHT"),
    (("clip.mp4", "--fps", "0"), "--fps 0: must be > 0"),
    (("clip.mp4", "--quality", "101"), "--quality 101: must be 1-100"),
    (("clip.mp4", "--name", "a/b"), "--name a/b: letters, digits"),
    (("clip.mp4", "-o", "novalue"), "-o novalue: expected KEY=VALUE"),
], ids=lambda v: " ".join(v) if isinstance(v, tuple) else None)
def test_bad_input_is_one_line_and_exit_2(tmp_path, clip, args, words, teleop):
    (tmp_path / "notes.txt").write_text("not a video\n")
    (tmp_path / "clip.mp4").write_bytes(clip.read_bytes())
    with pytest.MonkeyPatch.context() as mp:
        mp.chdir(tmp_path)
        _one_line(teleop.main("camera", *args, "--wait", "1"), words)


def test_the_crash_bound_holds_with_a_camera_at_30_hz(tmp_path, teleop):
    """SIGKILL a recorder taking a rig's three 90 Hz poses and a 640x480 camera at 30 Hz:
    ``teleop recover`` gets back every message older than one second."""
    import zenoh

    from teleop_aog.recorder.session import ZenohOptions, open_session

    recorder = _Recorder(teleop, tmp_path / "out")
    session = camera = publisher = None
    keys = [f"teleop/rig0/{p}/pose" for p in ("head", "left", "right")]
    sent, stop = [], threading.Event()
    try:
        session = open_session(ZenohOptions(connect=(recorder.endpoint,)), listen_default=False)
        pubs = {k: session.declare_publisher(k, congestion_control=zenoh.CongestionControl.BLOCK,
                                             reliability=zenoh.Reliability.RELIABLE) for k in keys}
        wait_until(lambda: all(p.matching_status.matching for p in pubs.values()), TIMEOUT, "the recorder's subscriber")
        camera = teleop.popen("camera", "testsrc2=size=640x480:rate=30", "--format", "lavfi", "--rig", "rig0",
                              "--connect", recorder.endpoint, "--quiet")

        def publish_at_90_hz():
            seq, start = 0, time.monotonic()
            while not stop.is_set():
                for key in keys:
                    now = time.time_ns()
                    pubs[key].put(pose_payload(seq, now))
                    sent.append((key, seq, now))
                seq += 1
                stop.wait(max(0.0, start + seq / 90 - time.monotonic()))

        publisher = threading.Thread(target=publish_at_90_hz, daemon=True)
        publisher.start()
        wait_until(lambda: any(p.stat().st_size > 1_000_000 for p in recorder.out.glob("*.mcap")), TIMEOUT,
                   "1 MB recorded")
        wait_until(lambda: len(sent) >= 3 * 90 * 3, TIMEOUT, "3 s of poses")
        kill_ns = time.time_ns()
        recorder.proc.send_signal(signal.SIGKILL)
        recorder.proc.wait(TIMEOUT)
        camera.send_signal(signal.SIGINT)
        camera.communicate(timeout=TIMEOUT)
    finally:
        stop.set()
        if publisher is not None:
            publisher.join(TIMEOUT)
        recorder.kill()
        if camera is not None:
            camera.kill()
        if session is not None:
            session.close()
    (crashed,) = recorder.out.glob("*.mcap")
    salvaged = tmp_path / "salvaged.mcap"
    res = teleop("recover", crashed, "-o", salvaged, timeout=TIMEOUT)
    assert res.returncode == 3, res.stdout + res.stderr
    old_ns = kill_ns - 1_000_000_000
    back = [(m.topic, json.loads(m.data)) for m in read_messages(salvaged)]
    frames = [m for topic, m in back if topic == KEY]
    poses = {(topic, m["seq"]) for topic, m in back if topic != KEY}
    old_poses = [(k, s) for k, s, t in sent if t < old_ns]
    assert len(old_poses) > 500 and not [x for x in old_poses if x not in poses]
    old_frames = [m["seq"] for m in frames if _stamp_ns(m) < old_ns]
    assert len(old_frames) > 30 and old_frames == list(range(len(old_frames)))  # from the first, none missing
    assert [m["seq"] for m in frames] == list(range(len(frames)))
    print(f"salvaged {len(frames)} frames ({len(old_frames)} older than 1 s), {len(poses)} poses")
