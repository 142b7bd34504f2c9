"""Online Cartesian following on a :class:`robot.driver.Driver`: every control cycle, a
fingertip aim per arm -> IK warm from the last answer -> ruckig online
(:class:`robot.motion.OnlineStreamer`) -> :meth:`Driver.servo`.

This is the one follower behind live teleoperation (``teleop replay --live``) and the replay of
a recorded session (``teleop replay FILE.mcap``); only where the aims come from differs (the
newest sample of a live stream extrapolated, or the recording at the playback clock).

An :class:`Aim` says where the fingertip should be ``FollowConfig.horizon_s`` from now and how
fast it moves then. Its IK solution is the joint target; the target's joint velocity is the
finite difference of successive IK solutions, low-pass filtered (``velocity_smoothing_s``);
ruckig is asked to reach that state in at least the horizon (``minimum_duration``), so the arm
glides onto a moving target instead of chasing each sample at its limits. An arm without an
aim brakes to rest within its limits (:meth:`OnlineStreamer.brake`). The first aim is solved
cold (the driver may search); later ones warm from the last goal, so the arm never jumps across
IK branches. A target out of reach gives the closest reachable goal (counted in
``ArmTrace.unreachable`` when it stays more than ``ik_tolerance`` off; :attr:`Follower.residual`
is the part of the aim not reached).
"""

from __future__ import annotations

import time
from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np

from teleop_aog.robot.driver import ARMS, Driver
from teleop_aog.robot.motion import MotionConfig, OnlineStreamer


@dataclass(frozen=True)
class FollowConfig:
    """Follower settings: ``horizon_s`` the least time ruckig takes to reach each cycle's aim,
    s; ``velocity_smoothing_s`` the time constant of the target joint velocity's filter, s;
    ``ik_tolerance`` the fingertip error above which an aim counts as out of reach, m;
    ``reconfigure_m`` the error above which a cold IK solve is tried too (a solution half
    that much closer is taken: the arm reconfigures), ``retry_s`` / ``retry_m`` how often (s,
    or once the aim moved that far, m)."""

    horizon_s: float = 0.05
    velocity_smoothing_s: float = 0.01
    ik_tolerance: float = 0.002
    reconfigure_m: float = 0.02
    retry_s: float = 0.25
    retry_m: float = 0.01


@dataclass(frozen=True)
class Aim:
    """Where a fingertip should be ``horizon_s`` from now: ``position`` (3,) world m, moving at
    ``velocity`` (3,) m/s (informational: the joint velocity comes from the IK answers)."""

    position: np.ndarray
    velocity: np.ndarray = field(default_factory=lambda: np.zeros(3))


@dataclass
class ArmTrace:
    """One arm's cycles: time (since the follower started, at the end of the cycle, s), commanded joints q, dq, ddq
    (rad, rad/s, rad/s^2), fingertip after the cycle (m), the aim (NaN while braking), and the
    cycles whose aim the IK could not reach."""

    t: list[float] = field(default_factory=list)
    q: list[np.ndarray] = field(default_factory=list)
    dq: list[np.ndarray] = field(default_factory=list)
    ddq: list[np.ndarray] = field(default_factory=list)
    tip: list[np.ndarray] = field(default_factory=list)
    aim: list[np.ndarray] = field(default_factory=list)
    unreachable: int = 0

    def arrays(self) -> dict[str, np.ndarray]:
        """The lists as arrays: ``t`` (K,), ``q``/``dq``/``ddq`` (K, 7), ``tip``/``aim`` (K, 3)."""
        def stack(rows, width):
            return np.array(rows, dtype=float).reshape(-1, width)
        return {"t": np.array(self.t, dtype=float), "q": stack(self.q, 7), "dq": stack(self.dq, 7),
                "ddq": stack(self.ddq, 7), "tip": stack(self.tip, 3), "aim": stack(self.aim, 3)}


