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

Every target is clamped to the arm's box over the table (:class:`WorkspaceBounds`): its own
half of the table plus ``centre_margin`` across the centre line, between ``min_height`` and
``max_height`` above the table top.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import RigidTransform, Rotation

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
    """``world_from_vr`` (the rig's ``vr_world`` into the robot's world) and the bounds."""

    world_from_vr: RigidTransform
    table_z: float
    bounds: WorkspaceBounds

    def target(self, arm: str, position_vr) -> np.ndarray:
        """The clamped world fingertip target (3,) of a hand at ``position_vr`` (3,)."""
        return clamp_to_workspace(self.world_from_vr.apply(np.asarray(position_vr, dtype=float)), arm, self.table_z, self.bounds)


def hand_mapping(world_from_garment: RigidTransform, garment_from_vr: RigidTransform | None, table_z: float,
                 bounds: WorkspaceBounds = WorkspaceBounds()) -> HandMapping:
    """The mapping of a rig registered by ``garment_from_vr`` (None: :data:`DEFAULT_GARMENT_FROM_VR`)."""
    g = DEFAULT_GARMENT_FROM_VR if garment_from_vr is None else garment_from_vr
    return HandMapping(world_from_garment * g, table_z, bounds)

