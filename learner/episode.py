"""Recorded episodes as plain data: decoded messages -> :class:`Episode`, in the garment frame.

This module owns the learner's only contact with recordings: :func:`load_episode` reads an
MCAP file through ``recorder.reader`` and :func:`decode_messages` turns any iterable of
message-like objects (``.topic``, ``.log_time_ns``, ``.data`` bytes) into an :class:`Episode`
(hand poses and inputs through the recorder's regex fast path when it matches, else JSON).
Everything after this module (segmentation, induction, statistics) works on Episodes, which
tests can also build directly.

Frames (DESIGN.md "Frames and units", docs/ARCHITECTURE.md "Messages"): hand positions and
event points arrive in ``vr_world`` (OpenXR, +y up); SceneInfo carries ``table`` in
``vr_world`` (``calibration.table_in_vr_world``) and the garment frame in ``table``
(``garment.pose``). A point goes vr_world -> table -> garment by the inverses of those two
poses::

    p_table   = R_vt^T (p_vr - t_vt)
    p_garment = R_tg^T (p_table - t_tg)

so every position stored in an Episode is in the garment frame (x along the width, y hem to
collar, z up from the table), metres. Times are integer nanoseconds: the payload's own
``timestamp`` when it has one, else the message's log time.
"""

from __future__ import annotations

import json
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from teleop_aog.learner.errors import LearnerError
from teleop_aog.recorder.schemas import fast_matcher

HANDS = ("left", "right")


@dataclass(frozen=True)
class Pose:
    """A rigid pose: ``position`` (3,) in metres, ``orientation`` (4,) quaternion (x, y, z, w)."""

    position: np.ndarray
    orientation: np.ndarray


@dataclass(frozen=True)
class Features:
    """What a scene's recording lets the learner use (DESIGN.md, the paper's Table I)."""

    procedure: bool = True
    grasp_point: bool = True
    trajectory: str = "full"  # none | predefined | estimated | full


@dataclass(frozen=True)
class GarmentInfo:
    """The virtual garment of an episode: keypoints (garment frame, m), roles, size [w, l]."""

    type: str
    size: tuple[float, float]
    pose: Pose  # the garment frame in the table frame
    keypoints: dict[str, np.ndarray]
    roles: dict[str, str]
    outline: np.ndarray | None = None  # (K, 2), garment frame


@dataclass(frozen=True)
class SceneInfo:
    """The decoded ``teleop.SceneInfo`` of an episode (docs/ARCHITECTURE.md "Messages")."""

    scene: str
    physics: str
    interaction: str
    alpha: float
    beta: float
    features: Features
    garment: GarmentInfo
    table_in_vr_world: Pose
    subject: str = ""
    episode: int = 0
    rig: str = ""


@dataclass(frozen=True)
class Track:
    """Samples over time: ``times_ns`` (N,) int64 and ``values`` (N, ...) float."""

    times_ns: np.ndarray
    values: np.ndarray

    def __len__(self) -> int:
        return len(self.times_ns)


@dataclass(frozen=True)
class Event:
    """A ``teleop.Event``; ``point`` (3,) is ``data.point`` in the garment frame, if any."""

    time_ns: int
    kind: str
    hand: str | None
    data: dict
    point: np.ndarray | None = None


@dataclass
class Episode:
    """One demonstration: scene, hand positions and grip per hand, events (garment frame).

    ``positions[hand]`` is a :class:`Track` of (N, 3) positions, ``grips[hand]`` a Track of
    (N,) grip values in [0, 1]; ``events`` are in time order.
    """

    source: str
    scene: SceneInfo
    positions: dict[str, Track] = field(default_factory=dict)
    grips: dict[str, Track] = field(default_factory=dict)
    events: list[Event] = field(default_factory=list)


# --------------------------------------------------------------------------------------
# Quaternion and frame math (pure, numpy)


def quat_to_matrix(q: np.ndarray) -> np.ndarray:
    """Rotation matrix (3, 3) of a quaternion (x, y, z, w); normalised first."""
    x, y, z, w = np.asarray(q, dtype=float) / np.linalg.norm(q)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def to_local(points: np.ndarray, frame: Pose) -> np.ndarray:
    """Express ``points`` (N, 3), given in a parent frame, in ``frame`` (a pose in that parent).

    ``p_local = R^T (p_parent - t)``; with row vectors that is ``(p - t) @ R``.
    """
    rot = quat_to_matrix(frame.orientation)
    return (np.asarray(points, dtype=float) - frame.position) @ rot


