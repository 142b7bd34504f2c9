"""``teleop replay --live``: the simulated Baxter follows a live rig (a headset through ``teleop
xr``, or ``teleop stream`` / ``teleop synth --publish``) with online jerk-limited motion.

Every control cycle (the simulation step, paced to the wall clock):

1. The newest sample of each hand (``teleop/<rig>/<hand>/pose`` and ``/input``, decoded by the
   one decoder, ``recorder.messages``) is taken, extrapolated to now along its velocity (at most
   ``extrapolate_s``) and mapped onto the robot's table (:mod:`replay.hands`: the rig's
   SceneInfo calibration, or a default operator frame), clamped to the arm's workspace.
2. **The clutch** (``--clutch``): ``grip`` (held = engaged) or ``button`` (A / X toggles)
   engage an arm *relatively*: at engagement the offset between the fingertip and the hand is
   captured, and the arm follows the hand's motion from there (GELLO, Open-TeleVision); ``off``
   maps absolutely through the rig's calibration (a calibrated rig, a recording being
   streamed), engaged while the hand's stream is live.
3. **The gripper** follows the trigger (or the grip, ``--gripper``), debounced 0.6 / 0.4.
4. **The follower** (:class:`robot.follow.Follower`, the one that replays recordings): IK
   warm from the last answer, then ruckig online toward the new target, within Baxter's limits.
5. **A safe stop**: a hand whose stream has had no sample for more than ``stall_s`` (100 ms)
   disengages and its arm decelerates to rest within its limits (ruckig's velocity interface,
   :meth:`robot.motion.OnlineStreamer.brake`); it re-engages as the clutch says once samples
   flow again (``off``: at once, jerk-limited from where it stopped).

Latency is measured per sample used: from its zenoh publication time stamp (the publisher's
clock; the same host in ``bench/live.py``) and from its arrival to the wall-clock instant the
joint command built from it is issued to the driver. Rerun shows the hands and the robot live
(``--rrd`` and/or a web viewer).
"""

from __future__ import annotations

import threading
import time
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from teleop_aog.recorder.session import ZenohOptions
from teleop_aog.replay.defaults import CLUTCHES, GRIPPERS, LIVE_NODES
from teleop_aog.replay.errors import ReplayError
from teleop_aog.replay.hands import HandMapping, WorkspaceBounds, rig_mapping
from teleop_aog.robot.driver import ARMS, Driver
from teleop_aog.robot.follow import Aim, FollowConfig, Follower
from teleop_aog.utils.hysteresis import Hysteresis

#: An engaged arm tracks its hand once its fingertip first came this close to the target, m.
CAUGHT_UP_M = 0.02


@dataclass(frozen=True)
class LiveOptions:
    """What ``teleop replay --live`` does (module docstring).

    ``rig`` the rig to follow (None: the first one heard); ``clutch`` one of
    :data:`CLUTCHES`; ``gripper`` one of :data:`GRIPPERS` (None: the trigger with the grip
    clutch, else the grip); ``stall_s`` the stream silence that stops an arm, s;
    ``extrapolate_s`` how far a sample is carried forward along its velocity, s; ``duration_s``
    stop after this much simulated time (None: until stopped); ``bounds`` the fingertips'
    region; ``follow`` the follower's settings; ``rrd`` / ``serve`` where rerun goes (a file, a
    loopback web viewer); ``log_hz`` how often the state is logged, Hz of sim time; ``zenoh``
    the session's endpoints (the subscriber side: it listens on the loopback default); ``dt``
    the control period; ``nodes`` the cloth's target node count (:data:`LIVE_NODES`).
    """

    rig: str | None = None
    clutch: str = "grip"
    gripper: str | None = None
    stall_s: float = 0.1
    extrapolate_s: float = 0.05
    duration_s: float | None = None
    bounds: WorkspaceBounds = field(default_factory=WorkspaceBounds)
    follow: FollowConfig = field(default_factory=FollowConfig)
    rrd: Path | None = None
    serve: bool = False
    log_hz: float = 15.0
    zenoh: ZenohOptions = field(default_factory=ZenohOptions)
    #: The simulator's step = control period of a live run, s: 1/120 (the cloth is stable
    #: there, docs/robot.md) leaves room in each cycle for IK, ruckig and the samples' arrival.
    dt: float = 1.0 / 120.0
    nodes: int = LIVE_NODES

    @property
    def gripper_signal(self) -> str:
        return self.gripper or ("trigger" if self.clutch == "grip" else "grip")


