"""Fold metrics of the paper's Fig. 10, pure numpy: the cloth's projected area on the table
(rasterised triangles, so a crumpled or layered cloth is measured right, unlike a convex
hull), the size reduction R = 1 - A_after / A_before, and the fold error (mean distance of
the folded part's vertices to their mirror targets about the intended fold line).

All inputs are in one plane frame (the table's x, y, or the garment frame), metres.
"""

from __future__ import annotations

import numpy as np

#: Raster cell size for the projected area, m (2 mm: < 1% error on a 0.2 m^2 cloth).
DEFAULT_CELL = 0.002


def projected_area(points: np.ndarray, triangles: np.ndarray, cell: float = DEFAULT_CELL) -> float:
    """Area of the union of ``triangles`` projected on the plane, m^2.

    Parameters
    ----------
    points : ndarray, shape (N, 2) or (N, 3)
        Vertex positions; only x, y are used (the plane is z = const).
    triangles : ndarray, shape (M, 3)
        Vertex indices.
    cell : float
        Raster cell size, m: a cell counts when its centre is inside any triangle.
    """
    xy = np.asarray(points, dtype=float)[:, :2]
    tri = np.asarray(triangles, dtype=np.int64)
    if len(tri) == 0:
        return 0.0
    if not np.isfinite(xy).all():
        raise ValueError("projected_area: non-finite vertex positions")
    lo = xy.min(axis=0)
    shape = np.ceil((xy.max(axis=0) - lo) / cell).astype(int) + 1
    covered = np.zeros(shape, dtype=bool)
    a, b, c = xy[tri[:, 0]], xy[tri[:, 1]], xy[tri[:, 2]]
    tmin = np.floor((np.minimum(np.minimum(a, b), c) - lo) / cell).astype(int)
    tmax = np.ceil((np.maximum(np.maximum(a, b), c) - lo) / cell).astype(int)
    for k in range(len(tri)):
        (i0, j0), (i1, j1) = tmin[k], np.minimum(tmax[k], shape - 1)
        gx = lo[0] + (np.arange(i0, i1 + 1) + 0.5) * cell
        gy = lo[1] + (np.arange(j0, j1 + 1) + 0.5) * cell
        px, py = np.meshgrid(gx, gy, indexing="ij")
        inside = _inside_triangle(px, py, a[k], b[k], c[k])
        covered[i0 : i1 + 1, j0 : j1 + 1] |= inside
    return float(covered.sum() * cell * cell)


def _inside_triangle(px, py, a, b, c) -> np.ndarray:
    d1 = (px - b[0]) * (a[1] - b[1]) - (a[0] - b[0]) * (py - b[1])
    d2 = (px - c[0]) * (b[1] - c[1]) - (b[0] - c[0]) * (py - c[1])
    d3 = (px - a[0]) * (c[1] - a[1]) - (c[0] - a[0]) * (py - a[1])
    neg = (d1 < 0) | (d2 < 0) | (d3 < 0)
    pos = (d1 > 0) | (d2 > 0) | (d3 > 0)
    return ~(neg & pos)


def size_reduction(area_before: float, area_after: float) -> float:
    """Size reduction R = 1 - A_after / A_before (Fig. 10): 0.5 for a perfect half fold."""
    if area_before <= 0.0:
        raise ValueError(f"size_reduction: area before must be positive, got {area_before}")
    return 1.0 - area_after / area_before


def mirror(points: np.ndarray, line: tuple) -> np.ndarray:
    """Reflect ``points`` (N, 2+) about the line through ``line = ((x0, y0), (x1, y1))``."""
    p = np.asarray(points, dtype=float)[:, :2]
    p0, p1 = np.asarray(line[0], dtype=float), np.asarray(line[1], dtype=float)
    d = (p1 - p0) / np.linalg.norm(p1 - p0)
    foot = p0 + np.outer((p - p0) @ d, d)
    return 2.0 * foot - p


def side(points: np.ndarray, line: tuple) -> np.ndarray:
    """Signed side of each point (N,) relative to ``line``; same sign = same side."""
    p = np.asarray(points, dtype=float)[:, :2]
    (x0, y0), (x1, y1) = line
    return (x1 - x0) * (p[:, 1] - y0) - (y1 - y0) * (p[:, 0] - x0)


def fold_error(before: np.ndarray, after: np.ndarray, line: tuple, moving_side: float) -> float:
    """Mean distance of the folded part's vertices to their mirror targets, m.

    Parameters
    ----------
    before, after : ndarray, shape (N, 2) or (N, 3)
        Vertex positions before and after the fold (same order); x, y are used.
    line : ((x0, y0), (x1, y1))
        The intended fold line.
    moving_side : float
        Sign (or any point's :func:`side` value) of the side that is folded over.

    The folded part is the set of vertices on ``moving_side`` before the fold; the target of
    each is its mirror image about ``line``.
    """
    b = np.asarray(before, dtype=float)[:, :2]
    a = np.asarray(after, dtype=float)[:, :2]
    moved = side(b, line) * np.sign(moving_side) > 0
    if not moved.any():
        raise ValueError("fold_error: no vertex lies on the moving side of the fold line")
    return float(np.linalg.norm(a[moved] - mirror(b[moved], line), axis=1).mean())
