"""Baxter description, IK and ruckig streaming on a real pybullet DIRECT client."""

import xml.etree.ElementTree as ET

import numpy as np
import pybullet as p
import pytest

from teleop_aog.robot import baxter
from teleop_aog.robot.driver import ARMS
from teleop_aog.robot.errors import RobotError
from teleop_aog.robot.ik import ArmIk
from teleop_aog.robot.motion import JointStreamer, MotionConfig, sample_path, smooth_joint_path, time_path


def _tip(robot, arm, q):
    for joint, angle in zip(robot.arm_joints[arm], q):
        p.resetJointState(robot.body, joint.index, float(angle), physicsClientId=robot.client)
    return np.array(p.getLinkState(robot.body, robot.ee_link[arm], computeForwardKinematics=True,
                                   physicsClientId=robot.client)[4])


def test_patched_urdf_and_joint_table(robot):
    text = baxter.urdf_path().read_text()
    assert "package://" not in text
    meshes = [m.get("filename") for m in ET.fromstring(text).iter("mesh")]
    assert meshes and all(baxter.Path(f).is_file() for f in meshes)
    limits = {j.get("name"): j.find("limit") for j in ET.fromstring(text).iter("joint") if j.find("limit") is not None}
    for arm in ARMS:
        joints = robot.arm_joints[arm]
        assert [j.name for j in joints] == [f"{arm}_{n}" for n in baxter.ARM_JOINTS]
        for j in joints:
            assert j.lower == pytest.approx(float(limits[j.name].get("lower")))
            assert j.upper == pytest.approx(float(limits[j.name].get("upper")))
        assert [j.velocity for j in joints] == list(baxter.VELOCITY_LIMITS)
    assert len(robot.joints) == 19  # head pan, 14 arm joints, 4 fingers


def test_missing_description_names_the_package(tmp_path, monkeypatch):
    monkeypatch.setenv("TELEOP_ROBOT_DESCRIPTION", str(tmp_path))
    with pytest.raises(RobotError, match="example-robot-data"):
        baxter.urdf_path()


@pytest.mark.parametrize("arm", ARMS)
def test_ik_reaches_table_targets_within_limits(robot, arm):
    solver = ArmIk(robot, arm)
    sign = 1.0 if arm == "left" else -1.0
    rng = np.random.default_rng(3)
    targets = np.column_stack([rng.uniform(0.35, 0.78, 12), sign * rng.uniform(0.05, 0.40, 12),
                               rng.uniform(-0.14, -0.05, 12)])
    for target in targets:
        sol = solver.solve_path(target[None])
        q = sol.q[0]
        assert (q >= solver.lower - 1e-9).all() and (q <= solver.upper + 1e-9).all()
        assert np.linalg.norm(_tip(robot, arm, q) - target) < 0.002


def test_unreachable_target_is_reported(robot):
    solver = ArmIk(robot, "left")
    with pytest.raises(RobotError, match=r"unreachable: best \d+\.\d cm off"):
        solver.solve_path(np.array([[1.40, 0.30, -0.10]]))


def _fold_arc_joint_path(robot, arm="left"):
    """IK of a half-ellipse fold arc over the towel (world frame), 1 cm apart."""
    theta = np.linspace(0.0, np.pi, 60)
    start, end = np.array([0.36, 0.24]), np.array([0.74, 0.24])
    xy = (start + end) / 2 - np.outer(np.cos(theta), (end - start) / 2)
    points = np.column_stack([xy, -0.138 + 0.095 * np.sin(theta)])
    return points, ArmIk(robot, arm).solve_path(points).q


def test_streamed_fold_arc_respects_limits_and_tracks_the_path(robot):
    cfg = MotionConfig()
    points, q = _fold_arc_joint_path(robot)
    reference = sample_path(q, time_path(q, points, cfg), cfg.dt)
    streamer = JointStreamer(q[0], cfg)
    out = list(streamer.follow(reference))
    qs, dqs, ddqs = (np.array([o[k] for o in out]) for k in range(3))
    lim = cfg.limits
    assert (np.abs(dqs) <= lim.velocity + 1e-9).all()
    assert (np.abs(ddqs) <= lim.acceleration + 1e-9).all()
    jerk = np.diff(np.vstack([np.zeros(7), ddqs]), axis=0) / cfg.dt
    assert (np.abs(jerk) <= lim.jerk * (1 + 1e-6)).all()
    # joint tracking within 1 mrad, fingertip within 3 mm of the requested arc
    assert np.abs(qs[: len(reference) - 1] - reference[1:]).max() < 1e-3
    assert np.allclose(qs[-1], q[-1], atol=1e-6)
    tips = np.array([_tip(robot, "left", row) for row in qs[::4]])
    from teleop_aog.robot.driver import polyline_distance

    assert polyline_distance(tips, points).max() < 0.003


