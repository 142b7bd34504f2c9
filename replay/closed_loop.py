"""``teleop replay model.json`` closed-loop: the learned task run as the paper intends.

One step at a time (docs/replay.md "Closed-loop execution"):

1. **Perceive** the cloth (:func:`robot.perception.perceive`): where the garment lies now (a
   garment pushed across the table is registered, not mistaken for folded), its area, its
   keypoints, the fold line, and the S-AOG's fluents (:func:`learner.saog.fluents`, with the
   thresholds the model learned them with), on the physical garment's own S-AOG.
2. **Choose** the next action by Earley prediction over the executed prefix
   (:func:`learner.pcfg.predict_next`), among the actions whose C-AOG preconditions
   (:class:`learner.causal.FluentCause`) hold on the perceived fluents; **stop** when P(end)
   is at least the best such action's probability (the task is complete), or when no
   action's preconditions hold.
3. **Plan** it onto the physical garment (:func:`replay.plan.plan_action`) in the registered
   garment frame, and **execute** it (:func:`robot.fold.execute`).
4. **Check** its C-AOG effect on the perceived cloth: each part it grasps in the state the
   C-AOG says (folded, or flat), and each grasped keypoint laid within tolerance of where the
   plan laid it (``landing_tolerance_m``, or ``landing_sigmas`` of the learned landing
   Gaussian if wider).
5. **Recover**: a part not folded (the grasp slipped, the cloth dropped) is *retried*, a
   part folded but laid off its mark is *corrected*: either way its keypoint is grasped where
   it is now perceived and carried to where the plan lays it (a half-ellipse carry, in the
   registered frame, the plan's default lift), up to ``max_retries`` times; then the action counts as done and the
   report says it failed.

The report has, per action, the predicted distribution, the actions the preconditions allowed
(and why others were not), the action chosen, the effect observed and the attempts.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from scipy.spatial.transform import RigidTransform

from teleop_aog.learner.errors import LearnerError
from teleop_aog.learner.model import Model
from teleop_aog.learner.pcfg import predict_next, sequence_probability, to_pcfg
from teleop_aog.learner.saog import FLAT, SAOG, Fluent, FluentConfig, build_saog, fluents
from teleop_aog.replay.errors import ReplayError
from teleop_aog.replay.execute import keypoint_positions
from teleop_aog.replay.plan import PerceivedGarment, PlanConfig, PlannedAction, counterpart, plan_action
from teleop_aog.robot import metrics
from teleop_aog.robot.driver import Driver, RobotState
from teleop_aog.robot.errors import RobotError
from teleop_aog.robot.fold import ArmStroke, FoldAction, FoldConfig, arm_for, carry_arc, execute
from teleop_aog.robot.garments import Fold, Garment
from teleop_aog.robot.perception import ClothView, PerceptionConfig, perceive


@dataclass(frozen=True)
class ClosedLoopOptions:
    """Closed-loop settings (module docstring): ``max_retries`` re-grasps per action, of
    which at most ``max_corrections`` corrections (a folded part laid off its mark);
    ``landing_tolerance_m`` / ``landing_sigmas`` how far a keypoint may land from its mark (m,
    or that many standard deviations of the learned landing Gaussian, whichever is wider);
    ``max_actions`` a bound on the steps; ``fold``, ``plan``, ``perception`` how actions are
    executed, planned, perceived; ``rrd`` the rerun file (None: none); ``log_hz`` how often the
    robot and cloth state is logged, Hz."""

    max_retries: int = 2
    max_corrections: int = 1
    landing_tolerance_m: float = 0.04
    landing_sigmas: float = 3.0
    max_actions: int = 16
    fold: FoldConfig = field(default_factory=FoldConfig)
    plan: PlanConfig = field(default_factory=PlanConfig)
    perception: PerceptionConfig = field(default_factory=PerceptionConfig)
    rrd: Path | None = None
    log_hz: float = 20.0
    #: The robot data being written (:class:`replay.robot_data.RobotData`, attached to the
    #: driver by the caller): told each executed action; its camera frames go to rerun.
    robot_data: Any = None


@dataclass
class Attempt:
    """One execution of an action: ``kind`` (``first``, ``retry``: the part was not folded,
    ``correction``: it was, off its mark), the nodes each arm grasped, simulated seconds, the
    observed fluents of the parts the action acts on, each grasped keypoint's distance to its
    mark (m), and whether the effect held (``why`` not, if not)."""

    kind: str
    grasped: dict[str, int]
    duration_s: float
    observed: dict[str, str]
    landing_m: dict[str, float]
    ok: bool
    why: str = ""

    def to_json(self) -> dict:
        out = dict(self.__dict__)
        out["duration_s"] = round(self.duration_s, 3)
        out["landing_m"] = {k: round(v, 4) for k, v in self.landing_m.items()}
        return out


@dataclass
class StepOutcome:
    """One step of the closed loop (module docstring): the action ``label``; ``predicted`` the
    Earley distribution over next actions and ``p_end``; ``allowed`` the actions whose
    preconditions held, ``blocked`` the others and why; ``expected`` the C-AOG effect (part ->
    value) mapped onto the physical garment; the ``attempts``; ``achieved`` whether the last
    attempt's effect held; the garment's displacement seen before planning (``shift``: dx, dy
    m, yaw rad); areas (m^2), R, fold error (m, None without a physical fold), the Eq. 12
    ``theta`` per part."""

    label: str
    predicted: dict[str, float]
    p_end: float
    allowed: list[str]
    blocked: dict[str, str]
    expected: dict[str, str]
    attempts: list[Attempt] = field(default_factory=list)
    achieved: bool = False
    shift: tuple[float, float, float] = (0.0, 0.0, 0.0)
    area_before: float = 0.0
    area_after: float = 0.0
    fold_error_m: float | None = None
    theta: dict[str, float] = field(default_factory=dict)
    skipped: str | None = None

    @property
    def size_reduction(self) -> float:
        return metrics.size_reduction(self.area_before, self.area_after) if self.area_before > 0 else 0.0

    @property
    def retries(self) -> int:
        return max(0, len(self.attempts) - 1)

    def to_json(self) -> dict:
        return {
            "label": self.label,
            "predicted": {k: round(v, 6) for k, v in self.predicted.items()},
            "p_end": round(self.p_end, 6),
            "allowed": self.allowed,
            "blocked": self.blocked,
            "expected": self.expected,
            "attempts": [a.to_json() for a in self.attempts],
            "retries": self.retries,
            "achieved": self.achieved,
            "shift": [round(v, 4) for v in self.shift],
            "area_before": round(self.area_before, 6),
            "area_after": round(self.area_after, 6),
            "size_reduction": round(self.size_reduction, 6),
            "fold_error_m": None if self.fold_error_m is None else round(self.fold_error_m, 6),
            "theta": {k: round(v, 4) for k, v in self.theta.items()},
            "skipped": self.skipped,
        }


@dataclass
class ClosedLoopReport:
    """The whole closed-loop run: the steps, why it stopped, the executed sequence and its
    probability under the T-AOG, the areas (m^2), R, the mean fold error (m), the goal fluents
    (the S-AOG's, on the physical garment) and those perceived at the end, whether the task is
    complete (every goal part folded), times (s), the rerun file."""

    scene: str
    garment: str
    steps: list[StepOutcome]
    stopped: str
    area_initial: float
    area_final: float
    goal: dict[str, str]
    final: dict[str, str]
    sim_seconds: float
    wall_seconds: float
    sequence_probability: float = 0.0
    rrd: str | None = None
    final_keypoints: dict[str, list[float]] = field(default_factory=dict)
    #: What ``--robot-mcap`` wrote (:meth:`replay.robot_data.RobotDataSummary.to_json`), or None.
    robot_mcap: dict | None = None

    @property
    def labels(self) -> list[str]:
        return [s.label for s in self.steps]

    @property
    def size_reduction(self) -> float:
        return metrics.size_reduction(self.area_initial, self.area_final)

    @property
    def fold_error_m(self) -> float | None:
        errs = [s.fold_error_m for s in self.steps if s.fold_error_m is not None]
        return float(np.mean(errs)) if errs else None

    @property
    def completed(self) -> bool:
        return task_complete(self.goal, self.final)

    def to_json(self) -> dict:
        err = self.fold_error_m
        return {
            "mode": "closed-loop",
            "scene": self.scene,
            "garment": self.garment,
            "sequence": self.labels,
            "sequence_probability": round(self.sequence_probability, 6),
            "actions": [s.to_json() for s in self.steps],
            "stopped": self.stopped,
            "area_initial": round(self.area_initial, 6),
            "area_final": round(self.area_final, 6),
            "size_reduction": round(self.size_reduction, 6),
            "fold_error_m": None if err is None else round(err, 6),
            "goal": self.goal,
            "final": self.final,
            "completed": self.completed,
            "retries": sum(s.retries for s in self.steps),
            "final_keypoints": self.final_keypoints,
            "sim_seconds": round(self.sim_seconds, 3),
            "wall_seconds": round(self.wall_seconds, 3),
            "rrd": self.rrd,
            "robot_mcap": self.robot_mcap,
        }

    def table(self) -> str:
        """Per step: the prediction, the choice, the effect and the attempts; then the totals."""
        rows = []
        for k, s in enumerate(self.steps, 1):
            top = ", ".join(f"{a} {p:.2f}" for a, p in sorted(s.predicted.items(), key=lambda kv: -kv[1])[:4])
            rows.append(f"{k}. {s.label}  (predicted: {top}; end {s.p_end:.2f})")
            if s.blocked:
                rows.append("   preconditions unmet: " + "; ".join(f"{a} ({why})" for a, why in s.blocked.items()))
            if s.skipped:
                rows.append(f"   skipped: {s.skipped}")
            for a in s.attempts:
                effect = ", ".join(f"{p} {v}" for p, v in a.observed.items())
                landing = ", ".join(f"{kp} {d * 100:.1f} cm" for kp, d in a.landing_m.items())
                rows.append(f"   {a.kind:<10} {'ok' if a.ok else 'FAILED':<6} effect: {effect}; landed {landing}"
                            + (f" ({a.why})" if a.why else ""))
            err = "-" if s.fold_error_m is None else f"{s.fold_error_m * 100:.1f} cm"
            rows.append(f"   area {s.area_before:.4f} -> {s.area_after:.4f} m2, R {s.size_reduction:.3f}, fold error {err}, "
                        f"retries {s.retries}")
        err = "-" if self.fold_error_m is None else f"{self.fold_error_m * 100:.1f} cm"
        rows += [
            "",
            f"stopped: {self.stopped}",
            f"overall: R = {self.size_reduction:.3f} (area {self.area_initial:.4f} -> {self.area_final:.4f} m2), "
            f"fold error {err}, P(sequence | AOG) = {self.sequence_probability:.4f}",
            f"task complete (goal fluents hold): {'yes' if self.completed else 'no'}; "
            f"{self.sim_seconds:.1f} s simulated in {self.wall_seconds:.1f} s",
        ]
        return "\n".join(rows)


def task_complete(goal: dict[str, str], final: dict[str, str]) -> bool:
    """Every goal part folded (onto any part: the S-AOG's goal is the folded state)."""
    return bool(goal) and all(final.get(part, FLAT) != FLAT for part in goal)


# -- the physical garment's S-AOG, and the learned parts on it ---------------------------------


@dataclass(frozen=True)
class PhysicalParts:
    """The physical garment's S-AOG (``saog``) and the learned parts' counterparts on it
    (``of``: learned part -> physical part, by name on the same garment, else by role)."""

    saog: SAOG
    of: dict[str, str]

    def learned_state(self, physical: dict[str, Fluent]) -> dict[str, str]:
        """The perceived fluents as the learned C-AOG names its parts (only flat vs folded of a
        mapped part's value is compared)."""
        return {learned: physical[phys].value for learned, phys in self.of.items() if phys in physical}


def physical_parts(model: Model, garment: Garment) -> PhysicalParts:
    """The physical S-AOG of ``garment`` (learner.saog.build_saog, with the model's fluent
    thresholds) and the counterparts of the model's S-AOG parts."""
    if model.saog is None:
        raise ReplayError("the model has no S-AOG (learned before format version 3): run teleop learn again")
    saog = build_saog(garment.name, dict(garment.keypoints), dict(garment.roles), np.asarray(garment.outline))
    saog = SAOG(saog.garment, saog.parts, saog.relations, saog.keypoints, fluent=model.saog.fluent)
    of = {}
    for name, part in model.saog.parts.items():
        phys, _ = counterpart(model, garment, part.keypoint, part.role)
        if phys is not None and phys in saog.parts:
            of[name] = phys
    return PhysicalParts(saog, of)


def perceived(driver: Driver, parts: PhysicalParts, config: PerceptionConfig) -> tuple[ClothView, dict[str, Fluent]]:
    """The cloth as perceived now and the physical S-AOG's fluents on it. The radius within
    which a node looks for the layer beneath it is at least 1.25 node spacings (the simulated
    cloth's nodes lie farther apart than the virtual garment's grid the thresholds were learned
    on)."""
    model = driver.cloth_model()
    view = perceive(driver.state(links=False), model, driver.workspace.world_from_garment, config)
    edges = np.concatenate([model.rest_xy[model.triangles[:, k]] - model.rest_xy[model.triangles[:, (k + 1) % 3]]
                            for k in range(3)])
    spacing = float(np.median(np.linalg.norm(edges, axis=1)))
    cfg = parts.saog.fluent
    cfg = FluentConfig(cfg.move_m, cfg.folded_share, max(cfg.under_m, 1.25 * spacing), cfg.layer_m)
    return view, fluents(parts.saog, view.rest_xy, view.vertices, view.weights, cfg)


# -- frames ---------------------------------------------------------------------------------------


def _plane(transform: RigidTransform, xy) -> tuple[float, float]:
    p = transform.apply([float(xy[0]), float(xy[1]), 0.0])
    return float(p[0]), float(p[1])


def to_nominal(action: FoldAction, garment_from_registered: RigidTransform) -> FoldAction:
    """``action``, planned in the garment frame registered to the cloth, in the nominal garment
    frame the driver executes in (strokes, waypoints and the fold line moved with the garment)."""
    strokes = []
    for s in action.strokes:
        w = garment_from_registered.apply(np.asarray(s.waypoints, dtype=float).reshape(-1, 3))
        strokes.append(ArmStroke(s.arm, _plane(garment_from_registered, s.grasp), w, _plane(garment_from_registered, s.release)))
    fold = None
    if action.fold is not None:
        a, b = action.fold.line
        fold = Fold(action.fold.grasp, (_plane(garment_from_registered, a), _plane(garment_from_registered, b)))
    return FoldAction(action.label, tuple(strokes), fold)


# -- the loop -----------------------------------------------------------------------------------


def choose_next(model: Model, prefix: list[str], state: dict[str, str], grammar=None) -> tuple[str | None, StepOutcome | None, str]:
    """The next action after the executed ``prefix`` given the perceived fluents ``state``
    ({learned part: value}) (module docstring step 2): the most probable of the Earley
    prediction's actions whose C-AOG preconditions hold, with its outcome row (``expected``:
    its principal effects, learned part names); or None and why the loop stops: P(end) at
    least that action's probability, no action allowed, or a prefix the T-AOG does not know."""
    try:
        prediction = predict_next(model.aog, prefix, grammar)
    except LearnerError as exc:
        return None, None, f"the executed sequence is not one the T-AOG knows ({exc})"
    allowed, blocked = {}, {}
    for label, p in prediction.next.items():
        entry = model.caog.get(label)
        broken = entry.fluents.broken(state) if entry is not None and entry.fluents is not None else []
        if broken:
            blocked[label] = "; ".join(broken)
        else:
            allowed[label] = p
    if prediction.end > 0 and prediction.end >= max(allowed.values(), default=0.0):
        return None, None, f"P(end) = {prediction.end:.3f} dominates: the task is complete"
    if not allowed:
        return None, None, "no predicted action's preconditions hold: " + "; ".join(f"{a} ({w})" for a, w in blocked.items())
    label = max(sorted(allowed), key=lambda a: allowed[a])
    entry = model.caog.get(label)
    expected = {p: v for p, v, _ in entry.fluents.principal} if entry is not None and entry.fluents is not None else {}
    return label, StepOutcome(label, dict(prediction.next), prediction.end, sorted(allowed), blocked, expected), ""


class _Loop:
    """One closed-loop run's state and steps (module docstring)."""

    def __init__(self, model: Model, driver: Driver, options: ClosedLoopOptions) -> None:
        self.model, self.driver, self.options = model, driver, options
        self.garment = driver.garment
        self.parts = physical_parts(model, self.garment)
        self.grammar = to_pcfg(model.aog)
        self.steps: list[StepOutcome] = []
        self.spans: list[tuple[float, float, PlannedAction]] = []
        self.fluent_log: list[tuple[float, dict[str, str]]] = []

    def look(self) -> tuple[ClothView, dict[str, Fluent]]:
        view, state = perceived(self.driver, self.parts, self.options.perception)
        self.fluent_log.append((self.driver.state(links=False).time_s, {p: f.value for p, f in state.items()}))
        return view, state

    def choose(self, prefix: list[str], state: dict[str, Fluent]) -> tuple[str | None, StepOutcome | None, str]:
        """The next action (module docstring step 2), its outcome row, or why the loop stops."""
        label, step, why = choose_next(self.model, prefix, self.parts.learned_state(state), self.grammar)
        if step is not None:
            step.expected = {self.parts.of[p]: v for p, v in step.expected.items() if p in self.parts.of}
        return label, step, why

    def run_step(self, step: StepOutcome, view: ClothView, state: dict[str, Fluent]) -> tuple[ClothView, dict[str, Fluent]]:
        """Plan, execute, check and recover one action (module docstring steps 3-5); the cloth
        and its fluents as perceived after it."""
        opts = self.options
        planned = plan_action(self.model, self.model.actions[step.label], self.garment,
                              lambda xy: arm_for(self.driver, xy), opts.plan, PerceivedGarment.from_view(view))
        step.theta, step.shift = dict(planned.theta), view.shift
        t0 = self.driver.state(links=False).time_s
        before = self.driver.state(links=False)
        step.area_before = view.area
        if planned.action is None:
            step.skipped = planned.skipped
            step.area_after = view.area
            self.spans.append((t0, t0, planned))
            return view, state
        marks = {s.arm: np.asarray(s.release, dtype=float) for s in planned.action.strokes}
        keypoint_of = {s.arm: kp for s, kp in zip(planned.action.strokes, planned.mapping.values())}
        tolerance = self._tolerances(planned)
        action, kind = planned.action, "first"
        frame = planned_in = view.garment_from_registered
        for attempt in range(opts.max_retries + 1):
            t_start = self.driver.state(links=False).time_s
            try:
                result = execute(self.driver, to_nominal(action, frame), opts.fold)
                grasped = result.grasped
            except RobotError as exc:
                self.driver.home()
                step.attempts.append(Attempt(kind, {}, 0.0, {}, {}, False, f"not executed: {exc}"))
                break
            view, state = self.look()
            observed = {p: state[p].value for p in step.expected if p in state}
            landing = {keypoint_of[arm]: float(np.linalg.norm(view.keypoints[keypoint_of[arm]][:2] - mark))
                       for arm, mark in marks.items()}
            failed = self._failed(step.expected, observed, landing, tolerance, keypoint_of)
            why = "; ".join(f"{kp}: {reason}" for kp, reason in failed.items())
            step.attempts.append(Attempt(kind, grasped, self.driver.state(links=False).time_s - t_start, observed, landing,
                                         not failed, why))
            kind = "correction" if all(r.startswith("landed") for r in failed.values()) else "retry"
            corrections = sum(a.kind == "correction" for a in step.attempts)
            if not failed or attempt == opts.max_retries or (kind == "correction" and corrections >= opts.max_corrections):
                break
            action = self._regrasp(planned.action, failed, view, keypoint_of, marks)
            frame = view.garment_from_registered
        step.achieved = bool(step.attempts) and step.attempts[-1].ok
        step.area_after = view.area
        step.fold_error_m = self._fold_error(planned.action, planned_in, before)
        self.spans.append((t0, self.driver.state(links=False).time_s, planned))
        if self.options.robot_data is not None:
            self.options.robot_data.action(t0, self.spans[-1][1], planned.label)
        return view, state

    def _tolerances(self, planned: PlannedAction) -> dict[str, float]:
        """How far each grasped physical keypoint may land from its mark, m."""
        out = {}
        for learned, phys in planned.mapping.items():
            part = self.model.actions[planned.label].parts[learned]
            tol = self.options.landing_tolerance_m
            if part.end is not None:
                theta = planned.theta.get(learned, 1.0)
                sigma = float(np.sqrt(np.linalg.eigvalsh(np.asarray(part.end.cov)).max())) * theta
                tol = max(tol, self.options.landing_sigmas * sigma)
            out[phys] = tol
        return out

    def _failed(self, expected: dict[str, str], observed: dict[str, str], landing: dict[str, float],
                tolerance: dict[str, float], keypoint_of: dict[str, str]) -> dict[str, str]:
        """{keypoint: why} for the grasped keypoints whose effect did not hold (module docstring step 4)."""
        out = {}
        for kp in keypoint_of.values():
            part = kp  # a physical part is named by its keypoint
            want, have = expected.get(part), observed.get(part)
            if want is not None and have is not None and (want == FLAT) != (have == FLAT):
                out[kp] = f"{part} is {have}, the C-AOG's effect is {want}"
            elif landing.get(kp, 0.0) > tolerance.get(kp, self.options.landing_tolerance_m):
                out[kp] = f"landed {landing[kp] * 100:.1f} cm from its mark (tolerance {tolerance[kp] * 100:.1f} cm)"
        return out

    def _regrasp(self, action: FoldAction, failed: dict[str, str], view: ClothView, keypoint_of: dict[str, str],
                 marks: dict[str, np.ndarray]) -> FoldAction:
        """The recovery of ``failed`` keypoints (module docstring step 5), in the registered frame."""
        cfg = self.options.fold
        strokes = []
        for stroke in action.strokes:
            kp = keypoint_of[stroke.arm]
            if kp not in failed:
                continue
            grasp = view.keypoints[kp][:2]
            release = marks[stroke.arm]
            arc = carry_arc(grasp, release, self.options.plan.lift_ratio, cfg.arc_points, cfg.grasp_height)
            strokes.append(ArmStroke(stroke.arm, tuple(map(float, grasp)), arc, tuple(map(float, release))))
        return FoldAction(action.label, tuple(strokes), action.fold)

    def _fold_error(self, action: FoldAction, frame: RigidTransform, before: RobotState) -> float | None:
        """The fold error (Fig. 10) of the whole step: the vertices on the moving side before
        its first attempt against their mirror images about the planned fold line (planned in
        the registered ``frame``), after the last; nominal garment frame."""
        if action.fold is None:
            return None
        fold = to_nominal(action, frame).fold
        g_from_w = self.driver.workspace.world_from_garment.inv()
        after = self.driver.state(links=False)
        moving = fold.side(_plane(frame, action.strokes[0].grasp))
        try:
            return metrics.fold_error(g_from_w.apply(before.cloth_vertices), g_from_w.apply(after.cloth_vertices),
                                      fold.line, moving)
        except ValueError:
            return None


def run_closed_loop(model: Model, driver: Driver, options: ClosedLoopOptions = ClosedLoopOptions()) -> ClosedLoopReport:
    """Run ``model``'s task closed-loop on a connected ``driver`` (module docstring)."""
    loop = _Loop(model, driver, options)
    states: list[RobotState] = []
    if options.rrd is not None:
        driver.add_observer(states.append, 1.0 / options.log_hz)
    wall0 = time.perf_counter()
    start = driver.state(links=False)
    view, state = loop.look()
    area0 = view.area
    prefix: list[str] = []
    stopped = f"{options.max_actions} actions: the bound on the steps"
    for _ in range(options.max_actions):
        label, step, why = loop.choose(prefix, state)
        if label is None:
            stopped = why
            break
        view, state = loop.run_step(step, view, state)
        loop.steps.append(step)
        prefix.append(label)
    end = driver.state(links=False)
    if options.rrd is not None:
        driver.remove_observer(states.append)
    goal = {loop.parts.of[p]: v for p, v in model.saog.goal.items() if p in loop.parts.of}
    report = ClosedLoopReport(
        scene=model.scene, garment=driver.garment.name, steps=loop.steps, stopped=stopped,
        area_initial=area0, area_final=metrics.projected_area(end.cloth_vertices, end.cloth_triangles),
        goal=goal, final={p: f.value for p, f in state.items()},
        sim_seconds=end.time_s - start.time_s, wall_seconds=time.perf_counter() - wall0,
        sequence_probability=sequence_probability(model.aog, [s.label for s in loop.steps]) if loop.steps else 0.0,
        final_keypoints=keypoint_positions(view),
    )
    if options.rrd is not None:
        from teleop_aog.viewer.replay_log import ReplayTrace, log_replay

        trace = ReplayTrace("closed loop", driver, states, report.table(), model=model, spans=loop.spans,
                            choices=report.steps, fluents=loop.fluent_log,
                            images=options.robot_data.images if options.robot_data is not None else {})
        report.rrd = str(log_replay(options.rrd, trace))
    return report
