"""Online control: ruckig with a new target every cycle (robot.motion.OnlineStreamer), its safe
stop, the time-optimal pace of a path (path_rates), differential IK (ArmIk.track), and the
Cartesian follower on the real simulated Baxter (robot.follow)."""

import numpy as np

from teleop_aog.robot.diffik import DifferentialIk
from teleop_aog.robot.follow import Aim, FollowConfig, Follower
from teleop_aog.robot.ik import ArmIk
from teleop_aog.robot.motion import MotionConfig, MotionLimits, OnlineStreamer, path_rates, stopping_time

DT = 1.0 / 160.0


def _derivatives(q: np.ndarray, dt: float):
    v = np.diff(q, axis=0) / dt
    a = np.diff(v, axis=0) / dt
    return v, a, np.diff(a, axis=0) / dt


def _within(samples: np.ndarray, limit: np.ndarray, slack: float = 1e-6) -> bool:
    return bool((np.abs(samples) <= limit * (1 + slack) + 1e-9).all())


def test_random_targets_every_cycle_stay_within_every_limit():
    cfg = MotionConfig(dt=DT)
    lim = cfg.limits
    rng = np.random.default_rng(5)
    lower, upper = -np.full(7, 2.0), np.full(7, 2.0)
    s = OnlineStreamer(np.zeros(7), cfg, lower, upper)
    qs, dqs, ddqs = [], [], []
    for k in range(800):  # a new, jumping target every 20 cycles and random target velocities
        if k % 20 == 0:
            goal, vel = rng.uniform(-3, 3, 7), rng.uniform(-3, 3, 7)
        q, dq, ddq = s.track(goal, vel, None, None if k % 2 else 0.05)
        qs.append(q), dqs.append(dq), ddqs.append(ddq)
    q, dq, ddq = np.array(qs), np.array(dqs), np.array(ddqs)
    assert _within(dq, lim.velocity) and _within(ddq, lim.acceleration)
    assert _within(np.diff(ddq, axis=0) / DT, lim.jerk)
    assert (q >= lower - 1e-9).all() and (q <= upper + 1e-9).all()  # targets clipped into the limits


def test_a_moving_target_within_the_limits_is_tracked_closely():
    cfg = MotionConfig(dt=DT)
    t = np.arange(0, 6, DT)
    ref = 0.5 * np.sin(2 * t)[:, None] * np.ones(7)
    vel, acc = 1.0 * np.cos(2 * t)[:, None] * np.ones(7), -2.0 * np.sin(2 * t)[:, None] * np.ones(7)
    s = OnlineStreamer(ref[0], cfg)
    s._inp.current_velocity = vel[0].tolist()  # start on the reference
    out = np.array([s.track(ref[k + 1], vel[k + 1], acc[k + 1])[0] for k in range(len(t) - 1)])
    assert np.abs(out - ref[1:]).max() < 2e-3


def test_brake_stops_within_the_limits_and_the_bound():
    cfg = MotionConfig(dt=DT)
    s = OnlineStreamer(np.zeros(7), cfg)
    for _ in range(60):
        s.track(np.full(7, 3.0))
    assert np.abs(s.velocity).max() > 1.0  # moving fast
    bound = stopping_time(s.velocity, s.acceleration, cfg.limits)
    qs, n = [s.position], 0
    while not s.at_rest:
        qs.append(s.brake()[0])
        n += 1
        assert n * DT <= bound + DT
    v, a, j = _derivatives(np.array(qs), DT)
    assert _within(a[1:], cfg.limits.acceleration, 1e-3) and _within(j[2:], cfg.limits.jerk, 1e-3)
    assert np.abs(s.brake()[1]).max() == 0.0  # at rest it holds still


