"""From learned knowledge to robot fold actions: choose a parse graph of the T-AOG, then map
each atomic action onto the physical garment. One executor for every scene.

Pure (numpy only): :mod:`replay.execute` runs the plan on a :class:`robot.driver.Driver`.

Per grasped keypoint (an action's *part*) the robot needs four things, :data:`LEARNED_PARTS`:
where to grasp, where to lay the point down, the carry's path over the table, and its height
profile. Each comes from the scene's knowledge when the knowledge has it, else from **the one
fallback**, the robot's own scripted fold of the physical fold the action names
(:func:`robot.fold.scripted_action`, :func:`fallback_landing`, :func:`fallback_heights`):

========== ============================================ ==============================================
part       learned from (scenes that have it)           fallback
========== ============================================ ==============================================
grasp      the start Gaussian's mean, Eq. 13 (B-F)       the physical keypoint
landing    the end Gaussian's mean, Eq. 13 (B-F)         the grasp mirrored about the physical fold line,
                                                        ``FoldConfig.landing_offset`` short of it
path       the learned trajectory's x-y: D's pre-        the straight line from grasp to landing
           defined line, E's estimated line, F's
           Eq. 15 mean of the hand paths
height     F's recorded hand heights (Eq. 15)            the scripted half-ellipse: ``arc_height_ratio``
                                                        x half the carry's length, over the grasp height
========== ============================================ ==============================================

So scene A (procedure only) executes the robot's scripted fold in the order its T-AOG gives,
B and C fold from their learned grasp and landing points along the scripted carry, D and E
add their straight line (the same line the fallback draws between those points, so their path
adds nothing), F uses everything it recorded. :class:`PlanConfig` ``learned`` switches learned
parts off (the study's ablation: ``()`` is the fallback alone); :attr:`PlannedAction.source`
says, per part, which of the four came from where.

Learned points map onto the physical garment by Section IV-B:

- **Same garment** (the physical garment is of the demonstrated type and has the keypoint):
  Eq. 16, ``T^P = theta T^V`` in the garment frame, scaled about the garment's centre.
- **Another garment** (generalization, the paper's Fig. 9): the part acts on the physical
  keypoint with the same *role* (``robot.garments.ROLES``), which is also its grasp, and the
  learned path is carried over relative to its start: ``q^{P,s} + theta (T^V - mu_start)``.

``theta`` is Eq. 12, ``L^{P,Proj} / L^{V,Proj}``, from the learned virtual scale vector
(``mu_end - mu_start``) and the physical one (the physical fold's landing point minus its grasp
keypoint). A learned path is bent at its ends onto the grasp and the landing the plan uses
(:func:`anchored`), low-pass filtered (:func:`smooth_path`), and never lower than the grasp
height (a path on the table plane would push the gripper into the table).
"""

from __future__ import annotations

import random
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from teleop_aog.learner.aog import AOG, most_probable_parse, sample_parse
from teleop_aog.learner.atomic import map_trajectory, scale_theta
from teleop_aog.learner.model import ActionKnowledge, Model, PartKnowledge
from teleop_aog.replay.errors import ReplayError
from teleop_aog.robot.fold import ArmStroke, FoldAction, FoldConfig
from teleop_aog.robot.garments import Fold, Garment

#: What the robot needs per part, in the order the plan decides them (module docstring).
LEARNED_PARTS = ("grasp", "landing", "path", "height")
#: Trajectory kinds (``PartKnowledge.trajectory_kind``) whose x-y is a learned path, and those
#: that also recorded the carry's heights.
PATH_KINDS = ("straight", "weighted_mean")
HEIGHT_KINDS = ("weighted_mean",)


