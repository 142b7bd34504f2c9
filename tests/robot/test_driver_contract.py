"""The ``Driver`` contract (robot/driver.py), the same assertions over every driver: the
in-process simulated Baxter (robot/sim.py), the world in a child process (robot/sim_process.py)
and the fault injector with no fault armed (replay/faults.py) around a simulated Baxter.

Lifecycle, state, the cloth's layout, moving along a path and arriving, refusing what it cannot
reach before moving, grasp and release, waiting, going home, one control cycle at a time (IK,
joint and motion limits, servo) and observers at their period. Bad input is a RobotError. A
small cloth and short paths keep it quick."""

import numpy as np
import pytest

from teleop_aog.replay.faults import FaultConfig, FaultyDriver
from teleop_aog.robot.driver import ARMS, CartesianPath, ClothModel, Driver, MoveReport, RobotState
from teleop_aog.robot.errors import RobotError
from teleop_aog.robot.sim import PybulletBaxter, SimConfig
from teleop_aog.robot.sim_process import ProcessBaxter

CONFIG = SimConfig(garment="towel", dt=1.0 / 120.0, nodes=80, settle_s=0.2)
#: How close a move must end to its last point, m.
ARRIVE_M = 0.003

DRIVERS = {
    "sim": lambda: PybulletBaxter(CONFIG),
    "process": lambda: ProcessBaxter(CONFIG),
    "faults": lambda: FaultyDriver(PybulletBaxter(CONFIG), FaultConfig()),
}


@pytest.fixture(scope="module", params=sorted(DRIVERS))
def make(request):
    """A function making an unconnected driver of one kind."""
    return DRIVERS[request.param]


@pytest.fixture(scope="module")
def driver(make):
    """A connected driver of the kind, shared by the module's tests (each leaves the arms home);
    at the end, disconnecting twice is safe."""
    with make() as d:
        assert d.connected
        yield d
    assert not d.connected
    d.disconnect()
    assert not d.connected


@pytest.fixture(scope="module")
def rest(driver):
    """The fingertips where the driver came up (home)."""
    return {arm: driver.tip(arm).copy() for arm in ARMS}


def test_is_a_driver_that_refuses_calls_unconnected(make, driver):
    d = make()  # (the module's ``driver`` connects and disconnects one of the kind)
    assert isinstance(d, Driver) and not d.connected
    assert d.workspace is not None and d.garment is not None and d.garment.name == "towel"
    for call in (d.state, d.cloth_model, lambda: d.wait(0.1), lambda: d.grasp("left"), lambda: d.joint_state("left")):
        with pytest.raises(RobotError, match="connect"):
            call()
    d.disconnect()  # safe unconnected
    assert not d.connected and driver.connected


def test_state_is_plain_numpy_over_every_joint_link_arm_and_cloth_node(driver):
    s = driver.state()
    assert isinstance(s, RobotState) and np.isfinite(s.time_s)
    assert len(s.joint_names) == len(s.joint_positions) == len(s.joint_velocities) > 14
    assert s.link_poses.shape == (len(s.link_names), 7)
    assert set(s.tips) == set(ARMS) and all(s.tips[arm].shape == (3,) for arm in ARMS)
    assert s.cloth_vertices.ndim == 2 and s.cloth_vertices.shape[1] == 3 and np.isfinite(s.cloth_vertices).all()
    assert s.cloth_triangles.shape[1] == 3 and s.cloth_triangles.max() < len(s.cloth_vertices)
    assert s.grasped == {arm: () for arm in ARMS}
    light = driver.state(links=False)
    assert light.time_s == s.time_s and len(light.joint_positions) == len(s.joint_positions)
    for arm in ARMS:
        assert np.allclose(s.tips[arm], driver.tip(arm), atol=1e-3)


def test_cloth_model_is_the_flat_layout_of_the_states_nodes(driver):
    model = driver.cloth_model()
    n = len(driver.state(links=False).cloth_vertices)
    assert isinstance(model, ClothModel) and model.rest_xy.shape == (n, 2)
    assert model.triangles.shape[1] == 3 and model.triangles.max() < n
    assert {"bottom_left", "bottom_right"} <= set(model.keypoints) and all(0 <= i < n for i in model.keypoints.values())


