"""The Baxter description: find the example-robot-data files, write a URDF with every
``package://`` path resolved into a cache directory, load it into a pybullet client with a
fixed base, and give the arm joint table (names, indices, limits from the URDF).

Frame (docs/robot.md "Frames"): the torso origin is the pybullet world origin, +x forward, +z up; the
pedestal is part of the URDF. End-effector links ``left_gripper`` / ``right_gripper`` sit at
the fingertips with the approach axis +z.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from teleop_aog.robot._quiet import quiet_stdout
from teleop_aog.robot.driver import ARMS
from teleop_aog.robot.errors import RobotError
from teleop_aog.utils.cache import cache_dir

PACKAGE = "example-robot-data"
_PACKAGE_URI = "package://example-robot-data/robots/baxter_description/"
ARM_JOINTS = ("s0", "s1", "e0", "e1", "w0", "w1", "w2")
#: Baxter's rated joint speeds (rad/s): shoulder and elbow 1.5, wrist 4.0 (docs/design.md).
VELOCITY_LIMITS = np.array([1.5, 1.5, 1.5, 1.5, 4.0, 4.0, 4.0])


def description_dir() -> Path:
    """Directory of ``baxter_description`` inside the installed example-robot-data package.

    Raises
    ------
    RobotError
        If the package or its URDF is not installed.
    """
    import sysconfig

    env = os.environ.get("TELEOP_ROBOT_DESCRIPTION")
    if env:  # explicit override (also how tests point at a tree with missing files)
        return _check_description(Path(env))
    candidates = [Path(sysconfig.get_paths()[k]) / "cmeel.prefix" for k in ("purelib", "platlib")]
    for prefix in candidates:
        d = prefix / "share" / "example-robot-data" / "robots" / "baxter_description"
        if (d / "urdf" / "baxter.urdf").is_file():
            return d
    raise RobotError(
        f"Baxter description not found under {candidates[0]}/share/example-robot-data: "
        f"install the '{PACKAGE}' package (pip install {PACKAGE})"
    )


def _check_description(d: Path) -> Path:
    if not (d / "urdf" / "baxter.urdf").is_file():
        raise RobotError(
            f"{d / 'urdf' / 'baxter.urdf'}: Baxter URDF missing: install the '{PACKAGE}' "
            f"package (pip install {PACKAGE})"
        )
    if not (d / "meshes").is_dir():
        raise RobotError(f"{d / 'meshes'}: Baxter meshes missing: reinstall the '{PACKAGE}' package")
    return d


def mesh_dir() -> Path:
    """The directory of Baxter's (COLLADA) meshes that the patched URDF points into."""
    return description_dir() / "meshes"


def urdf_path() -> Path:
    """Path of the patched URDF (``package://`` rewritten to absolute paths) in the cache
    (:func:`robot.cache.cache_dir` ``"robot"``), rewritten only when its text changes."""
    d = _check_description(description_dir())
    text = (d / "urdf" / "baxter.urdf").read_text()
    patched = text.replace(_PACKAGE_URI, str(d) + "/")
    if "package://" in patched:
        raise RobotError(f"{d / 'urdf' / 'baxter.urdf'}: unresolved package:// path left after patching")
    out = cache_dir("robot") / "baxter.urdf"
    if not out.is_file() or out.read_text() != patched:
        tmp = out.with_suffix(f".{os.getpid()}.tmp")
        tmp.write_text(patched)
        tmp.replace(out)  # atomic: several processes may share the cache
    return out


@dataclass(frozen=True)
class Joint:
    """One movable joint of the loaded robot: pybullet index, name and URDF limits (rad, rad/s)."""

    index: int
    name: str
    lower: float
    upper: float
    velocity: float


@dataclass(frozen=True)
class Baxter:
    """A Baxter loaded into one pybullet client.

    ``joints`` lists every movable joint in pybullet order (19: head pan, 14 arm, 4 fingers);
    ``arm_joints[arm]`` the 7 arm joints s0..w2 in order; ``ee_link[arm]`` the fingertip link.
    """

    body: int
    client: int
    joints: tuple[Joint, ...]
    arm_joints: dict[str, tuple[Joint, ...]]
    finger_joints: dict[str, tuple[Joint, ...]]
    ee_link: dict[str, int]
    links: dict[str, int]

    def movable_index(self, joint: Joint) -> int:
        """Position of ``joint`` among the movable joints (the IK solution's index)."""
        return self.joints.index(joint)

    def limits(self, arm: str) -> tuple[np.ndarray, np.ndarray]:
        """``(lower, upper)`` arrays (7,) of the arm's joint limits, rad."""
        js = self.arm_joints[arm]
        return np.array([j.lower for j in js]), np.array([j.upper for j in js])


def load(client: int, *, base_position=(0.0, 0.0, 0.0)) -> Baxter:
    """Load Baxter with a fixed base into pybullet client ``client`` and index its joints."""
    import pybullet as p

    path = urdf_path()
    with quiet_stdout():
        body = p.loadURDF(str(path), basePosition=base_position, useFixedBase=True, physicsClientId=client)
    if body < 0:
        raise RobotError(f"{path}: pybullet could not load the Baxter URDF")
    joints, links = [], {}
    by_name = {}
    for j in range(p.getNumJoints(body, physicsClientId=client)):
        info = p.getJointInfo(body, j, physicsClientId=client)
        name, kind = info[1].decode(), info[2]
        links[info[12].decode()] = j
        if kind == p.JOINT_FIXED:
            continue
        joint = Joint(j, name, float(info[8]), float(info[9]), float(info[11]))
        joints.append(joint)
        by_name[name] = joint
    arm_joints = {arm: tuple(by_name[f"{arm}_{n}"] for n in ARM_JOINTS) for arm in ARMS}
    finger_joints = {
        arm: tuple(by_name[f"{arm[0]}_gripper_{s}_finger_joint"] for s in ("l", "r")) for arm in ARMS
    }
    ee = {arm: links[f"{arm}_gripper"] for arm in ARMS}
    return Baxter(body, client, tuple(joints), arm_joints, finger_joints, ee, links)
