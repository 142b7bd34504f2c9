"""Fold metrics (Fig. 10) on hand-made triangles: areas, size reduction, fold error."""

import numpy as np
import pytest

from teleop_aog.robot import metrics


def _grid(n: int, size: float = 1.0):
    """An n x n vertex grid over [0, size]^2 and its 2 (n-1)^2 triangles."""
    xs = np.linspace(0.0, size, n)
    pts = np.array([(x, y) for y in xs for x in xs])
    tri = []
    for j in range(n - 1):
        for i in range(n - 1):
            a = j * n + i
            tri += [(a, a + 1, a + n + 1), (a, a + n + 1, a + n)]
    return pts, np.array(tri)


def test_unit_square_area():
    pts = np.array([[0, 0], [1, 0], [1, 1], [0, 1]], dtype=float)
    tri = np.array([[0, 1, 2], [0, 2, 3]])
    assert metrics.projected_area(pts, tri) == pytest.approx(1.0, rel=0.01)


def test_unit_square_folded_in_half():
    pts, tri = _grid(11)
    line = ((0.5, -1.0), (0.5, 2.0))
    folded = pts.copy()
    left = metrics.side(pts, line) > 0  # x < 0.5 is the moving side
    folded[left] = metrics.mirror(pts[left], line)
    a0 = metrics.projected_area(pts, tri)
    a1 = metrics.projected_area(folded, tri)
    assert a1 == pytest.approx(0.5, rel=0.02)
    assert metrics.size_reduction(a0, a1) == pytest.approx(0.5, abs=0.01)
    assert metrics.fold_error(pts, folded, line, moving_side=1.0) == pytest.approx(0.0, abs=1e-12)


def test_fold_error_is_the_shift_of_a_shifted_mirror():
    pts, _ = _grid(6)
    line = ((0.0, 0.5), (1.0, 0.5))
    moving = metrics.side(pts, line) < 0  # y < 0.5
    folded = pts.copy()
    folded[moving] = metrics.mirror(pts[moving], line) + [0.0, 0.03]
    assert metrics.fold_error(pts, folded, line, moving_side=-1.0) == pytest.approx(0.03, abs=1e-12)


def test_layers_are_counted_once_and_3d_points_accepted():
    pts, tri = _grid(5)
    stacked = np.concatenate([pts, pts])
    both = np.concatenate([tri, tri + len(pts)])
    z = np.random.default_rng(0).uniform(0.0, 0.05, len(stacked))
    assert metrics.projected_area(np.column_stack([stacked, z]), both) == pytest.approx(1.0, rel=0.01)


def test_area_of_random_polygons_matches_shoelace():
    rng = np.random.default_rng(42)
    for _ in range(5):
        # a random convex polygon, fan-triangulated
        ang = np.sort(rng.uniform(0, 2 * np.pi, 9))
        r = rng.uniform(0.1, 0.3)
        poly = np.column_stack([r * np.cos(ang), r * np.sin(ang)])
        tri = np.array([(0, i, i + 1) for i in range(1, len(poly) - 1)])
        shoelace = 0.5 * abs(np.dot(poly[:, 0], np.roll(poly[:, 1], -1)) - np.dot(poly[:, 1], np.roll(poly[:, 0], -1)))
        assert metrics.projected_area(poly, tri, cell=0.001) == pytest.approx(shoelace, rel=0.02)


def test_bad_inputs_raise():
    with pytest.raises(ValueError, match="positive"):
        metrics.size_reduction(0.0, 0.1)
    pts, _ = _grid(3)
    with pytest.raises(ValueError, match="moving side"):
        metrics.fold_error(pts, pts, ((5.0, -1.0), (5.0, 1.0)), moving_side=-1.0)
    with pytest.raises(ValueError, match="non-finite"):
        metrics.projected_area(np.array([[0, 0], [1, 0], [np.nan, 1]]), np.array([[0, 1, 2]]))
    assert metrics.projected_area(pts, np.zeros((0, 3), dtype=int)) == 0.0
