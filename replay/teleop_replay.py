"""``teleop replay FILE.mcap``: drive the simulated Baxter from a recorded teleop session, at the
person's pace wherever Baxter's limits allow.

The mapping (docs/cli.md "Robot and replay", :mod:`replay.hands`):

- **Hands -> arms.** Each hand's position is taken through the recorded calibration
  (``vr_world -> table -> garment``, :func:`learner.episode.load_episode`) into the garment
  frame, then onto the robot's garment (:attr:`robot.workspace.Workspace.world_from_garment`): the
  robot's hand is where the person's hand was *relative to the garment*, so a grasp on the
  virtual sleeve is a grasp on the simulated one. The left hand drives the left arm. Targets
  are clamped to each arm's box over the table (:class:`replay.hands.WorkspaceBounds`).
- **Grip = gripper.** The debounced grip signal (:func:`learner.segment.grip_intervals`, the
  learner's segmentation) closes and opens the gripper.
- **No relative clutch.** A calibrated recording needs none: the calibration registers the
  hand to the garment. Live teleoperation has one (:mod:`replay.live`).
- **The follower.** The same online follower as live teleoperation
  (:class:`robot.follow.Follower`): every control cycle the fingertip aims at the recording a
  ``horizon_s`` ahead on the playback clock, IK, ruckig online within Baxter's limits.
- **The person's pace.** The playback clock runs at the recording's speed (``rate``) while the
  fingertips keep within ``slow_error_m`` of the recorded hands; where they fall behind (the
  limits bind), the clock slows (down to ``min_rate``) until they catch up, then recovers over
  ``recover_s``. At every grip change the clock waits until that hand's fingertip is within
  ``arrive_m`` of where the grasp or release happens (at most ``max_wait_s``). The start is a
  wait too: the arms move from where they are onto the first targets (jerk-limited, no jump).
  The report lists every stretch that ran slower and every wait, and the overall time ratio
  (simulated / recorded seconds).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from teleop_aog.learner.episode import Episode
from teleop_aog.learner.segment import SegmentConfig, grip_intervals
from teleop_aog.replay.errors import ReplayError
from teleop_aog.replay.hands import HandMapping, WorkspaceBounds, garment_mapping
from teleop_aog.robot import metrics
from teleop_aog.robot.driver import ARMS, Driver
from teleop_aog.robot.follow import Aim, FollowConfig, Follower
from teleop_aog.robot.motion import MotionLimits, path_rates


@dataclass(frozen=True)
class TeleopReplayOptions:
    """How to replay a recording (module docstring).

    ``rate`` playback speed (2 = twice as fast); ``start_offset_s`` skip the first seconds;
    ``bounds`` the fingertips' box; ``follow`` the follower's settings; ``slow_error_m``,
    ``min_rate``, ``recover_s``, ``arrive_m``, ``max_wait_s`` the playback clock's (module
    docstring; m, fraction of ``rate``, s, m, s); ``rrd`` the rerun file (None: no logging);
    ``log_hz`` how often the robot and cloth state is logged, Hz.
    """

    rate: float = 1.0
    start_offset_s: float = 0.0
    bounds: WorkspaceBounds = field(default_factory=WorkspaceBounds)
    follow: FollowConfig = field(default_factory=FollowConfig)
    pace_fraction: float = 0.8
    pace_jerk_fraction: float = 2.0
    slow_error_m: float = 0.02
    min_rate: float = 0.05
    recover_s: float = 0.5
    arrive_m: float = 0.005
    max_wait_s: float = 5.0
    rrd: Path | None = None
    log_hz: float = 20.0
    #: The robot data being written (:class:`replay.robot_data.RobotData`, attached to the
    #: driver by the caller): told the recording's atomic actions (the learner's segmentation,
    #: mapped onto the playback); its camera frames go to rerun.
    robot_data: Any = None


@dataclass(frozen=True)
class HandTrack:
    """One hand of a recording on the robot: ``times_s`` (N,) since the recording's first hand
    pose, ``targets`` (N, 3) clamped world fingertip targets (m), and the closed intervals of
    its gripper ``grips`` [(t0_s, t1_s)]."""

    times_s: np.ndarray
    targets: np.ndarray
    grips: tuple[tuple[float, float], ...]

    def __post_init__(self) -> None:
        from scipy.interpolate import CubicSpline

        object.__setattr__(self, "_spline", CubicSpline(self.times_s, self.targets, axis=0, bc_type="natural"))

    def at(self, t_s: float) -> np.ndarray:
        """The target (3,) at ``t_s``: a cubic spline through the samples (continuous velocity
        and acceleration: a linear interpolation's velocity steps at every sample would ask
        the arm for accelerations far beyond its limits), held outside them."""
        return self._spline(float(np.clip(t_s, self.times_s[0], self.times_s[-1])))

    def closed(self, t_s: float) -> bool:
        return any(a <= t_s < b for a, b in self.grips)


@dataclass(frozen=True)
class GripChange:
    """A grip change of ``hand`` at ``t_s`` (recording time): closing (True) or opening."""

    t_s: float
    hand: str
    closed: bool


def hand_tracks(episode: Episode, mapping: HandMapping, smooth_s: float = 0.02) -> dict[str, HandTrack]:
    """Each hand of ``episode`` on the robot (pure): ``mapping`` takes its garment-frame
    positions to clamped targets (:func:`replay.hands.garment_mapping`); the positions are
    smoothed first (zero-phase Gaussian, sigma ``smooth_s`` s: the tracker's sub-millimetre
    jitter, not the hand's motion)."""
    from scipy.ndimage import gaussian_filter1d

    hands = [h for h in ARMS if h in episode.positions and len(episode.positions[h]) > 1]
    if not hands:
        raise ReplayError(f"{episode.source}: no hand poses to replay")
    t_first = min(int(episode.positions[h].times_ns[0]) for h in hands)
    out = {}
    for h in hands:
        track = episode.positions[h]
        times = (track.times_ns.astype(np.int64) - t_first) / 1e9
        keep = np.concatenate([[True], np.diff(times) > 0])  # a spline needs increasing times
        times, xyz = times[keep], np.asarray(track.values[keep, :3], dtype=float)
        if smooth_s > 0 and len(times) > 2:
            xyz = gaussian_filter1d(xyz, smooth_s / float(np.median(np.diff(times))), axis=0, mode="nearest")
        targets = mapping.target(h, xyz)
        ivs = grip_intervals(episode.grips[h], SegmentConfig()) if h in episode.grips else []
        out[h] = HandTrack(times, targets, tuple(((a - t_first) / 1e9, (b - t_first) / 1e9) for a, b in ivs))
    return out


def grip_changes(tracks: dict[str, HandTrack], t_start: float, t_end: float) -> list[GripChange]:
    """Every grip change inside ``(t_start, t_end)``, in time order (pure)."""
    changes = [GripChange(t, h, closed) for h, tr in tracks.items() for a, b in tr.grips
               for t, closed in ((a, True), (b, False)) if t_start < t < t_end]
    return sorted(changes, key=lambda c: (c.t_s, c.hand))


#: Why a stretch ran slower than the recording: the joint velocity, acceleration or jerk limit
#: (the pace plan), or the fingertips falling behind anyway (the clock's feedback).
SLOW_REASONS = ("velocity", "acceleration", "jerk", "tracking")


@dataclass
class Stretch:
    """A stretch of the recording that ran slower than ``rate``: recording time ``t0_s`` ..
    ``t1_s`` played in ``sim_s`` simulated seconds (``ratio`` = sim_s / (recorded span /
    rate)); ``why`` is ``limits`` (the fingertips fell behind), or ``grasp`` / ``release`` /
    ``start`` for a wait."""

    t0_s: float
    t1_s: float
    sim_s: float
    why: str

    @property
    def ratio(self) -> float | None:
        span = self.t1_s - self.t0_s
        return None if span <= 0 else self.sim_s / span

    def to_json(self) -> dict:
        r = self.ratio
        return {"t0_s": round(self.t0_s, 3), "t1_s": round(self.t1_s, 3), "sim_s": round(self.sim_s, 3),
                "ratio": None if r is None else round(r, 3), "why": self.why}


@dataclass
class TeleopReplayReport:
    """What the replay did.

    ``recording_s`` the recorded span replayed, ``playback_s`` the simulated time it took
    (start wait excluded), ``time_ratio`` their ratio at ``rate`` 1 (1 = the person's pace),
    ``start_s`` the simulated time of the safe start; ``slowdowns`` the stretches slower than
    the recording and the waits (:class:`Stretch`); ``grasps`` per arm; ``tracking_mm`` the
    fingertip-to-hand distance's p50 / p95 / max (mm); ``limit_use`` the largest commanded
    joint velocity, acceleration and jerk as a fraction of Baxter's limits; ``unreachable``
    control cycles whose target the IK could not reach; cloth areas (m^2), times (s).
    """

    source: str
    garment: str
    rate: float = 1.0
    recording_s: float = 0.0
    playback_s: float = 0.0
    start_s: float = 0.0
    slowdowns: list[Stretch] = field(default_factory=list)
    grasps: dict[str, int] = field(default_factory=dict)
    tracking_mm: dict[str, float] = field(default_factory=dict)
    limit_use: dict[str, float] = field(default_factory=dict)
    unreachable: int = 0
    area_initial: float = 0.0
    area_final: float = 0.0
    sim_seconds: float = 0.0
    wall_seconds: float = 0.0
    rrd: str | None = None
    #: What ``--robot-mcap`` wrote (:meth:`replay.robot_data.RobotDataSummary.to_json`), or None.
    robot_mcap: dict | None = None

    @property
    def time_ratio(self) -> float:
        """Simulated playback seconds per recorded second at the requested rate (1 = on time)."""
        return self.playback_s * self.rate / self.recording_s if self.recording_s > 0 else float("nan")

    @property
    def size_reduction(self) -> float:
        return metrics.size_reduction(self.area_initial, self.area_final)

    def to_json(self) -> dict:
        out = {k: v for k, v in self.__dict__.items() if k != "slowdowns"}
        out["slowdowns"] = [s.to_json() for s in self.slowdowns]
        out["time_ratio"] = round(self.time_ratio, 4)
        out["size_reduction"] = round(self.size_reduction, 6)
        for k in ("recording_s", "playback_s", "start_s", "sim_seconds", "wall_seconds", "area_initial", "area_final"):
            out[k] = round(out[k], 6)
        return out

    def summary(self) -> str:
        slow = [s for s in self.slowdowns if s.why in SLOW_REASONS]
        waits = [s for s in self.slowdowns if s.why in ("grasp", "release")]
        lines = [
            f"{self.source}: {self.recording_s:.1f} s of recording played in {self.playback_s:.1f} s simulated "
            f"(time ratio {self.time_ratio:.2f} at rate {self.rate:g}; start {self.start_s:.1f} s); "
            f"{self.sim_seconds:.1f} s simulated in {self.wall_seconds:.1f} s",
            "grasps: " + ", ".join(f"{arm} {n}" for arm, n in self.grasps.items()),
            f"cloth ({self.garment}): area {self.area_initial:.4f} -> {self.area_final:.4f} m2, R = {self.size_reduction:.3f}",
            "fingertip to hand: " + ", ".join(f"{k} {v:.1f} mm" for k, v in self.tracking_mm.items())
            + "; joint limits used: " + ", ".join(f"{k} {v:.0%}" for k, v in self.limit_use.items()),
        ]
        if slow:
            lines.append(f"slower than the recording ({len(slow)} stretch(es); the limit that binds):")
            lines += [f"  {s.t0_s:6.2f}-{s.t1_s:6.2f} s: {s.sim_s:.2f} s simulated (x{s.ratio * self.rate:.2f}, {s.why})"
                      for s in slow if s.ratio is not None]
        if waits:
            lines.append(f"waits at grip changes ({len(waits)}): "
                         + ", ".join(f"{s.why} at {s.t0_s:.2f} s +{s.sim_s:.2f} s" for s in waits))
        if self.unreachable:
            lines.append(f"control cycles with an unreachable target (arm held its last reachable one): {self.unreachable}")
        return "\n".join(lines)


@dataclass(frozen=True)
class PacePlan:
    """The playback speed the limits allow along the recording (:func:`plan_pace`): at the
    recording times ``t_s`` (K,), ``rate`` (K,) (recording seconds per second, at most the
    requested rate) and the limit that binds there (``binding``, :class:`robot.motion.PathRates`)."""

    t_s: np.ndarray
    rate: np.ndarray
    binding: np.ndarray

    def at(self, t: float) -> tuple[float, str]:
        k = int(np.clip(np.searchsorted(self.t_s, t), 0, len(self.t_s) - 1))
        return float(np.interp(t, self.t_s, self.rate)), str(self.binding[k])


def plan_pace(driver: Driver, tracks: dict[str, HandTrack], t_start: float, t_end: float, options: TeleopReplayOptions,
              hz: float = 100.0) -> PacePlan:
    """Where Baxter's limits let the replay keep the recording's pace: the hands' targets
    sampled at ``hz`` on the recording's clock, each arm's joint path by the same warm IK the
    follower runs, and the fastest playback of both arms' paths together within the limits
    (:func:`robot.motion.path_rates`, capped at ``options.rate``)."""
    t = np.arange(t_start, t_end, 1.0 / hz)
    t = np.append(t, t_end) if t[-1] < t_end else t
    columns, velocity, acceleration, jerk = [], [], [], []
    for arm, track in tracks.items():
        seed, q = None, np.empty((len(t), 7))
        for k, tk in enumerate(t):
            sol = driver.solve_ik(arm, track.at(tk), seed=seed)
            q[k] = seed = sol.q
        columns.append(q)
        lim = driver.motion_limits(arm)
        velocity.append(lim.velocity)
        acceleration.append(lim.acceleration)
        jerk.append(lim.jerk)
    both = MotionLimits(np.concatenate(velocity), np.concatenate(acceleration), np.concatenate(jerk))
    rates = path_rates(np.hstack(columns), t, both, fraction=options.pace_fraction,
                       jerk_fraction=options.pace_jerk_fraction, cap=options.rate)
    return PacePlan(t, rates.rate, rates.binding)


class _PlaybackClock:
    """The playback clock (module docstring): the planned pace, slowed further by feedback
    when the fingertips fall behind anyway; its account of the stretches slower than the
    requested rate and of the waits.

    Not a pacer against the wall clock (``utils/pacing.py``): it never sleeps. Each simulated
    control cycle it decides how much recording time that cycle covers, from the pace plan and
    the fingertips' error, so the recording is replayed at the pace the robot can follow."""

    def __init__(self, t0: float, plan: PacePlan, options: TeleopReplayOptions, dt: float) -> None:
        self.t, self.plan, self.options, self.dt = t0, plan, options, dt
        self.feedback = 1.0
        self.stretches: list[Stretch] = []
        self._open: Stretch | None = None

    @property
    def rate(self) -> float:
        """Recording seconds per simulated second now."""
        planned, _ = self.plan.at(self.t)
        return max(self.options.min_rate * self.options.rate, planned * self.feedback)

    def advance(self, error_m: float) -> None:
        """One control cycle: move the clock at the current rate, then adapt the feedback to
        the fingertips' error."""
        o = self.options
        rate = self.rate
        step = rate * self.dt
        if rate < 0.999 * o.rate:
            why = "tracking" if self.feedback < 0.999 else (self.plan.at(self.t)[1] or "limits")
            if self._open is None or self._open.why != why:
                self.close()
                self._open = Stretch(self.t, self.t, 0.0, why)
            self._open.t1_s = self.t + step
            self._open.sim_s += self.dt
        else:
            self.close()
        self.t += step
        if error_m > o.slow_error_m:
            self.feedback = max(o.min_rate, self.feedback * 0.95)
        else:
            self.feedback = min(1.0, self.feedback + self.dt / o.recover_s)

    def close(self) -> None:
        if self._open is not None:
            self.stretches.append(self._open)
            self._open = None


def replay_recording(episode: Episode, driver: Driver, options: TeleopReplayOptions = TeleopReplayOptions()) -> TeleopReplayReport:
    """Drive a connected ``driver`` from a decoded recording (module docstring)."""
    if not options.rate > 0:
        raise ReplayError(f"--rate must be positive, got {options.rate}")
    tracks = hand_tracks(episode, garment_mapping(driver.workspace, options.bounds))
    t_first = 0.0
    t_last = max(float(tr.times_s[-1]) for tr in tracks.values())
    t_start = t_first + options.start_offset_s
    if t_start >= t_last:
        raise ReplayError(f"{episode.source}: --start-offset {options.start_offset_s} s is past the end ({t_last:.1f} s)")
    changes = grip_changes(tracks, t_start, t_last)
    report = TeleopReplayReport(source=episode.source, garment=driver.garment.name, rate=options.rate,
                                grasps={h: 0 for h in tracks}, recording_s=t_last - t_start)
    start = driver.state(links=False)
    report.area_initial = metrics.projected_area(start.cloth_vertices, start.cloth_triangles)
    states = []
    if options.rrd is not None:
        driver.add_observer(states.append, 1.0 / options.log_hz)
    wall0 = time.perf_counter()
    follower = Follower(driver, options.follow, arms=tuple(tracks), record=False)
    closed = {h: False for h in tracks}
    for h, tr in tracks.items():  # a hand already holding at the start closes at once, in place
        if tr.closed(t_start):
            changes.insert(0, GripChange(t_start, h, True))
    dt, horizon = driver.control_period, options.follow.horizon_s
    errors: list[float] = []
    sim0 = start.time_s

    def aims(t: float, ahead: float) -> dict[str, Aim]:
        return {h: Aim(tr.at(min(t + ahead, t_last))) for h, tr in tracks.items()}

    def error(t: float, hands) -> float:
        """How far the fingertips are from the hands at ``t``, less what is out of their reach."""
        return max(float(np.linalg.norm(driver.tip(h) - tracks[h].at(t) + follower.residual[h])) for h in hands)

    def wait_until_arrived(t: float, hands, why: str) -> Stretch:
        waited = Stretch(t, t, 0.0, why)
        limit = int(np.ceil(options.max_wait_s / dt))
        for _ in range(limit):
            if error(t, hands) <= options.arrive_m:
                break
            follower.cycle(aims(t, 0.0))
            waited.sim_s += dt
        return waited

    plan = plan_pace(driver, tracks, t_start, t_last, options)
    report.start_s = wait_until_arrived(t_start, tuple(tracks), "start").sim_s
    playback0 = driver.state(links=False).time_s
    boundaries = [playback0]
    played = [(t_start, playback0)]  # (recording s, sim s) at the start and every grip change
    clock = _PlaybackClock(t_start, plan, options, dt)
    pending = list(changes)
    while clock.t < t_last:
        while pending and pending[0].t_s <= clock.t + 1e-12:
            change = pending.pop(0)
            if change.t_s > t_start:
                clock.close()
                clock.stretches.append(wait_until_arrived(change.t_s, (change.hand,), "grasp" if change.closed else "release"))
            _grip(driver, change, closed, report)
            boundaries.append(driver.state(links=False).time_s)
            played.append((max(change.t_s, t_start), boundaries[-1]))
        follower.cycle(aims(clock.t, horizon * clock.rate))
        t_next = min(clock.t + clock.rate * dt, t_last)
        if pending:
            t_next = min(t_next, pending[0].t_s)
        e = error(t_next, tracks)
        errors.append(e)
        clock.advance(e)
        if pending and clock.t > pending[0].t_s:
            clock.t = pending[0].t_s
    clock.close()
    for change in pending:
        _grip(driver, change, closed, report)
    for arm, is_closed in closed.items():
        if is_closed:
            driver.release(arm)
            closed[arm] = False
    report.playback_s = driver.state(links=False).time_s - playback0
    played.append((t_last, playback0 + report.playback_s))
    if options.robot_data is not None:
        _tell_actions(options.robot_data, episode, played)
    follower.brake()
    if options.rrd is not None:
        driver.remove_observer(states.append)
    end = driver.state(links=False)
    report.slowdowns = clock.stretches
    report.unreachable = sum(tr.unreachable for tr in follower.trace.values())
    report.tracking_mm = _percentiles_mm(errors)
    report.limit_use = {k: round(v, 4) for k, v in follower.limit_use.items()}
    report.area_final = metrics.projected_area(end.cloth_vertices, end.cloth_triangles)
    report.sim_seconds = end.time_s - sim0
    report.wall_seconds = time.perf_counter() - wall0
    if options.rrd is not None:
        from teleop_aog.viewer.replay_log import ReplayTrace, log_replay

        trace = ReplayTrace("teleop replay", driver, states, report.summary(), boundaries_s=boundaries,
                            images=options.robot_data.images if options.robot_data is not None else {},
                            hand_targets={arm: track.targets for arm, track in tracks.items()})
        report.rrd = str(log_replay(options.rrd, trace))
    return report


def _tell_actions(robot_data, episode: Episode, played: list[tuple[float, float]]) -> None:
    """The recording's atomic actions (``learner.segment``) told to ``robot_data`` in sim time:
    recording time is mapped piecewise linearly through ``played``, the (recording s, sim s)
    of the playback's start, every grip change (where an action's grasp and release are) and
    its end."""
    from teleop_aog.learner.errors import LearnerError
    from teleop_aog.learner.segment import segment

    try:
        actions = segment(episode)
    except LearnerError:
        return  # a recording the learner cannot segment: the robot data has no actions
    hands = [h for h in ARMS if h in episode.positions and len(episode.positions[h]) > 1]
    t_first = min(int(episode.positions[h].times_ns[0]) for h in hands)  # hand_tracks' zero
    rec = np.array([r for r, _ in played])
    sim = np.maximum.accumulate(np.array([s for _, s in played]))
    order = np.argsort(rec, kind="stable")
    for a in actions:
        t0, t1 = ((t - t_first) / 1e9 for t in (a.start_ns, a.end_ns))
        s0, s1 = np.interp([t0, t1], rec[order], sim[order])
        if s1 > s0:
            robot_data.action(float(s0), float(s1), a.label)


def _grip(driver: Driver, change: GripChange, closed: dict[str, bool], report: TeleopReplayReport) -> None:
    if change.closed and not closed[change.hand]:
        driver.grasp(change.hand)
        report.grasps[change.hand] += 1
    elif not change.closed and closed[change.hand]:
        driver.release(change.hand)
    closed[change.hand] = change.closed


def _percentiles_mm(errors: list[float]) -> dict[str, float]:
    if not errors:
        return {}
    e = 1000.0 * np.asarray(errors)
    return {"p50": round(float(np.percentile(e, 50)), 2), "p95": round(float(np.percentile(e, 95)), 2),
            "max": round(float(e.max()), 2)}


