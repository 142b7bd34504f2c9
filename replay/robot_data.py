"""A replay's robot side as an MCAP file: the robot data of one episode (``--robot-mcap DIR``).

A recording (``teleop record``) holds the human's side; a replay's robot data holds what the
simulated Baxter did and saw, sampled from the driver while it runs (an observer,
:meth:`robot.driver.Driver.add_observer`), in the project's MCAP form (JSON messages with
JSON Schema schemas, zstd chunks, written by :class:`recorder.chunk_writer.ChunkWriter`), in
schemas Foxglove knows where one exists (docs/design.md "A replay's robot data"):

======================================  ==============================  ========================
topic                                   schema                          rate
======================================  ==============================  ========================
``robot/joint_states``                  ``teleop.JointState``           ``hz`` (default 30)
``robot/joint_commands``                ``teleop.JointState``           ``hz``
``robot/{left,right}/ee_pose``          ``foxglove.PoseInFrame``        ``hz``
``robot/tf``                            ``foxglove.FrameTransform``     ``hz`` (+ two static)
``robot/cloth``                         ``foxglove.PointCloud``         ``cloth_hz`` (default 2)
``robot/cameras/<camera>/image``        ``foxglove.CompressedImage``    camera ``hz`` (JPEG)
``robot/cameras/<camera>/calibration``  ``foxglove.CameraCalibration``  with each image
``robot/actions``                       ``teleop.ActionSegment``        one per action
======================================  ==============================  ========================

Samples come at the first control cycle at least ``1 / hz`` after the last (26.7 Hz for 30
at the 160 Hz step: every 6th cycle).

- joint states: every movable joint of Baxter (19: ``head_pan``, the 14 arm joints, the 4
  finger joints), positions (rad, m) and velocities, as the simulation holds them;
- joint commands: the 14 arm joints' commanded positions and velocities (the driver's
  :meth:`~robot.driver.Driver.joint_state`), then ``left_gripper`` and ``right_gripper``: 1
  closed, 0 open (the simulated gripper is commanded fully open or closed, and its fingers are
  placed there kinematically each cycle: the command is read off the fingers' state);
- end-effector poses: each fingertip link (``<arm>_gripper``) in ``world`` (the pybullet
  world, Baxter's base at its origin; docs/robot.md "Frames");
- tf: ``world`` -> ``table`` and ``world`` -> ``garment`` once (at the first sample), then per
  sample ``world`` -> ``left_gripper`` / ``right_gripper`` and ``world`` -> ``<camera>_optical``
  for every camera (x right, y down, z into the picture, as Foxglove's images expect);
- cloth: the cloth's node positions in ``world`` (float32 x, y, z per node); its triangles and
  keypoint nodes are in the file's ``teleop.robot`` metadata (with ``gripper_open_m``, a
  finger joint's full opening, which the gripper states are fractions of);
- actions: per executed action its label (the AOG's atomic action; for a replayed recording
  the learner's segmentation of it), start and end.

Times: ``log_time`` = ``publish_time`` = the stamps = the wall clock at the first sample plus
the simulated time since (a simulated second is a second of the file), so files of one run
line up with its rerun recording by ``sim_time``.
"""

from __future__ import annotations

import base64
import json
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from teleop_aog.recorder.robot_format import (
    ACTIONS,
    ARMS,
    CLOTH,
    FLOAT32,
    JOINT_COMMANDS,
    JOINT_STATES,
    KIND,
    SCHEMAS,
    TF,
    WORLD,
    calibration_topic,
    ee_topic,
    image_topic,
)
from teleop_aog.replay.errors import ReplayError
from teleop_aog.robot.camera import CameraConfig
from teleop_aog.utils.jpeg import encode_jpeg

JPEG_QUALITY = 90


