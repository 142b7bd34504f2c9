"""Segmentation of an :class:`~learner.episode.Episode` into labelled atomic actions.

DESIGN.md "Knowledge": an atomic action is one hand's grasp .. release. The grasp intervals
come from ``grasp``/``release`` events when the episode has them (their ``data.point`` is the
grasp and landing point), else from the grip signal with hysteresis and debouncing, so a live
rig without events segments the same way:

- the hand closes when grip rises above ``grip_on`` and opens when it falls below
  ``grip_off`` (hysteresis around the 0.5 of DESIGN.md);
- openings shorter than ``merge_gap_ns`` are flicker and are bridged;
- closures shorter than ``min_duration_ns`` are dropped.

Points without events are the hand's position at the interval's ends. The label of a
one-hand action is the garment keypoint nearest its start point (in the garment's x-y
plane); two hands whose intervals overlap by at least ``bimanual_overlap`` of the shorter one
form one action labelled with both keypoints, sorted, joined by ``+``. Scene A has no grasp
points: its actions come from ``action`` events (``data.area``, ``data.phase``). Never is a
label the stream hands over used for B-F.

Only what the scene's features allow is kept: no points without ``grasp_point``, and a hand
path only when ``trajectory == "full"``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from teleop_aog.learner.episode import HANDS, Episode, Track


@dataclass(frozen=True)
class SegmentConfig:
    """Thresholds of the grip segmentation (seconds given in ns)."""

    grip_on: float = 0.6
    grip_off: float = 0.4
    merge_gap_ns: int = 150_000_000
    min_duration_ns: int = 150_000_000
    bimanual_overlap: float = 0.5


@dataclass(frozen=True)
class Part:
    """One hand's share of an action: the keypoint it grasped, where, and its path.

    ``start`` and ``end`` are (3,) in the garment frame (None without grasp points);
    ``path`` is (N, 3) in the garment frame, only for scenes that record the trajectory.
    """

    keypoint: str
    hand: str | None
    start: np.ndarray | None = None
    end: np.ndarray | None = None
    path: np.ndarray | None = None


@dataclass(frozen=True)
class Action:
    """An atomic action: its label, time span (ns) and parts (one per hand; none in scene A)."""

    label: str
    start_ns: int
    end_ns: int
    parts: tuple[Part, ...] = ()


@dataclass(frozen=True)
class _Interval:
    hand: str
    start_ns: int
    end_ns: int
    start: np.ndarray | None
    end: np.ndarray | None


def grip_intervals(track: Track, config: SegmentConfig) -> list[tuple[int, int]]:
    """Closed-hand intervals ``[(start_ns, end_ns)]`` of a grip track, debounced (module doc)."""
    raw: list[list[int]] = []
    closed = False
    for t, g in zip(track.times_ns.tolist(), track.values.tolist()):
        if not closed and g > config.grip_on:
            closed = True
            raw.append([t, t])
        elif closed:
            if g < config.grip_off:
                closed = False
                raw[-1][1] = t
            else:
                raw[-1][1] = t
    merged: list[list[int]] = []
    for iv in raw:
        if merged and iv[0] - merged[-1][1] < config.merge_gap_ns:
            merged[-1][1] = iv[1]
        else:
            merged.append(iv)
    return [(a, b) for a, b in merged if b - a >= config.min_duration_ns]


def _position_at(track: Track | None, t_ns: int) -> np.ndarray | None:
    if track is None or len(track) == 0:
        return None
    i = int(np.clip(np.searchsorted(track.times_ns, t_ns), 0, len(track) - 1))
    if i > 0 and abs(track.times_ns[i - 1] - t_ns) < abs(track.times_ns[i] - t_ns):
        i -= 1
    return track.values[i].copy()


def _event_intervals(episode: Episode) -> list[_Interval]:
    open_: dict[str, tuple[int, np.ndarray | None]] = {}
    out = []
    for ev in episode.events:
        hand = ev.hand or "right"
        if ev.kind == "grasp":
            open_[hand] = (ev.time_ns, ev.point)
        elif ev.kind == "release" and hand in open_:
            t0, p0 = open_.pop(hand)
            out.append(_Interval(hand, t0, ev.time_ns, p0, ev.point))
    return out


def _grip_intervals(episode: Episode, config: SegmentConfig) -> list[_Interval]:
    out = []
    for hand in HANDS:
        if hand not in episode.grips:
            continue
        track = episode.positions.get(hand)
        for t0, t1 in grip_intervals(episode.grips[hand], config):
            out.append(_Interval(hand, t0, t1, _position_at(track, t0), _position_at(track, t1)))
    return out


def nearest_keypoint(point: np.ndarray, keypoints: dict[str, np.ndarray]) -> str:
    """The name of the keypoint nearest ``point`` in the garment's x-y plane."""
    names = list(keypoints)
    xy = np.array([keypoints[n] for n in names])
    return names[int(np.argmin(np.linalg.norm(xy - np.asarray(point)[:2], axis=1)))]


