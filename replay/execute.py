"""``teleop replay model.json``: run learned knowledge on the simulated Baxter, measure it, log
it to rerun.

The parse graph comes from the T-AOG (:func:`replay.plan.choose_parse_graph`), each action is
mapped onto the physical garment (:func:`replay.plan.plan`), then executed through the
:class:`robot.driver.Driver` seam with ``robot.fold.execute`` (IK + ruckig, grasp, carry,
release) and scored with the paper's Fig. 10 metrics: size reduction R per action and
overall, fold error, and the sequence's probability under the AOG.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from teleop_aog.learner.model import Model
from teleop_aog.learner.pcfg import sequence_probabilities, sequence_probability
from teleop_aog.replay.errors import ReplayError
from teleop_aog.replay.plan import PerceivedGarment, PlanConfig, PlannedAction, choose_parse_graph, plan
from teleop_aog.robot import metrics
from teleop_aog.robot.driver import Driver, RobotState
from teleop_aog.robot.errors import RobotError
from teleop_aog.robot.fold import FoldConfig, arm_for, execute
from teleop_aog.robot.perception import ClothView, perceive


@dataclass(frozen=True)
class ReplayOptions:
    """What to replay and how (the garment is the one the driver holds).

    ``labels`` a parse graph given (every label must have knowledge in the model), else
    ``sample``/``seed`` sample the parse graph instead of taking the most probable; ``rrd`` the
    rerun file (None: no logging); ``log_hz`` how often the robot and cloth state is logged, Hz;
    ``fold`` how each action is executed; ``plan`` how actions are mapped onto the garment.
    """

    sample: bool = False
    seed: int | None = None
    labels: tuple[str, ...] | None = None
    rrd: Path | None = None
    log_hz: float = 20.0
    #: The robot data being written (:class:`replay.robot_data.RobotData`, attached to the
    #: driver by the caller): told each executed action; its camera frames go to rerun.
    robot_data: Any = None
    fold: FoldConfig = field(default_factory=FoldConfig)
    plan: PlanConfig = field(default_factory=PlanConfig)


@dataclass
class ActionOutcome:
    """One row of the replay table (areas m^2, times s, distances m)."""

    label: str
    target: str | None
    ik_ok: bool
    skipped: str | None
    duration_s: float
    area_before: float
    area_after: float
    size_reduction: float
    fold_error_m: float | None
    theta: dict[str, float]

    def to_json(self) -> dict:
        out = dict(self.__dict__)
        for k in ("duration_s", "area_before", "area_after", "size_reduction", "fold_error_m"):
            if out[k] is not None:
                out[k] = round(float(out[k]), 6)
        out["theta"] = {k: round(v, 4) for k, v in self.theta.items()}
        return out


@dataclass
class ReplayReport:
    """The whole replay: per-action outcomes and the overall metrics."""

    scene: str
    garment: str
    labels: list[str]
    sequence_probability: float
    actions: list[ActionOutcome]
    area_initial: float
    area_final: float
    sim_seconds: float
    wall_seconds: float
    rrd: str | None = None
    final_keypoints: dict[str, list[float]] = field(default_factory=dict)
    #: What ``--robot-mcap`` wrote (:meth:`replay.robot_data.RobotDataSummary.to_json`), or None.
    robot_mcap: dict | None = None

    @property
    def size_reduction(self) -> float:
        return metrics.size_reduction(self.area_initial, self.area_final)

    @property
    def fold_error_m(self) -> float | None:
        """Mean fold error over the executed actions that have an intended fold line."""
        errs = [a.fold_error_m for a in self.actions if a.fold_error_m is not None]
        return float(np.mean(errs)) if errs else None

    @property
    def shrinks_every_step(self) -> bool:
        """Fig. 10a: the garment's size never grows from one executed action to the next."""
        done = [a for a in self.actions if a.skipped is None and a.ik_ok]
        return all(a.area_after <= a.area_before + 1e-4 for a in done)

    def to_json(self) -> dict:
        return {
            "mode": "open-loop",
            "scene": self.scene,
            "garment": self.garment,
            "sequence": self.labels,
            "sequence_probability": round(self.sequence_probability, 6),
            "actions": [a.to_json() for a in self.actions],
            "area_initial": round(self.area_initial, 6),
            "area_final": round(self.area_final, 6),
            "size_reduction": round(self.size_reduction, 6),
            "fold_error_m": None if self.fold_error_m is None else round(self.fold_error_m, 6),
            "shrinks_every_step": self.shrinks_every_step,
            "final_keypoints": self.final_keypoints,
            "sim_seconds": round(self.sim_seconds, 3),
            "wall_seconds": round(self.wall_seconds, 3),
            "rrd": self.rrd,
            "robot_mcap": self.robot_mcap,
        }

    def table(self) -> str:
        """The per-action table and the totals, for a terminal."""
        head = f"{'action':<22} {'on':<22} {'IK':<4} {'time s':>7} {'area before':>12} {'area after':>11} {'R':>7} {'fold err':>9}"
        rows = [head, "-" * len(head)]
        for a in self.actions:
            if a.skipped:
                rows.append(f"{a.label:<22} skipped: {a.skipped}")
                continue
            err = "-" if a.fold_error_m is None else f"{a.fold_error_m * 100:.1f} cm"
            rows.append(f"{a.label:<22} {a.target or '-':<22} {'ok' if a.ik_ok else 'FAIL':<4} {a.duration_s:>7.1f} "
                        f"{a.area_before:>10.4f}m2 {a.area_after:>9.4f}m2 {a.size_reduction:>7.3f} {err:>9}")
        err = "-" if self.fold_error_m is None else f"{self.fold_error_m * 100:.1f} cm"
        rows += [
            "",
            f"overall: R = {self.size_reduction:.3f} (area {self.area_initial:.4f} -> {self.area_final:.4f} m2), "
            f"fold error {err}, P(sequence | AOG) = {self.sequence_probability:.4f}",
            f"size shrinks at every step: {'yes' if self.shrinks_every_step else 'no'}; "
            f"{self.sim_seconds:.1f} s simulated in {self.wall_seconds:.1f} s",
        ]
        return "\n".join(rows)


