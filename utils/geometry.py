"""Plane geometry shared by the learner (garment grids, keypoints on cut pieces) and the robot
(cloth meshes): which points lie inside a polygon.

Imports nothing of the project, so the learner and the robot, which may not import each other,
both use this one implementation.
"""

from __future__ import annotations

import numpy as np


def points_in_polygon(points: np.ndarray, polygon: np.ndarray) -> np.ndarray:
    """Even-odd rule: which of ``points`` (N, 2) lie inside ``polygon`` (K, 2). Returns (N,) bool.

    A ray from each point towards +x is tested against every edge; a point exactly on an edge
    may fall either way.
    """
    x, y = points[:, 0:1], points[:, 1:2]
    x0, y0 = polygon[:, 0], polygon[:, 1]
    x1, y1 = np.roll(x0, -1), np.roll(y0, -1)
    crosses = (y0 > y) != (y1 > y)
    with np.errstate(divide="ignore", invalid="ignore"):
        xi = x0 + (y - y0) * (x1 - x0) / (y1 - y0)
    return (crosses & (x < xi)).sum(axis=1) % 2 == 1
