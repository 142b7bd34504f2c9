"""The page's frames as the rig's zenoh streams (docs/design.md "Wire and record format").

:class:`Bridge` publishes exactly what the synthetic rig (``fixtures/messages.py``) does, on
``teleop/<rig>/...``: ``head/pose``, ``left|right/pose`` (``foxglove.PoseInFrame``, frame
``vr_world`` = the page's ``local-floor`` space), ``left|right/input``
(``teleop.ControllerInput``), ``events`` (``teleop.Event``), ``scene`` (``teleop.SceneInfo``)
and ``tf`` (``foxglove.FrameTransform`` ``vr_world`` -> ``table``); SceneInfo and tf at each
episode start, then once a second (during an episode SceneInfo carries ``episode_start``: the
episode's start and each stream's first ``seq`` in it). Each stream has its own ``seq``, counting the samples
published on it from 0 over the whole run (page reconnects included), so a gap in a recording
is a loss on the way from here to the recorder.

Stamps: the frame's XR time on the host clock (:mod:`.clock`). A frame whose stamp is not
later than the last published one (it arrived late, or the clock estimate stepped back past
it) is not published: it is counted as ``late`` and shown, never slipped in out of order.
Frames before the first clock sample are counted as ``unsynced``.

Within one frame the order is the synthetic rig's: ``episode_start``, scene, tf, head, left,
right poses, left, right inputs, grasps and releases, ``episode_end``.

Controls (the recorder's keys' meanings, ``teleop record``): A (right primary button) starts
or ends an episode; B (right secondary) ends the episode in progress as incomplete (``data:
{"complete": false, "reason": "re-recorded"}``) and starts it again under the same number;
the right thumbstick's click starts a calibration (three trigger pulls at three table
corners, :mod:`.calibration`). ``grasp`` and ``release`` come from the grip (squeeze, or a
pinch) with hysteresis, as ``learner.segment`` reads it (``utils/hysteresis.py``): closed
above 0.6, open below 0.4; a trigger pull is the trigger closing by the same rule.
An episode starts only once the table is calibrated (SceneInfo needs it), and ends, as
incomplete, when the page goes away or its XR session ends.

Buttons follow the ``xr-standard`` gamepad mapping (WebXR Gamepads Module, section 3.3):
``buttons[0]`` trigger, ``[1]`` squeeze, ``[3]`` thumbstick press, ``[4]`` A or X, ``[5]`` B
or Y; ``axes[2:4]`` the thumbstick, published with +y pushed forward (the gamepad's +y is
pulled back). A tracked hand has no buttons: its grip and trigger are the pinch,
``(PINCH_OPEN_M - d) / (PINCH_OPEN_M - PINCH_CLOSED_M)`` clipped to [0, 1] for a
thumb-to-index distance ``d``, and its pose is the wrist's.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import msgspec
import numpy as np
from scipy.spatial.transform import RigidTransform, Rotation

from teleop_aog.recorder.messages import (
    HANDS,
    Buttons,
    Calibration,
    ControllerInput,
    EpisodeStart,
    Event,
    Features,
    FoxgloveTime,
    FrameTransform,
    GarmentInfo,
    Pose,
    PoseInFrame,
    Quaternion,
    SceneInfo,
    Thumbstick,
    Time,
    Vector3,
    encode,
    stream_key,
)
from teleop_aog.rig import calibration as cal
from teleop_aog.rig.clock import ClockOffset, ClockSample
from teleop_aog.rig.protocol import Frame, Hand, Pose7
from teleop_aog.utils.hysteresis import Hysteresis

PINCH_CLOSED_M, PINCH_OPEN_M = 0.015, 0.05
SCENE_PERIOD_NS = 1_000_000_000
#: Published positions are rounded to 10 um, quaternions to 1e-6 (far below tracking noise).
POSITION_DECIMALS, QUATERNION_DECIMALS = 5, 6
#: xr-standard button indices.
TRIGGER, SQUEEZE, STICK_PRESS, PRIMARY, SECONDARY = 0, 1, 3, 4, 5


def rig_keys(rig: str) -> dict[str, str]:
    """The rig's stream keys by stream name, as ``fixtures.messages.keys`` names them."""
    out = {"head": stream_key(rig, "pose", "head"), "events": stream_key(rig, "events"),
           "scene": stream_key(rig, "scene"), "tf": stream_key(rig, "tf")}
    for h in HANDS:
        out[f"{h}/pose"] = stream_key(rig, "pose", h)
        out[f"{h}/input"] = stream_key(rig, "input", h)
    return out


