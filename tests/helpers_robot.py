"""A short real robot-data file for tests: the simulated Baxter (real pybullet, ruckig, a small
cloth) reaches over the towel, grasps, lifts, releases, while ``replay.robot_data.RobotData``
writes its robot side with two cameras; the driver's own states are kept beside it.

    run = robot_run(tmp_path / "robot.mcap")
    run.path, run.states, run.action
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from teleop_aog.replay.robot_data import RobotData, RobotDataConfig
from teleop_aog.robot.camera import CameraConfig
from teleop_aog.robot.driver import CartesianPath
from teleop_aog.robot.sim import PybulletBaxter, SimConfig

CAMERAS = ("head", "left_wrist")
SIZE = (64, 48)
CAMERA_HZ = 4.0
HZ = 30.0
LABEL = "bottom_left"


@dataclass
class RobotRun:
    path: Path
    states: list = field(default_factory=list)  # the driver's own RobotStates, sampled beside the writer's
    action: tuple[float, float, str] = (0.0, 0.0, "")
    summary: object = None
    gripper_open_m: float = 0.0


def robot_run(path: Path, *, nodes: int = 40, cameras=CAMERAS) -> RobotRun:
    run = RobotRun(path)
    config = RobotDataConfig(hz=HZ, cloth_hz=2.0, cameras=CameraConfig(cameras=tuple(cameras), hz=CAMERA_HZ,
                                                                      width=SIZE[0], height=SIZE[1]))
    with PybulletBaxter(SimConfig(garment="towel", nodes=nodes)) as driver:
        data = RobotData(path, config, metadata={"task": "fold the towel", "source": "test"})
        data.attach(driver)
        driver.add_observer(run.states.append, 1.0 / HZ)
        corner = driver.workspace.world_from_garment.apply(np.array([[-0.2, -0.2, 0.012]]))
        driver.move({"left": CartesianPath(corner + [0.0, 0.0, 0.08])})
        t0 = driver.state(links=False).time_s
        driver.move({"left": CartesianPath(corner)})
        driver.grasp("left")
        driver.move({"left": CartesianPath(corner + [0.1, 0.1, 0.1])})
        driver.release("left")
        t1 = driver.state(links=False).time_s
        driver.wait(0.2)
        data.action(t0, t1, LABEL)
        driver.remove_observer(run.states.append)
        run.summary = data.close()
        run.gripper_open_m = max(abs(j.upper) for j in driver.robot.finger_joints["left"])
    run.action = (t0, t1, LABEL)
    return run