def parts_learned(features: dict) -> tuple[str, ...]:
    """Which of :data:`LEARNED_PARTS` a scene recording ``features`` (SceneInfo.features) can
    supply; the fallback supplies the rest (module docstring's table)."""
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
    where it has them (:data:`LEARNED_PARTS`; the rest from the fallback); ``fallback_arc_ratio``
    and ``fallback_landing_offset`` the scripted fold's (``robot.fold.FoldConfig``)."""

    grasp_height: float = 0.012
    carry_points: int = 21
    smooth_m: float = 0.02
    learned: tuple[str, ...] = LEARNED_PARTS
    fallback_arc_ratio: float = FoldConfig.arc_height_ratio
    fallback_landing_offset: float = FoldConfig.landing_offset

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
    :data:`LEARNED_PARTS` came from the knowledge (``learned``) and which from the fallback
    (``fallback``).
    """

    label: str
    action: FoldAction | None
    skipped: str | None = None
    mapping: dict[str, str] = field(default_factory=dict)
    theta: dict[str, float] = field(default_factory=dict)
    source: dict[str, dict[str, str]] = field(default_factory=dict)


def physical_description(garment: Garment, sigma_m: float = 0.01) -> dict:
    """The physical garment as the plain data the learner's KETF takes (docs/model.md):
    ``robot.garments.Garment`` field by field (its outline too, for the parse-graph KETF of
    :func:`learner.ketf.parse_graph_ketf`), with the physical attributes' spread."""
    return {
        "name": garment.name,
        "keypoints": {k: list(v) for k, v in garment.keypoints.items()},
        "roles": dict(garment.roles),
        "folds": [{"grasp": list(f.grasp), "line": [list(f.line[0]), list(f.line[1])]} for f in garment.folds],
        "outline": [list(p) for p in garment.outline],
        "sigma_m": sigma_m,
    }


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


# -- the fallback (pure) -------------------------------------------------------------------


def fallback_landing(grasp, fold: Fold, offset: float = FoldConfig.landing_offset) -> np.ndarray:
    """The scripted fold's lay-down point for a grasp at ``grasp`` (x, y): its mirror image
    about ``fold``'s line, moved ``offset`` m along the carry (negative: short of it)."""
    g = np.asarray(grasp, dtype=float)
    mirror = np.asarray(fold.landing((float(g[0]), float(g[1]))), dtype=float)
    span = float(np.linalg.norm(mirror - g))
    return mirror if span == 0.0 else mirror + offset * (mirror - g) / span


