"""Folding: one *fold action* primitive that both scripted folds and replayed (learned)
trajectories go through, and the scripted fold of a garment from its :class:`Fold` list.

A :class:`FoldAction` gives, per arm, a stroke in the ``garment`` frame: the grasp point, the
carry waypoints ``(x, y, h)`` (h = height above the table) and the release point. Executing it:
approach above the grasp points, descend, grasp, carry along the waypoints, lay down at the
release points, release, lift, go home. Arms in one action move together (a two-keypoint fold
is one action with two strokes). Metrics (Fig. 10) are taken before and after.

:func:`fold_garment` is the scripted fold of a whole garment on the simulated Baxter: connect,
run the garment's folds through :func:`execute`, and report (:class:`FoldReport`, the JSON
``teleop fold --json`` prints).

The scripted carry is the half-ellipse that worked (docs/robot.md "Cloth"): from the grasp point to its
mirror image about the fold line, height ~0.5 x the fold radius (a semicircle keeps the cloth
taut and drags it).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from teleop_aog.robot import metrics
from teleop_aog.robot.driver import CartesianPath, Driver
from teleop_aog.robot.errors import RobotError
from teleop_aog.robot.garments import Fold, Garment
from teleop_aog.robot.workspace import on_table

if TYPE_CHECKING:
    from teleop_aog.robot.sim import PybulletBaxter


@dataclass(frozen=True)
class FoldConfig:
    """Fold motion settings (m, s, m/s).

    ``approach_height`` fingertip height above the table before descending and after
    lifting; ``grasp_height`` fingertip height at lay-down and the lowest at a grasp;
    ``grasp_clearance`` how far over the highest cloth it perceives near the grasp point the
    fingertip closes, when that is above ``grasp_height`` (:func:`grasp_height`);
    ``arc_height_ratio``
    carry height / fold radius; ``arc_points`` waypoints of a scripted carry; ``speed`` peak
    fingertip speed; ``settle_s`` wait after release; ``home_after`` send used arms home.
    """

    approach_height: float = 0.08
    grasp_height: float = 0.012
    grasp_clearance: float = 0.009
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
class FoldReport:
    """A whole scripted fold on the simulated Baxter (:func:`fold_garment`).

    ``garment`` its name, ``world`` the pybullet soft-body world, ``nodes`` the cloth's node
    count; ``area_initial`` / ``area_final`` the cloth's projected area before the first and
    after the last action, m^2; ``actions`` the per-action results in order. Times run from
    the connect: ``sim_seconds`` simulated, ``wall_seconds`` wall clock (connect included),
    ``connect_seconds`` of which the connect (with its settling), ``stepping_seconds`` the
    wall time the simulator spent stepping.
    """

    garment: str
    world: str
    nodes: int
    area_initial: float
    area_final: float = 0.0
    actions: list[ActionResult] = field(default_factory=list)
    sim_seconds: float = 0.0
    wall_seconds: float = 0.0
    connect_seconds: float = 0.0
    stepping_seconds: float = 0.0

    @property
    def reduction(self) -> float:
        """Overall size reduction R = 1 - A_final / A_initial (Fig. 10)."""
        return metrics.size_reduction(self.area_initial, self.area_final)

    @property
    def real_time_factor(self) -> float | None:
        """Simulated seconds per wall second spent stepping (None before any step)."""
        return self.sim_seconds / self.stepping_seconds if self.stepping_seconds > 0 else None

    def to_json(self) -> dict:
        """The ``teleop fold --json`` object: areas m^2 (6 decimals), times s (3 decimals)."""
        rtf = self.real_time_factor
        return {
            "garment": self.garment, "world": self.world, "nodes": self.nodes,
            "area_initial": round(self.area_initial, 6),
            "area_final": round(self.area_final, 6),
            "reduction": round(self.reduction, 6),
            "actions": [a.to_json() for a in self.actions],
            "sim_seconds": round(self.sim_seconds, 3),
            "wall_seconds": round(self.wall_seconds, 3),
            "real_time_factor": None if rtf is None else round(rtf, 3),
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
    """The arm on whose side of the table a garment-frame point (x, y) lies (world y >= 0: left)."""
    return "left" if driver.workspace.world_from_garment.apply(on_table([point]))[0, 1] >= 0.0 else "right"


def scripted_action(driver: Driver, garment: Garment, fold: Fold, config: FoldConfig = FoldConfig()) -> FoldAction:
    """The fold action of ``fold``: each grasped keypoint carried to its mirror image."""
    strokes = []
    for name in fold.grasp:
        g = garment.keypoints[name]
        l = np.asarray(fold.landing(g))
        u = (l - np.asarray(g)) / max(float(np.linalg.norm(l - np.asarray(g))), 1e-9)
        l = tuple(l + config.landing_offset * u)
        arc = carry_arc(g, l, config.arc_height_ratio, config.arc_points, config.grasp_height)
        strokes.append(ArmStroke(arm_for(driver, g), g, arc, l))
    arms = [s.arm for s in strokes]
    if len(set(arms)) != len(arms):
        raise RobotError(f"{garment.name}: fold {fold.label} needs one arm twice ({arms})")
    return FoldAction(fold.label, tuple(strokes), fold)


def _snap(stroke: ArmStroke, cloth: np.ndarray, radius: float) -> ArmStroke:
    """Move the stroke onto the cloth (``cloth`` (N, 3) its nodes, garment frame) when no node
    lies within ``radius`` of its grasp point (the keypoint was folded away): shift it to the
    nearest node."""
    d = np.linalg.norm(cloth[:, :2] - np.asarray(stroke.grasp), axis=1)
    if d.min() <= radius:
        return stroke
    return stroke.shifted(cloth[int(np.argmin(d)), :2] - np.asarray(stroke.grasp))


def grasp_height(stroke: ArmStroke, cloth: np.ndarray, radius: float, config: FoldConfig) -> float:
    """The fingertip height above the table at which ``stroke``'s grasp closes: ``config``'s
    ``grasp_clearance`` over the highest cloth node within ``radius`` (xy) of the grasp point,
    as perceived (``cloth`` (N, 3), garment frame: x, y, height), and at least
    ``grasp_height`` (m).

    A fold can leave cloth standing where the next grasp goes (the t-shirt's body bunched up to
    8 cm by both sleeve folds): a fingertip closing at ``grasp_height`` there holds a node or
    none from under it. Closing over it takes the standing cloth instead, which is not always
    the part the grasp means (docs/study.md "The default run": it fixed four trials and broke
    two). On flat cloth (2-3 mm over the table) the grasp stays at ``grasp_height``."""
    near = np.linalg.norm(cloth[:, :2] - np.asarray(stroke.grasp), axis=1) <= radius
    top = float(cloth[near, 2].max()) if near.any() else 0.0
    return max(config.grasp_height, top + config.grasp_clearance)


def execute(driver: Driver, action: FoldAction, config: FoldConfig = FoldConfig()) -> ActionResult:
    """Run one fold action on ``driver`` and measure it (see the module docstring)."""
    sim0, wall0 = driver.state(links=False).time_s, time.perf_counter()
    before = driver.state(links=False)
    tri = before.cloth_triangles
    world_from_garment = driver.workspace.world_from_garment
    cloth = world_from_garment.inv().apply(before.cloth_vertices)  # the cloth as perceived, garment frame
    reach = driver.grasp_radius * 0.75  # a grasp point with no cloth this near snaps onto the nearest
    strokes = [_snap(s, cloth, reach) for s in action.strokes]
    h0, h1 = config.grasp_height, config.approach_height
    hg = {s.arm: grasp_height(s, cloth, reach, config) for s in strokes}
    ha = {arm: max(h1, h + 0.02) for arm, h in hg.items()}  # the approach stays 2 cm over a raised grasp

    def at(xy, h):
        return world_from_garment.apply([xy[0], xy[1], h])

    deviation = 0.0

    def move(paths):
        nonlocal deviation
        report = driver.move({arm: CartesianPath(np.array(p), config.speed) for arm, p in paths.items()})
        deviation = max([deviation] + [m.deviation() for m in report.arms.values()])

    move({s.arm: [at(s.grasp, ha[s.arm])] for s in strokes})
    move({s.arm: [at(s.grasp, ha[s.arm]), at(s.grasp, hg[s.arm])] for s in strokes})
    grasped = {s.arm: len(driver.grasp(s.arm)) for s in strokes}
    move({s.arm: [at(s.grasp, hg[s.arm])] + list(world_from_garment.apply(np.asarray(s.waypoints).reshape(-1, 3)))
          + [at(s.release, h0)] for s in strokes})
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
        garment_from_world = world_from_garment.inv()
        g0 = garment_from_world.apply(before.cloth_vertices)
        g1 = garment_from_world.apply(after.cloth_vertices)
        moving = action.fold.side(action.strokes[0].grasp)
        err = metrics.fold_error(g0, g1, action.fold.line, moving)
    return ActionResult(
        action.label, a0, a1, metrics.size_reduction(a0, a1), err, grasped,
        after.time_s - sim0, time.perf_counter() - wall0, deviation,
    )


def fold_garment(driver: PybulletBaxter, labels: list[str] | None = None, config: FoldConfig = FoldConfig(),
                 on_action: Callable[[ActionResult], None] | None = None) -> FoldReport:
    """The scripted fold: connect ``driver``, run its garment's folds in order (or those named
    in ``labels``, in that order) through :func:`execute`, disconnect, and report.

    Parameters
    ----------
    driver : PybulletBaxter
        A simulated Baxter not connected yet: this call owns its connection (its counters,
        e.g. ``streamers``, stay readable afterwards). The folds are those of
        ``driver.garment``.
    labels : list of str, optional
        Fold labels (:attr:`Fold.label`) to run; checked before connecting.
    config : FoldConfig
        Motion settings of every action.
    on_action : callable, optional
        Called with each :class:`ActionResult` as soon as its action is done (progress).

    Raises
    ------
    RobotError
        An unknown fold label, a driver already connected, or anything the robot refuses.
    """
    garment = driver.garment
    folds = _folds(garment, labels)
    if driver.connected:
        raise RobotError("fold_garment: expected a driver not connected yet (it connects and disconnects it)")
    t0 = time.perf_counter()
    with driver:
        connected = time.perf_counter()
        start = driver.state(links=False)
        report = FoldReport(garment.name, driver.config.world, len(start.cloth_vertices),
                            metrics.projected_area(start.cloth_vertices, start.cloth_triangles))
        for fold in folds:
            result = execute(driver, scripted_action(driver, garment, fold, config), config)
            report.actions.append(result)
            if on_action is not None:
                on_action(result)
        end = driver.state(links=False)
        report.area_final = metrics.projected_area(end.cloth_vertices, end.cloth_triangles)
        report.sim_seconds, report.stepping_seconds = driver.time_s, driver.wall_seconds
    report.connect_seconds = connected - t0
    report.wall_seconds = time.perf_counter() - t0
    return report


def _folds(garment: Garment, labels: list[str] | None) -> list[Fold]:
    """``garment``'s folds, or those named in ``labels`` in that order; RobotError naming unknown ones."""
    if labels is None:
        return list(garment.folds)
    known = {f.label: f for f in garment.folds}
    missing = [label for label in labels if label not in known]
    if missing:
        raise RobotError(f"{garment.name}: unknown fold labels {missing}; expected some of {sorted(known)}")
    return [known[label] for label in labels]
