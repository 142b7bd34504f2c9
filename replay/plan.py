"""From learned knowledge to robot fold actions: choose a parse graph of the T-AOG, then map
each atomic action onto the physical garment *as perceived*. One executor for every scene.

Pure (numpy only): :mod:`replay.execute` (open loop) and :mod:`replay.closed_loop` run the plan
on a :class:`robot.driver.Driver`. The plan executes what the model holds on what the robot
perceives (:class:`PerceivedGarment`, from :func:`robot.perception.perceive`): it never reads a
garment definition's fold lines, landings or arcs (``robot.garments.Garment.folds`` is the
scripted fold of ``teleop fold``, an oracle, never a fallback).

Per grasped keypoint (an action's *part*) the robot needs four things, :data:`LEARNED_PARTS`:
where to grasp, where to lay the point down, the carry's path over the table, and its height
profile. Each comes from the scene's knowledge when the knowledge has it, else from **the one
uninformed default**, built from perception alone and the same for every scene and garment:

========== ============================================ ==============================================
part       learned from (scenes that have it)           uninformed default
========== ============================================ ==============================================
grasp      the start Gaussian's mean, Eq. 13 (B-F)       the physical keypoint as perceived
landing    the end Gaussian's mean, Eq. 13 (B-F)         the grasp mirrored across the perceived
                                                        garment's centre line (:func:`default_landings`)
path       the learned trajectory's x-y: D's pre-        the straight line from grasp to landing
           defined line, E's estimated line, F's
           Eq. 15 mean of the hand paths
height     F's recorded hand heights (Eq. 15)            a half-ellipse over the grasp height, its
                                                        height :data:`DEFAULT_LIFT_RATIO` x half the
                                                        carry's length (:func:`default_heights`)
========== ============================================ ==============================================

**The default landing** (:func:`default_landings`): take the centroid ``c`` of the cloth as
perceived (its nodes' area-weighted mean, registered garment frame) and the mean offset ``m``
of the action's grasps from it; of the garment frame's two axes, the one along which ``|m|``
is larger is the carry axis; every grasp is mirrored across the line through ``c``
perpendicular to it (its coordinate on that axis ``a`` becomes ``2 c_a - a``). A side is folded
onto the other side, a corner onto the corner beside it, both grasps of a two-arm action the
same way. Nothing in it knows what the demonstrator did.

So scene A (procedure only) executes its T-AOG's order with the default; B and C fold from
their learned grasp and landing points with the default's carry; D and E add their straight
line (the line the default draws between those points, so their path adds nothing); F uses
everything it recorded. :class:`PlanConfig` ``learned`` switches learned parts off (the
study's ablation: ``()`` is the default alone; one part alone is the study's mechanism swap:
the learned heights alone are laid over the default's straight line by arc length); :attr:`PlannedAction.source` says, per part,
which of the four came from the knowledge (``learned``) and which from the default
(``default``).

Learned points map onto the physical garment by Section IV-B:

- **Same garment** (the physical garment is of the demonstrated type and has the keypoint):
  Eq. 16, ``T^P = theta T^V`` in the garment frame, scaled about the garment's centre.
- **Another garment** (generalization, the paper's Fig. 9): the part acts on the physical
  keypoint with the same *role* (``robot.garments.ROLES``), grasped where it is perceived, and
  the learned path is carried over relative to its start: ``q^{P,s} + theta (T^V - mu_start)``.

``theta`` is Eq. 12, ``L^{P,Proj} / L^{V,Proj}`` (:func:`part_theta`): along the learned carry
direction ``u`` (the unit ``mu_end - mu_start``), the physical garment's extent (its perceived
flat layout) over the virtual garment's (the model's outline, else its size rectangle); so a
garment 20 % wider folds its sides 20 % farther. A learned path is bent at its ends onto the
grasp and the landing the plan uses (:func:`anchored`), low-pass filtered (:func:`smooth_path`),
and never lower than the grasp height (a path on the table plane would push the gripper into
the table).

Each planned action carries the fold line its own strokes imply (:func:`implied_fold`: the
perpendicular bisector of the mean carry), for the fold-error metric.
"""