def check_options(options: LiveOptions) -> None:
    """Refuse options that cannot work, naming the flag (pure)."""
    if options.clutch not in CLUTCHES:
        raise ReplayError(f"--clutch {options.clutch!r}: expected one of {', '.join(CLUTCHES)}")
    if options.gripper is not None and options.gripper not in GRIPPERS:
        raise ReplayError(f"--gripper {options.gripper!r}: expected one of {', '.join(GRIPPERS)}")
    if options.clutch == "grip" and options.gripper_signal == "grip":
        raise ReplayError("--clutch grip --gripper grip: the grip cannot both engage the arm and close the gripper")
    if not options.stall_s > 0:
        raise ReplayError(f"--stall {options.stall_s}: must be > 0 seconds")
    if options.duration_s is not None and not options.duration_s > 0:
        raise ReplayError(f"--duration {options.duration_s}: must be > 0 seconds")
    if not 20 <= options.nodes <= 2000:
        raise ReplayError(f"--nodes {options.nodes}: expected 20..2000 cloth nodes")


# -- what arrives ------------------------------------------------------------------------------


@dataclass(frozen=True)
class PoseSample:
    """One hand pose as it arrived: ``position`` (3,) in ``vr_world``, m; ``received_ns`` the
    wall clock at arrival, ``published_ns`` zenoh's publication stamp (None without one),
    ``number`` its order among this hand's samples, ``stamp_ns`` the payload's own time stamp
    (the rig's clock: what the hand's velocity is measured by)."""

    position: np.ndarray
    received_ns: int
    published_ns: int | None
    number: int
    stamp_ns: int | None = None


@dataclass(frozen=True)
class InputSample:
    """One controller input: ``trigger``, ``grip`` in [0, 1], ``primary`` (A on the right
    controller, X on the left), ``received_ns``."""

    trigger: float
    grip: float
    primary: bool
    received_ns: int


