"""robot.sim_process: the world stepped in a child process, one cycle behind the controller,
steps as the same world in this process would; observers, errors and a dead child."""

import os
import signal

import numpy as np
import pytest

from teleop_aog.robot.driver import CartesianPath
from teleop_aog.robot.errors import RobotError
from teleop_aog.robot.follow import Aim, Follower
from teleop_aog.robot.sim import PybulletBaxter, SimConfig
from teleop_aog.robot.sim_process import ProcessBaxter

CONFIG = SimConfig(garment="towel", dt=1.0 / 120.0, nodes=80)


def _corner_fold(driver) -> tuple[list, int, int]:
    """Follow the left fingertip down onto the towel's corner, grasp, lift 10 cm, release;
    returns the commands issued per cycle and the cycles of the grasp and the release."""
    corner = driver.state(links=False).cloth_vertices[driver.cloth_model().keypoints["bottom_left"]]
    follower = Follower(driver, arms=("left",))
    start = driver.tip("left")
    low = corner + [0.0, 0.0, driver.config.grasp_height]
    grasp_at, release_at = 240, 420
    for k in range(480):
        if k < 200:
            aim = start + (low - start) * min(k / 160, 1.0)
        elif k < grasp_at:
            aim = low
        else:
            aim = low + [0.0, 0.0, 0.10 * min((k - grasp_at) / 120, 1.0)]
        if k == grasp_at:
            driver.grasp("left")
        if k == release_at:
            driver.release("left")
        follower.cycle({"left": Aim(aim)})
    tr = follower.trace["left"]
    return list(zip(tr.q, tr.dq)), grasp_at, release_at


def test_the_world_in_its_own_process_steps_exactly_as_in_this_one():
    with PybulletBaxter(CONFIG) as here:
        commands, grasp_at, release_at = _corner_fold(here)
        kp = here.mesh.keypoints["bottom_left"]
        expected = here.state(links=False)
    with PybulletBaxter(CONFIG) as again:  # the same commands, replayed, on the same world
        for k, (q, dq) in enumerate(commands):
            if k == grasp_at:
                held = again.grasp("left")
            if k == release_at:
                again.release("left")
            again.servo({"left": (q, dq)})
        replayed = again.state(links=False)
    with ProcessBaxter(CONFIG) as apart:
        assert apart.connected and apart.pid != os.getpid()
        for k, (q, dq) in enumerate(commands):
            if k == grasp_at:
                held_apart = apart.grasp("left")
            if k == release_at:
                lifted = apart.state(links=False).cloth_vertices[kp]
                apart.release("left")
            apart.servo({"left": (q, dq)})
        got = apart.state(links=False)
        assert np.allclose(apart.tip("left"), got.tips["left"], atol=1e-3)  # the model is where the world is
    assert held and held_apart == held  # the grasp held cloth, the same nodes
    assert lifted[2] > expected.cloth_vertices[kp, 2] + 0.05  # the corner came up with the gripper
    assert np.array_equal(replayed.cloth_vertices, expected.cloth_vertices)  # pybullet replays exactly
    assert got.time_s == pytest.approx(expected.time_s)
    assert np.array_equal(got.cloth_vertices, expected.cloth_vertices)


def test_observers_get_the_childs_states_at_their_period_and_errors_come_back():
    with ProcessBaxter(CONFIG) as d:
        states = []
        d.add_observer(states.append, 0.1)
        q, _ = d.joint_state("right")
        for _ in range(120):
            d.servo({"right": (q, np.zeros(7))})
        d.remove_observer(states.append)
        times = np.array([s.time_s for s in states])
        assert len(states) == 11 and np.allclose(np.diff(times), 0.1, atol=1e-6)
        assert all(len(s.cloth_vertices) == len(d.cloth_model().rest_xy) for s in states)
        slow, fast = [], []  # a faster observer beside a slower one: each at its own period
        d.add_observer(slow.append, 0.1)
        d.add_observer(fast.append, 0.05)
        for _ in range(60):
            d.servo({"right": (q, np.zeros(7))})
        d.remove_observer(fast.append)  # the last step's state comes with the next answer
        d.remove_observer(slow.append)
        for got, period in ((slow, 0.1), (fast, 0.05)):
            assert np.allclose(np.diff([s.time_s for s in got]), period, atol=1e-6), (period, [s.time_s for s in got])
        assert len(fast) == 11 and len(slow) == 6
        tip = d.tip("left")
        far = CartesianPath(np.array([[2.0, 0.6, 0.0], [2.1, 0.6, 0.0]]))
        with pytest.raises(RobotError, match="reach"):  # the move is planned, and refused, in the child
            d.move({"left": far})
        d.wait(0.05)  # still answers after an error, the arm where it was
        assert np.allclose(d.state(links=False).tips["left"], tip, atol=1e-3) and np.array_equal(d.tip("left"), tip)


def test_a_world_process_that_dies_is_an_error_naming_its_exit_code_and_ignores_ctrl_c():
    d = ProcessBaxter(CONFIG)
    with d:
        os.kill(d.pid, signal.SIGINT)  # Ctrl-C goes to the process group: the world carries on
        d.wait(0.05)
        os.kill(d.pid, signal.SIGKILL)
        q, _ = d.joint_state("left")
        with pytest.raises(RobotError, match=r"world process died \(exit code -9\)"):
            for _ in range(3):
                d.servo({"left": (q, np.zeros(7))})
    assert not d.connected


def test_the_kinematic_world_is_baxter_alone_and_cannot_be_a_world_process():
    import dataclasses

    from scipy.spatial.transform import RigidTransform

    kinematic = dataclasses.replace(CONFIG, world="kinematic")
    with PybulletBaxter(kinematic) as k:
        tip = k.tip("left")
        sol = k.solve_ik("left", tip + [0.0, 0.0, -0.05])
        k.servo({"left": (sol.q, np.zeros(7))})
        assert np.linalg.norm(k.tip("left") - (tip + [0.0, 0.0, -0.05])) < 0.002  # the arm moves
        state = k.state(links=False)
        assert state.cloth_vertices.shape == (0, 3) and len(k.cloth_model().rest_xy) > 0
        assert k.grasp("left") == () and k.release("left") == ()
        with pytest.raises(RobotError, match="no cloth"):
            k.nudge(RigidTransform.identity())
    with pytest.raises(RobotError, match="needs a world with a cloth"):
        ProcessBaxter(kinematic)
