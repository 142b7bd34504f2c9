"""Recorded episodes as plain data: decoded messages -> :class:`Episode`, in the garment frame.

This module owns the learner's only contact with recordings: :func:`load_episode` reads an
MCAP file through ``recorder.reader`` and :func:`decode_messages` turns any iterable of
message-like objects (``.topic``, ``.log_time_ns``, ``.data`` bytes) into an :class:`Episode`
(every payload through the one decoder, ``recorder.messages``); :func:`decode_episodes` and
:func:`load_episodes_of` split a file that holds several episodes at its ``episode_start``
events. Everything after this module
(segmentation, induction, statistics) works on Episodes, which tests can also build directly.

What a recording must hold (docs/design.md "Wire and record format"; any rig name in
``teleop/<rig>/...``, any sample rate): a ``teleop.SceneInfo`` (or one given with
``--scene-info``, :func:`load_scene_info`), and per hand either ``grasp``/``release``
events or the ``input`` grip, plus the hand's ``pose`` wherever an event carries no
``data.point``. One rig per file: the episode is the streams of the rig that sent the
SceneInfo.

Frames (docs/design.md "Frames and units" and "Messages"): hand poses and
event points arrive in ``vr_world`` (OpenXR, +y up); SceneInfo carries ``table`` in
``vr_world`` (``calibration.table_in_vr_world``) and the garment frame in ``table``
(``garment.pose``). A point goes vr_world -> garment by
``garment_from_vr = (vr_from_table * table_from_garment)^-1``
(``recorder.messages.SceneInfo.garment_from_vr``, scipy's ``RigidTransform``), so every
position stored in an Episode is in the garment frame (x along the width, y hem to collar,
z up from the table), metres. A controller's aim is its -z axis, kept as a unit vector in the
garment frame (point-and-click scenes locate grasps by it, :mod:`learner.segment`).
Quaternions need only be approximately unit length: scipy normalises each one. Times are
integer nanoseconds: the payload's own ``timestamp`` when it has one, else the message's log
time.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path

import msgspec
import numpy as np
from scipy.spatial.transform import RigidTransform, Rotation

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
    """One demonstration: scene, hand positions, aims and grip per hand, events (garment frame).

    ``scene`` is the episode's first ``teleop.SceneInfo`` as decoded (``recorder.messages``),
    or the one given for a recording made without one; ``positions[hand]`` is a
    :class:`Track` of (N, 3) positions, ``aims[hand]`` of (N, 3) unit vectors along the
    controller's aim (its -z axis, docs/design.md; NaN where the quaternion is zero),
    ``grips[hand]`` of (N,) grip values in [0, 1]; ``events`` are in time order. ``rig`` is
    the rig whose streams these are. An event whose ``data.point`` is not three numbers keeps
    ``point`` None (the grasp is then located from the hand) and is counted in ``bad_points``.
    """

    source: str
    scene: SceneInfo
    positions: dict[str, Track] = field(default_factory=dict)
    grips: dict[str, Track] = field(default_factory=dict)
    events: list[EpisodeEvent] = field(default_factory=list)
    skipped: int = 0  # payloads that failed their schema (a file written without validation)
    aims: dict[str, Track] = field(default_factory=dict)
    rig: str = ""
    bad_points: int = 0  # events whose data.point is not [x, y, z]: located from the hand instead

    @property
    def incomplete(self) -> str | None:
        """Why this is not a whole demonstration, or None: it started (``episode_start``) but
        never ended, or its ``episode_end`` says ``complete: false`` (a rig that lost its page,
        a re-recorded try). A recording without episode events counts as whole."""
        ends = [e for e in self.events if e.kind == "episode_end"]
        if ends and ends[-1].data.get("complete") is False:
            return str(ends[-1].data.get("reason") or "its episode_end says it is incomplete")
        if not ends and any(e.kind == "episode_start" for e in self.events):
            return "no episode_end (the publisher stopped or vanished mid-episode)"
        return None


# --------------------------------------------------------------------------------------
# Decoding

#: The controller's aim in its own frame: -z (OpenXR grip/aim pose convention, docs/design.md).
AIM_AXIS = np.array([0.0, 0.0, -1.0])

NO_SCENE_HINT = "a recording made without one needs --scene-info FILE, a teleop.SceneInfo JSON"


def _garment_from_vr(m, source: str) -> RigidTransform:
    try:
        return m.garment_from_vr()
    except RecorderError as exc:
        raise LearnerError(f"{source}: SceneInfo: {exc}") from None


def _stream_kind(topic: str) -> tuple[str | None, str | None, str | None]:
    """``teleop/<rig>/left/pose`` -> ("pose", "left", rig); ``.../events`` -> ("events", None, rig)."""
    key = parse_key(topic)
    if key is None:
        return None, None, None
    if key.kind in ("pose", "input") and key.hand is not None:
        return key.kind, key.hand, key.rig
    if key.kind in ("events", "scene") and key.part is None:
        return key.kind, None, key.rig
    return None, None, None


def aims_in(garment_from_vr: RigidTransform, quats_xyzw: np.ndarray) -> np.ndarray:
    """Unit aim vectors (N, 3) in the garment frame of controller orientations (N, 4) x, y, z, w
    in ``vr_world``; quaternions need not be unit length (scipy normalises them), a zero or
    non-finite one gives NaN."""
    q = np.asarray(quats_xyzw, dtype=float).reshape(-1, 4)
    norm = np.linalg.norm(q, axis=1)
    bad = ~(np.isfinite(norm) & (norm > 1e-9))
    q = np.where(bad[:, None], [0.0, 0.0, 0.0, 1.0], q)
    vr = Rotation.from_quat(q).apply(AIM_AXIS)
    out = garment_from_vr.rotation.apply(vr)
    out[bad] = np.nan
    return out


class _RigStreams:
    """What one rig's streams of a file hold, as decoded (lists, before sorting)."""

    def __init__(self) -> None:
        self.pos_t: dict[str, list[int]] = {h: [] for h in HANDS}
        self.pos_v: dict[str, list[tuple[float, ...]]] = {h: [] for h in HANDS}
        self.grip_t: dict[str, list[int]] = {h: [] for h in HANDS}
        self.grip_v: dict[str, list[float]] = {h: [] for h in HANDS}
        self.events: list = []
        self.scenes: list[SceneInfo] = []
        self.bad_scene: str | None = None

    @property
    def scene(self) -> SceneInfo | None:
        """The first SceneInfo by its own time stamp (in any read order)."""
        return min(self.scenes, key=lambda m: m.timestamp.ns or 0) if self.scenes else None

    def has_hands(self) -> bool:
        return any(self.pos_t[h] or self.grip_t[h] for h in HANDS) or bool(self.events)


