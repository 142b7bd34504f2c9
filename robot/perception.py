"""Perceiving the cloth from its mesh: where the garment lies now, its projected area, its
keypoints, the fold line of what moved; the input of the S-AOG's fluents
(``learner.saog.fluents``, computed by ``replay``: ``robot/`` knows nothing of the learner).

Registration: the garment may have been pushed across the table since it was laid out (or
by the folds themselves), so positions are compared in a garment frame *registered* to the
cloth: the 2-D rigid motion (a shift and a yaw on the table) that best maps the flat layout
(:class:`robot.driver.ClothModel`) onto the nodes that still lie flat. A trimmed least-squares
fit (Kabsch, on the table plane) from the nominal frame: nodes farther from where the fit puts
them than a threshold are dropped (folded nodes, the ones a fold moved), the fit repeated, the
threshold tightened (``PerceptionConfig.thresholds``).

Fold line: a fold mirrors the moved nodes over a line, so each moved node's rest and current
positions are mirror images: the line is the perpendicular bisector of each pair. Its normal is
the mean direction rest -> now of the moved nodes, its offset the mean projection of their
midpoints.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import RigidTransform, Rotation

from teleop_aog.robot import metrics
from teleop_aog.robot.driver import ClothModel, RobotState


@dataclass(frozen=True)
class PerceptionConfig:
    """``thresholds`` the successive inlier distances of the registration, m; ``min_inliers``
    the least share of nodes a fit may rest on; ``moved_m`` how far a node must be from its
    registered rest place to count as moved (for the fold line), m."""

    thresholds: tuple[float, ...] = (0.10, 0.05, 0.03, 0.02)
    min_inliers: float = 0.15
    moved_m: float = 0.05


@dataclass(frozen=True)
class ClothView:
    """The cloth as perceived.

    ``garment_from_registered`` the registered garment frame in the nominal one (how far the
    garment was pushed: a shift and a yaw on the table); ``world_from_garment`` the registered
    frame in the world; ``vertices`` (N, 3) the nodes in the registered frame, (x, y, height
    above the table), m; ``rest_xy`` (N, 2), ``triangles`` (M, 3) and ``weights`` (N,) (each
    node's share of the flat garment's area) of the flat layout; ``keypoints`` {name: (3,)} in
    the registered frame; ``area`` the projected area, m^2; ``inliers`` the share of nodes the
    registration rests on; ``fold_line`` ((x0, y0), (x1, y1)) in the registered frame of the
    moved nodes, None when none moved.
    """

    garment_from_registered: RigidTransform
    world_from_garment: RigidTransform
    vertices: np.ndarray
    rest_xy: np.ndarray
    triangles: np.ndarray
    weights: np.ndarray
    keypoints: dict[str, np.ndarray]
    area: float
    inliers: float
    fold_line: tuple[tuple[float, float], tuple[float, float]] | None

    @property
    def shift(self) -> tuple[float, float, float]:
        """The garment's displacement from its nominal place: (dx, dy) m and the yaw, rad."""
        t, r = self.garment_from_registered.as_components()
        return float(t[0]), float(t[1]), float(r.as_euler("xyz")[2])