class Inbox:
    """The newest samples of one rig, filled from zenoh's threads, read by the control loop.

    ``rig`` None adopts the first rig a hand pose arrives from; samples of other rigs are
    counted in ``ignored``, payloads the decoder refuses in ``invalid``.
    """

    def __init__(self, rig: str | None) -> None:
        self.rig = rig
        self._lock = threading.Lock()
        self.poses: dict[str, deque[PoseSample]] = {h: deque(maxlen=2) for h in ARMS}
        self.inputs: dict[str, InputSample] = {}
        self.scene = None
        self.counts: dict[str, int] = {}
        self.ignored = 0
        self.invalid = 0

    def _accept(self, key_expr: str) -> tuple[str | None, str | None]:
        """The (kind, hand) of a sample of the followed rig, else (None, None)."""
        from teleop_aog.recorder.messages import parse_key

        key = parse_key(key_expr)
        if key is None:
            return None, None
        if self.rig is None and key.kind == "pose" and key.hand is not None:
            self.rig = key.rig
        if key.rig != self.rig:
            self.ignored += 1
            return None, None
        return key.kind, key.hand

    def on_sample(self, sample) -> None:
        """zenoh subscriber callback (never raises: zenoh would only print it)."""
        from teleop_aog.recorder.messages import FAST_DECODE, InvalidMessage, decode

        received = time.time_ns()
        try:
            key = str(sample.key_expr)
            payload = sample.payload.to_bytes()
            with self._lock:
                kind, hand = self._accept(key)
                if kind is None:
                    return
                self.counts[key] = self.counts.get(key, 0) + 1
                if kind == "pose" and hand is not None:
                    try:
                        m = FAST_DECODE["foxglove.PoseInFrame"](payload)
                    except Exception:
                        m = decode("foxglove.PoseInFrame", payload, explain=False)
                    p = m.pose.position
                    stamp = sample.timestamp
                    published = None if stamp is None else int(stamp.get_time_as_ntp64().as_nanos())
                    queue = self.poses[hand]
                    number = queue[-1].number + 1 if queue else 0
                    queue.append(PoseSample(np.array([p.x, p.y, p.z]), received, published, number, m.timestamp.ns))
                elif kind == "input" and hand is not None:
                    m = decode("teleop.ControllerInput", payload, explain=False)
                    primary = m.buttons.a if hand == "right" else m.buttons.x
                    self.inputs[hand] = InputSample(float(m.trigger), float(m.grip), bool(primary), received)
                elif kind == "scene":
                    self.scene = decode("teleop.SceneInfo", payload, explain=False)
        except InvalidMessage:
            self.invalid += 1
        except Exception:  # a raising callback is swallowed by zenoh: count it instead
            self.invalid += 1

    def snapshot(self) -> tuple[dict[str, list[PoseSample]], dict[str, InputSample], object]:
        with self._lock:
            return {h: list(q) for h, q in self.poses.items()}, dict(self.inputs), self.scene


def extrapolated(samples: list[PoseSample], now_ns: int, limit_s: float) -> tuple[np.ndarray, np.ndarray]:
    """The hand's position (3,) carried from its newest sample to ``now_ns`` along the velocity
    (3,) of its last two samples (timed by their own stamps, else by arrival: delivery
    batches samples), at most ``limit_s`` past its arrival; both vr_world."""
    last = samples[-1]
    if len(samples) < 2:
        return last.position, np.zeros(3)
    prev = samples[-2]
    if last.stamp_ns is not None and prev.stamp_ns is not None:
        span = (last.stamp_ns - prev.stamp_ns) / 1e9
    else:
        span = (last.received_ns - prev.received_ns) / 1e9
    velocity = (last.position - prev.position) / span if span > 1e-4 else np.zeros(3)
    ahead = min(max((now_ns - last.received_ns) / 1e9, 0.0), limit_s)
    return last.position + velocity * ahead, velocity


# -- what the robot does -----------------------------------------------------------------------


@dataclass
class HandState:
    """One hand's clutch and gripper: ``engaged``, the captured ``offset`` (3,) world m, the
    debounced signals, whether its stream is live, the newest sample number used, and whether
    the arm has caught up with the hand since it engaged."""

    clutch: Hysteresis = field(default_factory=Hysteresis)
    gripper: Hysteresis = field(default_factory=Hysteresis)
    engaged: bool = False
    toggled: bool = False
    primary_was: bool = False
    offset: np.ndarray = field(default_factory=lambda: np.zeros(3))
    live: bool = False
    closed: bool = False
    used: int = -1
    caught_up: bool = False


@dataclass
class Stall:
    """A stream stall of one hand: when it was noticed (sim time, s), the hand's last sample's
    arrival before it (s, on the same clock), the arm's speed then (largest joint velocity /
    limit), and how long the arm took to come to rest (s, None if the run ended first)."""

    hand: str
    noticed_s: float
    speed_fraction: float
    to_rest_s: float | None = None

    def to_json(self) -> dict:
        return {"hand": self.hand, "noticed_s": round(self.noticed_s, 4), "speed_fraction": round(self.speed_fraction, 4),
                "to_rest_s": None if self.to_rest_s is None else round(self.to_rest_s, 4)}