from __future__ import annotations

import random
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from teleop_aog.learner.aog import AOG, most_probable_parse, sample_parse
from teleop_aog.learner.atomic import map_trajectory
from teleop_aog.learner.model import ActionKnowledge, Model, PartKnowledge
from teleop_aog.replay.errors import ReplayError
from teleop_aog.robot.fold import ArmStroke, FoldAction
from teleop_aog.robot.garments import Fold, Garment

#: What the robot needs per part, in the order the plan decides them (module docstring).
LEARNED_PARTS = ("grasp", "landing", "path", "height")
#: Trajectory kinds (``PartKnowledge.trajectory_kind``) whose x-y is a learned path, and those
#: that also recorded the carry's heights.
PATH_KINDS = ("straight", "weighted_mean")
HEIGHT_KINDS = ("weighted_mean",)
#: The default carry's lift: a half-ellipse this many times half the carry's length high.
DEFAULT_LIFT_RATIO = 0.5


def parts_learned(features: dict) -> tuple[str, ...]:
    """Which of :data:`LEARNED_PARTS` a scene recording ``features`` (SceneInfo.features) can
    supply; the uninformed default supplies the rest (module docstring's table)."""
    parts = []
    if features.get("grasp_point"):
        parts += ["grasp", "landing"]
        if features.get("trajectory") in ("predefined", "estimated", "full"):
            parts.append("path")
        if features.get("trajectory") == "full":
            parts.append("height")
    return tuple(parts)


def choose_parse_graph(aog: AOG, *, sample: bool = False, seed: int | None = None) -> list[str]:
    """A parse graph of ``aog`` as its action labels: the most probable one, or one sampled by
    the Or-branch probabilities with ``seed`` (:mod:`learner.aog`)."""
    if sample:
        return sample_parse(aog, random.Random(seed))
    return most_probable_parse(aog)[0]


@dataclass(frozen=True)
class PlanConfig:
    """Mapping knobs: ``grasp_height`` the lowest fingertip height on a carry (m, matches
    ``robot.fold.FoldConfig.grasp_height``); ``carry_points`` waypoints of every carry;
    ``smooth_m`` the arc length over which a learned path is low-pass filtered (the
    demonstrators' tremor and tracking noise survive the Eq. 15 mean of a few demos, and a
    jerk-limited arm slows down to follow them); ``learned`` the parts taken from the knowledge
    where it has them (:data:`LEARNED_PARTS`; the rest from the uninformed default);
    ``lift_ratio`` the default carry's lift (:data:`DEFAULT_LIFT_RATIO`)."""

    grasp_height: float = 0.012
    carry_points: int = 21
    smooth_m: float = 0.02
    learned: tuple[str, ...] = LEARNED_PARTS
    lift_ratio: float = DEFAULT_LIFT_RATIO

    def __post_init__(self) -> None:
        unknown = [p for p in self.learned if p not in LEARNED_PARTS]
        if unknown:
            raise ReplayError(f"PlanConfig.learned: unknown part(s) {unknown}; expected some of {list(LEARNED_PARTS)}")


@dataclass
class PlannedAction:
    """One learned action mapped onto the physical garment.

    ``action`` is None when the action was skipped, with ``skipped`` saying why. ``mapping``
    names, per learned keypoint, the physical keypoint it acts on; ``theta`` the Eq. 12 scale
    per part (for parts with learned Gaussians); ``source`` per part which of
    :data:`LEARNED_PARTS` came from the knowledge (``learned``) and which from the uninformed
    default (``default``); ``action.fold`` the fold line the strokes imply (:func:`implied_fold`).
    """

    label: str
    action: FoldAction | None
    skipped: str | None = None
    mapping: dict[str, str] = field(default_factory=dict)
    theta: dict[str, float] = field(default_factory=dict)
    source: dict[str, dict[str, str]] = field(default_factory=dict)


