"""The seam between "what to do" (scripted folds, replay of learned knowledge, live
teleoperation) and a robot: move an arm (or both together) along a Cartesian path, grasp,
release, wait, read the state; and, for online control, one control cycle at a time: joint
commands (:meth:`Driver.servo`), inverse kinematics, the arm's limits.

:class:`robot.sim.PybulletBaxter` implements it on the simulated Baxter; a real-robot driver
would implement the same calls. Positions are in the robot's world frame (m); use
``driver.workspace.world_from_garment.apply(points)`` to bring garment-frame points there.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np

from teleop_aog.robot.errors import RobotError

#: The arms of a two-armed robot, by the names every driver and path uses.
ARMS = ("left", "right")


@dataclass(frozen=True)
class CartesianPath:
    """A fingertip path for one arm: ``points`` (N, 3) world positions, m, gripper down.

    ``speed`` caps the fingertip speed, m/s. When the arm is not already at ``points[0]`` the
    driver first moves it there in joint space.
    """

    points: np.ndarray
    speed: float = 0.25

    def __post_init__(self) -> None:
        pts = np.atleast_2d(np.asarray(self.points, dtype=float))
        if pts.ndim != 2 or pts.shape[1] != 3 or len(pts) < 1:
            raise RobotError(f"CartesianPath: expected points of shape (N, 3), got {pts.shape}")
        if not np.isfinite(pts).all():
            raise RobotError("CartesianPath: non-finite point")
        if not self.speed > 0:
            raise RobotError(f"CartesianPath: speed must be positive, got {self.speed}")
        object.__setattr__(self, "points", pts)


@dataclass
class ArmMotion:
    """What one arm did during a move: the requested points and, per control cycle, the
    commanded joint samples (t s, q rad, dq rad/s, ddq rad/s^2) and the fingertip positions."""

    requested: np.ndarray
    t: np.ndarray
    q: np.ndarray
    dq: np.ndarray
    ddq: np.ndarray
    tip: np.ndarray

    def deviation(self) -> float:
        """Largest distance of a fingertip sample to the requested polyline, m."""
        return float(polyline_distance(self.tip, self.requested).max()) if len(self.tip) else 0.0


@dataclass
class MoveReport:
    """Per-arm motion of one :meth:`Driver.move`."""

    arms: dict[str, ArmMotion] = field(default_factory=dict)


@dataclass(frozen=True)
class RobotState:
    """A snapshot in plain numpy, for logging (e.g. rerun) and for metrics.

    ``joint_names`` / ``joint_positions`` (rad) / ``joint_velocities`` (rad/s) cover every
    movable joint; ``link_names`` and ``link_poses`` (L, 7: x, y, z, qx, qy, qz, qw) every link
    in the world; ``tips`` the fingertip positions per arm; ``cloth_vertices`` (N, 3) and
    ``cloth_triangles`` (M, 3); ``grasped`` the cloth nodes each arm holds; ``time_s`` the
    driver's clock.
    """

    time_s: float
    joint_names: tuple[str, ...]
    joint_positions: np.ndarray
    joint_velocities: np.ndarray
    link_names: tuple[str, ...]
    link_poses: np.ndarray
    tips: dict[str, np.ndarray]
    cloth_vertices: np.ndarray
    cloth_triangles: np.ndarray
    grasped: dict[str, tuple[int, ...]]


@dataclass(frozen=True)
class ClothModel:
    """The cloth's flat layout, what perception compares the cloth with: ``rest_xy`` (N, 2) each
    node on the flat garment (garment frame, m), ``triangles`` (M, 3), ``keypoints`` {name:
    node index} (the node at each keypoint)."""

    rest_xy: np.ndarray
    triangles: np.ndarray
    keypoints: dict[str, int]


def polyline_distance(points: np.ndarray, polyline: np.ndarray) -> np.ndarray:
    """Distance (N,) of each of ``points`` (N, 3) to the polyline (K, 3), m."""
    pts = np.asarray(points, dtype=float)
    line = np.asarray(polyline, dtype=float)
    if len(line) == 1:
        return np.linalg.norm(pts - line[0], axis=1)
    a, b = line[:-1], line[1:]
    ab = b - a
    denom = np.maximum((ab * ab).sum(-1), 1e-18)
    out = np.empty(len(pts))
    for start in range(0, len(pts), 512):  # chunks bound the (N, K, 3) temporary
        p = pts[start : start + 512, None, :]
        t = np.clip(((p - a) * ab).sum(-1) / denom, 0.0, 1.0)
        out[start : start + 512] = np.linalg.norm(p - (a + t[..., None] * ab), axis=-1).min(axis=1)
    return out


class Driver(ABC):
    """A two-armed robot that can fold cloth. Use as a context manager, or call
    :meth:`connect` first and :meth:`disconnect` at the end.

    Implementations set ``workspace`` (:class:`robot.workspace.Workspace`: the table and
    garment frames) and ``garment`` (:class:`robot.garments.Garment`: what lies on the table),
    and call :meth:`_notify` after every control cycle so observers (loggers) see the motion.
    """

    workspace = None
    garment = None

    @abstractmethod
    def connect(self) -> None:
        """Bring the robot (and its world) up."""

    @abstractmethod
    def disconnect(self) -> None:
        """Shut it down; safe to call twice."""

    @property
    @abstractmethod
    def connected(self) -> bool: ...

    @abstractmethod
    def move(self, paths: Mapping[str, CartesianPath]) -> MoveReport:
        """Move the given arms along their paths together (each ends at rest at its last point).

        Raises RobotError, before anything moves, if a point is out of reach.
        """

    @abstractmethod
    def home(self, arms=ARMS) -> None:
        """Move ``arms`` to their rest pose, clear of the table."""

    @abstractmethod
    def grasp(self, arm: str) -> tuple[int, ...]:
        """Close ``arm``'s gripper; returns the cloth nodes it now holds (may be empty)."""

    @abstractmethod
    def release(self, arm: str) -> tuple[int, ...]:
        """Open ``arm``'s gripper; returns the nodes it let go."""

    @abstractmethod
    def wait(self, seconds: float) -> None:
        """Hold still while the world runs for ``seconds``."""

    @abstractmethod
    def state(self, links: bool = True) -> RobotState:
        """The current state (see :class:`RobotState`); ``links=False`` skips the link poses."""

    @abstractmethod
    def cloth_model(self) -> ClothModel:
        """The cloth's flat layout (:class:`ClothModel`); its nodes are ``state().cloth_vertices``'."""

    @property
    def grasp_radius(self) -> float:
        """How far from the fingertip, in x-y (m), a closing gripper takes hold of cloth: an
        executor snaps a grasp point that strays further than this onto the cloth. A driver
        whose gripper reaches otherwise says so; 0.04 m, :class:`robot.sim.SimConfig`'s, else."""
        return 0.04

    # -- online control: one control cycle at a time (robot.follow drives these) ---------
    @property
    @abstractmethod
    def control_period(self) -> float:
        """The control cycle, s: :meth:`servo` advances the robot (and its world) by this much."""

    @abstractmethod
    def joint_state(self, arm: str) -> tuple[np.ndarray, np.ndarray]:
        """The commanded joint positions (7,) rad and velocities (7,) rad/s of ``arm``."""

    @abstractmethod
    def joint_limits(self, arm: str) -> tuple[np.ndarray, np.ndarray]:
        """``(lower, upper)`` joint position limits (7,) of ``arm``, rad."""

    @abstractmethod
    def motion_limits(self, arm: str):
        """The velocity, acceleration and jerk limits of ``arm`` (:class:`robot.motion.MotionLimits`)."""

    @abstractmethod
    def solve_ik(self, arm: str, position, seed: np.ndarray | None = None):
        """Joint angles putting ``arm``'s fingertip at ``position`` (3,) world m, gripper down:
        a :class:`robot.diffik.TrackSolution` (``q``; ``error``, m, how close it got; ``tip``, where).

        With ``seed`` (7,) (warm: following, the last answer) the answer stays near it, in the
        arm's gripper orientation, and is the closest reachable pose when the target is out of
        reach; without (cold) the driver may search (other seeds, orientations).
        """

    @abstractmethod
    def tip(self, arm: str) -> np.ndarray:
        """The fingertip position (3,) of ``arm`` in the world now, m."""

    @abstractmethod
    def servo(self, commands: Mapping[str, tuple[np.ndarray, np.ndarray]]) -> None:
        """One control cycle: command each named arm's joints to ``(q, dq)`` ((7,) rad, (7,)
        rad/s; the other arms hold their commands) and advance one :attr:`control_period`.

        The caller keeps the commands within :meth:`motion_limits` (robot.motion.OnlineStreamer
        does); a driver for a real robot sends them at the control rate.
        """

    # -- observers: sampled state while the robot runs (for logging, e.g. rerun) --------
    @property
    def _observers(self) -> list:
        if "_observer_list" not in self.__dict__:
            self._observer_list = []  # [callback, period_s, last time_s]
        return self._observer_list

    def add_observer(self, callback, period_s: float) -> None:
        """Call ``callback(state)`` (a :class:`RobotState` without link poses) now and then
        every ``period_s`` of robot time while the robot runs (moves and waits)."""
        if not period_s > 0:
            raise RobotError(f"add_observer: period_s must be positive, got {period_s}")
        state = self.state(links=False)
        self._observers.append([callback, period_s, state.time_s])
        callback(state)

    def remove_observer(self, callback) -> None:
        """Stop calling ``callback``, after one last state if time went on since its last."""
        for entry in list(self._observers):
            if entry[0] == callback:
                self._observers.remove(entry)
                state = self.state(links=False)
                if state.time_s > entry[2]:
                    callback(state)

    def _notify(self, time_s: float) -> None:
        """Implementations call this after every control cycle with their clock, s."""
        due = [e for e in self._observers if time_s - e[2] >= e[1] - 1e-9]
        if not due:
            return
        state = self.state(links=False)
        for entry in due:
            entry[2] = time_s
            entry[0](state)

    def _require(self) -> None:
        if not self.connected:
            raise RobotError(f"{type(self).__name__}: not connected; call connect() first or use it in a with block")

    def __enter__(self):
        self.connect()
        return self

    def __exit__(self, *exc) -> None:
        self.disconnect()