def test_move_goes_along_the_path_within_the_limits_and_arrives(driver, rest):
    start = rest["right"]
    end = start + [0.05, -0.04, -0.05]
    mid = (start + end) / 2 + [0.0, 0.0, 0.02]
    t0 = driver.state(links=False).time_s
    report = driver.move({"right": CartesianPath(np.array([start, mid, end]), speed=0.3)})
    assert isinstance(report, MoveReport) and set(report.arms) == {"right"}
    motion = report.arms["right"]
    limits = driver.motion_limits("right")
    assert len(motion.t) == len(motion.q) == len(motion.tip) > 1
    assert (np.abs(motion.dq) <= limits.velocity + 1e-9).all() and (np.abs(motion.ddq) <= limits.acceleration + 1e-9).all()
    assert motion.deviation() < 0.005
    assert np.linalg.norm(driver.tip("right") - end) < ARRIVE_M
    assert np.linalg.norm(driver.state(links=False).tips["right"] - end) < ARRIVE_M
    assert np.linalg.norm(driver.tip("left") - rest["left"]) < 1e-3  # the other arm held still
    assert driver.state(links=False).time_s > t0
    driver.home(["right"])
    assert np.linalg.norm(driver.tip("right") - rest["right"]) < ARRIVE_M


def test_both_arms_move_together(driver, rest):
    ends = {arm: rest[arm] + [0.0, 0.0, -0.04] for arm in ARMS}
    report = driver.move({arm: CartesianPath(np.array([rest[arm], ends[arm]])) for arm in ARMS})
    assert set(report.arms) == set(ARMS)
    for arm in ARMS:
        assert np.linalg.norm(driver.tip(arm) - ends[arm]) < ARRIVE_M
    driver.home()
    for arm in ARMS:
        assert np.linalg.norm(driver.tip(arm) - rest[arm]) < ARRIVE_M


def test_out_of_reach_and_unknown_arms_are_refused_before_anything_moves(driver):
    before = driver.state(links=False).joint_positions
    with pytest.raises(RobotError, match="reach"):
        driver.move({"left": CartesianPath(np.array([[2.0, 0.6, 0.0], [2.1, 0.6, 0.0]]))})
    with pytest.raises(RobotError, match="unknown arm"):
        driver.move({"middle": CartesianPath(np.array([driver.tip("left")]))})
    with pytest.raises(RobotError, match="unknown arm"):
        driver.servo({"middle": (np.zeros(7), np.zeros(7))})
    with pytest.raises(RobotError, match="period"):
        driver.add_observer(lambda state: None, 0.0)
    driver.wait(0.02)  # still answers after the errors
    assert np.allclose(driver.state(links=False).joint_positions, before, atol=1e-6)


def test_bad_paths_are_robot_errors():
    with pytest.raises(RobotError, match="shape"):
        CartesianPath(np.zeros((2, 2)))
    with pytest.raises(RobotError, match="non-finite"):
        CartesianPath(np.array([[0.0, 0.0, np.nan]]))
    with pytest.raises(RobotError, match="speed"):
        CartesianPath(np.zeros((1, 3)), speed=0.0)


def test_grasp_holds_the_corner_it_lifts_and_release_lets_exactly_it_go(driver):
    kp = driver.cloth_model().keypoints["bottom_left"]
    corner = driver.state(links=False).cloth_vertices[kp]
    low = corner + [0.0, 0.0, CONFIG.grasp_height]
    driver.move({"left": CartesianPath(np.array([low + [0.0, 0.0, 0.06], low]))})
    nodes = driver.grasp("left")
    assert kp in nodes and all(isinstance(n, int) for n in nodes)
    assert driver.state(links=False).grasped == {"left": nodes, "right": ()}
    with pytest.raises(RobotError, match="already closed"):
        driver.grasp("left")
    driver.move({"left": CartesianPath(np.array([low, low + [0.0, 0.0, 0.06]]))})
    assert driver.state(links=False).cloth_vertices[kp, 2] > corner[2] + 0.04  # the corner came up with it
    assert driver.release("left") == nodes
    assert driver.state(links=False).grasped == {arm: () for arm in ARMS}
    driver.home(["left"])
    driver.wait(0.3)
    assert driver.state(links=False).cloth_vertices[kp, 2] < corner[2] + 0.03  # it fell: nothing holds it