def counterpart(model: Model, garment: Garment, keypoint: str, role: str | None) -> tuple[str | None, bool]:
    """The physical keypoint a learned ``keypoint`` acts on, and whether it is the same garment.

    Same garment type and the keypoint exists: itself. Otherwise the keypoint with the same
    role (None if the garment has none).
    """
    if model.garment.type == garment.name and keypoint in garment.keypoints:
        return keypoint, True
    if role is None:
        return None, False
    return garment.keypoint_for_role(role), False


# -- the uninformed default (pure) ----------------------------------------------------------

@dataclass(frozen=True)
class PerceivedGarment:
    """The physical garment as the plan sees it, registered garment frame (m): ``keypoints``
    name -> (x, y) where each keypoint is perceived now, ``centroid`` (x, y) of the cloth as it
    lies, ``flat_xy`` (N, 2) its flat layout (for Eq. 12's physical extent)."""

    keypoints: dict[str, np.ndarray]
    centroid: np.ndarray
    flat_xy: np.ndarray

    @classmethod
    def from_view(cls, view) -> PerceivedGarment:
        """From a :class:`robot.perception.ClothView`."""
        w = np.asarray(view.weights, dtype=float)
        centroid = (w[:, None] * np.asarray(view.vertices)[:, :2]).sum(axis=0) / w.sum()
        return cls({k: np.asarray(v, dtype=float)[:2] for k, v in view.keypoints.items()}, centroid,
                   np.asarray(view.rest_xy, dtype=float))

    @classmethod
    def flat(cls, garment: Garment) -> PerceivedGarment:
        """``garment`` lying flat where it was laid out (no perception at hand: the pure tests)."""
        outline = np.asarray(garment.outline, dtype=float)
        return cls({k: np.asarray(v, dtype=float) for k, v in garment.keypoints.items()},
                   polygon_centroid(outline), outline)


def polygon_centroid(polygon: np.ndarray) -> np.ndarray:
    """The area centroid (2,) of a simple polygon (N, 2)."""
    p = np.asarray(polygon, dtype=float)
    q = np.roll(p, -1, axis=0)
    cross = p[:, 0] * q[:, 1] - q[:, 0] * p[:, 1]
    area = cross.sum() / 2.0
    if abs(area) < 1e-12:
        return p.mean(axis=0)
    return np.array([((p[:, 0] + q[:, 0]) * cross).sum(), ((p[:, 1] + q[:, 1]) * cross).sum()]) / (6.0 * area)


def default_landings(grasps: np.ndarray, centroid) -> np.ndarray:
    """The uninformed default landings (K, 2) of an action's grasps (K, 2) (module docstring):
    mirrored across the line through ``centroid`` perpendicular to the garment-frame axis along
    which the grasps' mean lies farthest from it."""
    g = np.atleast_2d(np.asarray(grasps, dtype=float))
    c = np.asarray(centroid, dtype=float)
    axis = int(np.argmax(np.abs(g.mean(axis=0) - c)))
    out = g.copy()
    out[:, axis] = 2.0 * c[axis] - g[:, axis]
    return out


def default_heights(s: np.ndarray, span: float, ratio: float = DEFAULT_LIFT_RATIO, base: float = 0.0) -> np.ndarray:
    """The default carry's height profile: at the normalised arc length ``s`` in [0, 1],
    ``base + ratio (span / 2) sin(pi s)`` for a carry ``span`` m long."""
    return base + ratio * (span / 2.0) * np.sin(np.pi * np.asarray(s, dtype=float))


def extent(points: np.ndarray, direction) -> float:
    """The extent (m) of ``points`` (N, 2) along the unit ``direction``."""
    proj = np.asarray(points, dtype=float)[:, :2] @ np.asarray(direction, dtype=float)[:2]
    return float(proj.max() - proj.min())