def _time(ns: int) -> dict:
    return {"sec": ns // 1_000_000_000, "nsec": ns % 1_000_000_000}


def _pose(position, quat) -> dict:
    return {"position": dict(zip("xyz", map(float, position))), "orientation": dict(zip("xyzw", map(float, quat)))}


def jpeg(image: np.ndarray, quality: int = JPEG_QUALITY) -> bytes:
    """``image`` (H, W, 3) uint8 RGB as JPEG bytes (:func:`utils.jpeg.encode_jpeg`)."""
    return encode_jpeg(image, quality)


def optical_pose(eye, target, up) -> tuple[np.ndarray, np.ndarray]:
    """The optical frame of a camera at ``eye`` looking at ``target`` with ``up`` up in the
    picture (pure): x right, y down, z forward; ``(position, quaternion x y z w)``."""
    from scipy.spatial.transform import Rotation

    z = np.asarray(target, dtype=float) - np.asarray(eye, dtype=float)
    z /= np.linalg.norm(z)
    y = -(np.asarray(up, dtype=float) - np.dot(up, z) * z)
    y /= np.linalg.norm(y)
    x = np.cross(y, z)
    return np.asarray(eye, dtype=float), Rotation.from_matrix(np.column_stack([x, y, z])).as_quat()


def intrinsics(config: CameraConfig) -> np.ndarray:
    """The pinhole matrix K (3, 3) of ``config``'s pictures (pure; square pixels, centred)."""
    fy = config.height / 2 / np.tan(np.radians(config.fov_deg) / 2)
    return np.array([[fy, 0.0, config.width / 2], [0.0, fy, config.height / 2], [0.0, 0.0, 1.0]])


@dataclass(frozen=True)
class RobotDataConfig:
    """What a replay's robot data holds: ``hz`` joint states, commands, end-effector poses and
    tf a second (robot time); ``cloth_hz`` cloth states a second; ``cameras`` which cameras
    render, how often and how big (:class:`robot.camera.CameraConfig`; none by default)."""

    hz: float = 30.0
    cloth_hz: float = 2.0
    cameras: CameraConfig = field(default_factory=CameraConfig)

    def __post_init__(self) -> None:
        if not self.hz > 0 or not self.cloth_hz > 0:
            raise ReplayError(f"robot data rates must be positive, got {self.hz} Hz and cloth {self.cloth_hz} Hz")


@dataclass
class RobotDataSummary:
    """What a :class:`RobotData` wrote: ``path``, messages per topic, camera frames per
    camera and the wall time spent rendering them (s)."""

    path: Path
    topics: dict[str, int] = field(default_factory=dict)
    frames: dict[str, int] = field(default_factory=dict)
    render_s: float = 0.0
    renderer: str | None = None

    @property
    def messages(self) -> int:
        return sum(self.topics.values())

    def render_ms_per_image(self) -> float | None:
        n = sum(self.frames.values())
        return None if n == 0 else 1000.0 * self.render_s / n

    def to_json(self) -> dict:
        return {"path": str(self.path), "messages": self.messages, "topics": dict(self.topics),
                "camera_frames": dict(self.frames), "renderer": self.renderer,
                "render_ms_per_image": None if self.render_ms_per_image() is None else round(self.render_ms_per_image(), 2)}


class RobotData:
    """Writes one episode's robot data to ``path`` (module docstring). :meth:`attach` to a
    connected driver before the replay runs, :meth:`action` for each executed action, and
    :meth:`close` at the end. ``metadata`` goes into the ``teleop.robot`` record (source, task,
    garment, ...); ``images`` (camera -> [(sim s, JPEG bytes)]) keeps the frames for the rerun
    log when ``keep_images``."""

    def __init__(self, path: str | Path, config: RobotDataConfig = RobotDataConfig(), *, metadata: dict | None = None,
                 keep_images: bool = False) -> None:
        self.path = Path(path)
        self.config = config
        self.metadata = {k: str(v) for k, v in (metadata or {}).items() if v is not None}
        self.summary = RobotDataSummary(self.path)
        self.keep_images = keep_images
        self.images: dict[str, list[tuple[float, bytes]]] = {c: [] for c in config.cameras.cameras}
        self._actions: list[tuple[float, float, str]] = []
        self._driver = None
        self._file = None
        self._mcap = None
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, int] = {}
        self._start_ns = 0
        self._next_cloth = self._next_camera = -1.0
        self._cameras = None

    # -- lifecycle -------------------------------------------------------------------------
    def attach(self, driver) -> None:
        """Start writing: open the file, the cameras' copy of the robot, and sample ``driver``
        every ``1 / hz`` of robot time from now on."""
        from teleop_aog import __version__
        from teleop_aog.recorder.chunk_writer import ChunkWriter
        from teleop_aog.robot.camera import SimCameras

        if self.path.exists():
            raise ReplayError(f"{self.path}: already exists; remove it or choose another --robot-mcap")
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._file = open(self.path, "wb")
        except OSError as exc:
            raise ReplayError(f"{self.path}: cannot create ({exc.strerror})") from None
        self._mcap = ChunkWriter(self._file)
        self._mcap.start(profile="", library=f"teleop-aog/{__version__}")
        self._driver = driver
        self._cameras = SimCameras(self.config.cameras, driver.workspace)
        self.summary.renderer = self._cameras.renderer if self.config.cameras.cameras else None
        model = driver.cloth_model()
        c = self.config
        self.metadata.update({
            "kind": "robot", "tool_version": __version__, "hz": f"{c.hz:g}", "cloth_hz": f"{c.cloth_hz:g}",
            "garment": driver.garment.name, "cameras": ",".join(c.cameras.cameras), "camera_hz": f"{c.cameras.hz:g}",
            "camera_size": f"{c.cameras.width}x{c.cameras.height}", "renderer": self.summary.renderer or "",
            "cloth_triangles": json.dumps(np.asarray(model.triangles).tolist()),
            "cloth_keypoints": json.dumps({k: int(v) for k, v in sorted(model.keypoints.items())}),
            "gripper_open_m": repr(max(abs(j.upper) for j in self._cameras.robot.finger_joints["left"])),
        })
        self._start_ns = None
        driver.add_observer(self._sample, 1.0 / c.hz)

    def action(self, t0_s: float, t1_s: float, label: str) -> None:
        """An executed action, from ``t0_s`` to ``t1_s`` robot time (the driver's clock)."""
        self._actions.append((float(t0_s), float(t1_s), str(label)))

    def close(self) -> RobotDataSummary:
        """Stop sampling, write the actions and the metadata, finish the file."""
        if self._mcap is None:
            return self.summary
        try:
            if self._driver is not None:
                if self._driver.connected:
                    self._driver.remove_observer(self._sample)
                self._driver = None
            for i, (t0, t1, label) in enumerate(sorted(self._actions)):
                a, b = self._ns(t0), self._ns(t1)
                self._write(ACTIONS, "teleop.ActionSegment", a, {"timestamp": _time(a), "start": _time(a),
                                                                  "end": _time(b), "label": label, "index": i})
            self._mcap.add_metadata(KIND, self.metadata)
            self._mcap.finish()
        finally:
            self._file.close()
            self._mcap = None
            if self._cameras is not None:
                self._cameras.close()
        return self.summary

    def __enter__(self) -> RobotData:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # -- writing -------------------------------------------------------------------------------
    def _ns(self, time_s: float) -> int:
        return self._start_ns + int(round(time_s * 1e9))

    def _schema(self, name: str) -> int:
        from teleop_aog.recorder.schemas import SCHEMA_ENCODING, schema_bytes

        if name not in self._schemas:
            data = schema_bytes(name) if name not in SCHEMAS else json.dumps(SCHEMAS[name], indent=2).encode()
            self._schemas[name] = self._mcap.register_schema(name, SCHEMA_ENCODING, data)
        return self._schemas[name]

    def _write(self, topic: str, schema: str, log_time_ns: int, message: dict) -> None:
        from teleop_aog.recorder.schemas import MESSAGE_ENCODING

        channel = self._channels.get(topic)
        if channel is None:
            channel = self._channels[topic] = self._mcap.register_channel(topic, MESSAGE_ENCODING, self._schema(schema), {})
        n = self.summary.topics.get(topic, 0)
        self._mcap.add_message(channel, log_time_ns, json.dumps(message, separators=(",", ":")).encode(), log_time_ns, n)
        self.summary.topics[topic] = n + 1

    def _transform(self, t_ns: int, child: str, position, quat) -> None:
        self._write(TF, "foxglove.FrameTransform", t_ns, {
            "timestamp": _time(t_ns), "parent_frame_id": WORLD, "child_frame_id": child,
            "translation": dict(zip("xyz", map(float, position))), "rotation": dict(zip("xyzw", map(float, quat)))})

    def _sample(self, state) -> None:
        """The observer: one sample of the robot (and, when due, of the cloth and the cameras)."""
        driver, cams, c = self._driver, self._cameras, self.config
        first = self._start_ns is None
        if first:
            self._start_ns = time.time_ns() - int(round(state.time_s * 1e9))
        t = self._ns(state.time_s)
        if first:
            ws = driver.workspace
            for child, tf in (("table", ws.world_from_table), ("garment", ws.world_from_garment)):
                self._transform(t, child, tf.translation, tf.rotation.as_quat())
        stamp = _time(t)
        names = list(state.joint_names)
        self._write(JOINT_STATES, "teleop.JointState", t, {
            "timestamp": stamp, "name": names, "position": np.asarray(state.joint_positions, dtype=float).tolist(),
            "velocity": np.asarray(state.joint_velocities, dtype=float).tolist()})
        grip = grips(names, state.joint_positions, cams.robot)
        cmd_names, cmd_q, cmd_dq = [], [], []
        for arm in ARMS:
            q, dq = driver.joint_state(arm)
            cmd_names += [j.name for j in cams.robot.arm_joints[arm]]
            cmd_q += np.asarray(q, dtype=float).tolist()
            cmd_dq += np.asarray(dq, dtype=float).tolist()
        for arm in ARMS:  # the gripper is commanded fully open or closed
            cmd_names.append(f"{arm}_gripper")
            cmd_q.append(float(round(grip[arm])))
            cmd_dq.append(0.0)
        self._write(JOINT_COMMANDS, "teleop.JointState", t,
                    {"timestamp": stamp, "name": cmd_names, "position": cmd_q, "velocity": cmd_dq})
        poses = cams.poses(state)
        for arm in ARMS:
            pos, quat = poses[f"{arm}_gripper"]
            self._write(ee_topic(arm), "foxglove.PoseInFrame", t,
                        {"timestamp": stamp, "frame_id": WORLD, "pose": _pose(pos, quat)})
            self._transform(t, f"{arm}_gripper", pos, quat)
        for camera in c.cameras.cameras:
            self._transform(t, f"{camera}_optical", *optical_pose(*cams.view(camera)))
        if state.time_s >= self._next_cloth - 1e-9 and len(state.cloth_vertices):
            self._next_cloth = max(self._next_cloth + 1.0 / c.cloth_hz, state.time_s + 0.5 / c.cloth_hz)
            v = np.asarray(state.cloth_vertices, dtype=np.float32)
            self._write(CLOTH, "foxglove.PointCloud", t, {
                "timestamp": stamp, "frame_id": WORLD, "pose": _pose((0, 0, 0), (0, 0, 0, 1)), "point_stride": 12,
                "fields": [{"name": n, "offset": 4 * i, "type": FLOAT32} for i, n in enumerate("xyz")],
                "data": base64.b64encode(v.tobytes()).decode()})
        if c.cameras.cameras and state.time_s >= self._next_camera - 1e-9:
            self._next_camera = max(self._next_camera + 1.0 / c.cameras.hz, state.time_s + 0.5 / c.cameras.hz)
            t0 = time.perf_counter()
            pictures = cams.render(state)
            self.summary.render_s += time.perf_counter() - t0
            k = intrinsics(c.cameras)
            for camera, image in pictures.items():
                data = jpeg(image)
                self._write(image_topic(camera), "foxglove.CompressedImage", t, {
                    "timestamp": stamp, "frame_id": f"{camera}_optical", "format": "jpeg",
                    "data": base64.b64encode(data).decode()})
                self._write(calibration_topic(camera), "foxglove.CameraCalibration", t, {
                    "timestamp": stamp, "frame_id": f"{camera}_optical", "width": c.cameras.width,
                    "height": c.cameras.height, "distortion_model": "plumb_bob", "D": [0.0] * 5,
                    "K": k.ravel().tolist(), "R": np.eye(3).ravel().tolist(),
                    "P": np.column_stack([k, np.zeros(3)]).ravel().tolist()})
                self.summary.frames[camera] = self.summary.frames.get(camera, 0) + 1
                if self.keep_images:
                    self.images[camera].append((state.time_s, data))


def grips(names, positions, robot) -> dict[str, float]:
    """Each gripper's closure from its finger joints (pure): 1 closed, 0 open (the fingers'
    mean opening over the joints' upper limit)."""
    at = dict(zip(names, positions))
    out = {}
    for arm in ARMS:
        fingers = robot.finger_joints[arm]
        opening = np.mean([abs(at[j.name]) / max(abs(j.upper), abs(j.lower), 1e-9) for j in fingers])
        out[arm] = float(np.clip(1.0 - opening, 0.0, 1.0))
    return out