def test_the_grasp_radius_is_the_worlds(driver):
    assert driver.grasp_radius == CONFIG.grasp_radius > 0


def test_a_grasp_over_the_bare_table_holds_nothing(driver):
    spot = driver.workspace.world_from_garment.apply([-0.30, 0.30, CONFIG.grasp_height])  # beside the towel
    driver.move({"left": CartesianPath(np.array([spot + [0.0, 0.0, 0.05], spot]))})
    assert driver.grasp("left") == ()
    assert driver.release("left") == ()
    driver.home(["left"])


def test_wait_advances_the_clock_and_holds_still(driver):
    t0, q0 = driver.state(links=False).time_s, driver.state(links=False).joint_positions
    driver.wait(0.25)
    s = driver.state(links=False)
    assert s.time_s == pytest.approx(t0 + 0.25, abs=driver.control_period + 1e-9)
    assert np.allclose(s.joint_positions, q0, atol=1e-3)


def test_joint_and_motion_limits_bound_the_commanded_joints(driver):
    for arm in ARMS:
        lower, upper = driver.joint_limits(arm)
        q, dq = driver.joint_state(arm)
        assert lower.shape == upper.shape == q.shape == dq.shape == (7,)
        assert (lower < upper).all() and (lower - 1e-6 <= q).all() and (q <= upper + 1e-6).all()
        limits = driver.motion_limits(arm)
        for bound in (limits.velocity, limits.acceleration, limits.jerk):
            assert (np.asarray(bound) > 0).all()


def test_servo_steps_one_control_period_toward_an_ik_answer(driver, rest):
    assert 0 < driver.control_period <= 0.02
    target = rest["left"] + [0.0, 0.0, -0.03]
    sol = driver.solve_ik("left", target)
    assert sol.q.shape == (7,) and sol.error < 0.002 and np.linalg.norm(sol.tip - target) < 0.002
    warm = driver.solve_ik("left", target, seed=sol.q)
    assert np.abs(warm.q - sol.q).max() < 0.05  # warm: stays near its seed
    q0, _ = driver.joint_state("left")
    t0 = driver.state(links=False).time_s
    steps = 60
    for k in range(1, steps + 1):  # a straight joint-space ramp, slow enough for every limit
        q = q0 + (sol.q - q0) * (k / steps)
        driver.servo({"left": (q, (sol.q - q0) / (steps * driver.control_period))})
    driver.servo({"left": (sol.q, np.zeros(7))})
    assert np.allclose(driver.joint_state("left")[0], sol.q)
    assert np.linalg.norm(driver.tip("left") - target) < ARRIVE_M
    assert np.linalg.norm(driver.state(links=False).tips["left"] - target) < ARRIVE_M
    assert driver.state(links=False).time_s == pytest.approx(t0 + (steps + 1) * driver.control_period, abs=1e-6)
    driver.home(["left"])


def test_observers_hear_the_state_now_then_at_their_period_and_nothing_after_removal(driver):
    seen = []
    driver.add_observer(seen.append, 0.1)
    assert len(seen) == 1 and isinstance(seen[0], RobotState)
    driver.wait(0.5)
    driver.remove_observer(seen.append)
    count = len(seen)
    driver.wait(0.2)
    times = [s.time_s for s in seen]
    assert len(seen) == count and count in (6, 7)
    assert np.allclose(np.diff(times[:6]), 0.1, atol=driver.control_period + 1e-9)
    assert times[-1] <= times[0] + 0.5 + 1e-9
    assert seen[0].cloth_vertices.shape == driver.state(links=False).cloth_vertices.shape
