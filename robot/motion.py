"""Jerk-limited joint motion with ruckig (community edition: state-to-state only, no offline
waypoints; ``max_waypoints`` / intermediate positions are never used).

A Cartesian path becomes a joint path by IK (:mod:`robot.ik`); :func:`time_path` gives it a
smooth time law slow enough for Baxter's joint speeds; :func:`sample_path` samples it at the
control rate; :class:`JointStreamer` then streams it through ruckig one control cycle at a
time, each cycle aiming ``lookahead`` samples ahead with that much ``minimum_duration``
(aiming at the next sample lags, docs/dependencies.md "ruckig";
aiming 10 samples ahead at the reference's position, velocity and acceleration tracks a
feasible reference within 0.1 mrad, measured in docs/robot.md).
Every commanded sample is ruckig's output, so it respects the limits below by construction.

Limits (per arm, joints s0, s1, e0, e1, w0, w1, w2):

- velocity: Baxter's rated 1.5 rad/s (shoulder, elbow) and 4.0 rad/s (wrist), from the URDF;
- acceleration: 4 rad/s^2 shoulder/elbow, 8 rad/s^2 wrist: full speed in ~0.4-0.5 s, gentle
  enough that a grasped cloth is not whipped, fast enough that a fold takes a few seconds;
- jerk: 40 rad/s^3 shoulder/elbow, 80 rad/s^3 wrist: the acceleration ramps in 0.1 s
  (4 / 40 on every joint already kept a fold path within limits, docs/robot.md "Motion").
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass, field

import numpy as np

from teleop_aog.robot.baxter import VELOCITY_LIMITS
from teleop_aog.robot.errors import RobotError


def _default_acceleration() -> np.ndarray:
    return np.array([4.0, 4.0, 4.0, 4.0, 8.0, 8.0, 8.0])


def _default_jerk() -> np.ndarray:
    return np.array([40.0, 40.0, 40.0, 40.0, 80.0, 80.0, 80.0])


@dataclass(frozen=True)
class MotionLimits:
    """Per-joint limits (7,) of one arm: rad/s, rad/s^2, rad/s^3."""

    velocity: np.ndarray = field(default_factory=lambda: VELOCITY_LIMITS.copy())
    acceleration: np.ndarray = field(default_factory=_default_acceleration)
    jerk: np.ndarray = field(default_factory=_default_jerk)


@dataclass(frozen=True)
class MotionConfig:
    """Streaming settings.

    ``dt`` control period, s (= the simulation step); ``lookahead`` samples ruckig aims ahead;
    ``speed_fraction`` of the velocity and acceleration limits the reference time law may use
    (the rest is ruckig's margin); ``cartesian_speed`` peak fingertip speed, m/s.
    """

    dt: float = 1.0 / 240.0
    lookahead: int = 10
    speed_fraction: float = 0.7
    #: fraction of the jerk limit the reference may use: jerk peaks where the arc turns over,
    #: and ruckig absorbs an excess with a few ms of lag, so this one can be the whole limit
    jerk_fraction: float = 1.0
    cartesian_speed: float = 0.25
    limits: MotionLimits = field(default_factory=MotionLimits)


# Smoothstep s(u) = 10u^3 - 15u^4 + 6u^5 (zero speed and acceleration at both ends).
_PEAK_SPEED = 1.875  # max ds/du
_PEAK_ACCEL = 5.7735  # max |d2s/du2|


def _smoothstep(u: np.ndarray) -> np.ndarray:
    return u * u * u * (10.0 + u * (-15.0 + 6.0 * u))


def smooth_joint_path(q: np.ndarray, sigma: float) -> np.ndarray:
    """A C2 joint path within about ``sigma`` rad (RMS per joint) of ``q`` (N, 7); same ends.

    Point-by-point IK leaves null-space jitter and, where a warm start fails, a step in the
    gripper's yaw (robot.ik lets it drift): kinks of 0.01-0.15 rad that a jerk-limited time law
    pays for along the whole path (docs/robot.md "Timing learned paths"). A cubic smoothing
    spline (scipy's ``splprep``, smoothing ``N sigma^2``, the end points weighted to stay put)
    takes them out, and the correction is blended out over the first and last 5% of the path
    (smoothstep) so both ends stay exactly where the IK put them (a jump there is what ruckig
    cannot stream); the caller checks what it costs the fingertip (robot.sim).
    """
    from scipy.interpolate import splev, splprep

    q = np.asarray(q, dtype=float)
    if len(q) < 6 or sigma <= 0.0:
        return q
    u = np.linspace(0.0, 1.0, len(q))
    weights = np.ones(len(q))
    weights[[0, -1]] = 1e3
    tck, _ = splprep(q.T, u=u, w=weights, s=len(q) * sigma**2, k=3)
    spline = np.array(splev(u, tck)).T
    ramp = _smoothstep(np.clip(np.minimum(u, 1.0 - u) / 0.05, 0.0, 1.0))[:, None]
    return q + ramp * (spline - q)


def equalize(q: np.ndarray, points: np.ndarray | None, config: MotionConfig) -> np.ndarray:
    """Resample a joint path (N, 7) so every segment costs the same time at full speed.

    A segment's cost is max(max_j |dq_j| / v_max_j, |dx| / cartesian_speed): IK paths are far
    from uniform in the joints (a lift can move the elbow ten times faster than the carry),
    and the smoothstep time law of :func:`time_path` is uniform in the path index, so without
    this the slowest segment would set the pace of the whole path.
    """
    if len(q) < 3:
        return q
    cost = (np.abs(np.diff(q, axis=0)) / config.limits.velocity).max(axis=1)
    if points is not None and len(points) == len(q):
        cost = np.maximum(cost, np.linalg.norm(np.diff(points, axis=0), axis=1) / config.cartesian_speed)
    s = np.concatenate([[0.0], np.cumsum(cost + 1e-9)])
    from scipy.interpolate import CubicSpline

    uniform = np.linspace(0.0, s[-1], len(q))
    return CubicSpline(s, q, axis=0, bc_type="natural")(uniform)


def time_path(q: np.ndarray, points: np.ndarray | None, config: MotionConfig) -> float:
    """Duration T (s) of a smoothstep time law along a joint path within the limits' fraction.

    Parameters
    ----------
    q : ndarray, shape (N, 7)
        Joint path, rad, parametrised uniformly by its index.
    points : ndarray, shape (N, 3) or None
        The Cartesian points the path goes through, m (for the fingertip speed bound).

    With s = smoothstep(t / T) and the path index u = s (N - 1), joint speed is
    |dq/du| ds/dt <= |dq/du| 1.875 / T: the first guess is the smallest T keeping every joint
    below ``speed_fraction`` x its velocity and acceleration limits and the fingertip below
    ``cartesian_speed``; T then grows until the sampled reference's finite-difference
    velocity, acceleration and jerk all fit the same fraction of the limits.
    """
    if len(q) < 2:
        return 0.0
    lim, frac = config.limits, config.speed_fraction
    n = len(q) - 1
    d1 = np.abs(np.gradient(q, axis=0)).max(axis=0) * n  # max |dq/ds| per joint, s in [0, 1]
    d2 = np.abs(np.gradient(np.gradient(q, axis=0), axis=0)).max(axis=0) * n * n if n > 1 else 0 * d1
    t_vel = _PEAK_SPEED * (d1 / (frac * lim.velocity)).max()
    # |q''| (ds/dt)^2 + |q'| |d2s/dt2| <= fraction x acceleration limit
    need = d2 * _PEAK_SPEED**2 + d1 * _PEAK_ACCEL
    t_acc = np.sqrt((need / (frac * lim.acceleration)).max())
    t_cart = 0.0
    if points is not None:
        length = float(np.linalg.norm(np.diff(points, axis=0), axis=1).sum())
        t_cart = _PEAK_SPEED * length / config.cartesian_speed
    duration = max(t_vel, t_acc, t_cart, 2 * config.dt)
    for _ in range(20):
        ratio = _limit_ratio(sample_path(q, duration, config.dt), config.dt, lim, frac, config.jerk_fraction)
        if ratio <= 1.0:
            break
        duration *= min(max(ratio ** (1.0 / 3.0), 1.05), 2.0)  # jerk scales as 1 / T^3
    return duration


def _limit_ratio(reference: np.ndarray, dt: float, lim: MotionLimits, frac: float, jerk_frac: float) -> float:
    """Largest |derivative| / (fraction x limit) over velocity, acceleration and jerk."""
    if len(reference) < 4:
        return 0.0
    v = np.diff(reference, axis=0) / dt
    a = np.diff(v, axis=0) / dt
    j = np.diff(a, axis=0) / dt
    return float(max((np.abs(v) / lim.velocity).max() / frac, (np.abs(a) / lim.acceleration).max() / frac,
                     (np.abs(j) / lim.jerk).max() / jerk_frac))


def sample_path(q: np.ndarray, duration: float, dt: float) -> np.ndarray:
    """Positions (K, 7) of the timed joint path at every control cycle (K >= 2), rad.

    Between path points the joints follow a cubic spline through them (C2: no acceleration
    steps at the points, so the reference stays within the jerk limits).
    """
    from scipy.interpolate import CubicSpline

    k = max(2, int(np.ceil(duration / dt)) + 1)
    s = _smoothstep(np.linspace(0.0, 1.0, k)) * (len(q) - 1)
    if len(q) < 3:
        w = s[:, None] / max(len(q) - 1, 1)
        return q[0] * (1.0 - w) + q[-1] * w
    return CubicSpline(np.arange(len(q)), q, axis=0, bc_type="natural")(s)


def _derivatives(reference: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Finite-difference velocity and acceleration of a sampled path, zero at the end (rest)."""
    if len(reference) < 3:
        z = np.zeros_like(reference)
        return z, z.copy()
    vel = np.gradient(reference, dt, axis=0)
    vel[-1] = 0.0
    acc = np.gradient(vel, dt, axis=0)
    acc[-2:] = 0.0
    return vel, acc


class _RuckigArm:
    """One 7-joint arm's ruckig state within ``config.limits``: what the offline
    (:class:`JointStreamer`) and the online (:class:`OnlineStreamer`) interfaces share."""

    def __init__(self, q0: np.ndarray, config: MotionConfig = MotionConfig()) -> None:
        from ruckig import InputParameter, OutputParameter, Ruckig

        self.config = config
        self._otg = Ruckig(7, config.dt)
        self._inp = InputParameter(7)
        self._out = OutputParameter(7)
        lim = config.limits
        self._inp.max_velocity = lim.velocity.tolist()
        self._inp.max_acceleration = lim.acceleration.tolist()
        self._inp.max_jerk = lim.jerk.tolist()
        self.update_seconds = 0.0
        self.updates = 0
        self.reset(q0)

    def reset(self, q: np.ndarray) -> None:
        """Set the commanded state to rest at ``q`` (7,) rad."""
        self._inp.current_position = [float(v) for v in q]
        self._inp.current_velocity = [0.0] * 7
        self._inp.current_acceleration = [0.0] * 7

    @property
    def position(self) -> np.ndarray:
        """The commanded joint positions (7,), rad."""
        return np.array(self._inp.current_position)

    @property
    def velocity(self) -> np.ndarray:
        """The commanded joint velocities (7,), rad/s."""
        return np.array(self._inp.current_velocity)


class JointStreamer(_RuckigArm):
    """ruckig streaming for one 7-joint arm: keeps the commanded state between moves."""

    def _update(self):
        """One ruckig cycle; on the numerical corners community ruckig raises for (or answers
        with a non-finite sample), fall back to easier targets (time-optimal, then without the
        target acceleration and at 0.8 x the target velocity, then at rest, then at rest
        without time synchronization); None when even that fails within 0.1 mrad of the target
        (the caller holds the arm there)."""
        from ruckig import RuckigError, Synchronization

        def attempt():
            try:
                result = self._otg.update(self._inp, self._out)
            except RuckigError:
                return None
            finite = np.isfinite(self._out.new_position).all() and np.isfinite(self._out.new_velocity).all()
            return result if finite else None

        if (result := attempt()) is not None:
            return result
        self._inp.minimum_duration = None
        if (result := attempt()) is not None:
            return result
        # An infeasible reference (faster than the limits): aim at it with reduced speed.
        self._inp.target_acceleration = [0.0] * 7
        self._inp.target_velocity = (0.8 * np.array(self._inp.target_velocity)).tolist()
        if (result := attempt()) is not None:
            return result
        self._inp.target_velocity = [0.0] * 7
        if (result := attempt()) is not None:
            return result
        # Time synchronization itself can fail ("error in step 2 ... for t sync", e.g. 0.5 mrad
        # from a target at rest): let each joint arrive on its own time, this cycle only.
        self._inp.synchronization = Synchronization.No
        try:
            if (result := attempt()) is not None:
                return result
            # Degenerate near-zero-length profile (at the target already): hold still. Up to
            # 0.1 mrad (0.1 mm at the fingertip) the snap onto the target is far inside every
            # limit (0.016 rad/s over one cycle at 160 Hz).
            gap = np.abs(np.subtract(self._inp.target_position, self._inp.current_position)).max()
            if gap > 1e-4:
                raise RobotError(f"ruckig failed {gap:.2e} rad from its target")
            return None
        finally:
            self._inp.synchronization = Synchronization.Time

    def follow(self, reference: np.ndarray) -> Iterator[tuple[np.ndarray, np.ndarray, np.ndarray]]:
        """Stream ``reference`` (K, 7) rad sampled at ``dt``; yield ``(q, dq, ddq)`` each cycle.

        Each cycle aims at the reference ``lookahead`` samples ahead - its position and its
        finite-difference velocity and acceleration - and asks ruckig to take at least that
        long; it ends once ruckig reports the last sample reached at rest. Aiming at the full
        state matters: with a zero target acceleration the profile cannot always be stretched
        to the minimum duration near a velocity reversal, and the arm falls behind (docs/robot.md).
        """
        import time

        from ruckig import Result

        dt, ahead = self.config.dt, self.config.lookahead
        vel, acc = _derivatives(reference, dt)
        vmax, amax = self.config.limits.velocity, self.config.limits.acceleration
        last = len(reference) - 1
        k = 0
        while True:
            j = min(k + ahead, last)
            self._inp.target_position = reference[j].tolist()
            self._inp.target_velocity = np.clip(vel[j], -vmax, vmax).tolist()
            self._inp.target_acceleration = np.clip(acc[j], -amax, amax).tolist()
            self._inp.minimum_duration = (j - k) * dt if j > k else None
            t0 = time.perf_counter()
            result = self._update()
            self.update_seconds += time.perf_counter() - t0
            self.updates += 1
            if result is None:  # held at the target
                self._inp.current_position = list(self._inp.target_position)
                self._inp.current_velocity = [0.0] * 7
                self._inp.current_acceleration = [0.0] * 7
                result = Result.Finished if j == last else Result.Working
                yield self.position, np.zeros(7), np.zeros(7)
            elif result not in (Result.Working, Result.Finished):
                raise RobotError(f"ruckig failed ({result}) streaming a joint path at sample {k}")
            else:
                self._out.pass_to_input(self._inp)
                yield (np.array(self._out.new_position), np.array(self._out.new_velocity),
                       np.array(self._out.new_acceleration))
            k += 1
            if result == Result.Finished and j == last:
                return
            if k > last + int(10.0 / dt):
                raise RobotError("ruckig did not reach the end of a joint path within 10 s")


class OnlineStreamer(_RuckigArm):
    """ruckig's online interface for one 7-joint arm: a new target every control cycle.

    :meth:`track` takes the target of this cycle (a joint position and, optionally, the
    velocity it moves with) and returns the next commanded sample: the first cycle of ruckig's
    time-optimal jerk-limited trajectory from the current commanded state to that target, so
    every sample respects :class:`MotionLimits` whatever the targets do (a step, a stall, a
    hand faster than the arm). :meth:`brake` is the safe stop: ruckig's velocity interface with
    a zero target velocity and no synchronisation, each joint decelerating to rest as fast as
    its acceleration and jerk limits allow (ruckig's stop trajectory, its example 06).

    Parameters
    ----------
    q0 : ndarray, shape (7,)
        The arm's joint positions at rest, rad.
    config : MotionConfig
        ``dt`` (the control period, s) and ``limits``.
    lower, upper : ndarray, shape (7,), optional
        Joint position limits, rad: a target is clipped into them (with ``margin``), so the
        arm never commands a joint past its limit.
    """

    #: Share of the velocity limit a target velocity may ask for (the rest keeps ruckig feasible).
    TARGET_VELOCITY_FRACTION = 0.9

    def __init__(self, q0: np.ndarray, config: MotionConfig = MotionConfig(), lower: np.ndarray | None = None,
                 upper: np.ndarray | None = None, margin: float = 1e-3):
        self.lower = None if lower is None else np.asarray(lower, dtype=float) + margin
        self.upper = None if upper is None else np.asarray(upper, dtype=float) - margin
        self.fallbacks = 0
        super().__init__(q0, config)

    @property
    def acceleration(self) -> np.ndarray:
        """The commanded joint accelerations (7,), rad/s^2."""
        return np.array(self._inp.current_acceleration)

    @property
    def at_rest(self) -> bool:
        """Whether the commanded velocity and acceleration are (numerically) zero."""
        return bool(np.abs(self._inp.current_velocity).max() < 1e-6 and np.abs(self._inp.current_acceleration).max() < 1e-5)

    def clip(self, q: np.ndarray) -> np.ndarray:
        """``q`` (7,) clipped into the joint position limits (with the margin)."""
        q = np.asarray(q, dtype=float)
        if self.lower is None or self.upper is None:
            return q
        return np.clip(q, self.lower, self.upper)

    def track(self, target_q: np.ndarray, target_dq: np.ndarray | None = None, target_ddq: np.ndarray | None = None,
              horizon: float | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """One control cycle toward the target state ``target_q`` (7,) rad, moving at
        ``target_dq`` (7,) rad/s and accelerating at ``target_ddq`` (7,) rad/s^2, to be reached
        no sooner than ``horizon`` s from now (ruckig's ``minimum_duration``; None:
        time-optimally).

        The target velocity is clipped to ``TARGET_VELOCITY_FRACTION`` of the velocity limit, the
        acceleration to the acceleration limit, and both are zeroed on a joint whose target was
        clipped into its position limits. Returns the commanded ``(q, dq, ddq)`` of the next
        cycle (rad, rad/s, rad/s^2).
        """
        from ruckig import ControlInterface

        goal = np.asarray(target_q, dtype=float)
        clipped = self.clip(goal)
        lim = self.config.limits
        vel = np.zeros(7) if target_dq is None else np.asarray(target_dq, dtype=float)
        acc = np.zeros(7) if target_ddq is None else np.asarray(target_ddq, dtype=float)
        vmax = self.TARGET_VELOCITY_FRACTION * lim.velocity
        inside = clipped == goal
        vel = np.where(inside, np.clip(vel, -vmax, vmax), 0.0)
        acc = np.where(inside, np.clip(acc, -lim.acceleration, lim.acceleration), 0.0)
        self._inp.control_interface = ControlInterface.Position
        self._inp.target_position = clipped.tolist()
        self._inp.target_velocity = vel.tolist()
        self._inp.target_acceleration = acc.tolist()
        self._inp.minimum_duration = horizon
        return self._cycle(fallback_to_rest=True)

    def brake(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """One control cycle of the safe stop (class docstring); at rest it holds still."""
        from ruckig import ControlInterface, Synchronization

        if self.at_rest:
            self._inp.current_velocity = [0.0] * 7
            self._inp.current_acceleration = [0.0] * 7
            return self.position, np.zeros(7), np.zeros(7)
        self._inp.control_interface = ControlInterface.Velocity
        self._inp.synchronization = Synchronization.No
        self._inp.target_velocity = [0.0] * 7
        self._inp.target_acceleration = [0.0] * 7
        try:
            return self._cycle(fallback_to_rest=False)
        finally:
            self._inp.control_interface = ControlInterface.Position
            self._inp.synchronization = Synchronization.Time

    def _cycle(self, fallback_to_rest: bool) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """ruckig's update for the input as set; on a numerical corner where community ruckig
        raises, aim at the target at rest, then without time synchronisation."""
        import time

        from ruckig import Result, RuckigError, Synchronization

        t0 = time.perf_counter()
        try:
            try:
                result = self._otg.update(self._inp, self._out)
            except RuckigError:
                if not fallback_to_rest:
                    raise
                self.fallbacks += 1
                self._inp.minimum_duration = None
                self._inp.target_velocity = [0.0] * 7
                self._inp.target_acceleration = [0.0] * 7
                self._inp.synchronization = Synchronization.No
                try:
                    result = self._otg.update(self._inp, self._out)
                finally:
                    self._inp.synchronization = Synchronization.Time
        except RuckigError as exc:
            raise RobotError(f"ruckig failed online: {exc}") from None
        finally:
            self.update_seconds += time.perf_counter() - t0
            self.updates += 1
        if result not in (Result.Working, Result.Finished):
            raise RobotError(f"ruckig failed online ({result})")
        self._out.pass_to_input(self._inp)
        return np.array(self._out.new_position), np.array(self._out.new_velocity), np.array(self._out.new_acceleration)


def stopping_time(velocity: np.ndarray, acceleration: np.ndarray, limits: MotionLimits) -> float:
    """An upper bound (s) on how long a jerk-limited stop from ``velocity`` and ``acceleration``
    (7,) takes within ``limits``, per joint ``|a| / j + (|v| + a^2 / (2 j)) / a_max + a_max / j``:
    ramp the acceleration to zero, brake at the full deceleration, with a jerk ramp at each end
    of it (docs/live.md).
    """
    v, a = np.abs(np.asarray(velocity, dtype=float)), np.abs(np.asarray(acceleration, dtype=float))
    amax, jmax = limits.acceleration, limits.jerk
    return float((a / jmax + (v + a * a / (2 * jmax)) / amax + amax / jmax).max())


@dataclass(frozen=True)
class PathRates:
    """How fast a timed joint path can be played within the limits (:func:`path_rates`):
    ``rate`` (N,) the largest playback speed at each sample (path seconds per second, at most
    the cap), ``binding`` (N,) which limit sets it: ``"velocity"``, ``"acceleration"``,
    ``"jerk"`` or ``""`` (none: the cap)."""

    rate: np.ndarray
    binding: np.ndarray


def path_rates(q: np.ndarray, tau: np.ndarray, limits: MotionLimits, *, fraction: float = 0.8, jerk_fraction: float = 1.0,
               cap: float = 1.0, smooth_s: float = 0.05) -> PathRates:
    """The fastest playback of a joint path along its own clock within ``fraction`` of the
    velocity and acceleration limits: time-optimal path parametrisation by the classic two
    passes on the squared path speed.

    Parameters
    ----------
    q : ndarray, shape (N, J)
        Joint positions along the path (J joints, rad), e.g. both arms side by side.
    tau : ndarray, shape (N,)
        The path's own clock (the recording's seconds), increasing.
    limits : MotionLimits
        Per-joint limits; arrays of shape (J,) (``np.tile`` one arm's for two).
    fraction, jerk_fraction : float
        The share of the velocity and acceleration limits, and of the jerk limit, to plan for.
    cap : float
        The playback speed never exceeds this (1: the recording's own pace).
    smooth_s : float
        The joint path is smoothed (Gaussian, sigma in path seconds) before it is
        differentiated: tracking noise would otherwise dominate its second derivative.

    With ``r = dtau/dt`` and ``u = r^2``, joint velocity is ``q' r`` and acceleration
    ``q'' u + q' u'/2`` (primes: d/dtau). The velocity limit bounds ``u <= (f v_j / |q'_j|)^2``
    and holding still at the speed ``u`` needs ``u <= f a_j / |q''_j|`` (and ``u^(3/2) <= f j_j /
    |q'''_j|`` for the jerk, which limits what ruckig can track); the acceleration
    limit bounds ``w = u'/2`` per joint between ``-(f a_j + s_j q''_j u) / |q'_j|`` and
    ``(f a_j - s_j q''_j u) / |q'_j|`` (``s_j = sign q'_j``). A forward pass accelerates as
    fast as that allows, a backward pass brakes in time for every later bound; ``rate =
    sqrt(u)``. Beyond that, jerk is left to ruckig, which tracks the result within its limit.
    """
    from scipy.ndimage import gaussian_filter1d

    q = np.asarray(q, dtype=float)
    tau = np.asarray(tau, dtype=float)
    n = len(tau)
    if n < 3:
        return PathRates(np.full(n, cap), np.full(n, "", dtype=object))
    step = float(np.median(np.diff(tau)))
    qs = gaussian_filter1d(q, max(smooth_s / step, 1e-6), axis=0, mode="nearest") if smooth_s > 0 else q
    d1 = np.gradient(qs, tau, axis=0)
    d2 = np.gradient(d1, tau, axis=0)
    d3 = np.gradient(d2, tau, axis=0)
    vmax = fraction * np.asarray(limits.velocity, dtype=float)
    amax = fraction * np.asarray(limits.acceleration, dtype=float)
    jmax = jerk_fraction * np.asarray(limits.jerk, dtype=float)
    with np.errstate(divide="ignore"):
        u_vel = np.min((vmax / np.maximum(np.abs(d1), 1e-12)) ** 2, axis=1)
        u_acc = np.min(amax / np.maximum(np.abs(d2), 1e-12), axis=1)
        u_jerk = np.min((jmax / np.maximum(np.abs(d3), 1e-12)) ** (2.0 / 3.0), axis=1)
    u_cap = np.full(n, cap * cap)
    u_lim = np.minimum(u_cap, np.minimum(np.minimum(u_vel, u_acc), u_jerk))
    tightest = np.argmin(np.stack([u_vel, u_acc, u_jerk]), axis=0)
    binding = np.where(u_lim >= u_cap, "", np.array(["velocity", "acceleration", "jerk"])[tightest]).astype(object)
    moving = np.abs(d1) > 1e-9
    sign = np.sign(d1)
    speed = np.maximum(np.abs(d1), 1e-12)

    def bounds(k: int, u: float) -> tuple[float, float]:
        """The least and largest ``w = u'/2`` at sample ``k`` and squared speed ``u``."""
        m = moving[k]
        if not m.any():
            return -np.inf, np.inf
        upper = (amax[m] - sign[k, m] * d2[k, m] * u) / speed[k, m]
        lower = -(amax[m] + sign[k, m] * d2[k, m] * u) / speed[k, m]
        return float(lower.max()), float(upper.min())

    u = u_lim.copy()
    dtau = np.diff(tau)
    for k in range(n - 1):  # forward: accelerate no faster than the limits allow
        _, hi = bounds(k, u[k])
        reach = max(0.0, u[k] + 2.0 * dtau[k] * hi)
        if reach < u[k + 1]:
            u[k + 1] = reach
            binding[k + 1] = "acceleration"
    for k in range(n - 2, -1, -1):  # backward: brake in time for what comes
        lo, _ = bounds(k + 1, u[k + 1])
        reach = max(0.0, u[k + 1] - 2.0 * dtau[k] * lo)
        if reach < u[k]:
            u[k] = reach
            binding[k] = "acceleration"
    return PathRates(np.sqrt(np.maximum(u, 0.0)), binding)