def node_weights(rest_xy: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    """Each node's share (N,) of the flat mesh's area: a third of every triangle it is in."""
    a, b, c = (rest_xy[triangles[:, k]] for k in range(3))
    u, v = b - a, c - a
    area = 0.5 * np.abs(u[:, 0] * v[:, 1] - u[:, 1] * v[:, 0])
    w = np.zeros(len(rest_xy))
    for k in range(3):
        np.add.at(w, triangles[:, k], area / 3.0)
    return w / w.sum()


def kabsch_2d(source: np.ndarray, target: np.ndarray, weights: np.ndarray | None = None) -> tuple[float, np.ndarray]:
    """The rotation angle (rad) and shift (2,) of the rigid motion of the plane that maps
    ``source`` (N, 2) onto ``target`` (N, 2) best in the (weighted) least-squares sense."""
    w = np.ones(len(source)) if weights is None else np.asarray(weights, dtype=float)
    w = w / w.sum()
    cs, ct = w @ source, w @ target
    s, t = source - cs, target - ct
    h = (s * w[:, None]).T @ t
    angle = float(np.arctan2(h[0, 1] - h[1, 0], h[0, 0] + h[1, 1]))
    rot = np.array([[np.cos(angle), -np.sin(angle)], [np.sin(angle), np.cos(angle)]])
    return angle, ct - rot @ cs


def register(rest_xy: np.ndarray, now_xy: np.ndarray, weights: np.ndarray,
             config: PerceptionConfig = PerceptionConfig()) -> tuple[RigidTransform, np.ndarray]:
    """The registered frame in the nominal one (a rigid motion of the table plane, as a
    RigidTransform) mapping the flat layout ``rest_xy`` (N, 2) onto the nodes ``now_xy`` (N, 2)
    that still lie flat (module docstring), and the inlier mask (N,)."""
    angle, shift = 0.0, np.zeros(2)
    inliers = np.ones(len(rest_xy), dtype=bool)
    for threshold in config.thresholds:
        rot = np.array([[np.cos(angle), -np.sin(angle)], [np.sin(angle), np.cos(angle)]])
        residual = np.linalg.norm(rest_xy @ rot.T + shift - now_xy, axis=1)
        candidate = residual <= threshold
        if candidate.sum() < config.min_inliers * len(rest_xy):
            break
        inliers = candidate
        angle, shift = kabsch_2d(rest_xy[inliers], now_xy[inliers], weights[inliers])
    return RigidTransform.from_components([shift[0], shift[1], 0.0], Rotation.from_euler("z", angle)), inliers


def fold_line(rest_xy: np.ndarray, now_xy: np.ndarray, moved: np.ndarray, weights: np.ndarray):
    """The line ((x0, y0), (x1, y1)) the ``moved`` nodes were mirrored over (module docstring),
    None if none moved."""
    if not moved.any():
        return None
    d = now_xy[moved] - rest_xy[moved]
    w = weights[moved]
    n = (d / np.maximum(np.linalg.norm(d, axis=1, keepdims=True), 1e-12) * w[:, None]).sum(axis=0)
    if np.linalg.norm(n) < 1e-9:
        return None
    n /= np.linalg.norm(n)
    c = float(w @ (((rest_xy[moved] + now_xy[moved]) / 2) @ n) / w.sum())
    foot, along = c * n, np.array([-n[1], n[0]])
    return (tuple(map(float, foot - along)), tuple(map(float, foot + along)))


def perceive(state: RobotState, model: ClothModel, world_from_garment: RigidTransform,
             config: PerceptionConfig = PerceptionConfig()) -> ClothView:
    """The cloth of ``state`` as perceived (:class:`ClothView`; module docstring), relative to
    the garment's nominal frame ``world_from_garment``."""
    nominal = world_from_garment.inv().apply(state.cloth_vertices)
    weights = node_weights(model.rest_xy, model.triangles)
    garment_from_registered, inliers = register(model.rest_xy, nominal[:, :2], weights, config)
    registered = garment_from_registered.inv().apply(nominal)
    moved = np.linalg.norm(registered[:, :2] - model.rest_xy, axis=1) > config.moved_m
    return ClothView(
        garment_from_registered=garment_from_registered,
        world_from_garment=world_from_garment * garment_from_registered,
        vertices=registered, rest_xy=model.rest_xy, triangles=model.triangles, weights=weights,
        keypoints={name: registered[i] for name, i in model.keypoints.items()},
        area=metrics.projected_area(state.cloth_vertices, state.cloth_triangles),
        inliers=float(inliers.mean()),
        fold_line=fold_line(model.rest_xy, registered[:, :2], moved, weights),
    )
