"""The robot's workspace: a table in front of Baxter (the robot's ``table`` frame) and the
garment's place on it (the ``garment`` frame), with the transforms between them and the
pybullet world. Pure numpy; :mod:`robot.sim` builds the pybullet bodies from it.

Frames (DESIGN.md), all right-handed, +z up, metres:

- ``world``: pybullet's, origin at Baxter's torso, +x forward, +y to the robot's left.
- ``table``: origin at the table top's near right corner (seen by the robot), axes along the
  world's. The table top is the box x in [0.20, 1.00], y in [-0.60, 0.60] at z = -0.15
  (REFERENCE.md: front edge at x >= 0.20 clears the pedestal; z = -0.15 suits the reach).
- ``garment``: origin at the garment's centre on the table top, +x along its width, +y from
  hem to collar. The garment lies collar away from the robot: garment +y = world +x, garment
  +x = world -y, so the garment's left (-x) is on the robot's left arm's side. Its centre is at
  world (0.52, 0): the t-shirt then spans x 0.27-0.77, y +-0.32, inside both arms' reach (a
  sleeve laid across the centre line at x 0.715 was 3 mm out of the left arm's reach at 0.55).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


def transform(position, yaw: float) -> np.ndarray:
    """4x4 homogeneous transform: rotation ``yaw`` (rad) about z, then translation ``position``."""
    c, s = np.cos(yaw), np.sin(yaw)
    t = np.eye(4)
    t[:2, :2] = [[c, -s], [s, c]]
    t[:3, 3] = position
    return t


@dataclass(frozen=True)
class SceneConfig:
    """Where the table and the garment are.

    ``table_corner`` world (x, y) of the table frame's origin; ``table_size`` (x, y) extent, m;
    ``table_top_z`` world height of the table top; ``garment_xy`` the garment centre in the
    table frame and ``garment_yaw`` its yaw there (rad).
    """

    table_corner: tuple[float, float] = (0.20, -0.60)
    table_size: tuple[float, float] = (0.80, 1.20)
    table_top_z: float = -0.15
    table_thickness: float = 0.05
    garment_xy: tuple[float, float] = (0.32, 0.60)
    garment_yaw: float = -np.pi / 2


@dataclass(frozen=True)
class Scene:
    """The workspace transforms. ``world_from_table`` and ``table_from_garment`` are 4x4."""

    config: SceneConfig

    @property
    def world_from_table(self) -> np.ndarray:
        c = self.config
        return transform((c.table_corner[0], c.table_corner[1], c.table_top_z), 0.0)

    @property
    def table_from_garment(self) -> np.ndarray:
        c = self.config
        return transform((c.garment_xy[0], c.garment_xy[1], 0.0), c.garment_yaw)

    @property
    def world_from_garment(self) -> np.ndarray:
        return self.world_from_table @ self.table_from_garment

    def garment_to_world(self, points) -> np.ndarray:
        """Map garment-frame points to the world.

        Parameters
        ----------
        points : array_like, shape (N, 2) or (N, 3)
            ``(x, y)`` on the table top, or ``(x, y, h)`` with ``h`` the height above it, m.

        Returns
        -------
        ndarray, shape (N, 3)
            World positions, m.
        """
        p = np.atleast_2d(np.asarray(points, dtype=float))
        if p.shape[1] == 2:
            p = np.column_stack([p, np.zeros(len(p))])
        if p.shape[1] != 3:
            raise ValueError(f"garment_to_world: expected (N, 2) or (N, 3) points, got {p.shape}")
        return p @ self.world_from_garment[:3, :3].T + self.world_from_garment[:3, 3]

    def world_to_garment(self, points) -> np.ndarray:
        """Inverse of :meth:`garment_to_world`: world (N, 3) -> garment ``(x, y, h)`` (N, 3)."""
        p = np.atleast_2d(np.asarray(points, dtype=float))
        inv = np.linalg.inv(self.world_from_garment)
        return p @ inv[:3, :3].T + inv[:3, 3]

    def garment_line_to_world(self, line) -> tuple[tuple[float, float], tuple[float, float]]:
        """A fold line (two garment-frame points) as two world (x, y) points."""
        w = self.garment_to_world(np.asarray(line, dtype=float))
        return (tuple(w[0, :2]), tuple(w[1, :2]))

    def table_box(self) -> tuple[np.ndarray, np.ndarray]:
        """``(centre, half_extents)`` of the table-top box in the world, m."""
        c = self.config
        half = np.array([c.table_size[0] / 2, c.table_size[1] / 2, c.table_thickness / 2])
        centre = np.array([c.table_corner[0] + half[0], c.table_corner[1] + half[1], c.table_top_z - half[2]])
        return centre, half