def virtual_outline(model: Model) -> np.ndarray:
    """The demonstrated garment's flat outline (N, 2): the model's, else its size rectangle."""
    if model.garment.outline:
        return np.asarray(model.garment.outline, dtype=float)
    w, h = model.garment.size
    return np.array([[-w / 2, -h / 2], [w / 2, -h / 2], [w / 2, h / 2], [-w / 2, h / 2]])


def part_theta(part: PartKnowledge, virtual_xy: np.ndarray, physical_xy: np.ndarray) -> float | None:
    """Eq. 12 for a part with learned Gaussians (module docstring), None without them; 1 for a
    learned action that did not move."""
    if part.start is None or part.end is None:
        return None
    scale = np.asarray(part.end.mean, dtype=float)[:2] - np.asarray(part.start.mean, dtype=float)[:2]
    n = float(np.linalg.norm(scale))
    if n < 1e-6:
        return 1.0
    u = scale / n
    lv = extent(virtual_xy, u)
    return 1.0 if lv <= 0 else extent(physical_xy, u) / lv


def implied_fold(grasp: tuple[str, ...], grasps: np.ndarray, landings: np.ndarray) -> Fold | None:
    """The fold line the carries ``grasps`` -> ``landings`` (K, 2) imply: the perpendicular
    bisector of their mean carry (normal: the mean carry direction; offset: the mean of the
    carries' midpoints along it). None if nothing moves."""
    g, lnd = np.atleast_2d(grasps), np.atleast_2d(landings)
    d = lnd - g
    norms = np.linalg.norm(d, axis=1, keepdims=True)
    if (norms < 1e-6).any():
        return None
    n = (d / norms).mean(axis=0)
    if np.linalg.norm(n) < 1e-6:
        return None
    n /= np.linalg.norm(n)
    c = float((((g + lnd) / 2.0) @ n).mean())
    foot, along = c * n, np.array([-n[1], n[0]])
    return Fold(tuple(grasp), (tuple(map(float, foot - along)), tuple(map(float, foot + along))))


def arc_parameter(xy: np.ndarray) -> np.ndarray:
    """Normalised arc length (N,) in [0, 1] along the polyline ``xy`` (N, 2+); zeros if it has none."""
    seg = np.linalg.norm(np.diff(np.asarray(xy, dtype=float)[:, :2], axis=0), axis=1)
    arc = np.concatenate([[0.0], np.cumsum(seg)])
    return arc / arc[-1] if arc[-1] > 0 else np.zeros(len(arc))


def anchored(path: np.ndarray, start, end) -> np.ndarray:
    """``path`` (N, 2) bent so it starts at ``start`` and ends at ``end``: each point moved by
    the end offsets blended along its normalised arc length (no change when they already match)."""
    p = np.asarray(path, dtype=float)[:, :2]
    s = arc_parameter(p)[:, None]
    return p + (1.0 - s) * (np.asarray(start, dtype=float) - p[0]) + s * (np.asarray(end, dtype=float) - p[-1])


def resample(path: np.ndarray, n: int) -> np.ndarray:
    """``path`` (N, D) resampled to ``n`` points evenly spaced in x-y arc length (D = 3 keeps heights)."""
    p = np.asarray(path, dtype=float)
    s = arc_parameter(p)
    if s[-1] == 0.0:
        return np.repeat(p[:1], n, axis=0)
    pick = np.linspace(0.0, 1.0, n)
    return np.column_stack([np.interp(pick, s, p[:, k]) for k in range(p.shape[1])])


def smooth_path(path: np.ndarray, smooth_m: float, n: int) -> np.ndarray:
    """``path`` (N, 3) low-pass filtered (Gaussian, sigma ``smooth_m`` of arc length) and
    resampled to ``n`` points evenly spaced along it; its end points stay where they were."""
    from scipy.ndimage import gaussian_filter1d

    p = np.asarray(path, dtype=float)
    arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(p, axis=0), axis=1))])
    if arc[-1] <= 0.0 or len(p) < 3:
        return p
    even = np.linspace(0.0, arc[-1], max(len(p), n))
    dense = np.column_stack([np.interp(even, arc, p[:, k]) for k in range(3)])
    sigma = smooth_m / (even[1] - even[0])
    filtered = gaussian_filter1d(dense, sigma, axis=0, mode="nearest")
    # keep the learned start and end exactly: blend the filter's offset out towards the ends
    w = np.minimum(1.0, np.minimum(even, arc[-1] - even) / max(3 * smooth_m, 1e-9))[:, None]
    blended = dense + w * (filtered - dense)
    pick = np.linspace(0.0, arc[-1], n)
    return np.column_stack([np.interp(pick, even, blended[:, k]) for k in range(3)])


