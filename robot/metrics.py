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
        Raster cell size, m: a cell counts when its centre is inside any triangle (on its
        border included), found row by row (a scanline per triangle and row, all at once).
    """
    xy = np.asarray(points, dtype=float)[:, :2]
    tri = np.asarray(triangles, dtype=np.int64)
    if len(tri) == 0:
        return 0.0
    if not np.isfinite(xy).all():
        raise ValueError("projected_area: non-finite vertex positions")
    lo = xy.min(axis=0)
    shape = np.ceil((xy.max(axis=0) - lo) / cell).astype(int) + 1
    # Scanlines: for every triangle and every raster row whose cell centres it spans, the run of
    # cells whose centre lies between its edges; the runs are summed into a difference array
    # (+1 at a run's first cell, -1 past its last), whose running sum > 0 is the union.
    v = (xy[tri] - lo) / cell - 0.5  # (M, 3, 2) in cell-centre units: centre of cell (i, j) at (i, j)
    y0 = np.ceil(v[:, :, 1].min(axis=1)).astype(np.int64)
    y1 = np.floor(v[:, :, 1].max(axis=1)).astype(np.int64)
    rows = np.maximum(y1 - y0 + 1, 0)
    k = np.repeat(np.arange(len(tri)), rows)
    j = y0[k] + np.arange(rows.sum()) - np.repeat(np.cumsum(rows) - rows, rows)
    p, q = v[k], np.roll(v[k], -1, axis=1)  # the three edges (p -> q) of each row's triangle
    py, qy = p[:, :, 1], q[:, :, 1]
    crossing = (np.minimum(py, qy) <= j[:, None]) & (j[:, None] <= np.maximum(py, qy))
    with np.errstate(divide="ignore", invalid="ignore"):
        x = np.where(qy != py, p[:, :, 0] + (j[:, None] - py) * (q[:, :, 0] - p[:, :, 0]) / (qy - py), p[:, :, 0])
    flat = qy == py  # a horizontal edge on the row: both of its ends bound the run
    x_lo = np.where(crossing, np.where(flat, np.minimum(p[:, :, 0], q[:, :, 0]), x), np.inf).min(axis=1)
    x_hi = np.where(crossing, np.where(flat, np.maximum(p[:, :, 0], q[:, :, 0]), x), -np.inf).max(axis=1)
    i0 = np.clip(np.ceil(x_lo - 1e-12).astype(np.int64), 0, shape[0])
    i1 = np.clip(np.floor(x_hi + 1e-12).astype(np.int64), -1, shape[0] - 1)
    run = (i1 >= i0) & (j >= 0) & (j < shape[1])
    diff = np.zeros((shape[0] + 1, shape[1]), dtype=np.int64)
    np.add.at(diff, (i0[run], j[run]), 1)
    np.add.at(diff, (i1[run] + 1, j[run]), -1)
    covered = np.cumsum(diff, axis=0)[: shape[0]] > 0
    return float(covered.sum() * cell * cell)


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