def fallback_heights(s: np.ndarray, span: float, ratio: float = FoldConfig.arc_height_ratio, base: float = 0.0) -> np.ndarray:
    """The scripted carry's height profile (``robot.fold.carry_arc``): at the normalised arc
    length ``s`` in [0, 1], ``base + ratio (span / 2) sin(pi s)`` for a carry ``span`` m long."""
    return base + ratio * (span / 2.0) * np.sin(np.pi * np.asarray(s, dtype=float))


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
    ``source`` (part -> ``learned`` | ``fallback``)."""

    path: np.ndarray
    theta: float | None
    source: dict[str, str]


def _theta(part: PartKnowledge, phys_xy: np.ndarray, phys_fold: Fold | None) -> float | None:
    """Eq. 12 for a part with learned Gaussians (1 when the physical side has no fold to compare)."""
    if part.start is None or part.end is None:
        return None
    if phys_fold is None or part.virtual_scale is None:
        return 1.0
    physical_scale = np.subtract(phys_fold.landing(tuple(phys_xy)), phys_xy)
    try:
        return scale_theta(part.virtual_scale, physical_scale)
    except ValueError:
        return 1.0  # a learned action that did not move: keep its size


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


def plan_part(part: PartKnowledge, phys_xy, phys_fold: Fold | None, same: bool, config: PlanConfig = PlanConfig()) -> PartPlan:
    """The carry of one part on the physical garment (module docstring's table).

    Raises ReplayError when the fallback is needed for the landing but the physical garment
    has no fold for the action (nothing says where the point should go).
    """
    phys_xy = np.asarray(phys_xy, dtype=float)
    theta = _theta(part, phys_xy, phys_fold)
    use = set(config.learned)
    source = dict.fromkeys(LEARNED_PARTS, "fallback")
    grasp = phys_xy
    if "grasp" in use and part.start is not None and same:
        grasp, source["grasp"] = _mapped(np.atleast_2d(part.start.mean), part, phys_xy, same, theta)[0], "learned"
    if "landing" in use and part.end is not None:
        landing, source["landing"] = _mapped(np.atleast_2d(part.end.mean), part, phys_xy, same, theta)[0], "learned"
    elif phys_fold is not None:
        landing = fallback_landing(grasp, phys_fold, config.fallback_landing_offset)
    else:
        raise ReplayError("no landing point: the scene did not learn one and the physical garment has no such fold")
    traj = None if part.trajectory is None else np.asarray(part.trajectory, dtype=float)
    if traj is not None and traj.shape[1] == 2:
        traj = np.column_stack([traj, np.zeros(len(traj))])
    if "path" in use and traj is not None and part.trajectory_kind in PATH_KINDS:
        mapped = _mapped(traj, part, phys_xy, same, theta)
        xy, source["path"] = anchored(mapped[:, :2], grasp, landing), "learned"
    else:
        mapped, xy = None, np.vstack([grasp, landing])
    if "height" in use and mapped is not None and part.trajectory_kind in HEIGHT_KINDS:
        path, source["height"] = np.column_stack([xy, mapped[:, 2]]), "learned"
        path = smooth_path(path, config.smooth_m, config.carry_points)
    else:
        xy = resample(xy, config.carry_points)
        if source["path"] == "learned":
            xy = smooth_path(np.column_stack([xy, np.zeros(len(xy))]), config.smooth_m, config.carry_points)[:, :2]
        span = float(np.linalg.norm(landing - grasp))
        path = np.column_stack([xy, fallback_heights(arc_parameter(xy), span, config.fallback_arc_ratio, config.grasp_height)])
    path[:, 2] = np.maximum(path[:, 2], config.grasp_height)
    return PartPlan(path, theta, source)


def _physical_fold(garment: Garment, keypoints: list[str]) -> Fold | None:
    return garment.fold_for("+".join(sorted(keypoints)))


def plan_action(model: Model, knowledge: ActionKnowledge, garment: Garment,
                arm_of: Callable[[tuple[float, float]], str], config: PlanConfig = PlanConfig()) -> PlannedAction:
    """Map one learned action onto ``garment`` (module docstring). ``arm_of`` picks the arm
    for a garment-frame point (each arm works its own half of the table)."""
    planned = PlannedAction(label=knowledge.label, action=None)
    targets: dict[str, tuple[str, bool]] = {}
    for name, part in knowledge.parts.items():
        phys, same = counterpart(model, garment, name, part.role)
        if phys is None:
            planned.skipped = f"{garment.name} has no keypoint with role {part.role!r} (for {name})"
            return planned
        targets[name] = (phys, same)
    planned.mapping = {name: phys for name, (phys, _) in targets.items()}
    phys_fold = _physical_fold(garment, list(planned.mapping.values()))
    strokes = []
    for name, part in knowledge.parts.items():
        phys, same = targets[name]
        try:
            pp = plan_part(part, garment.keypoints[phys], phys_fold, same, config)
        except ReplayError as exc:
            planned.skipped = f"{knowledge.label} on {garment.name}: {exc}"
            return planned
        if pp.theta is not None:
            planned.theta[name] = float(pp.theta)
        planned.source[name] = pp.source
        grasp, release = tuple(map(float, pp.path[0, :2])), tuple(map(float, pp.path[-1, :2]))
        strokes.append(ArmStroke(arm_of(grasp), grasp, pp.path[1:-1], release))
    arms = [s.arm for s in strokes]
    if len(set(arms)) != len(arms):
        planned.skipped = f"both grasp points of {knowledge.label} fall on the {arms[0]} arm's side"
        return planned
    planned.action = FoldAction(label=knowledge.label, strokes=tuple(strokes), fold=phys_fold)
    return planned


def plan(model: Model, labels: list[str], garment: Garment,
         arm_of: Callable[[tuple[float, float]], str], config: PlanConfig = PlanConfig()) -> list[PlannedAction]:
    """Plan every action of the parse graph ``labels`` on ``garment``."""
    out = []
    for label in labels:
        if label not in model.actions:
            raise ReplayError(f"the parse graph names {label!r}, which the model has no knowledge of")
        out.append(plan_action(model, model.actions[label], garment, arm_of, config))
    return out
