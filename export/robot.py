"""A replay's robot data (``teleop replay --robot-mcap``) read back, and as LeRobot episodes.

The robot data is the MCAP kind ``teleop.robot`` (its metadata record; the topics and schemas
are docs/design.md "A replay's robot data", written by ``replay.robot_data``). This module
reads it with ``recorder.reader`` and turns one file (one episode) into a
:class:`~teleop_aog.export.lerobot.LeRobotEpisode` at ``fps`` frames a second
(docs/export.md "From a replay: the robot's data"):

- ``observation.state`` (16): the 14 arm joints' positions (``left_s0`` .. ``left_w2``, then
  ``right_*``; rad) and ``left_gripper``, ``right_gripper`` (1 closed, 0 open: the fingers'
  opening over their full opening), linearly interpolated from ``robot/joint_states``;
- ``action`` (16): the commanded joint targets and gripper commands of ``robot/joint_commands``
  one frame later (what the robot was sent to reach by the next frame; the last frame its own
  time's), the same names;
- ``observation.images.<camera>``: each camera's latest JPEG frame at or before the frame's
  time (the first frame before it), decoded to RGB;
- ``observation.environment_state`` (3 per keypoint): the cloth's keypoint nodes (the file's
  ``cloth_keypoints``) in ``world``, linearly interpolated between cloth states;
- the subtask of a frame: the label of the action segment (``robot/actions``) holding it,
  ``idle`` between actions; the task: the file's ``task`` (``fold the <garment>``).

Frame k is at ``t0 + k / fps``, ``t0`` the first joint state's time, up to the last one.
"""

from __future__ import annotations

import base64
import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from teleop_aog.export.errors import ExportError
from teleop_aog.export.frames import frames_at
from teleop_aog.export.lerobot import LeRobotEpisode
from teleop_aog.recorder.robot_format import ACTIONS, ARMS, CLOTH, JOINT_COMMANDS, JOINT_STATES, KIND, image_camera

ARM_JOINTS = ("s0", "s1", "e0", "e1", "w0", "w1", "w2")
STATE_NAMES = [f"{arm}_{j}" for arm in ARMS for j in ARM_JOINTS] + [f"{arm}_gripper" for arm in ARMS]
FINGERS = {arm: (f"{arm[0]}_gripper_l_finger_joint", f"{arm[0]}_gripper_r_finger_joint") for arm in ARMS}
IDLE = "idle"
NS = 1_000_000_000


def ns_of(stamp: dict) -> int:
    return int(stamp["sec"]) * NS + int(stamp["nsec"])


@dataclass
class RobotStreams:
    """A robot-data file's streams as arrays, sorted by time (ns)."""

    path: Path
    metadata: dict[str, str]
    state_t: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    state_names: list[str] = field(default_factory=list)
    state_q: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)))
    command_t: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    command_names: list[str] = field(default_factory=list)
    command_q: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)))
    images: dict[str, list[tuple[int, bytes]]] = field(default_factory=dict)
    cloth_t: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    cloth: np.ndarray = field(default_factory=lambda: np.zeros((0, 0, 3)))
    actions: list[tuple[int, int, str]] = field(default_factory=list)


def is_robot_data(path: str | Path) -> bool:
    """Whether ``path`` is a replay's robot data (its ``teleop.robot`` record); ExportError for
    a file the reader cannot open (missing, not MCAP, truncated)."""
    from teleop_aog.recorder.errors import RecorderError
    from teleop_aog.recorder.reader import read_metadata

    try:
        return KIND in read_metadata(path)
    except RecorderError as exc:
        raise ExportError(str(exc)) from None