def _read(messages: Iterable) -> tuple[dict[str, _RigStreams], int]:
    """Decode every teleop message by rig; returns the rigs' streams and the payloads skipped."""
    rigs: dict[str, _RigStreams] = {}
    skipped = 0
    # topic -> (kind, rig's streams, times list, values list): resolved once per topic
    routes: dict[str, tuple] = {}
    pose_decode, input_decode = FAST_DECODE["foxglove.PoseInFrame"], FAST_DECODE["teleop.ControllerInput"]
    for msg in messages:
        route = routes.get(msg.topic)
        if route is None:
            kind, hand, rig = _stream_kind(msg.topic)
            r = None if kind is None else rigs.setdefault(rig, _RigStreams())
            if kind == "pose":
                route = (kind, r, r.pos_t[hand], r.pos_v[hand])
            elif kind == "input":
                route = (kind, r, r.grip_t[hand], r.grip_v[hand])
            else:
                route = (kind, r, None, None)
            routes[msg.topic] = route
        kind, r, times, values = route
        if kind is None:
            continue
        try:
            if kind == "pose":
                try:
                    m = pose_decode(msg.data)  # the typed decoder first: this loop reads millions
                except _REFUSED:
                    m = decode("foxglove.PoseInFrame", msg.data, explain=False)
                p, o = m.pose.position, m.pose.orientation
                times.append(m.timestamp.ns or msg.log_time_ns)
                values.append((p.x, p.y, p.z, o.x, o.y, o.z, o.w))
            elif kind == "input":
                try:
                    m = input_decode(msg.data)
                except _REFUSED:
                    m = decode("teleop.ControllerInput", msg.data, explain=False)
                times.append(m.timestamp.ns or msg.log_time_ns)
                values.append(m.grip)
            elif kind == "events":
                m = decode("teleop.Event", msg.data, explain=False)
                r.events.append((m.timestamp.ns or msg.log_time_ns, m))
            else:
                try:
                    m = decode("teleop.SceneInfo", msg.data)
                except InvalidMessage as exc:
                    r.bad_scene = r.bad_scene or exc.reason
                    raise
                r.scenes.append(m)
        except InvalidMessage:
            skipped += 1
    return rigs, skipped