def from_local(points: np.ndarray, frame: Pose) -> np.ndarray:
    """The inverse of :func:`to_local`: ``p_parent = R p_local + t``."""
    rot = quat_to_matrix(frame.orientation)
    return np.asarray(points, dtype=float) @ rot.T + frame.position


def garment_from_vr(points: np.ndarray, scene: SceneInfo) -> np.ndarray:
    """vr_world points (N, 3) -> garment frame, through ``table`` (module docstring)."""
    table = to_local(points, scene.table_in_vr_world)
    return to_local(table, scene.garment.pose)


# --------------------------------------------------------------------------------------
# Decoding


def _pose(obj: dict, where: str) -> Pose:
    try:
        p, q = obj["position"], obj["orientation"]
        position = np.array([p["x"], p["y"], p["z"]], dtype=float)
        orientation = np.array([q["x"], q["y"], q["z"], q["w"]], dtype=float)
    except (KeyError, TypeError) as exc:
        raise LearnerError(f"{where}: malformed pose ({exc!r})") from None
    if not np.isfinite(position).all() or not np.isfinite(orientation).all() or np.linalg.norm(orientation) < 1e-9:
        raise LearnerError(f"{where}: pose is not finite or has a zero quaternion")
    return Pose(position, orientation)


def scene_from_json(obj: dict, where: str) -> SceneInfo:
    """Decode a ``teleop.SceneInfo`` payload; raises LearnerError naming ``where``."""
    try:
        g = obj["garment"]
        f = obj.get("features", {})
        features = Features(
            procedure=bool(f.get("procedure", True)),
            grasp_point=bool(f.get("grasp_point", True)),
            trajectory=str(f.get("trajectory", "full")),
        )
        keypoints = {str(k): np.array(v, dtype=float)[:2] for k, v in g["keypoints"].items()}
        garment = GarmentInfo(
            type=str(g["type"]),
            size=(float(g["size"][0]), float(g["size"][1])),
            pose=_pose(g["pose"], f"{where}: garment.pose"),
            keypoints=keypoints,
            roles={str(k): str(v) for k, v in g.get("roles", {}).items()},
            outline=np.array(g["outline"], dtype=float) if g.get("outline") else None,
        )
        return SceneInfo(
            scene=str(obj["scene"]),
            physics=str(obj.get("physics", "")),
            interaction=str(obj.get("interaction", "")),
            alpha=float(obj.get("alpha", 0.0)),
            beta=float(obj.get("beta", 0.0)),
            features=features,
            garment=garment,
            table_in_vr_world=_pose(obj["calibration"]["table_in_vr_world"], f"{where}: calibration"),
            subject=str(obj.get("subject", "")),
            episode=int(obj.get("episode", 0)),
            rig=str(obj.get("rig", "")),
        )
    except LearnerError:
        raise
    except (KeyError, TypeError, ValueError, IndexError) as exc:
        raise LearnerError(f"{where}: malformed SceneInfo ({type(exc).__name__}: {exc})") from None


def _stamp_ns(obj: dict, fallback: int) -> int:
    ts = obj.get("timestamp") if isinstance(obj, dict) else None
    if isinstance(ts, dict) and "sec" in ts:
        return int(ts["sec"]) * 1_000_000_000 + int(ts.get("nsec", 0))
    return int(fallback)


def _stream_kind(topic: str) -> tuple[str | None, str | None]:
    """``teleop/<rig>/left/pose`` -> ("pose", "left"); ``.../events`` -> ("events", None)."""
    parts = topic.split("/")
    if topic.startswith("_invalid/") or len(parts) < 3:
        return None, None
    last = parts[-1]
    if last in ("pose", "input") and parts[-2] in HANDS:
        return last, parts[-2]
    if last in ("events", "scene"):
        return last, None
    return None, None


