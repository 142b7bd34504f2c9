"""Folding: one *fold action* primitive that both scripted folds and replayed (learned)
trajectories go through, and the scripted fold of a garment from its :class:`Fold` list.

A :class:`FoldAction` gives, per arm, a stroke in the ``garment`` frame: the grasp point, the
carry waypoints ``(x, y, h)`` (h = height above the table) and the release point. Executing it:
approach above the grasp points, descend, grasp, carry along the waypoints, lay down at the
release points, release, lift, go home. Arms in one action move together (a two-keypoint fold
is one action with two strokes). Metrics (Fig. 10) are taken before and after.

The scripted carry is the half-ellipse REFERENCE.md found to work: from the grasp point to its
mirror image about the fold line, height ~0.5 x the fold radius (a semicircle keeps the cloth
taut and drags it).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from teleop_aog.robot import metrics
from teleop_aog.robot.driver import CartesianPath, Driver
from teleop_aog.robot.errors import RobotError
from teleop_aog.robot.garments import Fold, Garment


@dataclass(frozen=True)
class FoldConfig:
    """Fold motion settings (m, s, m/s).

    ``approach_height`` fingertip height above the table before descending and after
    lifting; ``grasp_height`` fingertip height at grasp and lay-down; ``arc_height_ratio``
    carry height / fold radius; ``arc_points`` waypoints of a scripted carry; ``speed`` peak
    fingertip speed; ``settle_s`` wait after release; ``home_after`` send used arms home.
    """

    approach_height: float = 0.08
    grasp_height: float = 0.012
    arc_height_ratio: float = 0.5
    arc_points: int = 40
    speed: float = 0.25
    settle_s: float = 1.5
    home_after: bool = True
    #: Scripted folds lay the grasped point down this far past (+) or short of (-) its mirror
    #: image, along the carry: a negative value leaves room for the crease loop (docs/robot.md).
    landing_offset: float = -0.02


@dataclass(frozen=True)
class ArmStroke:
    """One arm's part of a fold action, garment frame: ``grasp`` (x, y), ``waypoints``
    (M, 3) of (x, y, height above table) between grasp and release, ``release`` (x, y), m."""

    arm: str
    grasp: tuple[float, float]
    waypoints: np.ndarray
    release: tuple[float, float]

    def shifted(self, offset: np.ndarray) -> "ArmStroke":
        """The same stroke moved by ``offset`` (2,) in the garment plane."""
        w = np.asarray(self.waypoints, dtype=float).reshape(-1, 3).copy()
        w[:, :2] += offset
        return ArmStroke(self.arm, tuple(np.add(self.grasp, offset)), w, tuple(np.add(self.release, offset)))


@dataclass(frozen=True)
class FoldAction:
    """A fold action: its label, the per-arm strokes, and (optional) the intended fold for
    the fold-error metric."""

    label: str
    strokes: tuple[ArmStroke, ...]
    fold: Fold | None = None


@dataclass
class ActionResult:
    """Metrics of one executed action (areas m^2, fold error m, times s)."""

    label: str
    area_before: float
    area_after: float
    reduction: float
    fold_error: float | None
    grasped: dict[str, int]
    sim_seconds: float
    wall_seconds: float
    max_deviation: float

    def to_json(self) -> dict:
        return {k: (round(v, 6) if isinstance(v, float) else v) for k, v in self.__dict__.items()}


@dataclass
class FoldResult:
    """A whole fold: per-action results and the overall size reduction."""

    garment: str
    area_initial: float
    area_final: float
    actions: list[ActionResult] = field(default_factory=list)

    @property
    def reduction(self) -> float:
        return metrics.size_reduction(self.area_initial, self.area_final)

    def to_json(self) -> dict:
        return {
            "garment": self.garment,
            "area_initial": round(self.area_initial, 6),
            "area_final": round(self.area_final, 6),
            "reduction": round(self.reduction, 6),
            "actions": [a.to_json() for a in self.actions],
        }


def carry_arc(grasp, landing, height_ratio: float, n: int, base: float = 0.0) -> np.ndarray:
    """Waypoints (n, 3) of a half-ellipse from ``grasp`` to ``landing`` (garment plane, m).

    Horizontal semi-axis r = |landing - grasp| / 2 (the fold radius), vertical semi-axis
    ``height_ratio`` x r, on top of ``base`` (the fingertip height at grasp, m); the end
    points themselves are excluded.
    """
    g, l = np.asarray(grasp, dtype=float), np.asarray(landing, dtype=float)
    r = np.linalg.norm(l - g) / 2.0
    theta = np.linspace(0.0, np.pi, n + 2)[1:-1]
    xy = (g + l) / 2.0 - np.outer(np.cos(theta), (l - g) / 2.0)
    return np.column_stack([xy, base + height_ratio * r * np.sin(theta)])


def arm_for(driver: Driver, point) -> str:
    """The arm on whose side of the table a garment-frame point lies (world y > 0: left)."""
    return "left" if driver.scene.garment_to_world(np.asarray(point)[None])[0, 1] >= 0.0 else "right"


def scripted_action(driver: Driver, garment: Garment, fold: Fold, config: FoldConfig = FoldConfig()) -> FoldAction:
    """The fold action of ``fold``: each grasped keypoint carried to its mirror image."""
    strokes = []
    for name in fold.grasp:
        g = garment.keypoints[name]
        l = np.asarray(fold.landing(g))
        u = (l - np.asarray(g)) / max(float(np.linalg.norm(l - np.asarray(g))), 1e-9)
        l = tuple(l + config.landing_offset * u)
        strokes.append(ArmStroke(arm_for(driver, g), g, carry_arc(g, l, config.arc_height_ratio, config.arc_points, config.grasp_height), l))
    arms = [s.arm for s in strokes]
    if len(set(arms)) != len(arms):
        raise RobotError(f"{garment.name}: fold {fold.label} needs one arm twice ({arms})")
    return FoldAction(fold.label, tuple(strokes), fold)


def _snap(driver: Driver, stroke: ArmStroke, vertices: np.ndarray, radius: float) -> ArmStroke:
    """Move the stroke onto the cloth when no node lies within ``radius`` of its grasp point
    (the keypoint was folded away): shift it to the nearest node, garment frame."""
    cloth = driver.scene.world_to_garment(vertices)[:, :2]
    d = np.linalg.norm(cloth - np.asarray(stroke.grasp), axis=1)
    if d.min() <= radius:
        return stroke
    return stroke.shifted(cloth[int(np.argmin(d))] - np.asarray(stroke.grasp))


def execute(driver: Driver, action: FoldAction, config: FoldConfig = FoldConfig()) -> ActionResult:
    """Run one fold action on ``driver`` and measure it (see the module docstring)."""
    sim0, wall0 = driver.state(links=False).time_s, time.perf_counter()
    before = driver.state(links=False)
    tri = before.cloth_triangles
    radius = getattr(getattr(driver, "config", None), "grasp_radius", 0.04)
    strokes = [_snap(driver, s, before.cloth_vertices, radius * 0.75) for s in action.strokes]
    to_world = driver.scene.garment_to_world
    h0, h1 = config.grasp_height, config.approach_height

    def at(xy, h):
        return to_world(np.array([[xy[0], xy[1], h]]))[0]

    deviation = 0.0

    def move(paths):
        nonlocal deviation
        report = driver.move({arm: CartesianPath(np.array(p), config.speed) for arm, p in paths.items()})
        deviation = max([deviation] + [m.deviation() for m in report.arms.values()])

    move({s.arm: [at(s.grasp, h1)] for s in strokes})
    move({s.arm: [at(s.grasp, h1), at(s.grasp, h0)] for s in strokes})
    grasped = {s.arm: len(driver.grasp(s.arm)) for s in strokes}
    move({s.arm: [at(s.grasp, h0)] + list(to_world(np.asarray(s.waypoints).reshape(-1, 3))) + [at(s.release, h0)]
          for s in strokes})
    for s in strokes:
        driver.release(s.arm)
    move({s.arm: [at(s.release, h0), at(s.release, h1)] for s in strokes})
    driver.wait(config.settle_s)
    if config.home_after:
        driver.home([s.arm for s in strokes])
    after = driver.state(links=False)
    a0 = metrics.projected_area(before.cloth_vertices, tri)
    a1 = metrics.projected_area(after.cloth_vertices, tri)
    err = None
    if action.fold is not None:
        g0 = driver.scene.world_to_garment(before.cloth_vertices)
        g1 = driver.scene.world_to_garment(after.cloth_vertices)
        moving = action.fold.side(action.strokes[0].grasp)
        err = metrics.fold_error(g0, g1, action.fold.line, moving)
    return ActionResult(
        action.label, a0, a1, metrics.size_reduction(a0, a1), err, grasped,
        after.time_s - sim0, time.perf_counter() - wall0, deviation,
    )


def fold_garment(driver: Driver, garment: Garment, labels: list[str] | None = None,
                 config: FoldConfig = FoldConfig()) -> FoldResult:
    """The scripted fold: run ``garment``'s folds in order (or those named in ``labels``)."""
    folds = list(garment.folds)
    if labels is not None:
        known = {f.label: f for f in folds}
        missing = [l for l in labels if l not in known]
        if missing:
            raise RobotError(f"{garment.name}: unknown fold labels {missing}; expected some of {sorted(known)}")
        folds = [known[l] for l in labels]
    start = driver.state(links=False)
    result = FoldResult(garment.name, metrics.projected_area(start.cloth_vertices, start.cloth_triangles), 0.0)
    for fold in folds:
        result.actions.append(execute(driver, scripted_action(driver, garment, fold, config), config))
    end = driver.state(links=False)
    result.area_final = metrics.projected_area(end.cloth_vertices, end.cloth_triangles)
    return result
