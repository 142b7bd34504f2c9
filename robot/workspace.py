"""The robot's workspace: a table in front of Baxter (the robot's ``table`` frame) and the
garment's place on it (the ``garment`` frame), as rigid transforms into the pybullet world.
Pure numpy and scipy; :mod:`robot.sim` builds the pybullet bodies from it.

Frames (docs/design.md, docs/robot.md), all right-handed, +z up, metres:

- ``world``: pybullet's, origin at Baxter's torso, +x forward, +y to the robot's left.
- ``table``: origin at the table top's near right corner (seen by the robot), axes along the
  world's. The table top is the box x in [0.20, 1.00], y in [-0.60, 0.60] at z = -0.15
  (the front edge at x >= 0.20 clears Baxter's pedestal, docs/dependencies.md; z = -0.15 suits the reach).
- ``garment``: origin at the garment's centre on the table top, +x along its width, +y from
  hem to collar. The garment lies collar away from the robot: garment +y = world +x, garment
  +x = world -y, so the garment's left (-x) is on the robot's left arm's side. Its centre is at
  world (0.52, 0): the t-shirt then spans x 0.27-0.77, y +-0.32, inside both arms' reach (with
  the centre at 0.55, a sleeve laid across the centre line at x 0.715 is 3 mm out of the left
  arm's reach).

Naming: ``a_from_b`` is the :class:`~scipy.spatial.transform.RigidTransform` taking b-frame
coordinates to a-frame coordinates, so ``world_from_garment.apply(p_garment)`` is ``p_world``,
``world_from_table * table_from_garment`` is ``world_from_garment`` and
``world_from_garment.inv()`` takes world points back to the garment frame.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import RigidTransform, Rotation


@dataclass(frozen=True)
class WorkspaceConfig:
    """Where the table and the garment are.

    ``table_corner`` world (x, y) of the table frame's origin; ``table_size`` (x, y) extent, m;
    ``table_top_z`` world height of the table top; ``table_thickness`` of the table-top box, m;
    ``garment_xy`` the garment centre in the table frame and ``garment_yaw`` its yaw there
    (rad, about +z).
    """

    table_corner: tuple[float, float] = (0.20, -0.60)
    table_size: tuple[float, float] = (0.80, 1.20)
    table_top_z: float = -0.15
    table_thickness: float = 0.05
    garment_xy: tuple[float, float] = (0.32, 0.60)
    garment_yaw: float = -np.pi / 2


@dataclass(frozen=True)
class Workspace:
    """The table and garment frames of a :class:`WorkspaceConfig` as rigid transforms."""

    config: WorkspaceConfig

    @property
    def world_from_table(self) -> RigidTransform:
        """Table-frame coordinates to world coordinates (a translation: the axes are the world's)."""
        c = self.config
        return RigidTransform.from_translation([c.table_corner[0], c.table_corner[1], c.table_top_z])

    @property
    def table_from_garment(self) -> RigidTransform:
        """Garment-frame coordinates to table coordinates: yaw ``garment_yaw`` about +z, then
        the shift to ``garment_xy`` on the table top."""
        c = self.config
        return RigidTransform.from_components([c.garment_xy[0], c.garment_xy[1], 0.0],
                                              Rotation.from_euler("z", c.garment_yaw))

    @property
    def world_from_garment(self) -> RigidTransform:
        """Garment-frame coordinates ``(x, y, height above the table top)`` to world coordinates."""
        return self.world_from_table * self.table_from_garment

    def table_box(self) -> tuple[np.ndarray, np.ndarray]:
        """``(centre, half_extents)`` (3,) each of the table-top box in the world, m."""
        c = self.config
        half = np.array([c.table_size[0] / 2, c.table_size[1] / 2, c.table_thickness / 2])
        centre = np.array([c.table_corner[0] + half[0], c.table_corner[1] + half[1], c.table_top_z - half[2]])
        return centre, half


def on_table(points) -> np.ndarray:
    """Points on a plane frame's table top as 3-D points: ``(x, y)`` gets height 0.

    Parameters
    ----------
    points : array_like, shape (N, 2) or (N, 3)
        ``(x, y)`` on the table top, or ``(x, y, h)`` with ``h`` the height above it, m.

    Returns
    -------
    ndarray, shape (N, 3)
        ``(x, y, h)``, ready for ``RigidTransform.apply``.
    """
    p = np.atleast_2d(np.asarray(points, dtype=float))
    if p.ndim == 2 and p.shape[1] == 2:
        p = np.column_stack([p, np.zeros(len(p))])
    if p.ndim != 2 or p.shape[1] != 3:
        raise ValueError(f"on_table: expected (N, 2) or (N, 3) points, got shape {p.shape}")
    return p
