"""The ``teleop study`` engine: the paper's six-scene experiment (Section V) and its
generalization test, in simulation, replicated, with information as the independent variable
of interaction (docs/study.md).

A study is ``replications`` independent replications. Replication ``r`` has its own seed
(:func:`replication_seed`), and with it its own subjects and virtual garment asset, and per
physics level one set of full demonstrations (:func:`fixtures.synth.write_physics_sets`: the
same subjects, garment draws and random numbers at every level). Each scene's knowledge is
learned from its level's set with the information its interaction level lacks deleted
(:func:`derive`, :func:`learner.learn.learn_from_episodes`). Nested in each replication,
``trials`` executions per scene on the simulated Baxter (:func:`replay.execute.replay_model`):
trial ``i`` of replication ``r`` moves, turns and resizes the physical t-shirt and fixes one
parse graph of the task (:func:`trial_parse_graph`) with seeds of ``(r, i)`` only, the same
for every scene and condition; a T-AOG's sequence correctness is scored apart
(:func:`sequence_scores`). Beside the scenes (:func:`trial_specs`): the uninformed default
alone, each learned part of scene F alone (the mechanism), the scripted fold (the oracle) and
a positive control (:func:`control_garment`). A cloth that blows up is re-run with a new
perturbation seed and counted (:func:`run_trial`).

Each trial is scored (:func:`score`): size reduction R (Fig. 10a), mean fold error, sequence
correctness of what was executed under the ground-truth task grammar (``fixtures/task.json``),
a utility that stands in for the paper's human rating (:func:`utility`), the goal error
(:func:`goal_error`) and a top view of the final cloth rendered from pybullet
(:func:`robot.render.render_cloth`).

Each replication's knowledge of each scene is summarised (:func:`model_summary`), with its
KETF over the parse graph (:func:`learner.ketf.parse_graph_ketf`) and what its virtual cloth
did (:class:`study.results.VirtualStats`).

Generalization (Fig. 9-10): replication 0's scene-F knowledge executed once, unperturbed, on
the t-shirt and on each unseen garment (trousers, shorts, dress, towel).

Demonstrations, learning and trials run where :mod:`study.executor` says (by default a local cluster of
``workers`` processes; :class:`study.executor.JobPool`), each trial with its
own pybullet client; the models reach the workers as ``model.json`` files (JSON on disk, no
pickle). The options and results are the plain types of :mod:`study.results`; the
statistics and the report are :mod:`study.stats` and :mod:`study.report`.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from teleop_aog.replay.physical import physical_description
from teleop_aog.study.errors import StudyError
from teleop_aog.study.executor import ExecutorConfig, JobPool, Progress
from teleop_aog.study.results import (
    FORMAT,
    SCENE_ORDER,
    VERSION,
    ModelSummary,
    Perturbation,
    PerturbationConfig,
    SimSettings,
    StudyConfig,
    StudyResults,
    StudyTiming,
    TrialOutcome,
    TrialResult,
    UtilityConfig,
    VirtualStats,
)

if TYPE_CHECKING:
    from teleop_aog.replay.execute import ActionOutcome, ReplayReport

TRAINING_GARMENT = "t-shirt"
#: Size of each trial's top view, px, and the height of table it shows, m.
IMAGE_SIZE = (160, 120)
IMAGE_SPAN_M = 0.5


def validate_study_config(cfg: StudyConfig) -> None:
    """Validate ``cfg`` (pure but for looking at ``--from``); StudyError naming the option if bad."""
    unknown = [s for s in cfg.scenes if s not in SCENE_ORDER]
    if unknown or not cfg.scenes:
        raise StudyError(f"--scenes: unknown scene {','.join(unknown) or '(none)'}; expected some of A-F")
    if cfg.trials < 1:
        raise StudyError(f"--trials must be at least 1, got {cfg.trials}")
    if not 0 <= cfg.ablation_trials <= cfg.trials:
        raise StudyError(f"--ablation-trials must be between 0 and --trials ({cfg.trials}), got {cfg.ablation_trials}")
    if cfg.replications < 2:
        raise StudyError(f"--replications must be at least 2 (the tests pair replications), got {cfg.replications}")
    if cfg.demos < 1 or cfg.control_demos < 1:
        raise StudyError(f"--demos and --control-demos must be at least 1, got {cfg.demos} and {cfg.control_demos}")
    if cfg.workers < 1:
        raise StudyError(f"--workers must be at least 1, got {cfg.workers}")
    if cfg.seed < 0:
        raise StudyError(f"--seed must be >= 0, got {cfg.seed}")
    if (cfg.sim.nodes is not None and cfg.sim.nodes < 20) or (cfg.sim.hz is not None and cfg.sim.hz < 60):
        raise StudyError(f"--nodes must be >= 20 and --sim-hz >= 60, got {cfg.sim.nodes} and {cfg.sim.hz}")
    from teleop_aog.robot.garments import GARMENTS

    bad = [g for g in cfg.garments if g not in GARMENTS]
    if bad:  # before the run, not at its first generalization trial
        raise StudyError(f"--garments: unknown garment {','.join(bad)}; expected some of {', '.join(sorted(GARMENTS))}")
    if cfg.from_dir is not None:
        replication_dirs(cfg)


def replication_dirs(cfg: StudyConfig) -> list[Path]:
    """The demonstration folder of each replication: ``<demos>/rep<r>`` (``out/demos``, or
    ``--from`` laid out the same way); StudyError if ``--from`` lacks one."""
    base = Path(cfg.from_dir) if cfg.from_dir is not None else Path(cfg.out) / "demos"
    dirs = [base / f"rep{r}" for r in range(cfg.replications)]
    if cfg.from_dir is not None:
        if not base.is_dir():
            raise StudyError(f"{base}: --from is not a directory")
        missing = [d.name for d in dirs if not d.is_dir()]
        if missing:
            raise StudyError(f"{base}: --from has no {', '.join(missing)} (one folder of .mcap files per replication, "
                              f"rep0 .. rep{cfg.replications - 1})")
    return dirs


# -- seeds ---------------------------------------------------------------------------------


def replication_seed(seed: int, replication: int) -> int:
    """The seed of replication ``replication`` of a study seeded ``seed``: independent streams
    (numpy ``SeedSequence`` of the pair), a non-negative 31-bit int for ``teleop synth``."""
    return int(np.random.SeedSequence([seed, replication]).generate_state(1)[0] % (2**31))


def perturbations(seed: int, replication: int, trials: int, config: PerturbationConfig = PerturbationConfig()) -> list[Perturbation]:
    """The ``trials`` perturbations of one replication, the same in every scene."""
    rng = np.random.default_rng([seed, replication, 707])
    out = []
    for _ in range(trials):
        dx, dy = rng.uniform(-config.xy_m, config.xy_m, 2)
        yaw = math.radians(rng.uniform(-config.yaw_deg, config.yaw_deg))
        scale = 1.0 + rng.uniform(-config.scale, config.scale)
        out.append(Perturbation(float(dx), float(dy), yaw, float(scale)))
    return out


def parse_seeds(seed: int, replication: int, trials: int) -> list[int]:
    """The seed of trial ``i``'s parse graph, of ``(seed, replication, i)`` only (every scene alike)."""
    return [int(np.random.SeedSequence([seed, replication, i, 709]).generate_state(1)[0] % (2**31)) for i in range(trials)]


