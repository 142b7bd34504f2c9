"""Segmentation of an :class:`~learner.episode.Episode` into labelled atomic actions.

docs/design.md "Knowledge": an atomic action is one hand's grasp .. release. The grasp intervals
come from ``grasp``/``release`` events when the episode has them, else from the grip signal
alone, so a live rig without events segments the same way:

- the hand closes when grip rises above ``grip_on`` = 0.6 and opens when it falls below
  ``grip_off`` = 0.4 (``utils/hysteresis.py``, the rule the rig's grasp events follow):
  hysteresis of +-0.1 around the 0.5 of docs/design.md, wider than the synthetic
  demonstrator's hold flicker (grip never below 0.59 inside its holds in 150 demos, scenes
  B-F, seed 21) and its 0.01 noise;
- openings shorter than ``merge_gap_ns`` = 150 ms are flicker and are bridged;
- closures shorter than ``min_duration_ns`` = 150 ms are dropped (an accidental squeeze: the
  same 150 demos' shortest hold is 0.72 s).

Where an event carries no ``data.point`` (a live rig: pressing the grip names no garment
point), and always without events, the point is found from the tracked hand at that time
(positions linearly interpolated): in a point-and-click scene (SceneInfo ``interaction`` =
``low``, scenes B and C) where the controller's aim ray (its -z axis) meets the table plane
(the garment frame's z = 0), otherwise the hand's position (the controller is a few cm above
the pinched cloth; labels and Gaussians use x-y only). Measured on those 150 demos against
the events' own points: the ray is within 5 mm (median, 12.5 mm at most) in B and C, where
the hand itself is 0.35-0.56 m away; the hand position within 3 mm (6 mm at most) in D-F. A
ray that does not point down at the table falls back to the hand's position. An event
without ``hand`` is given the hand that holds (or, for a release, the one open grasp).

**Slips.** A grasp released and re-grasped by the same hand within ``slip_gap_ns`` = 1.0 s,
the re-grasp within ``slip_distance_m`` = 0.05 m (garment x-y) of where it let go or of where
it first grasped (the same cloth point: the cloth slipped), is one action, from the first
grasp to the last release; :attr:`Segmentation.slips` counts them. Defaults from measured
data: in the 150 demos above, a hand's next grasp after a release comes 2.06 s later at the
soonest (median 3.5 s) and at least 0.063 m from the release point (0.35 m from the previous
grasp); a re-grasp after a slip is a visual reaction (~0.25 s) plus a short re-reach and
press: the slip recordings of ``tests/learner/test_learner_recordings.py`` re-grasp 0.5 s after the
cloth drops, which the segmenter sees as 0.50-0.51 s and at most 6 mm at 72-120 Hz, with
events, without points or from the grip alone. Set either threshold to 0 to keep every grasp.

The label of a one-hand action is the garment keypoint nearest its start point (in the
garment's x-y plane); two hands whose intervals overlap by at least ``bimanual_overlap`` of
the shorter one form one action labelled with both keypoints, sorted, joined by ``+``. Scene
A has no grasp points: its actions come from ``action`` events (``data.area``,
``data.phase``). Never is a label the stream hands over used for B-F.

Only what the scene's features allow is kept: no points without ``grasp_point``, and a hand
path (the samples while holding) only when ``trajectory == "full"``. The path kept is the
fingertips' (:func:`fingertip_path`): the tracked controller is held above the pinched cloth,
and its offset at the grasp is taken off, so heights are the grasped point's above the table.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from teleop_aog.learner.defaults import SLIP_DISTANCE_M, SLIP_GAP_NS
from teleop_aog.learner.episode import HANDS, Episode, Track
from teleop_aog.learner.errors import LearnerError
from teleop_aog.utils.hysteresis import OFF_BELOW, ON_ABOVE, hysteresis


@dataclass(frozen=True)
class SegmentConfig:
    """Thresholds of the segmentation (module docstring; durations in ns, distances in m)."""

    grip_on: float = ON_ABOVE
    grip_off: float = OFF_BELOW
    merge_gap_ns: int = 150_000_000
    min_duration_ns: int = 150_000_000
    bimanual_overlap: float = 0.5
    slip_gap_ns: int = SLIP_GAP_NS
    slip_distance_m: float = SLIP_DISTANCE_M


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
class Segmentation:
    """An episode's actions, the slips merged into them and the releases without a grasp."""

    actions: list[Action]
    slips: int = 0
    unmatched_releases: int = 0