@dataclass(frozen=True)
class SceneSpec:
    """What SceneInfo says besides the calibration and the episode (the verb builds it from
    ``--scene``, ``--garment``, ``--subject``); ``table_from_garment`` None puts the garment
    at the middle of the calibrated table."""

    scene: str
    physics: str
    interaction: str
    alpha: float
    beta: float
    features: Features
    garment: GarmentInfo
    subject: str
    table_from_garment: RigidTransform | None = None


@dataclass(frozen=True)
class BridgeConfig:
    rig: str
    scene: SceneSpec
    first_episode: int = 0
    calibration_path: Path | None = None  # where a new calibration is kept


@dataclass
class Counts:
    """What the bridge saw, for the status panel, the terminal and the summary."""

    frames: int = 0  # frame messages received
    published: int = 0  # frames published
    late: int = 0
    unsynced: int = 0
    skipped: int = 0  # frames the page did not send (its socket was backed up)
    bad: int = 0  # malformed messages, and frames with a non-finite or zero-length pose
    oversize: int = 0
    connections: int = 0
    episodes: int = 0  # episodes ended (complete or not)
    incomplete: int = 0
    bad_reason: str = ""


@dataclass
class _HandState:
    """Edge detection per controller over one page connection."""

    buttons: tuple[bool, ...] | None = None  # pressed, per xr-standard index, last frame
    grip: Hysteresis = field(default_factory=Hysteresis)  # grasp/release events
    trigger: Hysteresis = field(default_factory=Hysteresis)  # calibration touches


@dataclass
class _Sample:
    """One hand in one frame, decoded: pose, input values, pressed buttons, aim origin."""

    pose: tuple[float, ...] | None
    trigger: float
    grip: float
    pressed: tuple[bool, ...]
    stick: tuple[float, float]
    tip: tuple[float, float, float] | None


