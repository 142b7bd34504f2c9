"""Triangulate a garment outline into a cloth mesh (numpy + scipy's Delaunay, no pybullet).

The mesh is what the soft body simulates: nodes on a near-uniform grid of spacing ``spacing``
inside the outline, nodes every ``spacing`` along the outline itself (so the edge of the cloth
is the garment's edge), and every keypoint exactly on a node (so "grasp the left sleeve" has a
node to grasp and a node to track). Triangles whose centroid falls outside the outline are
dropped, which is what makes concave outlines (the trousers' crotch) come out right.
"""

from __future__ import annotations

import hashlib
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.spatial import Delaunay

from teleop_aog.robot.errors import RobotError
from teleop_aog.robot.garments import Garment
from teleop_aog.utils.geometry import points_in_polygon

#: Default node spacing of :func:`triangulate`, m (~350-450 nodes on the project's garments);
#: the simulator picks its spacing from a node count instead (:func:`spacing_for`, robot.sim.SIM_NODES).
DEFAULT_SPACING = 0.025


@dataclass(frozen=True)
class ClothMesh:
    """A flat triangle mesh in the garment frame.

    Attributes
    ----------
    vertices : ndarray, shape (N, 2)
        Node positions (x, y) in the garment frame, m.
    triangles : ndarray, shape (M, 3)
        Vertex indices, counter-clockwise seen from +z.
    keypoints : dict
        ``{keypoint name: vertex index}``; the vertex sits exactly at the keypoint.
    """

    vertices: np.ndarray
    triangles: np.ndarray
    keypoints: dict[str, int]

    def area(self) -> float:
        """Total triangle area, m^2."""
        a, b, c = (self.vertices[self.triangles[:, k]] for k in range(3))
        return float(0.5 * np.abs(_cross(b - a, c - a)).sum())


def spacing_for(garment: Garment, nodes: int) -> float:
    """Node spacing (m) giving about ``nodes`` nodes on ``garment``: a triangular grid of
    spacing h holds 2 / (sqrt(3) h^2) nodes per m^2, plus ~8% on the outline."""
    return float(np.clip(np.sqrt(2.0 * 1.08 * garment.area() / (np.sqrt(3.0) * nodes)), 0.01, 0.1))


def _cross(u: np.ndarray, v: np.ndarray) -> np.ndarray:
    return u[..., 0] * v[..., 1] - u[..., 1] * v[..., 0]


def distance_to_outline(points: np.ndarray, polygon: np.ndarray) -> np.ndarray:
    """Distance of each of ``points`` (N, 2) to the closed polyline ``polygon`` (K, 2), m."""
    a = polygon
    b = np.roll(polygon, -1, axis=0)
    ab = b - a
    ap = points[:, None, :] - a[None, :, :]
    t = np.clip((ap * ab).sum(-1) / (ab * ab).sum(-1), 0.0, 1.0)
    closest = a[None] + t[..., None] * ab[None]
    return np.linalg.norm(points[:, None, :] - closest, axis=-1).min(axis=1)


def _outline_samples(polygon: np.ndarray, spacing: float) -> np.ndarray:
    pts = []
    for a, b in zip(polygon, np.roll(polygon, -1, axis=0)):
        n = max(1, int(np.ceil(np.linalg.norm(b - a) / spacing)))
        pts.append(a + (b - a) * (np.arange(n) / n)[:, None])
    return np.concatenate(pts)