@dataclass
class LiveReport:
    """What a live run did: the rig followed, samples received per key, control cycles and
    times (sim and wall, s; the real-time factor), overruns (cycles that ended after their
    deadline), latencies (ms: ``publish_to_command`` and ``receive_to_command`` p50 / p99 /
    max, over every sample a command was built from; ``compute`` the controller's own part, from a
    cycle's start to its commands, IK and ruckig for both arms), ``tracking_mm`` (p50 / p99 / max of the
    fingertip's distance from the hand's mapped target, every cycle an arm was engaged after
    it first came within ``CAUGHT_UP_M`` of it: the approach from where the arm was at
    engagement is not tracking),
    engagements and grasps per arm, the stalls, the joint limits used (fraction), and ignored /
    invalid samples."""

    rig: str | None = None
    clutch: str = ""
    gripper: str = ""
    received: dict[str, int] = field(default_factory=dict)
    cycles: int = 0
    sim_seconds: float = 0.0
    wall_seconds: float = 0.0
    overruns: int = 0
    latency_ms: dict[str, dict[str, float]] = field(default_factory=dict)
    tracking_mm: dict[str, float] = field(default_factory=dict)
    engagements: dict[str, int] = field(default_factory=dict)
    grasps: dict[str, int] = field(default_factory=dict)
    stalls: list[Stall] = field(default_factory=list)
    limit_use: dict[str, float] = field(default_factory=dict)
    unreachable: int = 0
    ignored: int = 0
    invalid: int = 0
    stopped_by: str = ""
    rrd: str | None = None
    viewer: str | None = None
    #: What ``--robot-mcap`` wrote (:meth:`replay.robot_data.RobotDataSummary.to_json`), or None.
    robot_mcap: dict | None = None

    @property
    def real_time_factor(self) -> float | None:
        return self.sim_seconds / self.wall_seconds if self.wall_seconds > 0 else None

    def to_json(self) -> dict:
        out = {k: v for k, v in self.__dict__.items() if k != "stalls"}
        out["stalls"] = [s.to_json() for s in self.stalls]
        rtf = self.real_time_factor
        out["real_time_factor"] = None if rtf is None else round(rtf, 3)
        out["sim_seconds"], out["wall_seconds"] = round(self.sim_seconds, 3), round(self.wall_seconds, 3)
        return out

    def summary(self) -> str:
        rtf = self.real_time_factor
        lines = [f"followed rig {self.rig or '(none heard)'} ({self.clutch} clutch, gripper on the {self.gripper}): "
                 f"{self.cycles} control cycles, {self.sim_seconds:.1f} s simulated in {self.wall_seconds:.1f} s "
                 f"(real-time factor {rtf:.2f}, {self.overruns} late cycles); stopped by {self.stopped_by}"
                 if rtf is not None else f"followed rig {self.rig or '(none heard)'}: no control cycle ran"]
        lines.append("samples: " + (", ".join(f"{k} {n}" for k, n in sorted(self.received.items())) or "none"))
        for name, figures in self.latency_ms.items():
            lines.append(f"latency {name.replace('_', ' ')}: " + ", ".join(f"{k} {v:.1f} ms" for k, v in figures.items()))
        if self.tracking_mm:
            lines.append("fingertip to target while engaged: " + ", ".join(
                f"{k} {v:.1f} mm" for k, v in self.tracking_mm.items() if k != "n"))
        lines.append("engaged: " + ", ".join(f"{a} {n}x" for a, n in self.engagements.items())
                     + "; grasps: " + ", ".join(f"{a} {n}" for a, n in self.grasps.items()))
        if self.stalls:
            lines.append(f"stream stalls ({len(self.stalls)}): " + ", ".join(
                f"{s.hand} at {s.noticed_s:.2f} s, at rest after {s.to_rest_s:.2f} s" if s.to_rest_s is not None
                else f"{s.hand} at {s.noticed_s:.2f} s" for s in self.stalls))
        lines.append("joint limits used: " + ", ".join(f"{k} {v:.0%}" for k, v in self.limit_use.items()))
        if self.ignored or self.invalid:
            lines.append(f"samples of other rigs ignored: {self.ignored}; invalid: {self.invalid}")
        return "\n".join(lines)