def trial_parse_graph(parse_seed: int, garment_name: str = "t-shirt") -> tuple[str, ...]:
    """The fixed parse graph of a trial: one sequence of the ground-truth task
    (``fixtures/task.json``) drawn with ``parse_seed``, executed by every scene and condition
    of the trial. Which order a scene's T-AOG would choose is scored apart from the fold
    (:func:`sequence_scores`), so a scene's fold quality does not pay for its order."""
    from teleop_aog.fixtures.grammar import packaged_task, sample_sequence
    from teleop_aog.robot.garments import garment

    return tuple(sample_sequence(packaged_task(garment(garment_name)), np.random.default_rng(parse_seed)))


def redrawn_perturbation(seed: int, replication: int, trial: int, attempt: int,
                         config: PerturbationConfig = PerturbationConfig()) -> Perturbation:
    """The perturbation a trial is re-run with after its cloth blew up ``attempt`` times (a new
    seed of ``(seed, replication, trial, attempt)``)."""
    rng = np.random.default_rng([seed, replication, trial, attempt, 711])
    dx, dy = rng.uniform(-config.xy_m, config.xy_m, 2)
    yaw = math.radians(rng.uniform(-config.yaw_deg, config.yaw_deg))
    return Perturbation(float(dx), float(dy), yaw, float(1.0 + rng.uniform(-config.scale, config.scale)))


def size_perturbation_supported() -> bool:
    """Whether the simulator takes a garment size (``SimConfig.garment_scale``)."""
    from teleop_aog.robot.sim import SimConfig

    return "garment_scale" in {f.name for f in dataclasses.fields(SimConfig)}


# -- scoring (pure) ------------------------------------------------------------------------


@dataclass(frozen=True)
class SequenceCorrectness:
    """Sequence correctness of one executed sequence (Fig. 10b): ``p_task`` its probability
    under the task, ``valid`` whether the task produces it, ``nearest`` the closest sequence
    the task produces (the most probable on ties) and ``edit_distance`` to it."""

    p_task: float
    valid: bool
    nearest: tuple[str, ...]
    edit_distance: int


def edit_distance(a, b) -> int:
    """Levenshtein distance between two label sequences (nltk's, whole labels as symbols)."""
    import nltk

    return int(nltk.edit_distance(list(a), list(b)))


def sequence_correctness(executed, valid: dict[tuple[str, ...], float]) -> SequenceCorrectness:
    """``executed`` against the task's ``valid`` sequences (sequence -> probability)."""
    seq = tuple(executed)
    nearest = min(valid, key=lambda s: (edit_distance(seq, s), -valid[s]))
    return SequenceCorrectness(float(valid.get(seq, 0.0)), seq in valid, tuple(nearest), edit_distance(seq, nearest))


def utility(size_reduction: float | None, fold_error_m: float | None, edit_dist: int, nearest_len: int,
            ok: bool, config: UtilityConfig = UtilityConfig()) -> float:
    """The per-trial score standing in for the paper's human rating (higher is better).

    .. math:: U = U_{top} \\cdot q \\cdot \\max(0, R - \\lambda e), \\quad
              q = \\max(0, 1 - d / L)

    with R the overall size reduction (clipped to [0, 1]), e the mean fold error (m; none
    measured counts as 0), ``lambda = fold_error_per_m``, d the edit distance of the executed
    sequence to the nearest valid one and L that one's length: a smaller, neater garment folded
    in a valid order scores higher. A failed trial (the simulation failed, or nothing was
    executed) scores 0.
    """
    if not ok or size_reduction is None:
        return 0.0
    r = min(1.0, max(0.0, size_reduction))
    e = fold_error_m or 0.0
    q = max(0.0, 1.0 - edit_dist / max(1, nearest_len))
    return float(config.top * q * max(0.0, r - config.fold_error_per_m * e))


def executed_labels(actions: list[ActionOutcome]) -> list[str]:
    """The physical fold labels of the actions that ran (skipped and unreachable ones left out)."""
    return [a.target or a.label for a in actions if a.skipped is None and a.ik_ok]


