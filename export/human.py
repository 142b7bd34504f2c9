"""The human's side of a recording as LeRobot episodes: the stand-in for a robot's data.

A LeRobot policy learns a robot's actions from a robot's observations; a replay's robot data
(``--robot-mcap``, :mod:`teleop_aog.export.robot`) has those. The export from a recording is the
demonstrator's own: what the headset tracked, at ``fps`` frames a second (docs/export.md
"LeRobot"):

- ``observation.state`` (23): ``head``, ``left`` and ``right`` poses as recorded (frame
  ``vr_world``), each ``x, y, z`` (m) and the quaternion ``qx, qy, qz, qw``, then
  ``left.grip`` and ``right.grip`` in [0, 1];
- ``action`` (16): the controllers' poses and grips of the next frame (the last frame's own),
  ``left.*`` then ``right.*``: where the operator's hands went;
- the subtask of a frame: the label of the atomic action (``learner.segment``: the garment
  keypoints grasped, e.g. ``left_sleeve`` or ``left_hem+right_hem``) whose grasp..release span
  holds it, ``idle`` between actions;
- ``observation.environment_state`` (3 per keypoint): where the garment's keypoints are, in
  ``vr_world`` (from the scene's garment pose, keypoints and calibration; the same in every
  frame of an episode), ``<keypoint>.x/y/z`` in the keypoints' sorted order: what ``lerobot``'s
  ACT and diffusion policies need without a camera, so a dataset holds one garment;
- the task: ``fold the <garment>`` (the scene's garment), unless one is given.

Frame k is at ``start + k / fps``, ``start`` the latest first sample of the three poses, up to
the earliest last one; positions and grips are linearly interpolated, orientations spherically
(``scipy``'s Slerp). Times are the messages' own stamps (the log time where one has none), as
the learner reads them.

- ``observation.images.<name>``: each of the rig's cameras (``teleop camera``,
  ``teleop/<rig>/camera/<name>/image``) that took a picture during the episode: per frame its
  latest picture at or before the frame (its first before that), decoded as the dataset is
  written (:class:`export.frames.JpegFrames`), so memory holds the JPEG stream, not the frames.
"""

from __future__ import annotations

import base64
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from teleop_aog.export.errors import ExportError
from teleop_aog.export.frames import frames_at
from teleop_aog.export.lerobot import LeRobotEpisode

PARTS = ("head", "left", "right")
HANDS = ("left", "right")
POSE_FIELDS = ("x", "y", "z", "qx", "qy", "qz", "qw")
STATE_NAMES = [f"{p}.{f}" for p in PARTS for f in POSE_FIELDS] + [f"{h}.grip" for h in HANDS]
ACTION_NAMES = [f"{h}.{f}" for h in HANDS for f in POSE_FIELDS] + [f"{h}.grip" for h in HANDS]
IDLE = "idle"
DEFAULT_FPS = 30


@dataclass
class _Streams:
    """A rig's streams in a file, each sorted by time: poses ((N,) ns, (N, 7)) by part, grips
    ((N,) ns, (N,)) by hand, and each camera's pictures ((N,) ns, N encoded pictures) by name."""

    poses: dict[str, tuple[np.ndarray, np.ndarray]]
    grips: dict[str, tuple[np.ndarray, np.ndarray]]
    cameras: dict[str, tuple[np.ndarray, list[bytes]]]


def _streams(path: Path, rig: str) -> _Streams:
    from teleop_aog.recorder.errors import RecorderError
    from teleop_aog.recorder.messages import InvalidMessage, parse_key
    from teleop_aog.recorder.reader import read_messages

    poses: dict[str, list] = {p: [] for p in PARTS}
    grips: dict[str, list] = {h: [] for h in HANDS}
    cameras: dict[str, list] = {}
    try:
        for m in read_messages(path, log_time_order=False):
            key = parse_key(m.topic)
            if key is None or key.rig != rig:
                continue
            camera = key.camera
            if camera is None and (key.part not in PARTS or key.kind not in ("pose", "input")):
                continue
            try:
                d = m.decode()
            except InvalidMessage:
                continue
            t = d.timestamp.ns or m.log_time_ns
            if camera is not None:
                cameras.setdefault(camera, []).append((t, base64.b64decode(d.data)))
            elif key.kind == "pose":
                p, q = d.pose.position, d.pose.orientation
                poses[key.part].append((t, (p.x, p.y, p.z, q.x, q.y, q.z, q.w)))
            elif key.part in HANDS:
                grips[key.part].append((t, d.grip))
    except RecorderError as exc:
        raise ExportError(str(exc)) from None

    def arrays(samples: list) -> tuple[np.ndarray, np.ndarray]:
        samples.sort(key=lambda s: s[0])
        return np.array([s[0] for s in samples], dtype=np.int64), np.array([s[1] for s in samples], dtype=float)

    def pictures(samples: list) -> tuple[np.ndarray, list[bytes]]:
        samples.sort(key=lambda s: s[0])
        return np.array([s[0] for s in samples], dtype=np.int64), [s[1] for s in samples]

    return _Streams({p: arrays(s) for p, s in poses.items() if s}, {h: arrays(s) for h, s in grips.items() if s},
                    {c: pictures(s) for c, s in sorted(cameras.items())})