def _overlap(a: _Interval, b: _Interval) -> float:
    inter = min(a.end_ns, b.end_ns) - max(a.start_ns, b.start_ns)
    shorter = max(1, min(a.end_ns - a.start_ns, b.end_ns - b.start_ns))
    return inter / shorter


def _part(iv: _Interval, episode: Episode) -> Part:
    scene = episode.scene
    if iv.start is None:
        return Part(keypoint="?", hand=iv.hand)
    keypoint = nearest_keypoint(iv.start, scene.garment.keypoints)
    if not scene.features.grasp_point:
        return Part(keypoint=keypoint, hand=iv.hand)
    path = None
    track = episode.positions.get(iv.hand)
    if scene.features.trajectory == "full" and track is not None:
        inside = (track.times_ns >= iv.start_ns) & (track.times_ns <= iv.end_ns)
        if inside.sum() >= 2:
            path = track.values[inside].copy()
    return Part(keypoint=keypoint, hand=iv.hand, start=iv.start, end=iv.end, path=path)


def _area_actions(episode: Episode) -> list[Action]:
    """Scene A: actions from ``action`` events (``data.area``, ``phase`` start/end)."""
    actions: list[Action] = []
    open_: dict[str, int] = {}
    for ev in episode.events:
        if ev.kind != "action" or not isinstance(ev.data.get("area"), str):
            continue
        area, phase = ev.data["area"], ev.data.get("phase", "start")
        if phase == "start":
            open_[area] = ev.time_ns
        elif phase == "end":
            t0 = open_.pop(area, ev.time_ns)
            actions.append(Action(label=area, start_ns=t0, end_ns=ev.time_ns))
    for area, t0 in open_.items():  # a start without its end still names an action
        actions.append(Action(label=area, start_ns=t0, end_ns=t0))
    return sorted(actions, key=lambda a: a.start_ns)


def segment(episode: Episode, config: SegmentConfig = SegmentConfig()) -> list[Action]:
    """The atomic actions of ``episode``, in time order (module docstring for the rules)."""
    if any(ev.kind == "action" for ev in episode.events) and not any(ev.kind == "grasp" for ev in episode.events):
        return _area_actions(episode)
    has_events = any(ev.kind in ("grasp", "release") for ev in episode.events)
    intervals = _event_intervals(episode) if has_events else _grip_intervals(episode, config)
    intervals.sort(key=lambda iv: iv.start_ns)
    actions: list[Action] = []
    used: set[int] = set()
    for i, a in enumerate(intervals):
        if i in used:
            continue
        used.add(i)
        group = [a]
        for j in range(i + 1, len(intervals)):
            b = intervals[j]
            if j in used or b.hand == a.hand or b.start_ns > a.end_ns:
                continue
            if _overlap(a, b) >= config.bimanual_overlap:
                group.append(b)
                used.add(j)
                break
        parts = tuple(sorted((_part(iv, episode) for iv in group), key=lambda p: p.keypoint))
        label = "+".join(p.keypoint for p in parts)
        actions.append(
            Action(
                label=label,
                start_ns=min(iv.start_ns for iv in group),
                end_ns=max(iv.end_ns for iv in group),
                parts=parts,
            )
        )
    return actions