def read_robot_data(path: str | Path) -> RobotStreams:
    """The streams of the robot-data file ``path``.

    Raises
    ------
    ExportError
        For a file the reader cannot read, one that is not robot data, or one without joint
        states and commands.
    """
    from teleop_aog.recorder.errors import RecorderError
    from teleop_aog.recorder.reader import read_messages, read_metadata

    path = Path(path)
    try:
        metadata = read_metadata(path)
        if KIND not in metadata:
            raise ExportError(f"{path}: not a replay's robot data (no {KIND} metadata; teleop replay --robot-mcap writes it)")
        out = RobotStreams(path, dict(metadata[KIND]))
        states, commands, cloth, actions = [], [], [], []
        for m in read_messages(path):
            topic = m.topic
            camera = image_camera(topic)
            if topic not in (JOINT_STATES, JOINT_COMMANDS, CLOTH, ACTIONS) and camera is None:
                continue
            d = m.json()
            if topic == JOINT_STATES:
                states.append((ns_of(d["timestamp"]), d["name"], d["position"]))
            elif topic == JOINT_COMMANDS:
                commands.append((ns_of(d["timestamp"]), d["name"], d["position"]))
            elif topic == CLOTH:
                v = np.frombuffer(base64.b64decode(d["data"]), dtype="<f4").reshape(-1, d["point_stride"] // 4)[:, :3]
                cloth.append((ns_of(d["timestamp"]), v))
            elif topic == ACTIONS:
                actions.append((ns_of(d["start"]), ns_of(d["end"]), d["label"]))
            elif camera is not None:
                out.images.setdefault(camera, []).append((ns_of(d["timestamp"]), base64.b64decode(d["data"])))
    except RecorderError as exc:
        raise ExportError(str(exc)) from None
    except (KeyError, TypeError, ValueError) as exc:
        raise ExportError(f"{path}: a robot-data message without its fields ({type(exc).__name__}: {exc})") from None
    if not states or not commands:
        raise ExportError(f"{path}: no joint states or commands ({JOINT_STATES}, {JOINT_COMMANDS}): nothing to export")
    for rows, kind in ((states, "state"), (commands, "command")):
        if any(r[1] != rows[0][1] for r in rows):
            raise ExportError(f"{path}: the joint names of the {kind}s change within the file")
    states.sort(key=lambda r: r[0])
    commands.sort(key=lambda r: r[0])
    out.state_t = np.array([r[0] for r in states], dtype=np.int64)
    out.state_names, out.state_q = list(states[0][1]), np.array([r[2] for r in states], dtype=float)
    out.command_t = np.array([r[0] for r in commands], dtype=np.int64)
    out.command_names, out.command_q = list(commands[0][1]), np.array([r[2] for r in commands], dtype=float)
    if cloth:
        cloth.sort(key=lambda r: r[0])
        out.cloth_t = np.array([r[0] for r in cloth], dtype=np.int64)
        out.cloth = np.stack([r[1] for r in cloth]).astype(float)
    out.actions = sorted(actions)
    for frames in out.images.values():
        frames.sort(key=lambda f: f[0])
    return out


def _columns(names: list[str], wanted: list[str], path: Path, what: str) -> list[int]:
    missing = [n for n in wanted if n not in names]
    if missing:
        raise ExportError(f"{path}: the {what} have no {', '.join(missing)}")
    return [names.index(n) for n in wanted]


def _interp(times: np.ndarray, values: np.ndarray, at: np.ndarray) -> np.ndarray:
    """``values`` (N, D) at ``at``, linearly (held at the ends)."""
    return np.column_stack([np.interp(at, times, values[:, i]) for i in range(values.shape[1])])


def _labels(actions: list[tuple[int, int, str]], at: np.ndarray) -> list[str]:
    labels = [IDLE] * len(at)
    for start, end, label in reversed(actions):  # where spans overlap, the earlier action's label wins
        for k in np.flatnonzero((at >= start) & (at <= end)):
            labels[k] = label
    return labels


def episode_of(path: str | Path, *, fps: int = 30, task: str | None = None) -> LeRobotEpisode:
    """The robot-data file ``path`` as a :class:`LeRobotEpisode` (module docstring).

    Raises
    ------
    ExportError
        As :func:`read_robot_data`, and for joints, grippers or metadata the file lacks.
    """
    s = read_robot_data(path)
    path = Path(path)
    t0, t1 = int(s.state_t[0]), int(s.state_t[-1])
    n = int((t1 - t0) * fps // NS) + 1
    at = t0 + (np.arange(n) * NS) // fps
    try:
        open_m = float(s.metadata["gripper_open_m"])
    except (KeyError, ValueError):
        raise ExportError(f"{path}: no gripper_open_m in its {KIND} metadata") from None
    arm_cols = _columns(s.state_names, STATE_NAMES[:14], path, "joint states")
    finger_cols = {arm: _columns(s.state_names, list(FINGERS[arm]), path, "joint states") for arm in ARMS}
    q = _interp(s.state_t, s.state_q[:, arm_cols], at)
    closure = np.column_stack([1.0 - np.abs(s.state_q[:, finger_cols[arm]]).mean(axis=1) / open_m for arm in ARMS])
    grip = list(np.clip(_interp(s.state_t, closure, at), 0.0, 1.0).T)
    state = np.column_stack([q] + grip)
    next_at = np.minimum(at + NS // fps, t1)
    next_at[-1] = at[-1]
    command = _interp(s.command_t, s.command_q[:, _columns(s.command_names, STATE_NAMES, path, "joint commands")], next_at)
    images = {camera: frames_at(np.array([t for t, _ in frames], dtype=np.int64), [data for _, data in frames], at,
                                f"{path}: camera {camera}")
              for camera, frames in sorted(s.images.items())}
    env, env_names = None, []
    keypoints = json.loads(s.metadata.get("cloth_keypoints", "{}"))
    if len(s.cloth_t) and keypoints:
        names = sorted(keypoints)
        points = s.cloth[:, [keypoints[k] for k in names], :].reshape(len(s.cloth_t), -1)
        env, env_names = _interp(s.cloth_t, points, at), [f"{k}.{c}" for k in names for c in "xyz"]
    return LeRobotEpisode(
        fps=fps, timestamps=np.arange(n) / fps, state=state, state_names=STATE_NAMES, action=command,
        action_names=STATE_NAMES, task=task or s.metadata.get("task") or "fold the garment",
        subtasks=_labels(s.actions, at), images=images, source=str(path), env_state=env, env_state_names=env_names)