# -- one part ------------------------------------------------------------------------------


@dataclass(frozen=True)
class PartPlan:
    """One arm's carry for one part, garment frame: ``path`` (N, 3) from the grasp to the
    landing (x, y, height above the table), ``theta`` (None without learned Gaussians) and
    ``source`` (part -> ``learned`` | ``default``)."""

    path: np.ndarray
    theta: float | None
    source: dict[str, str]


def _mapped(points: np.ndarray, part: PartKnowledge, phys_xy: np.ndarray, same: bool, theta: float) -> np.ndarray:
    """Learned garment-frame ``points`` (N, 2 or 3) on the physical garment (module docstring)."""
    p = np.asarray(points, dtype=float)
    if same:
        return map_trajectory(p, theta)  # Eq. 16 about the garment centre
    start = np.zeros(p.shape[1])
    start[:2] = np.asarray(part.start.mean)
    origin = np.zeros(p.shape[1])
    origin[:2] = phys_xy
    return origin + theta * (p - start)


def part_grasp(part: PartKnowledge, phys_xy, same: bool, theta: float | None, config: PlanConfig = PlanConfig()) -> tuple[np.ndarray, str]:
    """Where one part is grasped (x, y) and whence (``learned`` | ``default``)."""
    phys_xy = np.asarray(phys_xy, dtype=float)
    if "grasp" in config.learned and part.start is not None and same:
        return _mapped(np.atleast_2d(part.start.mean), part, phys_xy, same, theta)[0], "learned"
    return phys_xy, "default"


def plan_part(part: PartKnowledge, phys_xy, grasp, default_landing, same: bool, theta: float | None,
              config: PlanConfig = PlanConfig(), grasp_source: str = "default") -> PartPlan:
    """The carry of one part on the physical garment (module docstring's table): ``phys_xy``
    the physical keypoint as perceived, ``grasp`` where it is grasped (:func:`part_grasp`),
    ``default_landing`` the uninformed default's landing (:func:`default_landings`)."""
    phys_xy = np.asarray(phys_xy, dtype=float)
    grasp = np.asarray(grasp, dtype=float)
    use = set(config.learned)
    source = dict.fromkeys(LEARNED_PARTS, "default")
    source["grasp"] = grasp_source
    if "landing" in use and part.end is not None:
        landing, source["landing"] = _mapped(np.atleast_2d(part.end.mean), part, phys_xy, same, theta)[0], "learned"
    else:
        landing = np.asarray(default_landing, dtype=float)
    traj = None if part.trajectory is None else np.asarray(part.trajectory, dtype=float)
    if traj is not None and traj.shape[1] == 2:
        traj = np.column_stack([traj, np.zeros(len(traj))])
    mapped = None
    if traj is not None and part.trajectory_kind in PATH_KINDS and part.start is not None:
        mapped = _mapped(traj, part, phys_xy, same, 1.0 if theta is None else theta)
    if "path" in use and mapped is not None:
        xy, source["path"] = anchored(mapped[:, :2], grasp, landing), "learned"
    else:
        xy = np.vstack([grasp, landing])
    if "height" in use and mapped is not None and part.trajectory_kind in HEIGHT_KINDS:
        if source["path"] != "learned":  # the learned heights, by arc length, over the default line
            xy = resample(xy, config.carry_points)
            z = np.interp(arc_parameter(xy), arc_parameter(mapped), mapped[:, 2])
        else:
            z = mapped[:, 2]
        path, source["height"] = np.column_stack([xy, z]), "learned"
        path = smooth_path(path, config.smooth_m, config.carry_points)
    else:
        xy = resample(xy, config.carry_points)
        if source["path"] == "learned":
            xy = smooth_path(np.column_stack([xy, np.zeros(len(xy))]), config.smooth_m, config.carry_points)[:, :2]
        span = float(np.linalg.norm(landing - grasp))
        path = np.column_stack([xy, default_heights(arc_parameter(xy), span, config.lift_ratio, config.grasp_height)])
    path[:, 2] = np.maximum(path[:, 2], config.grasp_height)
    return PartPlan(path, theta, source)


