"""The S-AOG: the garment's spatial decomposition and the fluents the C-AOG acts on (IV-A-2).

The paper's C-AOG is "derived from S-AOG and T-AOG". The S-AOG here is an And-graph

    garment -> parts -> keypoints

over the garment's flat layout (garment frame, m): one **part** per keypoint, the region of the
flat garment nearer to that keypoint than to any other (the Voronoi cell inside the outline,
the same partition ``teleop inspect`` colours the cloth by), and the **relations** between
parts: ``adjacent`` (their regions share a border) and, for adjacent parts, ``left_of``
(smaller mean x) and ``below`` (smaller mean y: nearer the hem).

Each part carries a **fluent**, its state at a moment, perceived from points of the garment
(grid points of the virtual garment, nodes of the simulated cloth): ``flat`` where it lay, or
folded ``on:<part>`` (onto the part that is now beneath most of it; ``on:table`` if nothing
is). A point is *displaced* when it lies farther than ``move_m`` from where it lay flat
(positions in a garment frame registered to the cloth, so a garment pushed across the table is
not "folded"); a part is folded when at least ``folded_share`` of its area is displaced. The
part beneath a displaced point is the part of the nearest point within ``under_m`` in the
plane that is lower by at least ``layer_m`` (or, where layers lie at one height, the nearest
point that has not moved). :func:`fluents` implements it for any points;
:func:`virtual_fold` folds the virtual garment the way a demonstration did (the part on the
grasp side of the fold line mirrored over it, on top), so the learner sees the garment's state
before and after each demonstrated action without a cloth simulator.

Pure numpy; the robot's side (``robot.perception``) supplies the cloth's points.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from teleop_aog.utils.geometry import points_in_polygon

FLAT = "flat"
ON_TABLE = "on:table"


@dataclass(frozen=True)
class FluentConfig:
    """Thresholds of :func:`fluents` (m, share of a part's area)."""

    move_m: float = 0.05
    folded_share: float = 0.5
    under_m: float = 0.03
    layer_m: float = 0.002


@dataclass(frozen=True)
class Part:
    """One part: the region of the flat garment nearest ``keypoint``; its ``role`` (the shared
    vocabulary), ``centre`` (x, y) and ``area`` (m^2) on the flat garment."""

    name: str
    keypoint: str
    role: str | None
    centre: tuple[float, float]
    area: float


@dataclass(frozen=True)
class Relation:
    """A spatial relation between two parts: ``adjacent``, ``left_of`` or ``below`` (a of b)."""

    kind: str
    a: str
    b: str


@dataclass(frozen=True)
class SAOG:
    """The garment's S-AOG (module docstring): ``garment`` type, ``parts`` by name (one per
    keypoint, the same names), ``relations``, ``keypoints`` (x, y) of the flat garment,
    ``states`` the fluent values seen per part in the demonstrations with their counts,
    ``goal`` the fluents that held at the end of every demonstration, and ``fluent`` the
    thresholds the fluents were perceived with (the robot perceives its cloth with the same)."""

    garment: str
    parts: dict[str, Part]
    relations: tuple[Relation, ...]
    keypoints: dict[str, tuple[float, float]]
    states: dict[str, dict[str, int]] = field(default_factory=dict)
    goal: dict[str, str] = field(default_factory=dict)
    fluent: FluentConfig = field(default_factory=FluentConfig)

    def part_of(self, rest_xy: np.ndarray) -> np.ndarray:
        """The part index (into ``list(self.parts)``) of each flat point (N, 2)."""
        names = list(self.parts)
        kp = np.array([self.keypoints[self.parts[n].keypoint] for n in names], dtype=float).reshape(-1, 2)
        xy = np.asarray(rest_xy, dtype=float).reshape(-1, 2)
        return np.argmin(np.linalg.norm(xy[:, None, :] - kp[None], axis=2), axis=1)


def grid_points(outline: np.ndarray, spacing: float) -> np.ndarray:
    """Points (N, 2) on a square grid of ``spacing`` inside the polygon ``outline`` (K, 2)."""
    outline = np.asarray(outline, dtype=float)
    lo, hi = outline.min(axis=0), outline.max(axis=0)
    xs = np.arange(lo[0] + spacing / 2, hi[0], spacing)
    ys = np.arange(lo[1] + spacing / 2, hi[1], spacing)
    grid = np.array(np.meshgrid(xs, ys)).reshape(2, -1).T
    return grid[points_in_polygon(grid, outline)]


def outline_of(size: Sequence[float], outline: Sequence | None) -> np.ndarray:
    """The garment's outline (K, 2): as given, or the rectangle of ``size`` (w, l) about the centre."""
    if outline:
        return np.asarray(outline, dtype=float)
    w, length = float(size[0]) / 2, float(size[1]) / 2
    return np.array([[-w, -length], [w, -length], [w, length], [-w, length]])


def build_saog(garment: str, keypoints: dict, roles: dict, outline: np.ndarray, spacing: float = 0.01) -> SAOG:
    """The S-AOG of a flat garment (module docstring): parts and their relations from the
    keypoints' Voronoi cells inside ``outline`` (K, 2), measured on a ``spacing`` grid."""
    names = list(keypoints)
    if not names:
        raise ValueError(f"{garment}: no keypoints to decompose the garment by")
    kp = {n: (float(keypoints[n][0]), float(keypoints[n][1])) for n in names}
    draft = SAOG(garment, {n: Part(n, n, roles.get(n), kp[n], 0.0) for n in names}, (), kp)
    points = grid_points(outline, spacing)
    owner = draft.part_of(points)
    parts = {}
    for i, n in enumerate(names):
        mine = points[owner == i]
        centre = tuple(map(float, mine.mean(axis=0))) if len(mine) else kp[n]
        parts[n] = Part(n, n, roles.get(n), centre, float(len(mine) * spacing * spacing))
    relations = []
    # neighbouring grid points (4-neighbourhood) of different parts: the parts share a border
    index = {tuple(np.round(p / spacing).astype(int)): k for k, p in enumerate(points)}
    touching = set()
    for (ix, iy), k in index.items():
        for dx, dy in ((1, 0), (0, 1)):
            other = index.get((ix + dx, iy + dy))
            if other is not None and owner[other] != owner[k]:
                touching.add(tuple(sorted((int(owner[k]), int(owner[other])))))
    for i, j in sorted(touching):
        a, b = names[i], names[j]
        relations.append(Relation("adjacent", a, b))
        (ax, ay), (bx, by) = parts[a].centre, parts[b].centre
        if abs(ax - bx) >= abs(ay - by):
            relations.append(Relation("left_of", a, b) if ax < bx else Relation("left_of", b, a))
        else:
            relations.append(Relation("below", a, b) if ay < by else Relation("below", b, a))
    return SAOG(garment, parts, tuple(relations), kp)


@dataclass(frozen=True)
class Fluent:
    """A part's perceived state: ``value`` (``flat`` or ``on:<part>``) and the share of its
    area displaced."""

    value: str
    share: float

    @property
    def folded(self) -> bool:
        return self.value != FLAT


def fluents(saog: SAOG, rest_xy: np.ndarray, now: np.ndarray, weights: np.ndarray | None = None,
            config: FluentConfig = FluentConfig()) -> dict[str, Fluent]:
    """Each part's fluent (module docstring) from points of the garment.

    Parameters
    ----------
    rest_xy : ndarray, shape (N, 2)
        Where each point lies on the flat garment, garment frame, m.
    now : ndarray, shape (N, 3)
        Where each point is now: (x, y) in the garment frame registered to the cloth, and its
        height above the table, m.
    weights : ndarray, shape (N,), optional
        Each point's share of the garment's area (default: equal).
    """
    rest_xy = np.asarray(rest_xy, dtype=float).reshape(-1, 2)
    now = np.asarray(now, dtype=float).reshape(-1, 3)
    w = np.ones(len(rest_xy)) if weights is None else np.asarray(weights, dtype=float)
    names = list(saog.parts)
    owner = saog.part_of(rest_xy)
    moved = np.linalg.norm(now[:, :2] - rest_xy, axis=1) > config.move_m
    beneath = _beneath(now, moved, ~moved, config)
    out = {}
    for i, name in enumerate(names):
        mine = owner == i
        total = w[mine].sum()
        share = float(w[mine & moved].sum() / total) if total > 0 else 0.0
        if share < config.folded_share:
            out[name] = Fluent(FLAT, share)
            continue
        votes: dict[str, float] = {}
        for k in np.flatnonzero(mine & moved):
            under = names[owner[beneath[k]]] if beneath[k] >= 0 and owner[beneath[k]] != i else "table"
            votes[under] = votes.get(under, 0.0) + w[k]
        onto = max(sorted(votes), key=lambda n: votes[n])
        out[name] = Fluent(f"on:{onto}", share)
    return out


def _beneath(now: np.ndarray, which: np.ndarray, flat: np.ndarray, config: FluentConfig, k: int = 24) -> np.ndarray:
    """For each point (N,) flagged in ``which``: the index of the point under it, else -1: the
    nearest point within ``under_m`` in the plane that lies at least ``layer_m`` lower; if none
    does (layers that pass through each other, as a cloth simulated without self-collision's),
    the nearest ``flat`` one (a point that has not moved lies under whatever was laid over it).
    A k-d tree query of the ``k`` nearest."""
    from scipy.spatial import cKDTree

    out = np.full(len(now), -1)
    idx = np.flatnonzero(which)
    if not len(idx):
        return out
    k = min(k, len(now))
    dist, nbr = cKDTree(now[:, :2]).query(now[idx, :2], k=k, distance_upper_bound=config.under_m)
    dist, nbr = dist.reshape(len(idx), k), nbr.reshape(len(idx), k)
    valid = np.isfinite(dist)
    safe = np.where(valid, nbr, 0)
    rows = np.arange(len(idx))
    for candidate in (valid & (now[safe, 2] < now[idx, 2][:, None] - config.layer_m), valid & flat[safe]):
        first = np.argmax(candidate, axis=1)
        found = candidate[rows, first] & (out[idx] < 0)
        out[idx[found]] = safe[rows, first][found]
    return out


def fold_line_of(grasps: Sequence[tuple[np.ndarray, np.ndarray]]) -> tuple[np.ndarray, float]:
    """The fold line of one action from its grasp -> landing pairs (garment x-y, m), as ``(n,
    c)``: the points ``x`` with ``n . x = c``, ``n`` the unit mean of the carry directions (so the
    grasped side is ``n . x < c``), ``c`` the mean of ``n`` at the carries' midpoints (each
    landing is its grasp mirrored over the perpendicular bisector)."""
    starts = np.array([np.asarray(s, dtype=float)[:2] for s, _ in grasps])
    ends = np.array([np.asarray(e, dtype=float)[:2] for _, e in grasps])
    dirs = ends - starts
    lengths = np.linalg.norm(dirs, axis=1, keepdims=True)
    if not (lengths > 1e-6).any():
        raise ValueError("fold line: no grasp moved")
    n = (dirs / np.maximum(lengths, 1e-12)).mean(axis=0)
    n /= np.linalg.norm(n)
    c = float((((starts + ends) / 2) @ n).mean())
    return n, c


def virtual_fold(now: np.ndarray, grasps: Sequence[tuple[np.ndarray, np.ndarray]], thickness: float = 0.003) -> np.ndarray:
    """The garment's points (N, 3) after a fold (module docstring): every point on the grasp
    side of :func:`fold_line_of` mirrored over it and laid on top, its layers in reverse order
    (the stack turns over)."""
    now = np.array(now, dtype=float).reshape(-1, 3)
    n, c = fold_line_of(grasps)
    s = now[:, :2] @ n - c
    moving = s < 0
    if not moving.any():
        return now
    out = now.copy()
    out[moving, :2] -= 2.0 * s[moving, None] * n
    top = now[~moving, 2].max() if (~moving).any() else 0.0
    out[moving, 2] = top + thickness + (now[moving, 2].max() - now[moving, 2])
    return out


def default_landing(point) -> np.ndarray:
    """Where an area is laid when the demonstration recorded no points (scene A): mirrored over
    the garment's centre line across its larger offset from the centre (a sleeve across the
    body, a hem corner up). The learner's own stand-in, used only to follow the S-AOG's fluents
    through a scene-A demonstration (the recording names no fold line); the robot's uninformed
    default mirrors about the perceived cloth's centroid instead (``replay.plan.default_landings``)."""
    p = np.asarray(point, dtype=float)[:2].copy()
    axis = 0 if abs(p[0]) >= abs(p[1]) else 1
    p[axis] = -p[axis]
    return p


def states_of(values: dict[str, Fluent]) -> dict[str, str]:
    """``{part: fluent value}`` of perceived fluents."""
    return {k: v.value for k, v in values.items()}
