"""Recorded episodes as plain data: decoded messages -> :class:`Episode`, in the garment frame.

This module owns the learner's only contact with recordings: :func:`load_episode` reads an
MCAP file through ``recorder.reader`` and :func:`decode_messages` turns any iterable of
message-like objects (``.topic``, ``.log_time_ns``, ``.data`` bytes) into an :class:`Episode`
(every payload through the one decoder, ``recorder.messages``). Everything after this module (segmentation, induction, statistics) works on Episodes, which
tests can also build directly.

Frames (DESIGN.md "Frames and units", docs/ARCHITECTURE.md "Messages"): hand positions and
event points arrive in ``vr_world`` (OpenXR, +y up); SceneInfo carries ``table`` in
``vr_world`` (``calibration.table_in_vr_world``) and the garment frame in ``table``
(``garment.pose``). A point goes vr_world -> garment by
``garment_from_vr = (vr_from_table * table_from_garment)^-1``
(``recorder.messages.SceneInfo.garment_from_vr``, scipy's ``RigidTransform``), so every position stored in an Episode is in the garment frame (x along the width, y hem to
collar, z up from the table), metres. Times are integer nanoseconds: the payload's own
``timestamp`` when it has one, else the message's log time.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path

import msgspec
import numpy as np
from scipy.spatial.transform import RigidTransform

from teleop_aog.learner.errors import LearnerError
from teleop_aog.recorder.errors import RecorderError
from teleop_aog.recorder.messages import FAST_DECODE, HANDS, InvalidMessage, SceneInfo, decode, parse_key

#: What a typed decoder raises for a payload it refuses (recorder.messages.decode judges it).
_REFUSED = (msgspec.DecodeError, UnicodeDecodeError)


@dataclass(frozen=True)
class Track:
    """Samples over time: ``times_ns`` (N,) int64 and ``values`` (N, ...) float."""

    times_ns: np.ndarray
    values: np.ndarray

    def __len__(self) -> int:
        return len(self.times_ns)


@dataclass(frozen=True)
class EpisodeEvent:
    """A ``teleop.Event`` of an episode; ``point`` (3,) is its ``data.point`` in the garment
    frame, if it has one."""

    time_ns: int
    kind: str
    hand: str | None
    data: dict
    point: np.ndarray | None = None


@dataclass
class Episode:
    """One demonstration: scene, hand positions and grip per hand, events (garment frame).

    ``scene`` is the episode's first ``teleop.SceneInfo`` as decoded (``recorder.messages``);
    ``positions[hand]`` is a :class:`Track` of (N, 3) positions, ``grips[hand]`` a Track of
    (N,) grip values in [0, 1]; ``events`` are in time order.
    """

    source: str
    scene: SceneInfo
    positions: dict[str, Track] = field(default_factory=dict)
    grips: dict[str, Track] = field(default_factory=dict)
    events: list[EpisodeEvent] = field(default_factory=list)
    skipped: int = 0  # payloads that failed their schema (a file written without validation)


# --------------------------------------------------------------------------------------
# Decoding


def _garment_from_vr(m, source: str) -> RigidTransform:
    try:
        return m.garment_from_vr()
    except RecorderError as exc:
        raise LearnerError(f"{source}: SceneInfo: {exc}") from None


def _stream_kind(topic: str) -> tuple[str | None, str | None]:
    """``teleop/<rig>/left/pose`` -> ("pose", "left"); ``.../events`` -> ("events", None)."""
    key = parse_key(topic)
    if key is None:
        return None, None
    if key.kind in ("pose", "input") and key.hand is not None:
        return key.kind, key.hand
    if key.kind in ("events", "scene") and key.part is None:
        return key.kind, None
    return None, None


def decode_messages(messages: Iterable, source: str) -> Episode:
    """Decode recorded messages into an :class:`Episode` (garment frame, ns).

    Parameters
    ----------
    messages : iterable
        Objects with ``.topic`` (str), ``.log_time_ns`` (int) and ``.data`` (JSON bytes), e.g.
        ``recorder.reader.Message``. Head poses, tf and ``_invalid/*`` channels are ignored, and
        so is a payload that fails its schema (a file written without validation): counted in
        :attr:`Episode.skipped`.
    source : str
        Name used in error messages and kept in the Episode (usually the file path).

    Raises
    ------
    LearnerError
        No valid SceneInfo.
    """
    scene_msg, skipped, bad_scene = None, 0, None
    pos_t: dict[str, list[int]] = {h: [] for h in HANDS}
    pos_v: dict[str, list[tuple[float, float, float]]] = {h: [] for h in HANDS}
    grip_t: dict[str, list[int]] = {h: [] for h in HANDS}
    grip_v: dict[str, list[float]] = {h: [] for h in HANDS}
    raw_events: list = []
    streams: dict[str, tuple[str | None, str | None]] = {}
    pose_decode, input_decode = FAST_DECODE["foxglove.PoseInFrame"], FAST_DECODE["teleop.ControllerInput"]
    for msg in messages:
        topic = msg.topic
        kind, hand = streams.get(topic) or streams.setdefault(topic, _stream_kind(topic))
        if kind is None:
            continue
        try:
            if kind == "pose":
                try:
                    m = pose_decode(msg.data)  # the typed decoder first: this loop reads millions
                except _REFUSED:
                    m = decode("foxglove.PoseInFrame", msg.data, explain=False)
                p = m.pose.position
                pos_t[hand].append(m.timestamp.ns or msg.log_time_ns)
                pos_v[hand].append((p.x, p.y, p.z))
            elif kind == "input":
                try:
                    m = input_decode(msg.data)
                except _REFUSED:
                    m = decode("teleop.ControllerInput", msg.data, explain=False)
                grip_t[hand].append(m.timestamp.ns or msg.log_time_ns)
                grip_v[hand].append(m.grip)
            elif kind == "events":
                m = decode("teleop.Event", msg.data, explain=False)
                raw_events.append((m.timestamp.ns or msg.log_time_ns, m))
            else:
                try:
                    m = decode("teleop.SceneInfo", msg.data)
                except InvalidMessage as exc:
                    bad_scene = bad_scene or exc.reason
                    raise
                if scene_msg is None or (m.timestamp.ns or 0) < (scene_msg.timestamp.ns or 0):
                    scene_msg = m  # the episode's first SceneInfo, in any read order
        except InvalidMessage:
            skipped += 1
    if scene_msg is None and bad_scene is not None:
        raise LearnerError(f"{source}: no valid teleop.SceneInfo (malformed SceneInfo: {bad_scene})")
    if scene_msg is None:
        raise LearnerError(f"{source}: no teleop.SceneInfo message (not a teleop episode?)")
    garment_from_vr = _garment_from_vr(scene_msg, source)
    positions, grips = {}, {}
    for h in HANDS:
        if pos_t[h]:
            order = np.argsort(pos_t[h], kind="stable")
            vr = np.asarray(pos_v[h], dtype=float)[order]
            positions[h] = Track(np.asarray(pos_t[h], dtype=np.int64)[order], garment_from_vr.apply(vr))
        if grip_t[h]:
            order = np.argsort(grip_t[h], kind="stable")
            grips[h] = Track(np.asarray(grip_t[h], dtype=np.int64)[order], np.asarray(grip_v[h], dtype=float)[order])
    events = [_event(t, e, garment_from_vr, source) for t, e in sorted(raw_events, key=lambda e: e[0])]
    return Episode(source=source, scene=scene_msg, positions=positions, grips=grips, events=events, skipped=skipped)


def _event(t: int, event, garment_from_vr: RigidTransform, source: str) -> EpisodeEvent:
    point = event.data.get("point")
    if point is not None:
        try:
            vr = np.asarray(point, dtype=float).reshape(1, 3)
        except (TypeError, ValueError):
            raise LearnerError(f"{source}: event at {t} ns: data.point is not [x, y, z]") from None
        point = garment_from_vr.apply(vr)[0]
    return EpisodeEvent(time_ns=t, kind=event.kind, hand=event.hand, data=event.data, point=point)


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