def plan_action(model: Model, knowledge: ActionKnowledge, garment: Garment,
                arm_of: Callable[[tuple[float, float]], str], config: PlanConfig = PlanConfig(),
                perceived: PerceivedGarment | None = None) -> PlannedAction:
    """Map one learned action onto ``garment`` as ``perceived`` (default: lying flat where it
    was laid out) (module docstring). ``arm_of`` picks the arm for a garment-frame point (each
    arm works its own half of the table). Only the garment's keypoint names and roles are read."""
    seen = PerceivedGarment.flat(garment) if perceived is None else perceived
    planned = PlannedAction(label=knowledge.label, action=None)
    targets: dict[str, tuple[str, bool]] = {}
    for name, part in knowledge.parts.items():
        phys, same = counterpart(model, garment, name, part.role)
        if phys is None or phys not in seen.keypoints:
            planned.skipped = f"{garment.name} has no keypoint with role {part.role!r} (for {name})"
            return planned
        targets[name] = (phys, same)
    planned.mapping = {name: phys for name, (phys, _) in targets.items()}
    virtual_xy = virtual_outline(model)
    names = list(knowledge.parts)
    thetas = {n: part_theta(knowledge.parts[n], virtual_xy, seen.flat_xy) for n in names}
    grasps = {n: part_grasp(knowledge.parts[n], seen.keypoints[targets[n][0]], targets[n][1], thetas[n], config)
              for n in names}
    defaults = default_landings(np.array([grasps[n][0] for n in names]), seen.centroid)
    strokes, g_all, l_all = [], [], []
    for k, name in enumerate(names):
        part = knowledge.parts[name]
        phys, same = targets[name]
        pp = plan_part(part, seen.keypoints[phys], grasps[name][0], defaults[k], same, thetas[name], config,
                       grasp_source=grasps[name][1])
        if pp.theta is not None:
            planned.theta[name] = float(pp.theta)
        planned.source[name] = pp.source
        grasp, release = tuple(map(float, pp.path[0, :2])), tuple(map(float, pp.path[-1, :2]))
        g_all.append(grasp)
        l_all.append(release)
        strokes.append(ArmStroke(arm_of(grasp), grasp, pp.path[1:-1], release))
    arms = [s.arm for s in strokes]
    if len(set(arms)) != len(arms):
        planned.skipped = f"both grasp points of {knowledge.label} fall on the {arms[0]} arm's side"
        return planned
    fold = implied_fold(tuple(planned.mapping.values()), np.array(g_all), np.array(l_all))
    planned.action = FoldAction(label=knowledge.label, strokes=tuple(strokes), fold=fold)
    return planned


def plan(model: Model, labels: list[str], garment: Garment,
         arm_of: Callable[[tuple[float, float]], str], config: PlanConfig = PlanConfig(),
         perceived: PerceivedGarment | None = None) -> list[PlannedAction]:
    """Plan every action of the parse graph ``labels`` on ``garment`` as ``perceived`` (open
    loop: the whole sequence from one look)."""
    out = []
    for label in labels:
        if label not in model.actions:
            raise ReplayError(f"the parse graph names {label!r}, which the model has no knowledge of")
        out.append(plan_action(model, model.actions[label], garment, arm_of, config, perceived))
    return out