def _percentiles(values_ms: list[float]) -> dict[str, float]:
    if not values_ms:
        return {}
    v = np.asarray(values_ms)
    return {"p50": round(float(np.percentile(v, 50)), 3), "p99": round(float(np.percentile(v, 99)), 3),
            "max": round(float(v.max()), 3), "n": int(len(v))}


class LiveFollower:
    """The control loop of a live run on a connected ``driver`` (module docstring): call
    :meth:`cycle` once per control period with the newest samples; :meth:`report` at the end.

    Separate from the zenoh plumbing (:func:`run_live`), so tests and the bench can drive it.
    ``record`` keeps every cycle (``follower.trace``) and the targets; a long live run keeps
    only the running figures.
    """

    def __init__(self, driver: Driver, options: LiveOptions, inbox: Inbox, record: bool = False) -> None:
        check_options(options)
        self.driver, self.options, self.inbox = driver, options, inbox
        self.follower = Follower(driver, options.follow, record=record)
        self.hands = {h: HandState() for h in ARMS}
        self.stalls: list[Stall] = []
        self.latency_publish: list[float] = []
        self.latency_receive: list[float] = []
        self.compute: list[float] = []
        self.tracking_m: list[float] = []
        self.engagements = {h: 0 for h in ARMS}
        self.grasps = {h: 0 for h in ARMS}
        self.targets: dict[str, list[tuple[float, np.ndarray]]] = {h: [] for h in ARMS}
        self.record_targets = record
        self._open_stall: dict[str, Stall] = {}
        self._scene = None
        self._mapping: HandMapping | None = None

    def mapping(self, scene) -> HandMapping | None:
        """The hands' mapping for the newest SceneInfo (its calibration), the default operator
        frame without one for a relative clutch, None while an absolute one waits for it."""
        if scene is not self._scene or self._mapping is None:
            self._scene = scene
            if scene is not None:
                try:
                    garment_from_vr = scene.garment_from_vr()
                except Exception:
                    garment_from_vr = None
            else:
                garment_from_vr = None
            if garment_from_vr is None and self.options.clutch == "off":
                self._mapping = None
            else:
                self._mapping = rig_mapping(self.driver.workspace, garment_from_vr, self.options.bounds)
        return self._mapping

    def _clutch_on(self, st: HandState, inp: InputSample | None) -> bool:
        clutch = self.options.clutch
        if clutch == "off":
            return True
        if inp is None:
            return False
        if clutch == "grip":
            return st.clutch.update(inp.grip)
        if inp.primary and not st.primary_was:
            st.toggled = not st.toggled
        st.primary_was = inp.primary
        return st.toggled

    def cycle(self) -> int:
        """One control cycle (module docstring); returns the wall clock (ns) its commands were issued."""
        now = time.time_ns()
        poses, inputs, scene = self.inbox.snapshot()
        mapping = self.mapping(scene)
        t_sim = self.follower.cycles * self.driver.control_period
        aims: dict[str, Aim | None] = {}
        used: dict[str, PoseSample] = {}
        targets: dict[str, np.ndarray] = {}
        for hand, st in self.hands.items():
            samples = poses[hand]
            live = bool(samples) and (now - samples[-1].received_ns) <= self.options.stall_s * 1e9
            if not live:
                if st.live:
                    speed = float(np.max(np.abs(self.follower.streamers[hand].velocity)
                                         / self.driver.motion_limits(hand).velocity))
                    self._open_stall[hand] = Stall(hand, t_sim, speed)
                st.live = st.engaged = False
                aims[hand] = None
                continue
            st.live = True
            if hand in self._open_stall and self.follower.at_rest(hand):
                self._close_stall(hand, t_sim)
            inp = inputs.get(hand)
            self._gripper(hand, st, inp)
            if mapping is None or not self._clutch_on(st, inp):
                st.engaged = False
                aims[hand] = None
                continue
            position, velocity = extrapolated(samples, now, self.options.extrapolate_s)
            world = mapping.world(position)
            world_velocity = mapping.world_velocity(velocity)
            if not st.engaged:
                st.engaged, st.caught_up = True, False
                self.engagements[hand] += 1
                st.offset = np.zeros(3) if self.options.clutch == "off" else self.driver.tip(hand) - world
            ahead = world + st.offset + world_velocity * min(self.options.follow.horizon_s, self.options.extrapolate_s)
            aims[hand] = Aim(mapping.clamp(hand, ahead), world_velocity)
            target = mapping.clamp(hand, world + st.offset)
            if self.record_targets:
                self.targets[hand].append((t_sim, target))
            used[hand] = samples[-1]
            targets[hand] = target
        issued = self.follower.cycle(aims)
        self.compute.append((issued - now) / 1e6)
        for hand, target in targets.items():
            error = float(np.linalg.norm(self.driver.tip(hand) - target))
            st = self.hands[hand]
            st.caught_up = st.caught_up or error <= CAUGHT_UP_M
            if st.caught_up:
                self.tracking_m.append(error)
        for hand, sample in used.items():
            st = self.hands[hand]
            if sample.number != st.used:  # the first command built from this sample
                st.used = sample.number
                self.latency_receive.append((issued - sample.received_ns) / 1e6)
                if sample.published_ns is not None:
                    self.latency_publish.append((issued - sample.published_ns) / 1e6)
        t_after = self.follower.cycles * self.driver.control_period
        for hand in list(self._open_stall):
            if self.follower.at_rest(hand):
                self._close_stall(hand, t_after)
        return issued

    def _close_stall(self, hand: str, t_sim: float) -> None:
        stall = self._open_stall.pop(hand)
        stall.to_rest_s = t_sim - stall.noticed_s
        self.stalls.append(stall)

    def _gripper(self, hand: str, st: HandState, inp: InputSample | None) -> None:
        if inp is None:
            return
        value = inp.trigger if self.options.gripper_signal == "trigger" else inp.grip
        want = st.gripper.update(value)
        if want and not st.closed:
            self.driver.grasp(hand)
            self.grasps[hand] += 1
        elif not want and st.closed:
            self.driver.release(hand)
        st.closed = want

    def report(self, wall_seconds: float, overruns: int, stopped_by: str) -> LiveReport:
        for hand in list(self._open_stall):
            self.stalls.append(self._open_stall.pop(hand))
        return LiveReport(
            rig=self.inbox.rig, clutch=self.options.clutch, gripper=self.options.gripper_signal,
            received=dict(self.inbox.counts), cycles=self.follower.cycles,
            sim_seconds=self.follower.cycles * self.driver.control_period, wall_seconds=wall_seconds,
            overruns=overruns,
            latency_ms={k: v for k, v in (("publish_to_command", _percentiles(self.latency_publish)),
                                          ("receive_to_command", _percentiles(self.latency_receive)),
                                          ("compute", _percentiles(self.compute))) if v},
            tracking_mm=_percentiles([1000.0 * d for d in self.tracking_m]),
            engagements=dict(self.engagements), grasps=dict(self.grasps), stalls=list(self.stalls),
            limit_use={k: round(v, 4) for k, v in self.follower.limit_use.items()},
            unreachable=sum(tr.unreachable for tr in self.follower.trace.values()),
            ignored=self.inbox.ignored, invalid=self.inbox.invalid, stopped_by=stopped_by,
        )