def _interp_pose(times: np.ndarray, values: np.ndarray, at: np.ndarray) -> np.ndarray:
    from scipy.spatial.transform import Rotation, Slerp

    out = np.empty((len(at), 7))
    for i in range(3):
        out[:, i] = np.interp(at, times, values[:, i])
    norm = np.linalg.norm(values[:, 3:], axis=1)
    keep = np.isfinite(norm) & (norm > 1e-9)
    keep[1:] &= np.diff(times) > 0  # Slerp needs strictly increasing times
    t, q = times[keep], values[keep, 3:]
    if len(t) == 0:
        raise ExportError("no valid orientation")
    if len(t) == 1:
        out[:, 3:] = Rotation.from_quat(q[0]).as_quat()
    else:
        out[:, 3:] = Slerp(t, Rotation.from_quat(q))(np.clip(at, t[0], t[-1])).as_quat()
    return out


def _labels(actions, at: np.ndarray) -> list[str]:
    labels = [IDLE] * len(at)
    for a in reversed(actions):  # where spans overlap, the earlier action's label wins
        inside = (at >= a.start_ns) & (at <= a.end_ns)
        for k in np.flatnonzero(inside):
            labels[k] = a.label
    return labels


def episodes_of(path: str | Path, *, fps: int = DEFAULT_FPS, task: str | None = None,
                scene_info: str | Path | None = None) -> list[LeRobotEpisode]:
    """The episodes of the recording ``path`` as :class:`LeRobotEpisode` (module docstring);
    ``scene_info``: a ``teleop.SceneInfo`` JSON file for a recording made without one.

    Raises
    ------
    ExportError
        For a file the recorder cannot read, a recording the learner cannot read (no scene),
        or an episode without the head's and both controllers' poses.
    """
    from teleop_aog.learner.episode import load_episodes_of, load_scene_info
    from teleop_aog.learner.errors import LearnerError
    from teleop_aog.learner.segment import segment

    path = Path(path)
    try:
        learned = load_episodes_of(path, load_scene_info(scene_info) if scene_info is not None else None)
    except LearnerError as exc:
        raise ExportError(str(exc)) from None
    out = []
    cache: dict[str, _Streams] = {}
    for ep in learned:
        if ep.rig not in cache:
            cache[ep.rig] = _streams(path, ep.rig)
        streams = cache[ep.rig]
        poses, grips = streams.poses, streams.grips
        missing = [p for p in PARTS if p not in poses] + [f"{h} input" for h in HANDS if h not in grips]
        if missing or not all(h in ep.positions for h in HANDS):
            what = ", ".join(missing) or "the controllers' poses inside the episode"
            raise ExportError(f"{path}: an episode without poses ({what}): nothing to export")
        hand_t = [ep.positions[h].times_ns for h in HANDS]
        t0 = max(int(poses["head"][0][0]), *(int(t[0]) for t in hand_t))
        t1 = min(int(poses["head"][0][-1]), *(int(t[-1]) for t in hand_t))
        if t1 < t0:
            raise ExportError(f"{path}: the head's and controllers' poses do not overlap in time")
        n = int((t1 - t0) * fps // 1_000_000_000) + 1
        at = t0 + (np.arange(n) * 1_000_000_000) // fps
        try:
            parts = {p: _interp_pose(*poses[p], at) for p in PARTS}
        except ExportError as exc:
            raise ExportError(f"{path}: {exc}") from None
        grip = {h: np.interp(at, *grips[h]) for h in HANDS}
        state = np.column_stack([parts[p] for p in PARTS] + [grip[h] for h in HANDS])
        hands_now = np.column_stack([parts[h] for h in HANDS] + [grip[h] for h in HANDS])
        action = np.concatenate([hands_now[1:], hands_now[-1:]])
        try:
            actions = segment(ep)
        except LearnerError as exc:
            raise ExportError(f"{path}: {exc}") from None
        images = {name: frames_at(times, pictures, at, f"{path}: camera {name}")
                  for name, (times, pictures) in streams.cameras.items()
                  if np.any((times >= t0) & (times <= t1))}  # a camera that took a picture during the episode
        keypoints = sorted(ep.scene.garment.keypoints)
        vr_from_garment = ep.scene.garment_from_vr().inv()
        points = vr_from_garment.apply(np.array([(*ep.scene.garment.keypoints[k], 0.0) for k in keypoints]))
        out.append(LeRobotEpisode(
            fps=fps, timestamps=np.arange(n) / fps, state=state, state_names=STATE_NAMES, action=action,
            action_names=ACTION_NAMES, task=task or f"fold the {ep.scene.garment.type}", subtasks=_labels(actions, at),
            source=str(path), images=images, env_state=np.tile(points.reshape(-1), (n, 1)),
            env_state_names=[f"{k}.{c}" for k in keypoints for c in "xyz"]))
    return out