@dataclass(frozen=True)
class _Interval:
    hand: str
    start_ns: int
    end_ns: int
    start: np.ndarray | None
    end: np.ndarray | None
    held: tuple[tuple[int, int], ...] = ()  # the spans the hand held (several after a slip)


def grip_intervals(track: Track, config: SegmentConfig) -> list[tuple[int, int]]:
    """Closed-hand intervals ``[(start_ns, end_ns)]`` of a grip track, debounced (module doc)."""
    closed = hysteresis(track.values, config.grip_on, config.grip_off)
    before = np.zeros_like(closed)  # the state before each sample
    before[1:] = closed[:-1]
    times = track.times_ns.tolist()
    # a closure runs from the sample that closes the hand to the one that opens it (or the last)
    ends = np.flatnonzero(before & ~closed).tolist() + [len(times) - 1]
    raw = [[times[a], times[b]] for a, b in zip(np.flatnonzero(closed & ~before).tolist(), ends)]
    merged: list[list[int]] = []
    for iv in raw:
        if merged and iv[0] - merged[-1][1] < config.merge_gap_ns:
            merged[-1][1] = iv[1]
        else:
            merged.append(iv)
    return [(a, b) for a, b in merged if b - a >= config.min_duration_ns]


def value_at(track: Track | None, t_ns: int, interpolate: bool = True) -> np.ndarray | None:
    """A track's value at ``t_ns``: linear between the neighbouring samples (or the nearest
    sample), held constant outside the track; None without samples."""
    if track is None or len(track) == 0:
        return None
    times = track.times_ns
    i = int(np.searchsorted(times, t_ns))
    if i <= 0 or i >= len(times):
        return track.values[min(max(i, 0), len(times) - 1)].copy()
    t0, t1 = int(times[i - 1]), int(times[i])
    if not interpolate:
        return track.values[i - 1 if t_ns - t0 < t1 - t_ns else i].copy()
    w = (t_ns - t0) / (t1 - t0) if t1 > t0 else 0.0
    return (1 - w) * track.values[i - 1] + w * track.values[i]


def ray_on_table(origin: np.ndarray, direction: np.ndarray) -> np.ndarray | None:
    """Where a ray from ``origin`` along ``direction`` (garment frame) meets the plane z = 0;
    None if it points up, sideways or is undefined."""
    if direction is None or not np.all(np.isfinite(direction)) or direction[2] > -1e-3:
        return None
    s = -origin[2] / direction[2]
    if s < 0:
        return None
    return origin + s * direction


def hand_point(episode: Episode, hand: str, t_ns: int) -> np.ndarray | None:
    """The garment point the hand works on at ``t_ns`` (module docstring): the aim ray on the
    table in a point-and-click scene, else the hand's position; None without a pose."""
    position = value_at(episode.positions.get(hand), t_ns)
    if position is None:
        return None
    if episode.scene.interaction == "low":
        aim = value_at(episode.aims.get(hand), t_ns, interpolate=False)
        hit = ray_on_table(position, aim) if aim is not None else None
        if hit is not None:
            return hit
    return position


def _located(episode: Episode, hand: str, t_ns: int, point: np.ndarray | None, kind: str) -> np.ndarray | None:
    if point is not None:
        return point
    found = hand_point(episode, hand, t_ns)
    if found is None and episode.scene.features.grasp_point:
        raise LearnerError(
            f"{episode.source}: {hand} {kind} at {t_ns} ns has no data.point and there is no "
            f"teleop/{episode.rig or '<rig>'}/{hand}/pose to locate it"
        )
    return found


