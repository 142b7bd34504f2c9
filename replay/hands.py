"""The operator's hands on the robot: how a controller position becomes a fingertip target.
Shared by the replay of a recording (:mod:`replay.teleop_replay`) and live teleoperation
(:mod:`replay.live`); a grip or trigger signal becomes a gripper state by
:class:`utils.hysteresis.Hysteresis`.

Frames (docs/design.md): a hand pose arrives in ``vr_world``; the rig's SceneInfo registers
``vr_world`` to the demonstrated garment (``garment_from_vr``); the robot's garment lies at
``world_from_garment`` (:class:`robot.workspace.Workspace`). So a hand maps to
``world_from_garment * garment_from_vr``: the robot's fingertip is where the hand is *relative
to the garment*. Without a SceneInfo (an uncalibrated rig, clutched teleoperation only)
:data:`DEFAULT_GARMENT_FROM_VR` stands in: the operator faces the table the way the robot does
(OpenXR -z forward = garment +y, +x right = garment +x, +y up = +z), the garment's centre at
the tracking origin.

A recording's hand positions come already in the garment frame (its calibration applied when
it is loaded), so they map by ``world_from_garment`` alone. :class:`HandMapping` is the one
mapping both use (:func:`rig_mapping`, :func:`garment_mapping`). Every target is clamped to the
arm's box over the table (:class:`WorkspaceBounds`): its own half of the table plus
``centre_margin`` across the centre line, between ``min_height`` and ``max_height`` above the
table top.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import RigidTransform, Rotation

from teleop_aog.robot.workspace import Workspace

#: OpenXR (x right, y up, -z forward) -> garment (x along the width, y away from the operator,
#: z up): a +90 degree turn about x.
DEFAULT_GARMENT_FROM_VR = RigidTransform.from_rotation(Rotation.from_euler("x", 90, degrees=True))


@dataclass(frozen=True)
class WorkspaceBounds:
    """The region a fingertip target is clamped to, world frame: ``x`` range (m), how far an
    arm may cross the table's centre line (``centre_margin``, m), the outer ``y`` limit (m),
    the heights above the table top (m), and the near edge's recession with height."""

    x: tuple[float, float] = (0.26, 0.85)
    centre_margin: float = 0.05
    y_outer: float = 0.55
    min_height: float = 0.012
    max_height: float = 0.35
    #: Above ``near_height`` the near x limit recedes by ``near_slope`` m per m of height: a
    #: gripper pointing down reaches the table's near edge only low over it (docs/dependencies.md "pybullet").
    near_height: float = 0.05
    near_slope: float = 0.5


def clamp_to_workspace(points: np.ndarray, arm: str, table_z: float, bounds: WorkspaceBounds) -> np.ndarray:
    """World fingertip targets (N, 3) (or (3,)) clamped to ``arm``'s box over the table."""
    p = np.array(points, dtype=float)
    flat = p.ndim == 1
    p = np.atleast_2d(p)
    p[:, 2] = np.clip(p[:, 2], table_z + bounds.min_height, table_z + bounds.max_height)
    near = bounds.x[0] + bounds.near_slope * np.maximum(0.0, p[:, 2] - table_z - bounds.near_height)
    p[:, 0] = np.clip(p[:, 0], near, bounds.x[1])
    if arm == "left":
        p[:, 1] = np.clip(p[:, 1], -bounds.centre_margin, bounds.y_outer)
    else:
        p[:, 1] = np.clip(p[:, 1], -bounds.y_outer, bounds.centre_margin)
    return p[0] if flat else p


@dataclass(frozen=True)
class HandMapping:
    """The one way a hand's position becomes a fingertip target (module docstring).

    ``world_from_hand`` takes the frame the hand's positions are in into the robot's world: a
    live rig's ``vr_world`` (:func:`rig_mapping`), or the garment frame of a recording whose
    calibration was applied when it was loaded (:func:`garment_mapping`). Targets are clamped
    to the arm's box over the table (``table_z``, the table top's world height, m; ``bounds``).
    """

    world_from_hand: RigidTransform
    table_z: float
    bounds: WorkspaceBounds

    def world(self, positions) -> np.ndarray:
        """Hand positions (3,) or (N, 3) in the robot's world, m, not clamped."""
        return self.world_from_hand.apply(np.asarray(positions, dtype=float))

    def world_velocity(self, velocity) -> np.ndarray:
        """A hand's velocity (3,) in the robot's world, m/s."""
        return self.world_from_hand.rotation.apply(velocity)

    def clamp(self, arm: str, points) -> np.ndarray:
        """World points (3,) or (N, 3) clamped to ``arm``'s box over the table."""
        return clamp_to_workspace(points, arm, self.table_z, self.bounds)

    def target(self, arm: str, positions) -> np.ndarray:
        """The clamped world fingertip targets (3,) or (N, 3) of ``arm``'s hand at ``positions``."""
        return self.clamp(arm, self.world(positions))


def rig_mapping(workspace: Workspace, garment_from_vr: RigidTransform | None,
                bounds: WorkspaceBounds = WorkspaceBounds()) -> HandMapping:
    """The mapping of a live rig's ``vr_world`` registered to the garment by ``garment_from_vr``
    (its SceneInfo; None: :data:`DEFAULT_GARMENT_FROM_VR`) onto ``workspace``'s garment."""
    g = DEFAULT_GARMENT_FROM_VR if garment_from_vr is None else garment_from_vr
    return HandMapping(workspace.world_from_garment * g, workspace.config.table_top_z, bounds)


def garment_mapping(workspace: Workspace, bounds: WorkspaceBounds = WorkspaceBounds()) -> HandMapping:
    """The mapping of hand positions already in the garment frame (a loaded recording) onto
    ``workspace``'s garment."""
    return HandMapping(workspace.world_from_garment, workspace.config.table_top_z, bounds)

