"""Inverse kinematics for one Baxter arm: joint angles that put the fingertip link at a
position with the gripper pointing down (approach axis -z of the world) at a chosen yaw.

pybullet's damped-least-squares IK (``calculateInverseKinematics``) ignores joint limits and
stops short of the target from far seeds; an outer loop of passes (reset the arm to
the last answer, solve again) converges (docs/robot.md "Motion"). Here each pass also clips the
answer to the URDF limits, so the loop converges inside them or reports how far off it stays.
A warm start (the previous waypoint's answer) makes a path cheap: one or two passes a point.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from teleop_aog.robot.baxter import Baxter
from teleop_aog.robot.errors import RobotError


@dataclass(frozen=True)
class IkConfig:
    """IK settings. ``tolerance`` is the accepted fingertip position error, m."""

    tolerance: float = 0.001
    max_passes: int = 12
    iterations: int = 100
    residual: float = 1e-5
    #: Position error above which a target is refused as unreachable, m.
    report_limit: float = 0.002
    random_seeds: int = 4
    #: Largest joint change between neighbouring path points, rad (bigger = IK changed branch).
    max_jump: float = 0.5


@dataclass(frozen=True)
class IkSolution:
    """Joint angles (7,) rad of one arm, and the fingertip position error they leave, m."""

    q: np.ndarray
    error: float
    passes: int


def down_orientation(yaw: float, tilt: float = 0.0) -> tuple[float, float, float, float]:
    """Quaternion (x, y, z, w) of a gripper pointing down, rotated ``yaw`` about world z.

    ``tilt`` (rad) leans the approach axis about the world y axis (positive: toward the robot).
    The rotation is extrinsic x-y-z Euler angles ``(pi, tilt, yaw)``, converted by pybullet's
    own ``getQuaternionFromEuler`` (the same as scipy's ``Rotation.from_euler("xyz", ...)``):
    it runs once per IK solve, where pybullet's is far cheaper (docs/benchmarks.md).
    """
    import pybullet as p

    return tuple(p.getQuaternionFromEuler([np.pi, tilt, yaw]))


class ArmIk:
    """IK for one arm of a loaded Baxter (uses and restores that client's joint state)."""

    def __init__(self, robot: Baxter, arm: str, config: IkConfig = IkConfig()):
        self.robot, self.arm, self.config = robot, arm, config
        self._joints = robot.arm_joints[arm]
        self._slots = [robot.movable_index(j) for j in self._joints]
        self.lower, self.upper = robot.limits(arm)
        self.calls = 0

    def _set(self, q: np.ndarray) -> None:
        import pybullet as p

        for joint, angle in zip(self._joints, q):
            p.resetJointState(self.robot.body, joint.index, float(angle), physicsClientId=self.robot.client)

    def _tip(self) -> np.ndarray:
        import pybullet as p

        s = p.getLinkState(
            self.robot.body, self.robot.ee_link[self.arm], computeForwardKinematics=True,
            physicsClientId=self.robot.client,
        )
        return np.array(s[4])

    def current(self) -> np.ndarray:
        """The arm's joint angles (7,) in the client now, rad."""
        import pybullet as p

        states = p.getJointStates(self.robot.body, [j.index for j in self._joints], physicsClientId=self.robot.client)
        return np.array([s[0] for s in states])

    def forward(self, q: np.ndarray) -> np.ndarray:
        """Fingertip position (3,) for joint angles ``q`` (restores the client's state)."""
        return self.forward_path(np.asarray(q, dtype=float)[None])[0]

    def forward_path(self, q: np.ndarray) -> np.ndarray:
        """Fingertip positions (N, 3) along a joint path (N, 7) (restores the client's state)."""
        saved = self.current()
        try:
            out = np.empty((len(q), 3))
            for i, qi in enumerate(q):
                self._set(qi)
                out[i] = self._tip()
            return out
        finally:
            self._set(saved)

    def solve(self, position, yaw: float, seed: np.ndarray | None = None, tilt: float = 0.0) -> IkSolution:
        """Joint angles putting the fingertip at ``position`` (3,) m, gripper down at ``yaw``.

        Starts from ``seed`` (7,) or the current angles; the client's state is restored.
        """
        saved = self.current()
        try:
            return self._solve(np.asarray(position, dtype=float), yaw, saved if seed is None else seed, tilt)
        finally:
            self._set(saved)

    def _solve(self, target: np.ndarray, yaw: float, seed: np.ndarray, tilt: float) -> IkSolution:
        import pybullet as p

        self.calls += 1
        orn = down_orientation(yaw, tilt)
        q = np.clip(np.asarray(seed, dtype=float), self.lower, self.upper)
        self._set(q)
        best = IkSolution(q, float(np.linalg.norm(self._tip() - target)), 0)
        for k in range(1, self.config.max_passes + 1):
            if best.error <= self.config.tolerance:
                break
            full = p.calculateInverseKinematics(
                self.robot.body, self.robot.ee_link[self.arm], target.tolist(), orn,
                maxNumIterations=self.config.iterations, residualThreshold=self.config.residual,
                physicsClientId=self.robot.client,
            )
            q = np.clip(np.array([full[s] for s in self._slots]), self.lower, self.upper)
            self._set(q)
            err = float(np.linalg.norm(self._tip() - target))
            if err < best.error:
                best = IkSolution(q, err, k)
        return best

    def solve_path(self, points: np.ndarray, seed: np.ndarray | None = None,
                   orientations: tuple[tuple[float, float], ...] | None = None) -> PathSolution:
        """Joint path (N, 7) through ``points`` (N, 3), one gripper orientation for the whole path.

        Tries each ``(yaw, tilt)`` of ``orientations`` (default :func:`orientations_for`) in turn;
        for each, the first point is solved from several seeds (``seed``, the neutral pose, a
        few seeded-random ones) and every later point warm from the previous answer.

        Raises
        ------
        RobotError
            Naming the first unreachable point and how far off the best answer stays.
        """
        points = np.asarray(points, dtype=float)
        saved = self.current()
        first = saved if seed is None else np.asarray(seed, dtype=float)
        worst = None
        try:
            for yaw, tilt in orientations or orientations_for(self.arm):
                q, failure = self._path(points, yaw, tilt, first)
                if failure is None:
                    return PathSolution(q, *self._last_orientation)
                if worst is None or failure[1] < worst[1]:
                    worst = failure
        finally:
            self._set(saved)
        i, err = worst
        p = points[i]
        raise RobotError(
            f"{self.arm} arm: target ({p[0]:.3f}, {p[1]:.3f}, {p[2]:.3f}) m unreachable: best "
            f"{err * 100:.1f} cm off (waypoint {i + 1} of {len(points)})"
        )

    def _path(self, points, yaw, tilt, first):
        """Solve along ``points``; when a warm-started point fails, let the gripper's yaw and
        tilt drift a little (a cloth gripper's yaw does not matter) before giving up."""
        out = np.empty((len(points), 7))
        seeds = [first, self.neutral()] + self._random_seeds()
        q = None
        for i, point in enumerate(points):
            if q is None:
                sol = None
                for s in seeds:
                    cand = self._solve(point, yaw, s, tilt)
                    if sol is None or cand.error < sol.error:
                        sol = cand
                    if sol.error <= self.config.tolerance:
                        break
            else:
                sol = self._continue(point, yaw, tilt, q)
                for dyaw, dtilt in _DRIFT:
                    if sol.error <= self.config.report_limit:
                        break
                    cand = self._continue(point, yaw + dyaw, tilt + dtilt, q)
                    if cand.error < sol.error:
                        sol = cand
                        yaw, tilt = yaw + dyaw, tilt + dtilt
            if sol.error > self.config.report_limit:
                return None, (i, sol.error)
            q = out[i] = sol.q
        self._last_orientation = (yaw, tilt)
        return out, None

    def _continue(self, point, yaw, tilt, q) -> IkSolution:
        sol = self._solve(point, yaw, q, tilt)
        if np.abs(sol.q - q).max() > self.config.max_jump:  # a branch flip, not a path
            return IkSolution(sol.q, max(sol.error, 1.0), sol.passes)
        return sol

    def neutral(self) -> np.ndarray:
        """Baxter's standard "untucked" neutral pose for this arm (7,), rad."""
        q = np.array([0.0, -0.55, 0.0, 0.75, 0.0, 1.26, 0.0])
        return q if self.arm == "left" else q * _MIRROR

    def _random_seeds(self) -> list[np.ndarray]:
        rng = np.random.default_rng(7)  # fixed: the same target gives the same answer
        return [rng.uniform(self.lower, self.upper) for _ in range(self.config.random_seeds)]


#: Orientation changes (yaw, tilt) rad tried, in order, when a path point is out of reach.
_DRIFT = ((0.3, 0.0), (-0.3, 0.0), (0.0, 0.15), (0.0, -0.15), (0.6, 0.0), (-0.6, 0.0), (0.3, 0.15), (-0.3, -0.15))

#: Sign flips that mirror a left-arm pose into the right arm's (s0, e0, w0, w2 change sign).
_MIRROR = np.array([-1.0, 1.0, -1.0, 1.0, -1.0, 1.0, -1.0])


@dataclass(frozen=True)
class PathSolution:
    """Joint path (N, 7) rad and the gripper orientation (yaw, tilt) rad it was solved for."""

    q: np.ndarray
    yaw: float
    tilt: float


def orientations_for(arm: str) -> tuple[tuple[float, float], ...]:
    """Gripper orientations tried in order: vertical at four yaws, then tilted ~14 degrees
    (the tilt extends the reach at the near and far table edges, docs/robot.md "Motion")."""
    yaws = (0.0, np.pi / 2, np.pi, -np.pi / 2)
    return tuple((y, 0.0) for y in yaws) + tuple((y, t) for t in (0.25, -0.25) for y in (0.0, np.pi))