def score(report: ReplayReport, valid: dict[tuple[str, ...], float], config: UtilityConfig = UtilityConfig()) -> TrialOutcome:
    """Score one open-loop replay (:class:`replay.execute.ReplayReport`) against the task's
    valid sequences. Nothing executed is a failed trial.

    The figures kept are rounded as the report's JSON form rounds them (R, the fold error and
    the areas to 1e-6, the probability to 1e-6, the simulated time to 1 ms), and the utility is
    computed from the rounded ones, so that a trial scores the same from a report as from
    ``results.json``; ``actions`` keeps the rows in their JSON form (``ActionOutcome.to_json()``)
    for ``results.json``. (A closed-loop run, :class:`replay.closed_loop.ClosedLoopReport`,
    is scored by :func:`replay.faults.run_fault_trial` on task completion instead.)
    """
    done = [a for a in report.actions if a.skipped is None and a.ik_ok]
    executed = [a.target or a.label for a in done]
    seq = sequence_correctness(executed, valid)
    ok = bool(executed)
    reduction = round(report.size_reduction, 6)
    fold_error = None if report.fold_error_m is None else round(report.fold_error_m, 6)
    areas = [report.area_initial] + [a.area_after for a in done]
    return TrialOutcome(
        status="ok" if ok else "failed",
        error=None if ok else "no action could be executed",
        size_reduction=reduction,
        fold_error_m=fold_error,
        planned=tuple(report.labels),
        executed=tuple(executed),
        p_aog=round(report.sequence_probability, 6),
        p_task=seq.p_task,
        valid=seq.valid,
        nearest=seq.nearest,
        edit_distance=seq.edit_distance,
        shrinks_every_step=report.shrinks_every_step,
        areas=tuple(round(float(a), 6) for a in areas),
        utility=utility(reduction, fold_error, seq.edit_distance, len(seq.nearest), ok, config),
        actions=tuple(a.to_json() for a in report.actions),
        sim_s=round(report.sim_seconds, 3),
    )


# -- the virtual world's record (pure) -----------------------------------------------------


def virtual_stats(demos) -> VirtualStats:
    """:class:`VirtualStats` of ``demos`` (``fixtures.demonstrator.Demo`` s, or anything with
    ``actions`` of ``ActionTruth`` s)."""
    errors, drags, lifts, blow_ups, n = [], [], [], 0, 0
    for demo in demos:
        for a in demo.actions:
            n += 1
            blow_ups += a.blew_up is not None
            errors += [float(np.linalg.norm(np.subtract(land, target))) for land, target in zip(a.landed, a.target)]
            if a.landed:
                drags.append(float(a.drag))
                lifts.append(float(a.lift))
    return VirtualStats(actions=n, landing_error_m=round(float(np.mean(errors)), 6) if errors else None,
                        drag_m=round(float(np.mean(drags)), 6) if drags else 0.0,
                        lift=round(float(np.mean(lifts)), 6) if lifts else 1.0, blow_ups=blow_ups)


# -- jobs (run in worker processes) --------------------------------------------------------


def control_garment():
    """The positive control's garment: the towel with one fold, its bottom-left corner laid on
    its centre (``robot.garments`` has the towel folded in half; this fold is the human's
    intent, never the robot's). Its correct landing is not the mirror the uninformed default
    makes (that lays the corner on the bottom-right corner), so learned landings must show
    (docs/study.md). A corner-to-centre carry stays in both arms' reach under the trials'
    perturbations, where a corner-to-corner one did not."""
    from teleop_aog.robot.garments import TOWEL, Fold, Garment

    a, b = np.asarray(TOWEL.keypoints["bottom_left"], dtype=float), np.zeros(2)
    mid, d = (a + b) / 2, b - a
    along = np.array([-d[1], d[0]]) / np.linalg.norm(d)
    line = (tuple(map(float, mid - along)), tuple(map(float, mid + along)))
    return Garment(name="towel", outline=TOWEL.outline, keypoints=dict(TOWEL.keypoints), roles=dict(TOWEL.roles),
                   folds=(Fold(("bottom_left",), line),))


#: The scene whose knowledge the positive control learns and executes (everything recorded).
CONTROL_SCENE = "F"


@dataclass(frozen=True)
class SynthJob:
    """One replication's full demonstrations at one physics level (``task`` ``main``: the
    t-shirt task; ``control``: the positive control's towel)."""

    replication: int
    physics: str
    seed: int
    demos: int
    out: str
    task: str = "main"


def run_synth(job: SynthJob) -> tuple[int, str, str, VirtualStats, float]:
    """Synthesize one :class:`SynthJob` (a worker's entry point): its virtual-world record and wall time."""
    from teleop_aog.fixtures.synth import SynthConfig, write_physics_sets

    t0 = time.perf_counter()
    demos = []
    control = job.task == "control"
    cfg = SynthConfig(demos=job.demos, seed=job.seed, out=Path(job.out), quiet=True,
                      garment="towel" if control else TRAINING_GARMENT)
    write_physics_sets(cfg, (job.physics,), on_demo=demos.append, garment=control_garment() if control else None)
    return job.replication, job.physics, job.task, virtual_stats(demos), round(time.perf_counter() - t0, 2)


def derive(episodes: list, scene) -> list:
    """The episodes of ``scene`` (:class:`fixtures.fidelity.Scene`) derived from full
    recordings at its physics level by deleting information: each episode's SceneInfo says
    ``scene``'s name, interaction and features, so the learner keeps only what ``scene``
    records (A the areas; B, C the grasp and release points; D, E the points and a straight
    line; F the hand path too). StudyError if an episode's physics is not ``scene``'s."""
    import msgspec

    from teleop_aog.recorder.messages import Features

    out = []
    for ep in episodes:
        if ep.scene.physics != scene.physics:
            raise StudyError(f"{ep.source}: recorded at physics {ep.scene.physics}, scene {scene.name} is {scene.physics}")
        info = msgspec.structs.replace(ep.scene, scene=scene.name, interaction=scene.interaction, alpha=scene.alpha,
                                       beta=scene.beta, features=Features(**scene.features))
        out.append(dataclasses.replace(ep, scene=info))
    return out