def subscribe(session, inbox: Inbox) -> list:
    """Plain zenoh subscribers for the rig's hands and scene (the newest sample is what counts
    live: no history, no recovery of old samples)."""
    rig = inbox.rig or "*"
    keys = [f"teleop/{rig}/{hand}/{kind}" for hand in ARMS for kind in ("pose", "input")] + [f"teleop/{rig}/scene"]
    return [session.declare_subscriber(key, inbox.on_sample) for key in keys]


def run_live(options: LiveOptions, driver: Driver, stop: threading.Event, *, session=None, log=None,
             on_cycle=None, record: bool = False) -> LiveReport:
    """Follow the rig until ``stop`` is set or ``options.duration_s`` of simulated time passed,
    paced to the wall clock (one control period per cycle; a late cycle starts the next at
    once and is counted).

    ``session``: an open zenoh session (default: one per ``options.zenoh``, the subscriber side,
    closed at the end). ``log``: a :class:`viewer.rerun_log.ReplayLog` to stream to (the caller
    owns it). ``on_cycle(live_follower)`` is called after every cycle (tests, the bench);
    ``record`` keeps every cycle (:class:`LiveFollower`).
    """
    from teleop_aog.recorder.session import open_session

    check_options(options)
    inbox = Inbox(options.rig)
    live = LiveFollower(driver, options, inbox, record=record)
    own = session is None
    if own:
        session = open_session(options.zenoh, listen_default=True)
    subscribers = []
    logger = None if log is None else LiveLog(log, driver, live, options.log_hz)
    overruns, stopped_by = 0, "a stop signal"
    dt = driver.control_period
    try:
        subscribers = subscribe(session, inbox)
        start = time.perf_counter()
        k = 0
        while not stop.is_set():
            if options.duration_s is not None and k * dt >= options.duration_s:
                stopped_by = f"--duration {options.duration_s:g} s"
                break
            live.cycle()
            k += 1
            if logger is not None:
                logger.maybe_flush()
            if on_cycle is not None:
                on_cycle(live)
            left = start + k * dt - time.perf_counter()
            if left > 0:
                stop.wait(left)
            else:
                overruns += 1
        wall = time.perf_counter() - start
        live.follower.brake()
    finally:
        for sub in subscribers:
            sub.undeclare()
        if own:
            session.close()
    report = live.report(wall, overruns, stopped_by)
    if logger is not None:
        logger.flush()
    return report