def decode_messages(messages: Iterable, source: str) -> Episode:
    """Decode recorded messages into an :class:`Episode` (garment frame, ns).

    Parameters
    ----------
    messages : iterable
        Objects with ``.topic`` (str), ``.log_time_ns`` (int) and ``.data`` (JSON bytes), e.g.
        ``recorder.reader.Message``. Head poses, tf and ``_invalid/*`` channels are ignored.
    source : str
        Name used in error messages and kept in the Episode (usually the file path).

    Raises
    ------
    LearnerError
        No SceneInfo, malformed SceneInfo, or undecodable JSON on a stream the learner reads.
    """
    scene_obj, scene_t = None, 0
    pos_t: dict[str, list[int]] = {h: [] for h in HANDS}
    pos_v: dict[str, list[list[float]]] = {h: [] for h in HANDS}
    grip_t: dict[str, list[int]] = {h: [] for h in HANDS}
    grip_v: dict[str, list[float]] = {h: [] for h in HANDS}
    raw_events: list[tuple[int, dict]] = []
    kinds: dict[str, tuple[str | None, str | None]] = {}
    loads = json.loads
    # The recorder's fast path reads the 90 Hz payloads without JSON (a match is a valid
    # message: recorder.schemas); anything it does not match takes json below.
    pose_match, input_match = fast_matcher("foxglove.PoseInFrame"), fast_matcher("teleop.ControllerInput")
    for msg in messages:
        topic = msg.topic
        kind, hand = kinds.get(topic) or kinds.setdefault(topic, _stream_kind(topic))
        if kind is None:
            continue
        if kind == "pose":
            m = pose_match(msg.data)
            if m is not None:
                sec, nsec, x, y, z = m.group("sec", "nsec", "x", "y", "z")
                pos_t[hand].append(int(sec) * 1_000_000_000 + int(nsec))
                pos_v[hand].append([float(x), float(y), float(z)])
                continue
        elif kind == "input":
            m = input_match(msg.data)
            if m is not None:
                sec, nsec, grip = m.group("sec", "nsec", "grip")
                grip_t[hand].append(int(sec) * 1_000_000_000 + int(nsec))
                grip_v[hand].append(float(grip))
                continue
        try:
            obj = loads(msg.data)
        except (ValueError, UnicodeDecodeError):
            raise LearnerError(f"{source}: {msg.topic}: payload is not JSON") from None
        t = _stamp_ns(obj, msg.log_time_ns)
        try:
            if kind == "pose":
                p = obj["pose"]["position"]
                pos_t[hand].append(t)
                pos_v[hand].append([float(p["x"]), float(p["y"]), float(p["z"])])
            elif kind == "input":
                grip_t[hand].append(t)
                grip_v[hand].append(float(obj["grip"]))
            elif kind == "events":
                raw_events.append((t, obj))
            elif kind == "scene" and (scene_obj is None or t < scene_t):
                scene_obj, scene_t = obj, t  # the episode's first SceneInfo, in any read order
        except (KeyError, TypeError, ValueError) as exc:
            raise LearnerError(f"{source}: {msg.topic}: malformed payload ({exc!r})") from None
    if scene_obj is None:
        raise LearnerError(f"{source}: no teleop.SceneInfo message (not a teleop episode?)")
    scene = scene_from_json(scene_obj, source)
    positions, grips = {}, {}
    for h in HANDS:
        if pos_t[h]:
            order = np.argsort(pos_t[h], kind="stable")
            vr = np.asarray(pos_v[h], dtype=float)[order]
            positions[h] = Track(np.asarray(pos_t[h], dtype=np.int64)[order], garment_from_vr(vr, scene))
        if grip_t[h]:
            order = np.argsort(grip_t[h], kind="stable")
            grips[h] = Track(np.asarray(grip_t[h], dtype=np.int64)[order], np.asarray(grip_v[h], dtype=float)[order])
    events = [_event(t, obj, scene, source) for t, obj in sorted(raw_events, key=lambda e: e[0])]
    return Episode(source=source, scene=scene, positions=positions, grips=grips, events=events)


def _event(t: int, obj: dict, scene: SceneInfo, source: str) -> Event:
    data = obj.get("data") or {}
    point = None
    if isinstance(data, dict) and data.get("point") is not None:
        try:
            vr = np.asarray(data["point"], dtype=float).reshape(1, 3)
        except (TypeError, ValueError):
            raise LearnerError(f"{source}: event at {t} ns: data.point is not [x, y, z]") from None
        point = garment_from_vr(vr, scene)[0]
    return Event(time_ns=t, kind=str(obj.get("kind", "")), hand=obj.get("hand"), data=data, point=point)


def load_episode(path: str | Path) -> Episode:
    """Read one MCAP episode (through ``recorder.reader``) into an :class:`Episode`.

    Raises LearnerError for any unreadable file (the recorder's error is re-raised as the
    learner's, message unchanged, so the CLI reports "<path>: <problem>").
    """
    from teleop_aog.recorder.errors import RecorderError
    from teleop_aog.recorder.reader import read_messages

    try:
        # The decoder sorts each stream by time itself: skip the reader's global log-time
        # merge, about half the reading cost.
        messages = read_messages(path, log_time_order=False)
        return decode_messages(messages, str(path))
    except RecorderError as exc:
        raise LearnerError(str(exc)) from None