def look(driver: Driver) -> ClothView:
    """The cloth on ``driver`` as perceived now (:func:`robot.perception.perceive`)."""
    return perceive(driver.state(links=False), driver.cloth_model(), driver.workspace.world_from_garment)


def keypoint_positions(view: ClothView) -> dict[str, list[float]]:
    """Every keypoint of ``view`` in the registered garment frame: name -> [x, y, z] (m, z the
    height above the table), rounded to 0.1 mm (the reports' ``final_keypoints``)."""
    return {k: [round(float(c), 4) for c in np.asarray(v, dtype=float)[:3]] for k, v in sorted(view.keypoints.items())}


class _StateLog:
    """Robot and cloth states sampled during the replay, for rerun (plain numpy)."""

    def __init__(self) -> None:
        self.states: list[RobotState] = []

    def __call__(self, state: RobotState) -> None:
        self.states.append(state)


def replay_model(model: Model, driver: Driver, options: ReplayOptions = ReplayOptions()) -> ReplayReport:
    """Execute ``model`` on a connected ``driver`` holding the physical garment.

    Raises ReplayError if the parse graph is empty (nothing to do).
    """
    garment = driver.garment
    labels = list(options.labels) if options.labels is not None else choose_parse_graph(
        model.aog, sample=options.sample, seed=options.seed)
    if not labels:
        raise ReplayError("the model's most probable parse graph has no actions")
    # a given parse graph may name actions the T-AOG never saw: probability 0, not an error
    p_seq = sequence_probabilities(model.aog, [labels])[0] if options.labels is not None else sequence_probability(model.aog, labels)
    planned = plan(model, labels, garment, lambda xy: arm_for(driver, xy), options.plan,
                   PerceivedGarment.from_view(look(driver)))
    states = _StateLog()
    if options.rrd is not None:
        driver.add_observer(states, 1.0 / options.log_hz)
    wall0 = time.perf_counter()
    start = driver.state(links=False)
    outcomes, spans = [], []
    for step in planned:
        t0 = driver.state(links=False).time_s
        outcomes.append(_run(driver, step, options))
        spans.append((t0, driver.state(links=False).time_s, step))
        if options.robot_data is not None and spans[-1][1] > t0:
            options.robot_data.action(t0, spans[-1][1], step.label)
    end = driver.state(links=False)
    if options.rrd is not None:
        driver.remove_observer(states)
    report = ReplayReport(
        scene=model.scene, garment=garment.name, labels=labels, sequence_probability=p_seq,
        actions=outcomes,
        area_initial=metrics.projected_area(start.cloth_vertices, start.cloth_triangles),
        area_final=metrics.projected_area(end.cloth_vertices, end.cloth_triangles),
        sim_seconds=end.time_s - start.time_s, wall_seconds=time.perf_counter() - wall0,
        final_keypoints=keypoint_positions(look(driver)),
    )
    if options.rrd is not None:
        from teleop_aog.viewer.replay_log import ReplayTrace, log_replay

        trace = ReplayTrace("replay", driver, states.states, report.table(), model=model, spans=spans,
                            images=options.robot_data.images if options.robot_data is not None else {})
        report.rrd = str(log_replay(options.rrd, trace))
    return report


def _run(driver: Driver, step: PlannedAction, options: ReplayOptions) -> ActionOutcome:
    target = step.action.fold.label if step.action is not None and step.action.fold is not None else None
    blank = dict(duration_s=0.0, area_before=0.0, area_after=0.0, size_reduction=0.0, fold_error_m=None)
    if step.action is None:
        return ActionOutcome(step.label, target, False, step.skipped, theta=step.theta, **blank)
    try:
        result = execute(driver, step.action, options.fold)
    except RobotError as exc:  # unreachable: reported, nothing executed for this action
        driver.home()
        return ActionOutcome(step.label, target, False, f"not executed: {exc}", theta=step.theta, **blank)
    return ActionOutcome(
        step.label, target or "+".join(sorted(step.mapping.values())), True, None,
        duration_s=result.sim_seconds, area_before=result.area_before, area_after=result.area_after,
        size_reduction=result.reduction, fold_error_m=result.fold_error, theta=step.theta,
    )
