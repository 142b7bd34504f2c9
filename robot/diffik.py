"""Differential inverse kinematics for following a moving fingertip target (robot.follow):
damped least squares from the last answer, gripper pointing down with its yaw free.

:class:`robot.ik.ArmIk` searches (several seeds, gripper orientations): right for the first
point of a planned path, wrong for a target that moves a millimetre per control cycle, where a
fresh search can land on another branch of the arm's redundancy and the arm would have to swing
across to follow. :class:`DifferentialIk` instead moves the joints by small minimum-norm steps
from the previous answer.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from teleop_aog.robot.baxter import Baxter

#: The largest position (m) and approach-axis (rad) error one step aims at.
STEP_M = 0.05
STEP_RAD = 0.2


@dataclass(frozen=True)
class DiffIkConfig:
    """Differential IK settings (see :meth:`DifferentialIk.track`): ``iterations`` per call,
    ``approach_weight`` m/rad, ``damping`` (m), ``tolerance`` m, ``approach_tolerance`` rad,
    ``posture_gain`` (share of the way to the neutral pose per call)."""

    iterations: int = 30
    approach_weight: float = 0.1
    damping: float = 0.01
    tolerance: float = 1e-5
    approach_tolerance: float = 1e-4
    posture_gain: float = 0.002


@dataclass(frozen=True)
class TrackSolution:
    """Joint angles ``q`` (7,) rad, the fingertip's distance to the target ``error`` (m), the
    steps taken, and where the fingertip is (``tip`` (3,) world, m)."""

    q: np.ndarray
    error: float
    passes: int
    tip: np.ndarray


class DifferentialIk:
    """Differential IK for one arm of a loaded Baxter (uses and restores the client's joints).

    ``lower`` / ``upper`` are the arm's URDF joint limits, ``neutral`` the pose the null-space
    posture task pulls toward (Baxter's untucked neutral pose, :meth:`robot.ik.ArmIk.neutral`).
    """

    def __init__(self, robot: Baxter, arm: str, neutral: np.ndarray, config: DiffIkConfig = DiffIkConfig()) -> None:
        import pybullet as p

        self.robot, self.arm, self.config = robot, arm, config
        self._joints = robot.arm_joints[arm]
        self.lower, self.upper = robot.limits(arm)
        self.neutral = np.asarray(neutral, dtype=float)
        self._indices = [j.index for j in self._joints]
        self._links = self._indices + [robot.ee_link[arm]]
        self._axes = np.array([p.getJointInfo(robot.body, j.index, physicsClientId=robot.client)[13] for j in self._joints],
                              dtype=float)
        self.calls = 0

    def _set(self, q: np.ndarray) -> None:
        import pybullet as p

        p.resetJointStatesMultiDof(self.robot.body, self._indices, [[float(angle)] for angle in q],
                                   physicsClientId=self.robot.client)

    def _current(self) -> np.ndarray:
        import pybullet as p

        states = p.getJointStates(self.robot.body, self._indices, physicsClientId=self.robot.client)
        return np.array([s[0] for s in states])

    def _frames(self, q: np.ndarray):
        """For joint angles ``q``: the joints' world origins (7, 3) and axes (7, 3), the fingertip
        (3,) and the gripper's approach axis (3,), the fingertip link's +z, in the world.

        The links' orientations are read as pybullet's own matrices (``getMatrixFromQuaternion``,
        row-major) and the joints set in one call: this runs up to ``iterations`` times per
        arm and control cycle, and scipy's ``Rotation`` objects plus one ``resetJointState``
        per joint cost several times as much for the same answers (to 1e-13 rad; the figures:
        docs/benchmarks.md "Robot and live control")."""
        import pybullet as p

        self._set(q)
        c = self.robot.client
        states = p.getLinkStates(self.robot.body, self._links, computeForwardKinematics=True, physicsClientId=c)
        pos = np.array([s[4] for s in states])
        rot = np.array([p.getMatrixFromQuaternion(s[5], physicsClientId=c) for s in states]).reshape(-1, 3, 3)
        return pos[:7], np.einsum("kij,kj->ki", rot[:7], self._axes), pos[7], rot[7][:, 2]

    def approach_axis(self, q: np.ndarray) -> np.ndarray:
        """The gripper's approach axis (3,), unit, in the world for joint angles ``q`` (the
        client's state is restored); (0, 0, -1) is pointing straight down."""
        saved = self._current()
        try:
            return self._frames(np.asarray(q, dtype=float))[3]
        finally:
            self._set(saved)

    def track(self, target, seed: np.ndarray, iterations: int | None = None) -> TrackSolution:
        """Joint angles near ``seed`` (7,) putting the fingertip at ``target`` (3,) with the
        gripper pointing down, its yaw free (a cloth gripper's yaw does not matter); the
        client's state is restored.

        Up to ``iterations`` (default ``config.iterations``) damped least-squares steps
        ``dq = J^T (J J^T + d^2 I)^-1 e`` on the error: the position (m) and the tilt of the
        approach axis ``a`` (the fingertip link's +z) from straight down, ``a x (0, 0, -1)``
        (rad, weighted by ``approach_weight`` m/rad: at the edge of the reach the gripper leans
        a little rather than stopping short). ``J`` is the geometric Jacobian of the arm's
        revolute joints (column i: ``z_i x (p_tip - p_i)`` over ``z_i``), its angular rows
        projected off ``a`` (a turn about the approach axis is free). Each step aims at most
        :data:`STEP_M` / :data:`STEP_RAD` away (a far target is approached by small steps, not
        one linearised leap into the joint limits); joints at a limit that a step would push
        past it leave the Jacobian (an active set: clipping instead pins the arm there). Each
        call also takes one nudge of ``posture_gain`` toward the neutral pose in the
        Jacobian's null space (the elbow moves, the fingertip does not), so the arm drifts away
        from its joint limits.

        It stops once within ``tolerance`` (m) and ``approach_tolerance`` (rad) of vertical:
        converged that far, successive answers along a moving target are as smooth as the
        target (a looser stop leaves each answer anywhere inside the tolerance: jitter that
        differentiates into joint accelerations far beyond Baxter's limits). Out of reach, it
        runs on until the steps vanish and returns the closest pose.
        """
        cfg = self.config
        saved = self._current()
        target = np.asarray(target, dtype=float)
        down = np.array([0.0, 0.0, -1.0])
        q = np.clip(np.asarray(seed, dtype=float), self.lower, self.upper)
        n = cfg.iterations if iterations is None else iterations
        self.calls += 1
        try:
            k, err, tip = 0, np.inf, None
            for k in range(n + 1):
                pos, z, tip, approach = self._frames(q)
                e_p = target - tip
                err = float(np.linalg.norm(e_p))
                e_a = _cross(approach, down)
                tilt = float(np.linalg.norm(e_a))
                if k == n or (k > 0 and err <= cfg.tolerance and tilt <= cfg.approach_tolerance):
                    break
                off_axis = np.eye(3) - np.outer(approach, approach)
                jac = np.vstack([_cross(z, tip - pos).T, cfg.approach_weight * (off_axis @ z.T)])
                e = np.concatenate([e_p * min(1.0, STEP_M / max(err, 1e-12)),
                                    cfg.approach_weight * e_a * min(1.0, STEP_RAD / max(tilt, 1e-12))])
                posture = cfg.posture_gain * (self.neutral - q) if k == 0 else None
                moved = np.clip(q + clamped_step(jac, e, q, self.lower, self.upper, cfg.damping, posture),
                                self.lower, self.upper)
                if np.abs(moved - q).max() < 1e-7:  # converged onto the closest reachable pose
                    break
                q = moved
            return TrackSolution(q, err, k, tip)
        finally:
            self._set(saved)


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``a x b`` over the last axis (3,): ``np.cross``'s axis handling costs more than the
    product for these (7, 3) and (3,) operands, once or twice per IK pass."""
    a0, a1, a2 = a[..., 0], a[..., 1], a[..., 2]
    b0, b1, b2 = b[..., 0], b[..., 1], b[..., 2]
    return np.stack([a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0], axis=-1)


def clamped_step(jac: np.ndarray, e: np.ndarray, q: np.ndarray, lower: np.ndarray, upper: np.ndarray,
                 damping: float, posture: np.ndarray | None = None) -> np.ndarray:
    """A damped least-squares step (J,) toward the error ``e`` (6,), plus ``posture`` (J,)
    projected into the Jacobian's null space (a secondary task that moves the arm without
    moving the fingertip), with the joints at a limit that the step would push past it taken
    out of the Jacobian ``jac`` (6, J) (an active set, at most J rounds)."""
    free = np.ones(len(q), dtype=bool)
    reg = damping**2 * np.eye(len(e))
    dq = np.zeros(len(q))
    for _ in range(len(q)):
        j = jac * free
        pinv = j.T @ np.linalg.inv(j @ j.T + reg)
        dq = pinv @ e
        if posture is not None:
            dq += ((np.eye(len(q)) - pinv @ j) @ posture) * free
        blocked = free & (((q <= lower + 1e-9) & (dq < 0)) | ((q >= upper - 1e-9) & (dq > 0)))
        if not blocked.any():
            return dq
        free &= ~blocked
    return dq * free