def _guess_hand(episode: Episode, kind: str, t_ns: int, open_: dict) -> str:
    """The hand of an event that names none: for a release the open grasp (the one letting go
    most, by grip, if both are open), for a grasp the free hand (the one gripping hardest, if
    both are free); right if nothing tells."""
    if kind == "release":
        candidates = [h for h in HANDS if h in open_] or list(HANDS)
    else:
        candidates = [h for h in HANDS if h not in open_] or list(HANDS)
    if len(candidates) == 1:
        return candidates[0]
    grips = {h: _grip_near(episode.grips[h], t_ns, kind) for h in candidates if h in episode.grips}
    if not grips:
        return "right"
    if kind == "release":
        return min(grips, key=lambda h: (grips[h], h))
    return max(grips, key=lambda h: (grips[h], h))


#: The window around a hand-less event in which its hand's grip is judged, ns.
_EVENT_WINDOW_NS = (50_000_000, 150_000_000)


def _grip_near(track: Track, t_ns: int, kind: str) -> float:
    """A hand's grip around an event: the highest from 50 ms before to 150 ms after a grasp,
    the lowest in the 150 ms after a release (the event and the input samples need not align)."""
    before, after = _EVENT_WINDOW_NS
    lo, hi = (t_ns - before, t_ns + after) if kind == "grasp" else (t_ns, t_ns + after)
    inside = track.values[(track.times_ns >= lo) & (track.times_ns <= hi)]
    if len(inside) == 0:
        return float(value_at(track, t_ns))
    return float(inside.max() if kind == "grasp" else inside.min())


def _event_intervals(episode: Episode) -> tuple[list[_Interval], int]:
    """Grasp .. release intervals from events; a grasp without release ends at the hand's
    next grasp or the episode's last sample. Returns them and the releases without a grasp."""
    open_: dict[str, tuple[int, np.ndarray | None]] = {}
    out: list[_Interval] = []
    unmatched = 0

    def close(hand: str, t_ns: int, point: np.ndarray | None) -> None:
        t0, p0 = open_.pop(hand)
        end = _located(episode, hand, t_ns, point, "release")
        out.append(_Interval(hand, t0, t_ns, p0, end, ((t0, t_ns),)))

    for ev in episode.events:
        if ev.kind not in ("grasp", "release"):
            continue
        hand = ev.hand or _guess_hand(episode, ev.kind, ev.time_ns, open_)
        if ev.kind == "grasp":
            if hand in open_:
                close(hand, ev.time_ns, None)
            open_[hand] = (ev.time_ns, _located(episode, hand, ev.time_ns, ev.point, "grasp"))
        elif hand in open_:
            close(hand, ev.time_ns, ev.point)
        else:
            unmatched += 1
    last = max([int(t.times_ns[-1]) for t in [*episode.positions.values(), *episode.grips.values()] if len(t)]
               + [ev.time_ns for ev in episode.events], default=0)
    for hand in list(open_):
        close(hand, max(last, open_[hand][0]), None)
    return out, unmatched


def _grip_intervals(episode: Episode, config: SegmentConfig) -> list[_Interval]:
    out = []
    for hand in HANDS:
        if hand not in episode.grips:
            continue
        for t0, t1 in grip_intervals(episode.grips[hand], config):
            start = _located(episode, hand, t0, None, "grasp")
            end = _located(episode, hand, t1, None, "release")
            out.append(_Interval(hand, t0, t1, start, end, ((t0, t1),)))
    return out


def _xy_distance(a: np.ndarray | None, b: np.ndarray | None) -> float:
    if a is None or b is None:
        return float("inf")
    return float(np.linalg.norm(np.asarray(a)[:2] - np.asarray(b)[:2]))