def _choose_rig(rigs: dict[str, _RigStreams], scene: SceneInfo | None, source: str) -> tuple[str, SceneInfo]:
    """The rig whose streams make the episode, and its SceneInfo (module docstring)."""
    with_scene = sorted(r for r, s in rigs.items() if s.scene is not None)
    if len(with_scene) > 1:
        raise LearnerError(f"{source}: streams of several rigs with a SceneInfo ({', '.join(with_scene)}); record one rig per file")
    if with_scene:
        return with_scene[0], rigs[with_scene[0]].scene
    bad = next((s.bad_scene for s in rigs.values() if s.bad_scene), None)
    if scene is None:
        if bad is not None:
            raise LearnerError(f"{source}: no valid teleop.SceneInfo (malformed SceneInfo: {bad}); {NO_SCENE_HINT}")
        raise LearnerError(f"{source}: no teleop.SceneInfo message ({NO_SCENE_HINT})")
    active = sorted(r for r, s in rigs.items() if s.has_hands())
    if len(active) > 1:
        raise LearnerError(f"{source}: streams of several rigs ({', '.join(active)}) and no SceneInfo to choose one; record one rig per file")
    return (active[0] if active else ""), scene


def decode_messages(messages: Iterable, source: str, scene: SceneInfo | None = None) -> Episode:
    """Decode recorded messages into one :class:`Episode` (garment frame, ns): the whole file.

    Parameters
    ----------
    messages : iterable
        Objects with ``.topic`` (str), ``.log_time_ns`` (int) and ``.data`` (JSON bytes), e.g.
        ``recorder.reader.Message``. Keys may name any rig (``teleop/<rig>/...``); the episode
        is the streams of the rig that sent the SceneInfo. Head poses, tf and ``_invalid/*``
        channels are ignored, and so is a payload that fails its schema (a file written
        without validation): counted in :attr:`Episode.skipped`.
    source : str
        Name used in error messages and kept in the Episode (usually the file path).
    scene : SceneInfo, optional
        The scene of a recording made without a (valid) SceneInfo (``teleop learn
        --scene-info``); a recording's own SceneInfo always wins.

    Raises
    ------
    LearnerError
        No valid SceneInfo and none given, or several rigs in one file.
    """
    rigs, skipped = _read(messages)
    rig, scene_msg = _choose_rig(rigs, scene, source)
    return _episode(rigs.get(rig, _RigStreams()), scene_msg, source, rig, skipped)


def decode_episodes(messages: Iterable, source: str, scene: SceneInfo | None = None) -> list[Episode]:
    """The episodes of a recording: one, or one per ``episode_start`` event when a file holds
    several (``teleop record --split none|size|duration``).

    Episode ``k`` runs from its ``episode_start`` to its ``episode_end`` (or the next start, or
    the end of the file); its scene is the first SceneInfo of the same ``episode`` number, else
    the last one before it starts, else the file's first (else ``scene``). Each is named
    ``<source>#<k>``. A file with at most one ``episode_start`` is one episode, as
    :func:`decode_messages` decodes it. Raises as :func:`decode_messages`.
    """
    rigs, skipped = _read(messages)
    rig, first_scene = _choose_rig(rigs, scene, source)
    r = rigs.get(rig, _RigStreams())
    spans = _episode_spans(r.events)
    if not spans:
        return [_episode(r, first_scene, source, rig, skipped)]
    out = []
    for i, (number, t0, t1) in enumerate(spans):
        mine = [m for m in r.scenes if m.episode == number]
        before = [m for m in r.scenes if (m.timestamp.ns or 0) <= t0]
        chosen = (min(mine, key=lambda m: m.timestamp.ns or 0) if mine
                  else max(before, key=lambda m: m.timestamp.ns or 0) if before else first_scene)
        out.append(_episode(r, chosen, f"{source}#{number}", rig, skipped if i == 0 else 0, (t0, t1)))
    return out


def _episode_spans(events: list) -> list[tuple[int, int, int]]:
    """``(episode, start_ns, end_ns)`` of each episode when there are two or more starts."""
    ordered = sorted(events, key=lambda e: e[0])
    starts = [(t, e.episode) for t, e in ordered if e.kind == "episode_start"]
    if len(starts) < 2:
        return []
    spans = []
    for i, (t0, number) in enumerate(starts):
        t_next = starts[i + 1][0] if i + 1 < len(starts) else 2**63 - 1
        ends = [t for t, e in ordered if e.kind == "episode_end" and e.episode == number and t0 <= t <= t_next]
        spans.append((number, t0, ends[0] if ends else t_next))
    return spans