class Follower:
    """Follows per-arm aims on ``driver`` one control cycle at a time (module docstring).

    ``trace[arm]`` keeps every cycle when ``record`` is true; :attr:`limit_use` the largest
    commanded joint velocity, acceleration and jerk so far as fractions of the limits (jerk:
    the change of the commanded acceleration over a cycle); ``ik_seconds`` and ``cycles``
    count the IK's wall time and the cycles run.
    """

    def __init__(self, driver: Driver, config: FollowConfig = FollowConfig(), arms=ARMS, record: bool = True):
        self.driver, self.config, self.arms, self.record = driver, config, tuple(arms), record
        self.motion = {arm: MotionConfig(dt=driver.control_period, limits=driver.motion_limits(arm)) for arm in self.arms}
        self.streamers: dict[str, OnlineStreamer] = {}
        self.trace = {arm: ArmTrace() for arm in self.arms}
        self.ik_seconds = 0.0
        self.cycles = 0
        self._goal: dict[str, np.ndarray | None] = {}
        self._goal_velocity: dict[str, np.ndarray] = {}
        self._goal_acceleration: dict[str, np.ndarray] = {}
        self.residual = {arm: np.zeros(3) for arm in self.arms}
        self.reconfigurations = 0
        self.limit_use = {"velocity": 0.0, "acceleration": 0.0, "jerk": 0.0}
        self._last_ddq: dict[str, np.ndarray] = {}
        self._retried: dict[str, tuple[int, np.ndarray]] = {}
        self.sync()

    def sync(self) -> None:
        """Take the driver's commanded joints as the streamers' state (at rest): after anything
        else moved the arms (a blocking :meth:`Driver.move`)."""
        for arm in self.arms:
            q, _ = self.driver.joint_state(arm)
            lower, upper = self.driver.joint_limits(arm)
            if arm in self.streamers:
                self.streamers[arm].reset(q)
            else:
                self.streamers[arm] = OnlineStreamer(q, self.motion[arm], lower, upper)
            self._goal[arm] = None
            self._goal_velocity[arm] = np.zeros(7)
            self._goal_acceleration[arm] = np.zeros(7)
            self._last_ddq.pop(arm, None)

    def at_rest(self, arm: str) -> bool:
        return self.streamers[arm].at_rest

    def cycle(self, aims: Mapping[str, Aim | None]) -> int:
        """Run one control cycle: each arm toward its aim, or braking without one (None or not
        named). Returns the wall clock (``time.time_ns()``) at which the joint commands were
        issued to the driver."""
        commands = {}
        for arm in self.arms:
            aim = aims.get(arm)
            streamer = self.streamers[arm]
            goal = self._goal_for(arm, aim) if aim is not None else None
            if goal is None:
                self._goal[arm] = None if aim is None else self._goal[arm]
                q, dq, ddq = streamer.brake()
            else:
                q, dq, ddq = streamer.track(goal, self._goal_velocity[arm], self._goal_acceleration[arm], self.config.horizon_s)
            commands[arm] = (q, dq)
            self._use(arm, dq, ddq)
        issued = time.time_ns()
        self.driver.servo(commands)
        self.cycles += 1
        if self.record:
            t = self.cycles * self.driver.control_period
            for arm in self.arms:
                tr = self.trace[arm]
                q, dq = commands[arm]
                tr.t.append(t)
                tr.q.append(q)
                tr.dq.append(dq)
                tr.ddq.append(self.streamers[arm].acceleration)
                tr.tip.append(self.driver.tip(arm))
                aim = aims.get(arm)
                tr.aim.append(np.full(3, np.nan) if aim is None else np.asarray(aim.position, dtype=float))
        return issued

    def _use(self, arm: str, dq: np.ndarray, ddq: np.ndarray) -> None:
        lim = self.motion[arm].limits
        use = self.limit_use
        use["velocity"] = max(use["velocity"], float((np.abs(dq) / lim.velocity).max()))
        use["acceleration"] = max(use["acceleration"], float((np.abs(ddq) / lim.acceleration).max()))
        last = self._last_ddq.get(arm)
        if last is not None:
            jerk = np.abs(ddq - last) / self.driver.control_period
            use["jerk"] = max(use["jerk"], float((jerk / lim.jerk).max()))
        self._last_ddq[arm] = ddq

    def _goal_for(self, arm: str, aim: Aim) -> np.ndarray | None:
        """The joint goal of ``aim``, updating the goal velocity and acceleration and
        :attr:`residual`: IK warm from the last goal (cold for the first); when the warm answer
        stays more than ``reconfigure_m`` off, a cold solve too (at most every ``retry_s`` of
        control time, or sooner once the aim moved ``retry_m``), taken if it gets closer; ruckig
        then carries the arm over to it within the limits."""
        previous = self._goal[arm]
        position = np.asarray(aim.position, dtype=float)
        t0 = time.perf_counter()
        sol = self.driver.solve_ik(arm, position, seed=previous)
        if previous is not None and sol.error > self.config.reconfigure_m and self._may_retry(arm, position):
            cold = self.driver.solve_ik(arm, position)
            self._retried[arm] = (self.cycles, position)
            if cold.error < sol.error - self.config.reconfigure_m / 2:
                sol = cold
                self.reconfigurations += 1
        self.ik_seconds += time.perf_counter() - t0
        if sol.error > self.config.ik_tolerance:
            self.trace[arm].unreachable += 1
        self.residual[arm] = np.zeros(3) if sol.tip is None else position - sol.tip
        goal = self.streamers[arm].clip(sol.q)
        if previous is not None:
            dt = self.driver.control_period
            alpha = dt / (self.config.velocity_smoothing_s + dt)
            velocity = (1 - alpha) * self._goal_velocity[arm] + alpha * (goal - previous) / dt
            accel = (velocity - self._goal_velocity[arm]) / dt
            self._goal_acceleration[arm] = (1 - alpha) * self._goal_acceleration[arm] + alpha * accel
            self._goal_velocity[arm] = velocity
        self._goal[arm] = goal
        return goal

    def _may_retry(self, arm: str, position: np.ndarray) -> bool:
        last = self._retried.get(arm)
        if last is None:
            return True
        cycles, where = last
        waited = (self.cycles - cycles) * self.driver.control_period >= self.config.retry_s
        return waited or float(np.linalg.norm(position - where)) >= self.config.retry_m

    def brake(self, max_s: float = 5.0) -> float:
        """Brake every arm to rest (cycles of :meth:`cycle` without aims); returns the
        simulated seconds it took."""
        n = 0
        limit = int(np.ceil(max_s / self.driver.control_period))
        while not all(self.at_rest(arm) for arm in self.arms) and n < limit:
            self.cycle({})
            n += 1
        return n * self.driver.control_period