def is_slip(first: _Interval, second: _Interval, config: SegmentConfig) -> bool:
    """Whether ``second`` re-grasps what slipped out of ``first`` (same hand; module docstring)."""
    if first.hand != second.hand or second.start_ns - first.end_ns > config.slip_gap_ns:
        return False
    return min(_xy_distance(first.end, second.start), _xy_distance(first.start, second.start)) <= config.slip_distance_m


def merge_slips(intervals: list[_Interval], config: SegmentConfig) -> tuple[list[_Interval], int]:
    """Each hand's slipped grasps joined to their re-grasps; the intervals and the slips merged."""
    out: list[_Interval] = []
    last: dict[str, int] = {}  # hand -> index in out of its latest interval
    slips = 0
    for iv in sorted(intervals, key=lambda iv: iv.start_ns):
        j = last.get(iv.hand)
        if j is not None and is_slip(out[j], iv, config):
            prev = out[j]
            out[j] = _Interval(iv.hand, prev.start_ns, max(prev.end_ns, iv.end_ns), prev.start, iv.end, prev.held + iv.held)
            slips += 1
        else:
            last[iv.hand] = len(out)
            out.append(iv)
    return sorted(out, key=lambda iv: iv.start_ns), slips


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
    if not scene.garment.keypoints:
        raise LearnerError(f"{episode.source}: SceneInfo garment.keypoints is empty: no keypoint to label the grasp at {iv.start_ns} ns by")
    keypoint = nearest_keypoint(iv.start, scene.garment.keypoints)
    if not scene.features.grasp_point:
        return Part(keypoint=keypoint, hand=iv.hand)
    path = None
    track = episode.positions.get(iv.hand)
    if scene.features.trajectory == "full" and track is not None:
        inside = np.zeros(len(track), dtype=bool)
        for t0, t1 in iv.held:
            inside |= (track.times_ns >= t0) & (track.times_ns <= t1)
        if inside.sum() >= 2:
            path = fingertip_path(track.values[inside], value_at(track, iv.start_ns), iv.start)
    return Part(keypoint=keypoint, hand=iv.hand, start=iv.start, end=iv.end, path=path)


def fingertip_path(hand_path: np.ndarray, hand_at_grasp: np.ndarray | None, grasped: np.ndarray) -> np.ndarray:
    """The path of the pinched point (the fingertips) from the tracked hand's ``hand_path``
    (N, 3): the hand's offset from the grasped point at the grasp (``hand_at_grasp -
    grasped``; the controller is held a few cm above the pinch) removed from every sample.
    Zero offset when the grasp was located from the hand itself."""
    path = np.asarray(hand_path, dtype=float).copy()
    if hand_at_grasp is None:
        return path
    return path - (np.asarray(hand_at_grasp, dtype=float) - np.asarray(grasped, dtype=float))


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


def segment_episode(episode: Episode, config: SegmentConfig = SegmentConfig()) -> Segmentation:
    """The atomic actions of ``episode`` in time order, and what it took (module docstring).

    Raises
    ------
    LearnerError
        A grasp or release to locate (no ``data.point``) without the hand's pose, in a scene
        with grasp points.
    """
    if any(ev.kind == "action" for ev in episode.events) and not any(ev.kind == "grasp" for ev in episode.events):
        return Segmentation(_area_actions(episode))
    unmatched = 0
    if any(ev.kind in ("grasp", "release") for ev in episode.events):
        intervals, unmatched = _event_intervals(episode)
    else:
        intervals = _grip_intervals(episode, config)
    intervals, slips = merge_slips(intervals, config)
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
    return Segmentation(actions, slips, unmatched)


def segment(episode: Episode, config: SegmentConfig = SegmentConfig()) -> list[Action]:
    """The atomic actions of ``episode``, in time order (:func:`segment_episode`'s)."""
    return segment_episode(episode, config).actions