def _episode(r: _RigStreams, scene_msg: SceneInfo, source: str, rig: str, skipped: int,
             window: tuple[int, int] | None = None) -> Episode:
    """One Episode of a rig's streams, in the garment frame of ``scene_msg``; only the samples
    and events inside ``window`` (ns, inclusive) if given."""
    garment_from_vr = _garment_from_vr(scene_msg, source)

    def inside(times: np.ndarray) -> np.ndarray:
        return np.ones(len(times), dtype=bool) if window is None else (times >= window[0]) & (times <= window[1])

    positions, aims, grips = {}, {}, {}
    for h in HANDS:
        if r.pos_t[h]:
            order = np.argsort(r.pos_t[h], kind="stable")
            raw = np.asarray(r.pos_v[h], dtype=float)[order]
            times = np.asarray(r.pos_t[h], dtype=np.int64)[order]
            keep = inside(times)
            if keep.any():
                positions[h] = Track(times[keep], garment_from_vr.apply(raw[keep, :3]))
                aims[h] = Track(times[keep], aims_in(garment_from_vr, raw[keep, 3:]))
        if r.grip_t[h]:
            order = np.argsort(r.grip_t[h], kind="stable")
            times = np.asarray(r.grip_t[h], dtype=np.int64)[order]
            keep = inside(times)
            if keep.any():
                grips[h] = Track(times[keep], np.asarray(r.grip_v[h], dtype=float)[order][keep])
    events, bad_points = [], 0
    for t, e in sorted(r.events, key=lambda e: e[0]):
        if window is not None and not window[0] <= t <= window[1]:
            continue
        raw = e.data.get("point")
        point = None if raw is None else _point(raw, garment_from_vr)
        bad_points += raw is not None and point is None
        events.append(EpisodeEvent(time_ns=t, kind=e.kind, hand=e.hand, data=e.data, point=point))
    return Episode(source=source, scene=scene_msg, positions=positions, grips=grips, events=events, skipped=skipped,
                   aims=aims, rig=rig, bad_points=bad_points)


def _point(value, garment_from_vr: RigidTransform) -> np.ndarray | None:
    """An event's ``data.point`` ([x, y, z] in vr_world) in the garment frame; None if it is
    not three finite numbers."""
    try:
        vr = np.asarray(value, dtype=float).reshape(1, 3)
    except (TypeError, ValueError):
        return None
    return garment_from_vr.apply(vr)[0] if np.isfinite(vr).all() else None


def load_episode(path: str | Path, scene: SceneInfo | None = None) -> Episode:
    """Read one MCAP episode (through ``recorder.reader``) into an :class:`Episode`.

    ``scene``: the SceneInfo of a recording made without one (:func:`decode_messages`).
    Raises LearnerError for any unreadable file (the recorder's error is re-raised as the
    learner's, message unchanged, so the CLI reports "<path>: <problem>").
    """
    from teleop_aog.recorder.reader import read_messages

    try:
        # The decoder sorts each stream by time itself: skip the reader's global log-time
        # merge, about half the reading cost.
        messages = read_messages(path, log_time_order=False)
        return decode_messages(messages, str(path), scene)
    except RecorderError as exc:
        raise LearnerError(str(exc)) from None


def load_episodes_of(path: str | Path, scene: SceneInfo | None = None) -> list[Episode]:
    """Every episode of one MCAP file (:func:`decode_episodes`); raises as :func:`load_episode`."""
    from teleop_aog.recorder.reader import read_messages

    try:
        return decode_episodes(read_messages(path, log_time_order=False), str(path), scene)
    except RecorderError as exc:
        raise LearnerError(str(exc)) from None


def load_scene_info(path: str | Path) -> SceneInfo:
    """A ``teleop.SceneInfo`` JSON file (``teleop learn --scene-info``), checked by its schema.

    Raises LearnerError("<path>: <problem>") for a missing, unreadable or invalid file.
    """
    path = Path(path)
    try:
        payload = path.read_bytes()
    except FileNotFoundError:
        raise LearnerError(f"{path}: no such file") from None
    except OSError as exc:
        raise LearnerError(f"{path}: cannot read ({exc.__class__.__name__})") from None
    try:
        scene = decode("teleop.SceneInfo", payload)
    except InvalidMessage as exc:
        raise LearnerError(f"{path}: not a valid teleop.SceneInfo ({exc.reason})") from None
    _garment_from_vr(scene, str(path))
    return scene