def triangulate(garment: Garment, spacing: float = DEFAULT_SPACING) -> ClothMesh:
    """Mesh ``garment``'s outline with nodes about ``spacing`` apart, keypoints on nodes.

    Parameters
    ----------
    garment : Garment
        Outline (CCW polygon) and keypoints in the garment frame, m.
    spacing : float
        Target node spacing, m (0.01-0.1).
    """
    if not 0.01 <= spacing <= 0.1:
        raise RobotError(f"{garment.name}: mesh spacing {spacing} m out of range; expected 0.01..0.1")
    polygon = np.asarray(garment.outline, dtype=float)
    boundary = _outline_samples(polygon, spacing)
    lo, hi = polygon.min(axis=0), polygon.max(axis=0)
    # Hexagonal-ish grid (odd rows shifted half a step): near-equilateral triangles, stable springs.
    dy = spacing * np.sqrt(3.0) / 2.0
    rows = []
    for i, y in enumerate(np.arange(lo[1], hi[1] + dy, dy)):
        xs = np.arange(lo[0] + (spacing / 2.0 if i % 2 else 0.0), hi[0] + spacing, spacing)
        rows.append(np.column_stack([xs, np.full_like(xs, y)]))
    grid = np.concatenate(rows)
    inside = points_in_polygon(grid, polygon) & (distance_to_outline(grid, polygon) > 0.5 * spacing)
    nodes = np.concatenate([boundary, grid[inside]])
    names = list(garment.keypoints)
    kp = np.array([garment.keypoints[n] for n in names], dtype=float)
    # Each keypoint replaces the nearest node closer than half a spacing, else is added.
    near = np.linalg.norm(nodes[:, None] - kp[None], axis=-1)
    drop = np.zeros(len(nodes), dtype=bool)
    for k in range(len(kp)):
        i = int(np.argmin(near[:, k]))
        if near[i, k] < 0.5 * spacing and not np.any(distance_to_outline(nodes[i : i + 1], polygon) < 1e-9):
            drop[i] = True
    nodes = np.concatenate([nodes[~drop], kp])
    nodes = _unique(nodes, 1e-6)
    tri = Delaunay(nodes).simplices
    centroids = nodes[tri].mean(axis=1)
    tri = tri[points_in_polygon(centroids, polygon)]
    # Orient counter-clockwise.
    a, b, c = (nodes[tri[:, k]] for k in range(3))
    flip = _cross(b - a, c - a) < 0
    tri[flip] = tri[flip][:, [0, 2, 1]]
    used = np.unique(tri)
    remap = -np.ones(len(nodes), dtype=int)
    remap[used] = np.arange(len(used))
    nodes, tri = nodes[used], remap[tri]
    index = {}
    for name, p in zip(names, kp):
        i = int(np.argmin(np.linalg.norm(nodes - p, axis=1)))
        if np.linalg.norm(nodes[i] - p) > 1e-6:
            raise RobotError(f"{garment.name}: keypoint {name} at {tuple(p)} is outside the outline")
        index[name] = i
    return ClothMesh(nodes, tri.astype(np.int64), index)


def _unique(points: np.ndarray, tol: float) -> np.ndarray:
    keys = np.round(points / tol).astype(np.int64)
    _, first = np.unique(keys, axis=0, return_index=True)
    return points[np.sort(first)]


def write_obj(mesh: ClothMesh, path: Path, z: np.ndarray | None = None) -> Path:
    """Write ``mesh`` as a Wavefront OBJ (1-based faces); vertex order is node order.

    ``z`` (N,) gives the vertices' heights (default 0: the flat garment).
    """
    zs = np.zeros(len(mesh.vertices)) if z is None else np.asarray(z, dtype=float)
    lines = [f"v {x:.6f} {y:.6f} {h:.6f}" for (x, y), h in zip(mesh.vertices, zs)]
    lines += [f"f {a + 1} {b + 1} {c + 1}" for a, b, c in mesh.triangles]
    path.write_text("\n".join(lines) + "\n")
    return path


def cached_obj(mesh: ClothMesh, directory: Path, stem: str) -> Path:
    """Write ``mesh`` to ``directory`` under a content-addressed name (reused when unchanged)."""
    digest = hashlib.sha1(mesh.vertices.tobytes() + mesh.triangles.tobytes()).hexdigest()[:12]
    path = directory / f"{stem}-{digest}.obj"
    if not path.is_file():
        tmp = path.with_suffix(f".{os.getpid()}.tmp")  # parallel workers write their own
        write_obj(mesh, tmp)
        tmp.replace(path)
    return path
