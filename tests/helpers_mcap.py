"""Small real recordings for tests: payload builders and ``write_recording``.

    from helpers_mcap import write_recording, pose_payload, input_payload, small_episode
    stats = write_recording(tmp_path / "a.mcap", small_episode(seconds=1.0))

A message is a tuple ``(key, payload, log_time_ns)``; ``payload`` is bytes (written as is) or a
dict (encoded as compact JSON). Everything goes through the real
:class:`recorder.writer.EpisodeWriter`.
"""

from __future__ import annotations

import json
from collections.abc import Iterable
from pathlib import Path

from teleop_aog.recorder.writer import EpisodeWriter, WriterConfig, WriterStats

T0_NS = 1_700_000_000_000_000_000
RIG = "rig0"


def stamp(t_ns: int) -> dict:
    """``{"sec", "nsec"}`` of an integer-ns time."""
    return {"sec": t_ns // 1_000_000_000, "nsec": t_ns % 1_000_000_000}


def encode(obj: dict) -> bytes:
    return json.dumps(obj, separators=(",", ":")).encode()


def _pose(position=(0.0, 0.0, 0.0), orientation=(0.0, 0.0, 0.0, 1.0)) -> dict:
    return {
        "position": dict(zip("xyz", map(float, position))),
        "orientation": dict(zip("xyzw", map(float, orientation))),
    }


def pose_payload(seq: int, t_ns: int, *, position=(0.0, 1.2, -0.4), orientation=(0.0, 0.0, 0.0, 1.0),
                 frame_id: str = "vr_world") -> bytes:
    """A ``foxglove.PoseInFrame`` message."""
    return encode({"timestamp": stamp(t_ns), "frame_id": frame_id, "pose": _pose(position, orientation), "seq": seq})


def input_payload(seq: int, t_ns: int, *, hand: str = "left", grip: float = 0.0, trigger: float = 0.0) -> bytes:
    """A ``teleop.ControllerInput`` message."""
    return encode({
        "timestamp": stamp(t_ns), "hand": hand, "seq": seq, "trigger": trigger, "grip": grip,
        "buttons": {b: False for b in ("a", "b", "x", "y", "thumbstick", "menu")},
        "thumbstick": {"x": 0.0, "y": 0.0},
    })


def event_payload(seq: int, t_ns: int, kind: str, *, episode: int = 0, hand: str | None = None,
                  data: dict | None = None) -> bytes:
    """A ``teleop.Event`` message."""
    return encode({"timestamp": stamp(t_ns), "kind": kind, "episode": episode, "hand": hand,
                   "data": data or {}, "seq": seq})


def tf_payload(seq: int, t_ns: int, *, translation=(0.0, 0.8, -0.5), rotation=(-0.7071068, 0.0, 0.0, 0.7071068)) -> bytes:
    """A ``foxglove.FrameTransform`` vr_world -> table."""
    return encode({"timestamp": stamp(t_ns), "parent_frame_id": "vr_world", "child_frame_id": "table",
                   "translation": dict(zip("xyz", translation)), "rotation": dict(zip("xyzw", rotation)), "seq": seq})


def scene_payload(seq: int, t_ns: int, *, scene: str = "F", episode: int = 0, subject: str = "s01",
                  garment: str = "towel", rig: str = RIG) -> bytes:
    """A ``teleop.SceneInfo`` message (scene F fidelity by default)."""
    return encode({
        "timestamp": stamp(t_ns), "seq": seq, "rig": rig, "scene": scene,
        "physics": "high", "interaction": "high", "alpha": 1.0, "beta": 1.0,
        "features": {"procedure": True, "grasp_point": True, "trajectory": "full"},
        "garment": {"type": garment, "size": [0.6, 0.4], "pose": _pose((0.3, 0.2, 0.0)),
                    "keypoints": {"bottom_left": [-0.3, -0.2], "bottom_right": [0.3, -0.2]},
                    "roles": {"bottom_left": "bottom_left", "bottom_right": "bottom_right"},
                    "outline": [[-0.3, -0.2], [0.3, -0.2], [0.3, 0.2], [-0.3, 0.2]]},
        "calibration": {"table_in_vr_world": _pose((0.0, 0.8, -0.5), (-0.7071068, 0.0, 0.0, 0.7071068))},
        "subject": subject, "episode": episode,
    })


def camera_payload(seq: int, t_ns: int, *, size: int = 100_000, frame_id: str = "head") -> bytes:
    """A camera frame of ``size`` bytes: a ``foxglove.CompressedImage``-like JSON object with a
    ``seq`` and base64-looking filler as its ``data`` (the recorder keeps a key without a
    schema verbatim, and counts its ``seq``)."""
    head = encode({"timestamp": stamp(t_ns), "frame_id": frame_id, "format": "jpeg", "seq": seq, "data": ""})[:-2]
    filler = (b"ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz0123456789+/" * (size // 64 + 1))
    body = filler[seq % 64:][: max(0, size - len(head) - 2)]
    return head + body + b'"}'


def camera_stream(seconds: float, *, rate_hz: float = 30.0, size: int = 100_000, t0_ns: int = T0_NS, rig: str = RIG,
                  part: str = "head") -> list[tuple[str, bytes, int]]:
    """``teleop/<rig>/camera/<part>`` frames of :func:`camera_payload` at ``rate_hz`` (merge
    them with :func:`small_episode`'s messages and sort by log time)."""
    dt = int(1e9 / rate_hz)
    return [(f"teleop/{rig}/camera/{part}", camera_payload(i, t0_ns + i * dt, size=size, frame_id=part), t0_ns + i * dt + 4000)
            for i in range(int(seconds * rate_hz))]


def small_episode(seconds: float = 1.0, *, rate_hz: float = 90.0, t0_ns: int = T0_NS, rig: str = RIG,
                  episode: int = 0, scene: str = "F") -> list[tuple[str, bytes, int]]:
    """Head + both hands (pose and input) at ``rate_hz``, a scene message at start, tf at 1 Hz,
    and ``episode_start``/``grasp``/``release``/``episode_end`` events; sorted by log time."""
    n = int(seconds * rate_hz)
    dt = int(1e9 / rate_hz)
    end_ns = t0_ns + n * dt
    msgs = [(f"teleop/{rig}/scene", scene_payload(0, t0_ns, scene=scene, episode=episode, rig=rig), t0_ns),
            (f"teleop/{rig}/events", event_payload(0, t0_ns, "episode_start", episode=episode), t0_ns)]
    for i in range(n):
        t = t0_ns + i * dt
        for part in ("head", "left", "right"):
            msgs.append((f"teleop/{rig}/{part}/pose", pose_payload(i, t, position=(0.01 * i, 1.0, -0.4)), t + 1000))
        for hand in ("left", "right"):
            grip = 1.0 if n // 3 <= i < 2 * n // 3 else 0.0
            msgs.append((f"teleop/{rig}/{hand}/input", input_payload(i, t, hand=hand, grip=grip), t + 2000))
        if i % int(rate_hz) == 0:
            msgs.append((f"teleop/{rig}/tf", tf_payload(i // int(rate_hz), t), t + 3000))
    g, r = t0_ns + (n // 3) * dt, t0_ns + (2 * n // 3) * dt
    msgs.append((f"teleop/{rig}/events", event_payload(1, g, "grasp", episode=episode, hand="left", data={"point": [0.1, 0.8, -0.5]}), g))
    msgs.append((f"teleop/{rig}/events", event_payload(2, r, "release", episode=episode, hand="left", data={"point": [0.1, 0.8, -0.2]}), r))
    msgs.append((f"teleop/{rig}/events", event_payload(3, end_ns, "episode_end", episode=episode), end_ns))
    msgs.sort(key=lambda m: m[2])
    return msgs


def canonical(topic: str, data: bytes) -> tuple[str, bytes]:
    """``(topic, data)`` with a SceneInfo's JSON members sorted: ``teleop stream`` re-encodes
    the SceneInfo it adds an ``episode_start`` to, so its bytes compare as JSON."""
    return (topic, json.dumps(json.loads(data), sort_keys=True).encode()) if topic.endswith("/scene") else (topic, data)


def as_streamed(topic: str, data: bytes) -> tuple[str, bytes]:
    """``(topic, data)`` as compared across ``teleop stream``: a SceneInfo without the
    ``episode_start`` the stream adds to one of a file written offline (:func:`canonical`)."""
    if not topic.endswith("/scene"):
        return topic, data
    obj = json.loads(data)
    obj.pop("episode_start", None)
    return canonical(topic, json.dumps(obj).encode())


def write_recording(path: str | Path, messages: Iterable[tuple[str, bytes | dict, int]], *,
                    metadata: dict | None = None, config: WriterConfig = WriterConfig(flush_interval_s=0)) -> WriterStats:
    """Write ``messages`` to ``path`` through the real EpisodeWriter; return its stats."""
    meta = {"rig": RIG} if metadata is None else metadata
    with EpisodeWriter(path, metadata=meta, config=config) as writer:
        for key, payload, log_time_ns in messages:
            writer.write(key, encode(payload) if isinstance(payload, dict) else payload, log_time_ns)
    return writer.stats