@dataclass(frozen=True)
class LearnJob:
    """One replication's learning: every scene of ``scenes`` derived from the full recordings
    in ``demos`` (:func:`derive`); with ``control_demos`` also the positive control's scene."""

    replication: int
    scenes: tuple[str, ...]
    demos: str
    models: str
    figures: str | None  # where the knowledge figures go (replication 0 only), else None
    study_out: str
    control_demos: str | None = None


def run_learn(job: LearnJob) -> list[ModelSummary]:
    """Learn one :class:`LearnJob` (a worker's entry point): writes ``model_<S>.json`` (and
    ``model_control.json``) and the figures, returns the summaries. StudyError when a physics
    level has no demonstrations."""
    from teleop_aog.fixtures.fidelity import DEMONSTRATION, DERIVED_FROM, SCENES
    from teleop_aog.learner.figures import write_figures
    from teleop_aog.learner.learn import LearnOptions, learn_from_episodes, load_episodes, split_by_scene
    from teleop_aog.learner.model import save_model
    from teleop_aog.robot.garments import garment

    physical = physical_description(garment(TRAINING_GARMENT))
    options = LearnOptions(physical=physical, physical_source=f"robot.garments {TRAINING_GARMENT}")
    recorded = split_by_scene(load_episodes([job.demos])) if job.scenes else {}
    out = []
    for s in job.scenes:
        source = DEMONSTRATION[DERIVED_FROM[s]].name
        if source not in recorded:
            raise StudyError(f"{job.demos}: no full demonstrations at physics {DERIVED_FROM[s]} (scene {source} files) "
                             f"to derive scene {s} from (found {','.join(recorded) or 'none'})")
        model = learn_from_episodes(derive(recorded[source], SCENES[s]), options)
        save_model(model, Path(job.models) / f"model_{s}.json")
        figures: tuple[str, ...] = ()
        if job.figures is not None:
            figures = tuple(str(p.relative_to(job.study_out)) for p in write_figures(model, Path(job.figures)))
        out.append(dataclasses.replace(model_summary(model, job.replication, physical), figures=figures))
    if job.control_demos is not None:
        control = split_by_scene(load_episodes([job.control_demos]))
        source = DEMONSTRATION[DERIVED_FROM[CONTROL_SCENE]].name
        if source not in control:
            raise StudyError(f"{job.control_demos}: no positive-control demonstrations")
        model = learn_from_episodes(derive(control[source], SCENES[CONTROL_SCENE]), LearnOptions())
        save_model(model, Path(job.models) / "model_control.json")
    return out


def model_summary(model, replication: int, physical: dict) -> ModelSummary:
    """What the report needs of a scene's knowledge: fidelities, features, parse graph, the
    KETF over the parse graph against ``physical`` (plain data, ``replay.physical.physical_description``)
    and ``model.json``'s own KETF (no figures or virtual record: the study adds them)."""
    from teleop_aog.learner.aog import most_probable_parse
    from teleop_aog.learner.ketf import parse_graph_ketf, physical_from_dict
    from teleop_aog.learner.pcfg import language

    labels, p = most_probable_parse(model.aog)
    info = model.scene_info
    parts = {label: {kp: {"start": None if pk.start is None else {"mean": pk.start.mean, "cov": pk.start.cov},
                          "end": None if pk.end is None else {"mean": pk.end.mean, "cov": pk.end.cov}}
                     for kp, pk in ak.parts.items()}
             for label, ak in model.actions.items()}
    k = parse_graph_ketf(parts, language(model.aog), model.garment.roles, model.garment.size,
                         physical_from_dict(physical))
    return ModelSummary(
        p_valid=sequence_scores(model.aog, task_sequences(TRAINING_GARMENT)),
        replication=replication, scene=model.scene, alpha=info.alpha, beta=info.beta, physics=info.physics,
        interaction=info.interaction, features=info.features.to_json(), demos=len(model.demos), actions=tuple(sorted(model.actions)),
        parse=tuple(labels), parse_probability=round(float(p), 6), ketf=round(k.total, 6),
        ketf_per_action={a: round(float(v), 6) for a, v in k.per_action.items()},
        ketf_model=None if model.ketf is None else round(model.ketf.total, 6),
    )


@dataclass(frozen=True)
class TrialSpec:
    """One robot execution: ``kind`` ``scene`` (a study trial of a scene's knowledge, in
    ``condition`` ``learned``, ``default`` (nothing learned: the uninformed default, the same
    for every scene, so run once per trial under ``scene`` ``-``) or one learned part alone
    (``grasp``, ``landing``, ``path``, ``height``: the mechanism swaps)), ``control`` (the
    positive control), ``oracle`` (``teleop fold``'s scripted fold: a bound) or
    ``generalization``. ``labels`` the trial's fixed parse graph (None: the model's most
    probable); ``image`` where to write the final cloth's top view (absolute), ``image_rel``
    the same relative to the study's folder; ``seed`` the study's seed (a blown-up trial is
    re-run with a perturbation of a new seed, :func:`redrawn_perturbation`)."""

    kind: str
    condition: str
    scene: str
    replication: int
    trial: int
    garment: str
    model_path: str | None
    perturbation: Perturbation
    parse_seed: int | None
    labels: tuple[str, ...] | None = None
    image: str | None = None
    image_rel: str | None = None
    utility: UtilityConfig = UtilityConfig()
    sim: SimSettings = SimSettings()
    seed: int = 0
    perturb: PerturbationConfig = PerturbationConfig()


#: How often a trial whose cloth blew up is run (each time with a new perturbation seed).
MAX_ATTEMPTS = 3


_MODELS: dict[str, object] = {}


def sequence_scores(aog, valid: dict[tuple[str, ...], float]) -> float:
    """Sequence correctness of a T-AOG apart from any fold: the probability that a parse graph
    drawn from it is a sequence the task produces, ``sum_{s valid} P(s | T-AOG)``."""
    from teleop_aog.learner.pcfg import sequence_probabilities

    return round(float(sum(sequence_probabilities(aog, list(valid)))), 6)