class Bridge:
    """Page messages in, ``put(key, payload)`` out (module docstring). Not thread-safe: the
    server calls it from its one event loop.

    Parameters
    ----------
    config : BridgeConfig
    put : callable
        ``put(key, payload)``: publish one sample (``recorder.delivery.Publishers.put``).
    calibration : TableCalibration or None
        A calibration from the file, or None until the operator touches the corners.
    listening : callable
        Whether a subscriber matches the rig's streams (shown as "recording" in the headset).
    """

    def __init__(self, config: BridgeConfig, put: Callable[[str, bytes], None], *,
                 calibration: cal.TableCalibration | None = None, listening: Callable[[], bool] = lambda: True,
                 now_ns: Callable[[], int] = time.time_ns) -> None:
        self.config = config
        self.keys = rig_keys(config.rig)
        self.counts = Counts()
        self.clock = ClockOffset()
        self.calibration = calibration
        self.calibration_note = "from file: check the outline, click the right thumbstick to recalibrate" if calibration else ""
        self.corners: list[tuple[float, float, float]] | None = None if calibration else []
        self.episode: int | None = None  # in progress
        self.next_episode = config.first_episode
        self.notice = ""
        self.geometry_version = 0
        self._put, self._listening, self._now_ns = put, listening, now_ns
        self._seq: dict[str, int] = dict.fromkeys(self.keys.values(), 0)
        self._hands = {h: _HandState() for h in HANDS}
        self._pings: dict[int, int] = {}
        self._next_ping = 0
        self._last_stamp_ns = 0
        self._scene_due_ns = 0
        self._episode_start_ns = 0
        self._episode_first_seq: dict[str, int] = {}  # each stream's seq at the episode's start
        self._attempt = 0
        self._episode_counts = (0, 0, 0)  # published, late, skipped at the episode's start

    # -- the connection ---------------------------------------------------------------------
    def connect(self) -> None:
        """A page connected: a new ``performance.now()`` origin, new button states."""
        self.counts.connections += 1
        self.clock.reset()
        self._pings.clear()
        self._hands = {h: _HandState() for h in HANDS}

    def disconnect(self, why: str) -> None:
        """The page went away: an episode in progress ends, incomplete."""
        if self.episode is not None:
            self._end_episode(max(self._last_stamp_ns, self._now_ns()), complete=False, reason=why)
        self._hands = {h: _HandState() for h in HANDS}

    def ping(self) -> int:
        """The id of a new ping, its send time noted (send it right away)."""
        ping_id, self._next_ping = self._next_ping, self._next_ping + 1
        self._pings[ping_id] = self._now_ns()
        if len(self._pings) > 64:  # unanswered ones
            self._pings.pop(min(self._pings))
        return ping_id

    def on_pong(self, ping_id: int, page_ms: float, arrival_ns: int) -> None:
        sent = self._pings.pop(ping_id, None)
        if sent is not None and math.isfinite(page_ms):
            self.clock.add(ClockSample(sent, page_ms, arrival_ns))

    def on_bad(self, reason: str, *, oversize: bool = False) -> None:
        """A message that was refused (never published): counted, its reason kept."""
        if oversize:
            self.counts.oversize += 1
        else:
            self.counts.bad += 1
        self.counts.bad_reason = reason[:200]

    def on_session(self, state: str, now_ns: int) -> None:
        if state == "ended" and self.episode is not None:
            self._end_episode(max(self._last_stamp_ns, now_ns), complete=False, reason="the XR session ended")
        self._hands = {h: _HandState() for h in HANDS}

    def on_reset(self, transform: Pose7 | None) -> None:
        """``local-floor`` was reset: move the table with it, or ask to check it."""
        if self.calibration is None:
            return
        old_from_new = _transform(transform) if transform is not None else None
        if old_from_new is None:
            self.calibration_note = "tracking origin moved: check the outline, click the right thumbstick to recalibrate"
            return
        self.calibration = self.calibration.after_reset(old_from_new)
        self._calibration_changed()

    # -- frames -----------------------------------------------------------------------------
    def on_frame(self, frame: Frame, arrival_ns: int) -> None:
        """Publish one frame's samples and whatever its buttons did (module docstring)."""
        counts = self.counts
        counts.frames += 1
        counts.skipped += frame.skipped
        if not self.clock.ready:
            counts.unsynced += 1
            return
        stamp = self.clock.to_host_ns(frame.t)
        if stamp <= self._last_stamp_ns:
            counts.late += 1
            return
        head = _pose(frame.head) if frame.head is not None else None
        samples = {h: _sample(getattr(frame, h), h) for h in HANDS}
        if (frame.head is not None and head is None) or any(s is False for s in samples.values()):
            self.on_bad(f"frame {frame.n}: a pose that is not finite or has a zero quaternion")
            return
        self._last_stamp_ns = stamp
        counts.published += 1
        self._frame(stamp, head, samples)

    def _frame(self, stamp: int, head, samples: dict) -> None:
        right = samples["right"]
        edges = {h: self._edges(h, s) for h, s in samples.items() if s is not None}
        ending = False
        if right is not None:
            rising = edges["right"]
            if rising[PRIMARY]:
                if self.episode is None:
                    self._start_episode(stamp)
                else:
                    ending = True
            elif rising[SECONDARY] and self.episode is not None:
                self._restart_episode(stamp)
            elif rising[STICK_PRESS] and self.episode is None:
                self.corners, self.notice = [], "calibrating: touch the table's origin corner, pull the trigger"
            self._calibration_touch(right)
        if self.calibration is not None and stamp >= self._scene_due_ns:
            self._scene_and_tf(stamp)
        time_f = FoxgloveTime.from_ns(stamp)
        if head is not None:
            self._pose("head", time_f, head)
        for h in HANDS:
            if samples[h] is not None and samples[h].pose is not None:
                self._pose(f"{h}/pose", time_f, samples[h].pose)
        time_t = Time.from_ns(stamp)
        for h in HANDS:
            if samples[h] is not None:
                self._input(h, time_t, samples[h])
        for h in HANDS:
            if samples[h] is not None:
                self._grip_events(h, stamp, samples[h].grip)
        if ending:
            self._end_episode(stamp, complete=True)

    def _edges(self, hand: str, s: _Sample) -> tuple[bool, ...]:
        """Buttons pressed in this frame and not in the last (none on a connection's first)."""
        state = self._hands[hand]
        before = state.buttons if state.buttons is not None else s.pressed
        state.buttons = s.pressed
        return tuple(now and not then for now, then in zip(s.pressed, before))

    # -- publishing -------------------------------------------------------------------------
    def _take(self, name: str) -> tuple[str, int]:
        """The key of stream ``name`` and the ``seq`` of its next sample."""
        key = self.keys[name]
        seq = self._seq[key]
        self._seq[key] = seq + 1
        return key, seq

    def _pose(self, name: str, stamp: FoxgloveTime, p: tuple[float, ...]) -> None:
        key, seq = self._take(name)
        pose = Pose(position=Vector3(x=p[0], y=p[1], z=p[2]), orientation=Quaternion(x=p[3], y=p[4], z=p[5], w=p[6]))
        self._put(key, encode(PoseInFrame(timestamp=stamp, frame_id="vr_world", pose=pose, seq=seq)))

    def _input(self, hand: str, stamp: Time, s: _Sample) -> None:
        right = hand == "right"
        primary, secondary = s.pressed[PRIMARY], s.pressed[SECONDARY]
        buttons = Buttons(a=right and primary, b=right and secondary, x=not right and primary, y=not right and secondary,
                          thumbstick=s.pressed[STICK_PRESS], menu=False)
        key, seq = self._take(f"{hand}/input")
        self._put(key, encode(ControllerInput(timestamp=stamp, hand=hand, seq=seq, trigger=s.trigger, grip=s.grip,
                                              buttons=buttons, thumbstick=Thumbstick(x=s.stick[0], y=s.stick[1]))))

    def _event(self, stamp: int, kind: str, episode: int, hand: str | None = None, **data) -> None:
        key, seq = self._take("events")
        self._put(key, encode(Event(timestamp=Time.from_ns(stamp), kind=kind, episode=episode, hand=hand, data=data, seq=seq)))

    def _scene_and_tf(self, stamp: int) -> None:
        self._scene_due_ns = stamp + SCENE_PERIOD_NS
        episode = self.episode if self.episode is not None else self.next_episode
        key, seq = self._take("scene")
        self._put(key, encode(msgspec.structs.replace(self.scene_info(stamp, episode), seq=seq)))
        pose = self.calibration.pose()
        key, seq = self._take("tf")
        self._put(key, encode(FrameTransform(timestamp=FoxgloveTime.from_ns(stamp), parent_frame_id="vr_world",
                                             child_frame_id="table", translation=pose.position, rotation=pose.orientation, seq=seq)))

    def scene_info(self, stamp: int, episode: int) -> SceneInfo:
        """The SceneInfo of ``episode`` with the current calibration."""
        spec = self.config.scene
        garment = msgspec.structs.replace(spec.garment, pose=Pose.from_transform(self.table_from_garment(), 6))
        start = msgspec.UNSET
        if self.episode is not None and episode == self.episode:  # for recorders that join mid-episode
            start = EpisodeStart(timestamp=Time.from_ns(self._episode_start_ns), first_seq=dict(self._episode_first_seq))
        return SceneInfo(timestamp=Time.from_ns(stamp), seq=0, rig=self.config.rig, scene=spec.scene, physics=spec.physics,
                         interaction=spec.interaction, alpha=spec.alpha, beta=spec.beta, features=spec.features,
                         garment=garment, calibration=Calibration(table_in_vr_world=self.calibration.pose()),
                         subject=spec.subject, episode=episode, episode_start=start)

    def table_from_garment(self) -> RigidTransform:
        given = self.config.scene.table_from_garment
        if given is not None or self.calibration is None:
            return given if given is not None else RigidTransform.identity()
        w, d = self.calibration.size
        return RigidTransform.from_translation([w / 2, d / 2, 0.0])

    # -- episodes ---------------------------------------------------------------------------
    def _start_episode(self, stamp: int) -> None:
        if self.calibration is None:
            self.notice = "calibrate first: click the right thumbstick, then touch three table corners"
            return
        self.episode, self.next_episode = self.next_episode, self.next_episode + 1
        self._episode_start_ns, self._attempt = stamp, 0
        self._announce_start(stamp)

    def _announce_start(self, stamp: int) -> None:
        c = self.counts
        self._episode_counts = (c.published - 1, c.late, c.skipped)  # the starting frame is the episode's first
        self._episode_first_seq = dict(self._seq)
        self._event(stamp, "episode_start", self.episode, source="xr", attempt=self._attempt)
        self._scene_and_tf(stamp)
        self.notice = f"episode {self.episode} started"
        for h in HANDS:  # a hand already closed holds from the start
            if self._hands[h].grip.state:
                self._event(stamp, "grasp", self.episode, h, grip=1.0)

    def _end_episode(self, stamp: int, *, complete: bool, reason: str = "") -> None:
        c = self.counts
        published, late, skipped = (now - then for now, then in zip((c.published, c.late, c.skipped), self._episode_counts))
        for h in HANDS:
            if self._hands[h].grip.state:
                self._event(stamp, "release", self.episode, h, grip=0.0)
        data = {"complete": complete, "frames": published, "late": late, "skipped": skipped}
        if reason:
            data["reason"] = reason
        self._event(stamp, "episode_end", self.episode, **data)
        c.episodes += 1
        c.incomplete += not complete
        self.notice = f"episode {self.episode} {'ended' if complete else 'incomplete: ' + reason}"
        self.episode = None

    def _restart_episode(self, stamp: int) -> None:
        episode, attempt = self.episode, self._attempt + 1
        self._end_episode(stamp, complete=False, reason="re-recorded")
        self.episode, self._attempt = episode, attempt
        self._episode_start_ns = stamp
        self._announce_start(stamp)
        self.notice = f"episode {episode}: recording it again"

    def _grip_events(self, hand: str, stamp: int, grip: float) -> None:
        held = self._hands[hand].grip
        was = held.state
        if held.update(grip) != was and self.episode is not None:
            self._event(stamp, "grasp" if held.state else "release", self.episode, hand, grip=grip)

    # -- calibration ------------------------------------------------------------------------
    def _calibration_touch(self, right: _Sample) -> None:
        trigger = self._hands["right"].trigger
        was = trigger.state
        pulled = trigger.update(right.trigger) and not was
        if not pulled or self.corners is None or self.episode is not None or right.tip is None:
            return
        self.corners.append(right.tip)
        if len(self.corners) < 3:
            self.notice = f"corner {len(self.corners)} of 3: now a corner next to the first"
            self._calibration_changed(geometry_only=True)
            return
        corners, self.corners = self.corners, None
        try:
            self.calibration = cal.table_from_corners(corners)
        except cal.CalibrationError as exc:
            self.corners, self.notice = [], f"{exc}; start again at the origin corner"
            self._calibration_changed(geometry_only=True)
            return
        w, d = self.calibration.size
        self.calibration_note = f"table {w * 100:.0f} x {d * 100:.0f} cm"
        if self.config.calibration_path is not None:
            cal.save(self.calibration, self.config.calibration_path)
            self.calibration_note += f", kept in {self.config.calibration_path}"
        self.notice = "calibrated"
        self._calibration_changed()

    def _calibration_changed(self, geometry_only: bool = False) -> None:
        self.geometry_version += 1
        if not geometry_only:
            self._scene_due_ns = 0  # SceneInfo and tf with the new table at the next frame

    # -- what the headset shows -------------------------------------------------------------
    def status(self, now_ns: int) -> dict:
        """The status panel's fields (``status`` message, docs/xr.md)."""
        c = self.counts
        ready = self.clock.ready
        if self.calibration is None:
            calibration = f"touch corner {len(self.corners or []) + 1} of 3" if self.corners is not None else "none"
        else:
            calibration = self.calibration_note or "ok"
        elapsed = (self._last_stamp_ns - self._episode_start_ns) / 1e9 if self.episode is not None else 0.0
        return {
            "rig": self.config.rig,
            "listening": bool(self._listening()),
            "episode": self.episode,
            "next_episode": self.next_episode,
            "elapsed_s": round(max(elapsed, 0.0), 2),
            "offset_ms": round(self.clock.offset_ns / 1e6, 3) if ready else None,
            "uncertainty_ms": round(self.clock.uncertainty_ns(now_ns) / 1e6, 3) if ready else None,
            "calibrated": self.calibration is not None,
            "calibration": calibration,
            "notice": self.notice,
            "counts": {"frames": c.frames, "published": c.published, "late": c.late, "unsynced": c.unsynced,
                       "skipped": c.skipped, "bad": c.bad, "oversize": c.oversize},
            "bad_reason": c.bad_reason,
        }

    def geometry(self) -> list[dict]:
        """What the headset draws in ``vr_world``: the table's outline, the garment's outline
        and keypoints 2 mm above it, the corners touched so far (``geometry`` message)."""
        lines = []
        if self.calibration is not None:
            w, d = self.calibration.size
            table = np.array([[0, 0, 0], [w, 0, 0], [w, d, 0], [0, d, 0]], dtype=float)
            lines.append({"rgb": [0.2, 0.8, 1.0], "closed": True, "points": _rounded(self.calibration.vr_from_table.apply(table))})
            vr_from_garment = self.calibration.vr_from_table * self.table_from_garment()
            g = self.config.scene.garment
            if g.outline is not msgspec.UNSET and g.outline:
                outline = np.array([[x, y, 0.002] for x, y in g.outline])
                lines.append({"rgb": [1.0, 0.85, 0.2], "closed": True, "points": _rounded(vr_from_garment.apply(outline))})
            for x, y in g.keypoints.values():
                cross = np.array([[x - 0.01, y, 0.002], [x + 0.01, y, 0.002], [x, y - 0.01, 0.002], [x, y + 0.01, 0.002]])
                pts = _rounded(vr_from_garment.apply(cross))
                lines.append({"rgb": [1.0, 0.4, 0.3], "closed": False, "points": pts[:2]})
                lines.append({"rgb": [1.0, 0.4, 0.3], "closed": False, "points": pts[2:]})
        for x, y, z in self.corners or []:
            lines.append({"rgb": [0.3, 1.0, 0.4], "closed": False, "points": [[x - 0.02, y, z], [x + 0.02, y, z]]})
            lines.append({"rgb": [0.3, 1.0, 0.4], "closed": False, "points": [[x, y, z - 0.02], [x, y, z + 0.02]]})
        return lines


