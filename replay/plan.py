"""From learned knowledge to robot fold actions: choose a parse graph of the T-AOG, then map
each atomic action's learned grasp points and trajectory onto the physical garment.

Pure (numpy only): :mod:`replay.execute` runs the plan on a :class:`robot.driver.Driver`.

The mapping, per grasped keypoint (an action's *part*), follows Section IV-B:

- **Same garment** (the physical garment is of the demonstrated type and has the keypoint):
  Eq. 16, ``T^P = theta T^V`` in the garment frame, scaled about the garment's centre, so the
  robot grasps where the demonstrators grasped (``theta mu_start``) and lays down where they
  laid down (``theta mu_end``). What the scene recorded is all the robot gets: a distorted
  virtual garment (low physics fidelity) shows up here as grasp points off the physical
  keypoints.
- **Another garment** (generalization, the paper's Fig. 9): the grasp point is the physical
  garment's keypoint with the same *role* (``robot.garments.ROLES``), and the learned path is
  carried over relative to its start: ``q^{P,s} + theta (T^V - mu_start)``.

``theta`` is Eq. 12, ``L^{P,Proj} / L^{V,Proj}``, from the learned virtual scale vector
(``mu_end - mu_start``) and the physical one (the physical fold's landing point minus its grasp
keypoint). A part whose scene recorded no grasp points (scene A) gets the physical keypoint of
the named area and a default fold: the area laid over the garment's centre line across its
larger offset from the centre (a sleeve across the body, a hem corner up), on the default
carry. Heights below the grasp height are raised to it (a path on the table plane, scenes D and
E, would push the gripper into the table).
"""

from __future__ import annotations

import random
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from teleop_aog.learner.aog import AOG, most_probable_parse, sample_parse
from teleop_aog.learner.atomic import default_carry, map_trajectory, scale_theta
from teleop_aog.learner.model import ActionKnowledge, Model, PartKnowledge
from teleop_aog.replay.errors import ReplayError
from teleop_aog.robot.fold import ArmStroke, FoldAction
from teleop_aog.robot.garments import Fold, Garment


def choose_parse_graph(aog: AOG, *, sample: bool = False, seed: int | None = None) -> list[str]:
    """A parse graph of ``aog`` as its action labels: the most probable one, or one sampled by
    the Or-branch probabilities with ``seed`` (:mod:`learner.aog`)."""
    if sample:
        return sample_parse(aog, random.Random(seed))
    return most_probable_parse(aog)[0]


@dataclass(frozen=True)
class PlanConfig:
    """Mapping knobs: ``grasp_height`` the lowest fingertip height on a carry (m, matches
    ``robot.fold.FoldConfig.grasp_height``); ``carry_points`` waypoints of a default carry and
    of every executed carry; ``smooth_m`` the arc length over which a learned path is low-pass
    filtered before the robot follows it (the demonstrators' tremor and tracking noise survive
    the Eq. 15 mean of a few demos, and a jerk-limited arm slows down to follow them)."""

    grasp_height: float = 0.012
    carry_points: int = 21
    smooth_m: float = 0.02


@dataclass
class PlannedAction:
    """One learned action mapped onto the physical garment.

    ``action`` is None when the action was skipped, with ``skipped`` saying why. ``mapping``
    names, per learned keypoint, the physical keypoint it acts on; ``theta`` the Eq. 12 scale
    per part; ``source`` per part: ``learned`` or ``default`` (scene A).
    """

    label: str
    action: FoldAction | None
    skipped: str | None = None
    mapping: dict[str, str] = field(default_factory=dict)
    theta: dict[str, float] = field(default_factory=dict)
    source: dict[str, str] = field(default_factory=dict)


def physical_description(garment: Garment, sigma_m: float = 0.01) -> dict:
    """The physical garment as the plain data the learner's KETF takes (docs/model.md):
    ``robot.garments.Garment`` field by field, with the physical attributes' spread."""
    return {
        "name": garment.name,
        "keypoints": {k: list(v) for k, v in garment.keypoints.items()},
        "roles": dict(garment.roles),
        "folds": [{"grasp": list(f.grasp), "line": [list(f.line[0]), list(f.line[1])]} for f in garment.folds],
        "sigma_m": sigma_m,
    }


def counterpart(model: Model, garment: Garment, keypoint: str, role: str | None) -> tuple[str | None, bool]:
    """The physical keypoint a learned ``keypoint`` acts on, and whether it is the same garment.

    Same garment type and the keypoint exists: itself. Otherwise the keypoint with the same
    role (None if the garment has none).
    """
    if model.garment.get("type") == garment.name and keypoint in garment.keypoints:
        return keypoint, True
    if role is None:
        return None, False
    return garment.keypoint_for_role(role), False


def default_landing(point: np.ndarray) -> np.ndarray:
    """Scene A's default lay-down point: ``point`` mirrored over the garment's centre line
    across its larger offset from the centre (x for a sleeve or leg, y for a hem corner)."""
    p = np.asarray(point, dtype=float).copy()
    axis = 0 if abs(p[0]) >= abs(p[1]) else 1
    p[axis] = -p[axis]
    return p


def _physical_fold(garment: Garment, keypoints: list[str]) -> Fold | None:
    return garment.fold_for("+".join(sorted(keypoints)))


def _part_path(part: PartKnowledge, phys_xy: np.ndarray, phys_fold: Fold | None, same: bool,
               config: PlanConfig) -> tuple[np.ndarray, float | None, str]:
    """The part's garment-frame path (N, 3) on the physical garment, its theta, its source."""
    if part.start is None or part.end is None or part.trajectory is None:
        end = default_landing(phys_xy)
        return default_carry(phys_xy, end, config.carry_points), None, "default"
    traj = np.asarray(part.trajectory, dtype=float)
    if traj.shape[1] == 2:
        traj = np.column_stack([traj, np.zeros(len(traj))])
    theta = 1.0
    if phys_fold is not None and part.virtual_scale is not None:
        physical_scale = np.subtract(phys_fold.landing(tuple(phys_xy)), phys_xy)
        try:
            theta = scale_theta(part.virtual_scale, physical_scale)
        except ValueError:
            theta = 1.0  # a learned action that did not move: keep its size
    if same:
        path = map_trajectory(traj, theta)  # Eq. 16 about the garment centre
    else:
        start = np.array([*np.asarray(part.start.mean), 0.0])
        path = np.array([*phys_xy, 0.0]) + theta * (traj - start)
    path = smooth_path(path, config.smooth_m, config.carry_points)
    path[:, 2] = np.maximum(path[:, 2], config.grasp_height)
    return path, theta, "learned"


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
        phys_xy = np.asarray(garment.keypoints[phys], dtype=float)
        path, theta, source = _part_path(part, phys_xy, phys_fold, same, config)
        if theta is not None:
            planned.theta[name] = float(theta)
        planned.source[name] = source
        grasp, release = tuple(map(float, path[0, :2])), tuple(map(float, path[-1, :2]))
        strokes.append(ArmStroke(arm_of(grasp), grasp, path[1:-1], release))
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