def _model(path: str):
    from teleop_aog.learner.model import load_model

    if path not in _MODELS:
        _MODELS[path] = load_model(path)
    return _MODELS[path]


def sim_config(garment, p: Perturbation, sim: SimSettings = SimSettings()):
    """The simulator configuration of a garment (a library name or a
    :class:`robot.garments.Garment`) under perturbation ``p``."""
    from teleop_aog.robot.sim import SimConfig
    from teleop_aog.robot.workspace import WorkspaceConfig

    base = WorkspaceConfig()
    workspace = dataclasses.replace(base, garment_xy=(base.garment_xy[0] + p.dx_m, base.garment_xy[1] + p.dy_m),
                                    garment_yaw=base.garment_yaw + p.yaw_rad)
    extra = {"garment_scale": p.scale} if size_perturbation_supported() else {}
    if sim.nodes is not None:
        extra["nodes"] = sim.nodes
    if sim.hz is not None:
        extra["dt"] = 1.0 / sim.hz
    return SimConfig(garment=garment, workspace=workspace, **extra)


def goal_positions(garment, labels) -> dict[str, np.ndarray]:
    """Where the task wants every keypoint of ``garment`` (garment frame, x-y) after the folds
    ``labels`` in order: each fold of the garment definition (the task's intent, used to score,
    never to plan) flips the keypoints on its grasped side rigidly about its line."""
    pts = {k: np.asarray(v, dtype=float) for k, v in garment.keypoints.items()}
    for label in labels:
        fold = garment.fold_for(label)
        moving = np.sign(fold.side(tuple(pts[fold.grasp[0]])))
        for k, pt in pts.items():
            if np.sign(fold.side(tuple(pt))) == moving:
                pts[k] = np.asarray(fold.landing(tuple(pt)), dtype=float)
    return pts


def goal_error(garment, labels, final_keypoints: dict) -> float | None:
    """Mean x-y distance (m) of the keypoints the folds ``labels`` move from where the task
    wants them (:func:`goal_positions`), by the final keypoints perceived (``ReplayReport``'s
    ``final_keypoints``); None if nothing was to move or nothing was perceived."""
    goal = goal_positions(garment, labels)
    moved = [k for k in goal if k in final_keypoints and np.linalg.norm(goal[k] - np.asarray(garment.keypoints[k])) > 1e-6]
    if not moved:
        return None
    return round(float(np.mean([np.linalg.norm(np.asarray(final_keypoints[k][:2]) - goal[k]) for k in moved])), 6)


def task_sequences(garment_name) -> dict[tuple[str, ...], float]:
    """Every valid sequence of the ground-truth task of ``garment_name`` (or of a garment of
    one's own: its default task) with its probability."""
    from teleop_aog.fixtures.grammar import default_task, packaged_task, sequence_probabilities
    from teleop_aog.robot.garments import garment

    if not isinstance(garment_name, str):
        return sequence_probabilities(default_task(garment_name))
    return sequence_probabilities(packaged_task(garment(garment_name)))


