"""Garment meshes: node counts, keypoints on nodes, outline respected, OBJ round trip."""

import numpy as np
import pytest

from teleop_aog.robot.errors import RobotError
from teleop_aog.robot.garments import GARMENTS
from teleop_aog.robot.mesh import DEFAULT_SPACING, distance_to_outline, triangulate, write_obj
from teleop_aog.utils.geometry import points_in_polygon


@pytest.mark.parametrize("name", sorted(GARMENTS))
def test_default_mesh_fits_the_outline(name):
    g = GARMENTS[name]
    m = triangulate(g)
    assert 200 <= len(m.vertices) <= 1500
    poly = np.asarray(g.outline)
    inside = points_in_polygon(m.vertices, poly) | (distance_to_outline(m.vertices, poly) < 1e-9)
    assert inside.all()
    # the triangles tile the outline exactly: same area, counter-clockwise, every node used
    assert m.area() == pytest.approx(g.area(), rel=1e-3)
    a, b, c = (m.vertices[m.triangles[:, k]] for k in range(3))
    cross = (b - a)[:, 0] * (c - a)[:, 1] - (b - a)[:, 1] * (c - a)[:, 0]
    assert (cross > 0).all()
    assert set(np.unique(m.triangles)) == set(range(len(m.vertices)))
    # every outline vertex is a node, so the cloth's edge is the garment's edge
    for corner in poly:
        assert np.linalg.norm(m.vertices - corner, axis=1).min() < 1e-6


@pytest.mark.parametrize("name", sorted(GARMENTS))
def test_keypoints_are_nodes(name):
    g = GARMENTS[name]
    m = triangulate(g)
    assert set(m.keypoints) == set(g.keypoints)
    for kp, index in m.keypoints.items():
        assert np.allclose(m.vertices[index], g.keypoints[kp], atol=1e-6)


def test_spacing_sets_the_resolution():
    g = GARMENTS["t-shirt"]
    coarse, fine = triangulate(g, 0.035), triangulate(g, 0.015)
    assert len(coarse.vertices) < len(triangulate(g, DEFAULT_SPACING).vertices) < len(fine.vertices) <= 1500
    edges = np.concatenate([fine.triangles[:, [0, 1]], fine.triangles[:, [1, 2]], fine.triangles[:, [2, 0]]])
    lengths = np.linalg.norm(fine.vertices[edges[:, 0]] - fine.vertices[edges[:, 1]], axis=1)
    assert np.median(lengths) == pytest.approx(0.015, rel=0.2)


def test_obj_round_trip(tmp_path):
    m = triangulate(GARMENTS["towel"])
    path = write_obj(m, tmp_path / "towel.obj")
    lines = path.read_text().splitlines()
    verts = np.array([[float(t) for t in l.split()[1:]] for l in lines if l.startswith("v ")])
    faces = np.array([[int(t) - 1 for t in l.split()[1:]] for l in lines if l.startswith("f ")])
    assert np.allclose(verts[:, :2], m.vertices, atol=1e-6)
    assert (faces == m.triangles).all()


def test_bad_spacing_is_a_robot_error():
    with pytest.raises(RobotError, match="spacing"):
        triangulate(GARMENTS["towel"], 0.5)


def test_unknown_garment_is_one_robot_error_naming_the_known_ones():
    from teleop_aog.robot.garments import garment

    assert garment("towel") is GARMENTS["towel"]
    with pytest.raises(RobotError) as err:
        garment("sock")
    assert str(err.value) == "unknown garment 'sock'; expected one of dress, shorts, t-shirt, towel, trousers"
