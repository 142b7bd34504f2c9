"""utils.geometry: the even-odd rule against shapes whose inside is known in closed form."""

import numpy as np
import pytest

from teleop_aog.utils.geometry import points_in_polygon


def _off_edges(points: np.ndarray, polygon: np.ndarray, margin: float = 1e-6) -> np.ndarray:
    """Points farther than ``margin`` from every edge (on an edge the rule may fall either way)."""
    a, b = polygon, np.roll(polygon, -1, axis=0)
    ab = b - a
    ap = points[:, None, :] - a[None]
    t = np.clip((ap * ab).sum(-1) / (ab * ab).sum(-1), 0.0, 1.0)
    return np.linalg.norm(ap - t[..., None] * ab[None], axis=-1).min(axis=1) > margin


@pytest.mark.parametrize("seed", range(5))
def test_a_rectangle_either_way_round(seed):
    rng = np.random.default_rng(seed)
    lo, size = rng.uniform(-1, 1, 2), rng.uniform(0.1, 2, 2)
    corners = np.array([lo, lo + [size[0], 0], lo + size, lo + [0, size[1]]])
    points = rng.uniform(lo - 0.5, lo + size + 0.5, (500, 2))
    expected = ((points > lo) & (points < lo + size)).all(axis=1)
    assert (points_in_polygon(points, corners) == expected).all()
    assert (points_in_polygon(points, corners[::-1]) == expected).all()  # clockwise too


@pytest.mark.parametrize("seed", range(5))
def test_a_regular_polygon_is_the_inner_side_of_every_edge(seed):
    rng = np.random.default_rng(seed)
    k = int(rng.integers(3, 12))
    angles = rng.uniform(0, 2 * np.pi) + 2 * np.pi * np.arange(k) / k  # counter-clockwise
    polygon = np.stack([np.cos(angles), np.sin(angles)], axis=1)
    points = rng.uniform(-1.2, 1.2, (2000, 2))
    points = points[_off_edges(points, polygon)]
    # convex: inside iff on the inner side of every edge
    edge = np.roll(polygon, -1, axis=0) - polygon
    rel = points[:, None, :] - polygon[None]
    expected = (edge[None, :, 0] * rel[..., 1] - edge[None, :, 1] * rel[..., 0] > 0).all(axis=1)
    assert (points_in_polygon(points, polygon) == expected).all()


def test_a_concave_outline_and_its_notch():
    u = np.array([[0, 0], [3, 0], [3, 2], [2, 2], [2, 1], [1, 1], [1, 2], [0, 2]], dtype=float)  # a U
    inside = points_in_polygon(np.array([[0.5, 1.5], [2.5, 1.5], [1.5, 0.5], [1.5, 1.5], [4.0, 1.0], [-1, 0.5]]), u)
    assert inside.tolist() == [True, True, True, False, False, False]


def test_no_points_and_a_vertex_on_the_ray():
    square = np.array([[0, 0], [1, 0], [1, 1], [0, 1]], dtype=float)
    assert points_in_polygon(np.empty((0, 2)), square).shape == (0,)
    diamond = np.array([[0, -1], [1, 0], [0, 1], [-1, 0]], dtype=float)  # the ray from (-0.5, 0) meets the vertex (1, 0)
    assert points_in_polygon(np.array([[-0.5, 0.0], [-2.0, 0.0]]), diamond).tolist() == [True, False]