def test_path_rates_slow_a_path_exactly_where_a_limit_binds():
    limits = MotionLimits(np.full(1, 1.0), np.full(1, 4.0), np.full(1, 40.0))
    tau = np.arange(0, 4, 0.005)
    ramp = 1 / (1 + np.exp(-(tau - 1.5) / 0.05)) - 1 / (1 + np.exp(-(tau - 2.5) / 0.05))
    speed = 0.5 + 2.0 * ramp  # the middle second is 2.5x faster than the joint may move
    q = np.concatenate([[0.0], np.cumsum(0.5 * (speed[1:] + speed[:-1]) * np.diff(tau))])[:, None]
    rates = path_rates(q, tau, limits, fraction=1.0, jerk_fraction=100.0, smooth_s=0.0)
    fast, slow = (tau > 1.8) & (tau < 2.2), (tau < 0.8) | (tau > 3.4)
    assert np.allclose(rates.rate[fast], 1.0 / 2.5, rtol=0.02)
    assert np.allclose(rates.rate[slow], 1.0)
    assert set(rates.binding[fast]) == {"velocity"}
    # played at those rates (dtau/dt = rate), the joint keeps within its limits
    from scipy.interpolate import CubicSpline

    path, dt = CubicSpline(tau, q[:, 0]), 2e-3
    t_tau, played = 0.0, []
    while t_tau < tau[-1]:
        played.append(path(t_tau))
        t_tau += dt * np.interp(t_tau, tau, rates.rate)
    v, a, _ = _derivatives(np.array(played)[:, None], dt)
    assert np.abs(v).max() <= 1.0 * 1.01 and np.abs(a).max() <= 4.0 * 1.05


def test_differential_ik_follows_a_path_smoothly_and_restores_the_state(robot):
    ik = DifferentialIk(robot, "left", ArmIk(robot, "left").neutral())
    saved = ik._current()
    s = np.linspace(0, 1, 200)
    path = np.column_stack([0.45 + 0.25 * s, 0.15 + 0.1 * np.sin(3 * s), -0.10 + 0.05 * s])
    seed, qs = ik.neutral, []
    for x in path:
        sol = ik.track(x, seed, iterations=200 if not qs else 30)
        assert sol.error < 1e-4
        np.testing.assert_allclose(sol.tip, x, atol=1e-4)
        approach = ik.approach_axis(sol.q)
        assert approach[2] < -0.99  # pointing down
        qs.append(seed := sol.q)
    np.testing.assert_array_equal(ik._current(), saved)
    steps = np.abs(np.diff(np.array(qs), axis=0)).max(axis=1)
    assert steps.max() < 0.05  # 1.6 mm apart on the path: no jump across the redundancy
    far = ik.track(np.array([1.6, 0.2, 0.0]), qs[-1])  # out of reach: the closest pose, reported
    assert far.error > 0.3


def test_follower_tracks_a_moving_target_and_brakes_within_limits():
    from teleop_aog.robot.sim import PybulletBaxter, SimConfig

    with PybulletBaxter(SimConfig(garment="towel", dt=DT, nodes=120)) as d:
        f = Follower(d, FollowConfig(horizon_s=0.05))
        centre = d.workspace.world_from_garment.apply([-0.15, 0.0, 0.08])

        def pos(t):  # a 0.1 m/s circle of 8 cm radius, its speed ramped in over 1 s
            u = max(t - 1.0, 0.0)
            a = 0.1 / 0.08 * (u - (1 - np.exp(-u)))
            return centre + 0.08 * np.array([np.cos(a), np.sin(a), 0.0])

        errors = []
        for k in range(int(4.0 / DT)):
            t = k * DT
            f.cycle({"left": Aim(pos(t + 0.05))})
            errors.append(np.linalg.norm(d.tip("left") - pos(t + DT)))
        assert np.median(errors[int(2.5 / DT):]) < 0.002
        moving = np.abs(f.streamers["left"].velocity).max()
        stopped_in = f.brake()
        assert moving > 0.05 and f.at_rest("left")
        assert stopped_in <= stopping_time(np.full(7, 1.5), np.full(7, 4.0), f.motion["left"].limits) + DT
        assert f.limit_use["velocity"] <= 1.0 + 1e-6 and f.limit_use["acceleration"] <= 1.0 + 1e-6
        assert f.limit_use["jerk"] <= 1.0 + 1e-3
        tr = f.trace["left"].arrays()
        assert len(tr["t"]) == f.cycles and np.isnan(tr["aim"][-1]).all()  # braking cycles have no aim