def _rounded(points: np.ndarray) -> list:
    return np.round(points, 4).tolist()


def _pose(p: Pose7) -> tuple[float, ...] | None:
    """A sent pose rounded for publishing, or None if it is not finite or its quaternion is zero."""
    if not all(math.isfinite(v) for v in p) or p[3] * p[3] + p[4] * p[4] + p[5] * p[5] + p[6] * p[6] < 1e-12:
        return None
    return (*(round(v, POSITION_DECIMALS) + 0.0 for v in p[:3]), *(round(v, QUATERNION_DECIMALS) + 0.0 for v in p[3:]))


def _transform(p: Pose7) -> RigidTransform | None:
    if _pose(p) is None:
        return None
    return RigidTransform.from_components(p[:3], Rotation.from_quat(p[3:]))


def _button(values: list[float], i: int) -> float:
    return values[i] if i < len(values) else 0.0


def _sample(hand: Hand | None, side: str) -> _Sample | None | bool:
    """One hand's frame, decoded; None when absent, False when a pose in it is unusable."""
    if hand is None:
        return None
    aim = _pose(hand.aim) if hand.aim is not None else None
    if hand.aim is not None and aim is None:
        return False
    tip = tuple(aim[:3]) if aim is not None else None
    if hand.kind == "hand":
        pose = _pose(hand.wrist) if hand.wrist is not None else None
        if hand.wrist is not None and pose is None:
            return False
        d = hand.pinch if hand.pinch is not None else PINCH_OPEN_M
        grip = round(min(1.0, max(0.0, (PINCH_OPEN_M - d) / (PINCH_OPEN_M - PINCH_CLOSED_M))), 4)
        return _Sample(pose, grip, grip, (False,) * 6, (0.0, 0.0), tip)
    pose = _pose(hand.grip) if hand.grip is not None else None
    if hand.grip is not None and pose is None:
        return False
    b = hand.buttons
    pressed = tuple(_button(b, i) >= 0.5 for i in range(6))
    stick = (round(_button(hand.axes, 2), 4) + 0.0, round(-_button(hand.axes, 3), 4) + 0.0)
    return _Sample(pose, round(_button(b, TRIGGER), 4), round(_button(b, SQUEEZE), 4), pressed, stick, tip)