def _image(driver, path: str) -> bool:
    """Render the driver's final cloth from above into ``path`` (PNG); False if it could not be."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from teleop_aog.robot.render import render_cloth

    try:
        ws = driver.workspace.world_from_garment
        img = render_cloth(driver.client, driver.cloth.vertices(), driver.cloth.triangles, ws.apply([0.0, 0.0, 0.0]),
                           ws.rotation.apply([0.0, 1.0, 0.0]), span_m=IMAGE_SPAN_M, size=IMAGE_SIZE,
                           hide=(driver.robot.body, driver.cloth.body))
    except Exception:  # noqa: BLE001 - a picture must never fail a trial
        return False
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    plt.imsave(path, img)
    return True


def with_labels(model, labels) -> tuple[object, tuple[str, ...]]:
    """``model`` with knowledge of every action of ``labels``: an action its T-AOG never saw
    gets blank knowledge (its keypoints, nothing learned: the uninformed default executes it);
    returns the model and the labels so filled."""
    from teleop_aog.learner.causal import parts_of
    from teleop_aog.learner.model import ActionKnowledge, PartKnowledge

    missing = tuple(dict.fromkeys(lab for lab in labels if lab not in model.actions))
    if not missing:
        return model, ()
    actions = dict(model.actions)
    for lab in missing:
        actions[lab] = ActionKnowledge(lab, 0, 0.0, {kp: PartKnowledge(kp, model.garment.roles.get(kp), {})
                                                     for kp in parts_of(lab)}, ["procedure"])
    return dataclasses.replace(model, actions=actions), missing


def _plan_parts(condition: str) -> tuple[str, ...]:
    from teleop_aog.replay.plan import LEARNED_PARTS

    if condition == "learned":
        return LEARNED_PARTS
    return () if condition == "default" else (condition,)


def _oracle_report(driver, labels, fold_cfg):
    """``teleop fold``'s scripted fold of ``labels`` on ``driver`` (connected), as a
    :class:`replay.execute.ReplayReport` so it is scored like every trial."""
    from teleop_aog.replay.execute import ActionOutcome, ReplayReport, keypoint_positions, look
    from teleop_aog.robot import metrics
    from teleop_aog.robot.fold import execute, scripted_action

    garment = driver.garment
    start = driver.state(links=False)
    outcomes = []
    for label in labels:
        fold = garment.fold_for(label)
        result = execute(driver, scripted_action(driver, garment, fold, fold_cfg), fold_cfg)
        outcomes.append(ActionOutcome(label, fold.label, True, None, result.sim_seconds, result.area_before,
                                      result.area_after, result.reduction, result.fold_error, {}))
    end = driver.state(links=False)
    return ReplayReport(scene="oracle", garment=garment.name, labels=list(labels), sequence_probability=1.0,
                        actions=outcomes, area_initial=metrics.projected_area(start.cloth_vertices, start.cloth_triangles),
                        area_final=metrics.projected_area(end.cloth_vertices, end.cloth_triangles),
                        sim_seconds=end.time_s - start.time_s, wall_seconds=0.0, final_keypoints=keypoint_positions(look(driver)))


def _attempt(spec: TrialSpec, p: Perturbation) -> tuple[TrialOutcome, str | None, tuple[str, ...]]:
    """One execution of ``spec`` under perturbation ``p``: its outcome, image and the labels
    given blank knowledge."""
    from teleop_aog.learner.errors import LearnerError
    from teleop_aog.replay.errors import ReplayError
    from teleop_aog.replay.execute import ReplayOptions, replay_model
    from teleop_aog.replay.plan import PlanConfig
    from teleop_aog.robot.errors import RobotError
    from teleop_aog.robot.fold import FoldConfig
    from teleop_aog.robot.garments import garment as library_garment, scaled
    from teleop_aog.robot.sim import PybulletBaxter

    image, blank = None, ()
    physical = control_garment() if spec.kind == "control" else library_garment(spec.garment)
    try:
        fold_cfg = FoldConfig(home_after=spec.sim.home_after)
        with PybulletBaxter(sim_config(physical if spec.kind == "control" else spec.garment, p, spec.sim)) as driver:
            try:
                if spec.kind == "oracle":
                    report = _oracle_report(driver, spec.labels, fold_cfg)
                else:
                    model, blank = with_labels(_model(spec.model_path), spec.labels or ())
                    options = ReplayOptions(labels=spec.labels, fold=fold_cfg, plan=PlanConfig(learned=_plan_parts(spec.condition)))
                    report = replay_model(model, driver, options)
            finally:
                if spec.image is not None and _image(driver, spec.image):
                    image = spec.image_rel
        outcome = score(report, task_sequences(physical if spec.kind == "control" else spec.garment), spec.utility)
        done = [a for a in report.actions if a.skipped is None and a.ik_ok]
        task_garment = scaled(physical, p.scale) if size_perturbation_supported() and p.scale != 1.0 else physical
        executed = [a.target or a.label for a in done]
        known = {f.label for f in task_garment.folds}
        goal = goal_error(task_garment, [lab for lab in executed if lab in known], report.final_keypoints) \
            if all(lab in known for lab in executed) else None
        outcome = dataclasses.replace(outcome, goal_error_m=goal)
    except (RobotError, ReplayError, LearnerError) as exc:
        outcome = _failed("failed", exc)
    except Exception as exc:  # noqa: BLE001 - one broken trial must not sink the study
        outcome = _failed("error", exc)
    return outcome, image, blank


def blew_up(outcome: TrialOutcome) -> bool:
    """Whether a trial failed because the simulated cloth blew up (``robot.cloth``'s message)."""
    return outcome.status == "failed" and "blew up" in (outcome.error or "")


def run_trial(spec: TrialSpec) -> TrialResult:
    """Execute one trial on a fresh simulated Baxter, score it and picture its end (a worker's
    entry point).

    A cloth that blows up is the simulator's failure, not the knowledge's: the trial is run
    again with a new perturbation seed (:func:`redrawn_perturbation`), up to
    :data:`MAX_ATTEMPTS` times, and the blow-ups are counted (``blow_ups``); one that blows up
    every time has status ``blew_up`` and is left out of the scores, never scored 0. Any other
    robot or replay failure (unreachable) is a failed trial (utility 0) with its message; so
    is any other exception (status ``error``), so that one broken trial does not lose the others.

    A study trial is perturbed but fault-free, open-loop, and scored against the task grammar
    (:func:`score`) and the task's goal (:func:`goal_error`); :func:`replay.faults.run_fault_trial`
    is the other kind of trial: a fault injected, open- or closed-loop, scored on the S-AOG's goal.
    """
    t0 = time.perf_counter()
    p, blow_ups = spec.perturbation, 0
    for attempt in range(MAX_ATTEMPTS):
        if attempt:
            p = redrawn_perturbation(spec.seed, spec.replication, spec.trial, attempt, spec.perturb)
        outcome, image, blank = _attempt(spec, p)
        if not blew_up(outcome):
            break
        blow_ups += 1
    else:
        outcome = dataclasses.replace(outcome, status="blew_up")
    return TrialResult(spec.kind, spec.condition, spec.scene, spec.replication, spec.trial, spec.garment, p,
                       spec.parse_seed, outcome, round(time.perf_counter() - t0, 3), image,
                       attempts=attempt + 1, blow_ups=blow_ups, blank=blank)


def _failed(status: str, exc: Exception) -> TrialOutcome:
    """A trial that did not run through: the first line of the exception (300 characters)."""
    message = f"{type(exc).__name__}: {exc}"
    return TrialOutcome(status, error=message.splitlines()[0][:300])


#: The scene whose knowledge the mechanism swaps take their parts from (it has all four).
MECHANISM_SCENE = "F"


def trial_specs(cfg: StudyConfig, model_paths: dict[tuple[int, str], Path]) -> list[TrialSpec]:
    """Every execution of the study: per replication and trial (one perturbation and one
    fixed parse graph, :func:`trial_parse_graph`), each scene as learned; the uninformed
    default once (the first ``ablation_trials`` trials); the mechanism swaps (each learned part
    of :data:`MECHANISM_SCENE` alone); the oracle; the positive control as learned and by
    default; then the generalization runs of replication 0's ``generalize_scene``.

    A scene that learns no low-level part (A) executes a parse graph as the default does, step
    for step: on a trial the default runs, it runs as itself only at replication 0's first
    trial (the report checks the two are identical, :func:`study.report.same_as_default`), and
    its other trials are the default's executions."""
    from teleop_aog.fixtures.fidelity import SCENES
    from teleop_aog.replay.plan import LEARNED_PARTS, parts_learned

    out = Path(cfg.out)
    specs = []
    common = dict(utility=cfg.utility, sim=cfg.sim, seed=cfg.seed, perturb=cfg.perturb)

    def add(kind, condition, scene, r, i, garment, path, p, seed, labels, tag):
        rel = f"figures/trials/{condition}/r{r}_t{i}_{tag}.png"
        specs.append(TrialSpec(kind, condition, scene, r, i, garment, None if path is None else str(path), p, seed, labels,
                               str(out / rel), rel, **common))

    for r in range(cfg.replications):
        perturbs, seeds = perturbations(cfg.seed, r, cfg.trials, cfg.perturb), parse_seeds(cfg.seed, r, cfg.trials)
        for i in range(cfg.trials):
            labels = trial_parse_graph(seeds[i])
            for s in cfg.scenes:
                if i < cfg.ablation_trials and (r, i) != (0, 0) and not parts_learned(SCENES[s].features):
                    continue  # it executes as the default does (study.report.default_scenes); checked once, at r0#0
                add("scene", "learned", s, r, i, TRAINING_GARMENT, model_paths[(r, s)], perturbs[i], seeds[i], labels, s)
            if i < cfg.ablation_trials:
                add("scene", "default", "-", r, i, TRAINING_GARMENT, model_paths[(r, cfg.scenes[0])], perturbs[i], seeds[i],
                    labels, "default")
            if cfg.mechanism and MECHANISM_SCENE in cfg.scenes:
                for part in LEARNED_PARTS:
                    add("scene", part, MECHANISM_SCENE, r, i, TRAINING_GARMENT, model_paths[(r, MECHANISM_SCENE)],
                        perturbs[i], seeds[i], labels, part)
            if cfg.oracle:
                add("oracle", "scripted", "oracle", r, i, TRAINING_GARMENT, None, perturbs[i], seeds[i], labels, "oracle")
            if (r, "control") in model_paths:
                for c in ("learned", "default"):
                    add("control", c, CONTROL_SCENE, r, i, "towel", model_paths[(r, "control")], perturbs[i], None,
                        ("bottom_left",), f"control_{c}")
    if (0, cfg.generalize_scene) in model_paths:
        path = str(model_paths[(0, cfg.generalize_scene)])
        for g in (TRAINING_GARMENT, *cfg.garments):
            rel = f"figures/trials/generalization/{g}.png"
            specs.append(TrialSpec("generalization", "learned", cfg.generalize_scene, 0, 0, g, path, Perturbation(), None,
                                   None, str(out / rel), rel, **common))
    return specs


def _progress_line(result: TrialResult) -> str:
    if result.kind == "generalization":
        tag = f"{result.scene}->{result.garment}"
    else:
        what = "" if result.condition == "learned" and result.kind == "scene" else f" {result.condition}"
        tag = f"{result.kind if result.kind != 'scene' else result.scene} r{result.replication}#{result.trial}{what}"
    again = f", {result.blow_ups} blow-up(s) re-run" if result.blow_ups else ""
    return f"{tag} {result.outcome.status} U={result.outcome.utility:.2f} ({result.wall_s:.0f} s{again})"


def run_trials(specs: list[TrialSpec], workers: int, quiet: bool = False,
               executor: ExecutorConfig = ExecutorConfig()) -> list[TrialResult]:
    """Run ``specs`` on ``workers`` processes (in-process for 1) or ``executor``'s cluster; results in spec order."""
    with JobPool(workers, executor, shared=_shared_dirs(specs)) as pool:
        return pool.map(run_trial, specs, Progress(len(specs), quiet), _progress_line)


def _shared_dirs(specs: list[TrialSpec]) -> tuple[Path, ...]:
    """The folders of the trials' files: their models' and pictures' common folder."""
    paths = [p for s in specs for p in (s.model_path, s.image) if p is not None]
    return (Path(os.path.commonpath([str(Path(p).resolve().parent) for p in paths])),) if paths else ()


# -- the study -----------------------------------------------------------------------------


def _say(cfg: StudyConfig, line: str) -> None:
    if not cfg.quiet:
        print(f"study: {line}", file=sys.stderr, flush=True)


#: Relative cost of one demonstration by physics fidelity: the order the synthesis jobs are
#: handed out in, longest first, so that the workers finish together.
_SYNTH_COST = {"high": 3, "median": 1, "low": 0}


def control_dirs(cfg: StudyConfig) -> list[Path]:
    """The positive control's demonstrations of each replication: ``out/demos/control/rep<r>``
    (``--from``: ``DIR/control/rep<r>``)."""
    base = Path(cfg.from_dir) if cfg.from_dir is not None else Path(cfg.out) / "demos"
    return [base / "control" / f"rep{r}" for r in range(cfg.replications)]


def has_control(cfg: StudyConfig) -> bool:
    """Whether the study runs the positive control: asked for, and (``--from``) its demonstrations are there."""
    return cfg.control and all(d.is_dir() for d in control_dirs(cfg)) if cfg.from_dir is not None else cfg.control


def physics_levels(scenes) -> tuple[str, ...]:
    """The physics levels the scenes ``scenes`` are derived from, low to high."""
    from teleop_aog.fixtures.fidelity import DERIVED_FROM

    return tuple(lv for lv in ("low", "median", "high") if any(DERIVED_FROM[s] == lv for s in scenes))


def synthesize(cfg: StudyConfig, pool: JobPool) -> dict[tuple[int, str], VirtualStats]:
    """Every replication's full demonstrations, one set per physics level the scenes need, into
    ``out/demos/rep<r>`` (and the positive control's into ``out/demos/control/rep<r>``); the
    virtual record of each (replication, scene), a scene's being its physics level's.
    ``--from``: nothing to do, and no virtual record."""
    from teleop_aog.fixtures.fidelity import DERIVED_FROM

    if cfg.from_dir is not None:
        return {}
    dirs, cdirs = replication_dirs(cfg), control_dirs(cfg)
    for d in [*dirs, *cdirs]:
        for old in d.glob("*.mcap"):  # a previous run's files must not mix in
            old.unlink()
    jobs = [SynthJob(r, lv, replication_seed(cfg.seed, r), cfg.demos, str(dirs[r]))
            for r in range(cfg.replications) for lv in physics_levels(cfg.scenes)]
    if cfg.control:
        jobs += [SynthJob(r, "high", replication_seed(cfg.seed, r), cfg.control_demos, str(cdirs[r]), "control")
                 for r in range(cfg.replications)]
    jobs.sort(key=lambda j: -_SYNTH_COST[j.physics])
    done = pool.map(run_synth, jobs, Progress(len(jobs), cfg.quiet, "demonstrations"),
                    lambda r: f"r{r[0]} {r[1]} physics{' (control)' if r[2] == 'control' else ''}: demos in {r[4]:.0f} s")
    by_level = {(r, lv): st for r, lv, task, st, _ in done if task == "main"}
    return {(r, s): by_level[(r, DERIVED_FROM[s])] for r in range(cfg.replications) for s in cfg.scenes}


def learn_all(cfg: StudyConfig, pool: JobPool) -> list[ModelSummary]:
    """Every replication's knowledge of every scene, into ``out/models/rep<r>``."""
    out = Path(cfg.out)
    jobs = [LearnJob(r, tuple(cfg.scenes), str(d), str(out / "models" / f"rep{r}"),
                     str(out / "figures" / "knowledge") if r == 0 else None, str(out),
                     str(control_dirs(cfg)[r]) if has_control(cfg) else None)
            for r, d in enumerate(replication_dirs(cfg))]
    done = pool.map(run_learn, jobs, Progress(len(jobs), cfg.quiet, "learning"), lambda ms: f"r{ms[0].replication} learned")
    return [m for ms in done for m in ms]


def load_results(path: Path) -> StudyResults:
    """Read a study's ``results.json``; StudyError naming the file if it is not one."""
    path = Path(path)
    try:
        doc = json.loads(path.read_text())
    except FileNotFoundError:
        raise StudyError(f"{path}: no such file (run the study first)") from None
    except (OSError, ValueError) as exc:
        raise StudyError(f"{path}: not a readable JSON results file ({exc})") from None
    if not isinstance(doc, dict) or doc.get("format") != FORMAT:
        raise StudyError(f"{path}: not a teleop study results file (format {doc.get('format') if isinstance(doc, dict) else None!r})")
    if doc.get("version") != VERSION:
        raise StudyError(f"{path}: study results version {doc.get('version')!r}, this teleop reads version {VERSION} "
                          "(scenes derived from shared demonstrations, fixed parse graphs); run the study again")
    try:
        return StudyResults.from_json(doc, path.parent)
    except (KeyError, TypeError, ValueError, AttributeError) as exc:
        raise StudyError(f"{path}: an incomplete study results file ({type(exc).__name__}: {exc})") from None


def run_study(cfg: StudyConfig, executor: ExecutorConfig = ExecutorConfig()) -> StudyResults:
    """The whole study: demonstrations, knowledge, trials, statistics, ``report.md``.

    Writes into ``cfg.out``: ``demos/rep<r>/`` (unless ``--from``), ``models/rep<r>/model_<S>.json``,
    ``figures/``, ``report.md`` and ``results.json`` (every trial, plain JSON; its timing also
    counts the report, which states the time before it). Returns the results. The jobs run
    where ``executor`` says (:mod:`study.executor`; default a local cluster of ``cfg.workers``).
    """
    from teleop_aog.study.report import write_report

    validate_study_config(cfg)
    out = Path(cfg.out)
    out.mkdir(parents=True, exist_ok=True)
    load0 = os.getloadavg()[0]
    t0 = time.perf_counter()
    shared = (out,) if cfg.from_dir is None else (out, Path(cfg.from_dir))
    with JobPool(cfg.workers, executor, shared) as pool:
        virtual = synthesize(cfg, pool)
        t_synth = time.perf_counter() - t0
        summaries = [dataclasses.replace(m, virtual=virtual.get((m.replication, m.scene))) for m in learn_all(cfg, pool)]
        t_learn = time.perf_counter() - t0 - t_synth
        model_paths = {(m.replication, m.scene): out / "models" / f"rep{m.replication}" / f"model_{m.scene}.json" for m in summaries}
        if has_control(cfg):
            model_paths.update({(r, "control"): out / "models" / f"rep{r}" / "model_control.json" for r in range(cfg.replications)})
        specs = trial_specs(cfg, model_paths)
        _say(cfg, f"{len(specs)} robot executions on {pool.description}")
        trials = pool.map(run_trial, specs, Progress(len(specs), cfg.quiet), _progress_line)
    t_trials = time.perf_counter() - t0 - t_synth - t_learn
    results = StudyResults(config=cfg, size_perturbed=size_perturbation_supported(), models=tuple(summaries),
                           trials=tuple(t for t in trials if t.kind != "generalization"),
                           generalization=tuple(t for t in trials if t.kind == "generalization"),
                           timing=StudyTiming(round(t_synth, 1), round(t_learn, 1), round(t_trials, 1),
                                              round(float(np.mean([t.wall_s for t in trials])), 2) if trials else None,
                                              0.0, round(time.perf_counter() - t0, 1), (round(load0, 2), round(os.getloadavg()[0], 2))))
    (out / "results.json").write_text(json.dumps(results.to_json(), indent=1) + "\n")  # kept should the report fail
    t_report = time.perf_counter()
    write_report(results, out)
    timing = dataclasses.replace(results.timing, report_s=round(time.perf_counter() - t_report, 1),
                                 total_s=round(time.perf_counter() - t0, 1), load=(round(load0, 2), round(os.getloadavg()[0], 2)))
    results = dataclasses.replace(results, timing=timing)
    (out / "results.json").write_text(json.dumps(results.to_json(), indent=1) + "\n")
    _say(cfg, f"report: {out / 'report.md'}")
    return results