class LiveLog:
    """Streams a live run to rerun (:class:`viewer.rerun_log.ReplayLog`) through the world's one
    logger (:class:`viewer.replay_log.WorldLog`): the robot's joints, the cloth and the
    fingertip paths, sampled at ``hz`` of sim time (the driver's observer), and the hands'
    targets, sent in batches twice a second of wall time."""

    def __init__(self, log, driver: Driver, live: LiveFollower, hz: float) -> None:
        from teleop_aog.viewer.replay_log import WorldLog

        self.log, self.driver, self.live = log, driver, live
        self.states = []
        self._last_flush = time.perf_counter()
        self._sent_targets = {h: 0 for h in ARMS}
        start = driver.state(links=False)
        # the driver's clock at the follower's cycle 0: one step per cycle from here on
        self._offset = start.time_s - live.follower.cycles * driver.control_period
        self.world = WorldLog(log, driver, start.tips.values())
        log.send_layout()
        driver.add_observer(self.states.append, 1.0 / hz)

    def maybe_flush(self) -> None:
        if time.perf_counter() - self._last_flush >= 0.5:
            self.flush()

    def flush(self) -> None:
        self._last_flush = time.perf_counter()
        states, self.states[:] = list(self.states), []
        self.world.log_states(states)
        for hand, rows in self.live.targets.items():
            new = rows[self._sent_targets[hand]:]
            self._sent_targets[hand] = len(rows)
            if new:
                self.world.log_hand_targets(hand, np.array([t for t, _ in new]) + self._offset, np.array([p for _, p in new]))