def test_too_fast_reference_is_slowed_to_the_limits(robot):
    """Raw IK timing beyond Baxter's limits: ruckig lags instead of exceeding them."""
    cfg = MotionConfig()
    points, q = _fold_arc_joint_path(robot)
    reference = sample_path(q, 0.3 * time_path(q, points, cfg), cfg.dt)
    raw_speed = np.abs(np.diff(reference, axis=0)).max(axis=0) / cfg.dt
    assert (raw_speed > cfg.limits.velocity).any()
    out = list(JointStreamer(q[0], cfg).follow(reference))
    dqs = np.array([o[1] for o in out])
    ddqs = np.array([o[2] for o in out])
    assert (np.abs(dqs) <= cfg.limits.velocity + 1e-9).all()
    assert (np.abs(ddqs) <= cfg.limits.acceleration + 1e-9).all()
    assert np.allclose(out[-1][0], q[-1], atol=1e-6)


def test_smoothing_a_kinked_joint_path_shortens_its_timing_and_keeps_its_ends(robot):
    """A 0.15 rad wrist-roll step (an IK yaw drift) in a fold arc: the jerk-limited timing of
    the raw path is several times its speed-limited one; smoothed, most of that goes, the end
    points stay exact and the joints move less than 0.1 rad."""
    cfg = MotionConfig(dt=1 / 160)
    points, q = _fold_arc_joint_path(robot)
    kinked = q.copy()
    kinked[len(q) * 3 // 4:, 6] += 0.15
    smooth = smooth_joint_path(kinked, 0.02)
    assert np.array_equal(smooth[0], kinked[0]) and np.array_equal(smooth[-1], kinked[-1])
    assert np.abs(smooth - kinked).max() < 0.1
    raw_t, smooth_t = time_path(kinked, None, cfg), time_path(smooth, None, cfg)
    assert smooth_t < 0.6 * raw_t, (raw_t, smooth_t)
    assert smooth_joint_path(kinked[:5], 0.02) is not None and np.array_equal(smooth_joint_path(kinked[:5], 0.02), kinked[:5])


def test_streamer_survives_a_failed_time_synchronization():
    """A state seen on a learned sleeve fold, 0.5 mrad from a target at rest, where community
    ruckig's time synchronization raises ("error in step 2 ... for t sync"): the streamer's
    last fallback plans the joints unsynchronized for that cycle."""
    cfg = MotionConfig(dt=0.00625)
    streamer = JointStreamer(np.zeros(7), cfg)
    # repr-exact: the failure is a numerical corner, 16 printed digits miss it
    streamer._inp.current_position = [0.9154122717016582, -0.5683542754295925, -0.3078576361804595, 1.4965182062651494,
                                      0.4041338686542747, 0.7063177036971794, 2.7873206885887463]
    streamer._inp.current_velocity = [-0.010243714619887805, 0.028125000000000656, 0.012677648750156681,
                                      -0.019651313910615018, 0.011435655521330912, -0.02658784467316742,
                                      -0.004036059599758693]
    streamer._inp.current_acceleration = [0.0, -1.4999999999999538, 0.0, 0.3356161396250817, 0.0, 0.0, 0.0]
    streamer._inp.target_position = [0.9151920615623742, -0.5680027129295924, -0.3076079225425909, 1.496207754695651,
                                     0.40442598115463757, 0.7058053669842215, 2.787198003955506]
    streamer._inp.target_velocity = [0.0] * 7
    streamer._inp.target_acceleration = [0.0] * 7
    from ruckig import Result, RuckigError, Synchronization

    with pytest.raises(RuckigError, match="t sync"):  # what community ruckig does with it
        streamer._otg.update(streamer._inp, streamer._out)
    assert streamer._update() == Result.Working
    assert streamer._inp.synchronization == Synchronization.Time  # for the next cycles


def test_one_cache_rule_for_robot_and_replay(tmp_path, monkeypatch):
    from teleop_aog.utils.cache import cache_dir, cache_root
    from teleop_aog.viewer import meshes

    assert meshes.cache_root is cache_root  # replay keeps its rerun meshes under the same rule
    monkeypatch.delenv("TELEOP_CACHE", raising=False)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    assert cache_root() == tmp_path / "xdg" / "teleop-aog"
    monkeypatch.setenv("TELEOP_CACHE", str(tmp_path / "explicit"))
    assert cache_root() == tmp_path / "explicit" and not cache_root().exists()
    assert cache_dir("robot") == tmp_path / "explicit" / "robot" and (tmp_path / "explicit" / "robot").is_dir()
    assert baxter.urdf_path().parent == tmp_path / "explicit" / "robot"
