"""The ``teleop study`` engine: the paper's six-scene experiment (Section V) and its
generalization test, in simulation, replicated (docs/study.md).

A study is ``replications`` independent replications. Replication ``r`` has its own seed
(:func:`replication_seed`), and with it its own subjects, virtual garment asset and
demonstrations (:mod:`fixtures.synth`: per scene, a virtual human folds the scene's virtual
cloth, simulated at the scene's physics fidelity) and its own learned knowledge
(:func:`learner.learn.learn_per_scene`). Nested in each replication, ``trials`` executions per
scene on the simulated Baxter (:func:`replay.execute.replay_model`): trial ``i`` of
replication ``r`` moves, turns and resizes the physical t-shirt and draws the parse graph from
the scene's T-AOG with seeds of ``(r, i)`` only, so the scenes of a replication pair up. With
``ablation_trials`` the first trials of each replication also run with the fallback alone (the
scene's procedure executed by the robot's scripted fold, :mod:`replay.plan`), paired with the
learned runs.

Each trial is scored (:func:`score`): size reduction R (Fig. 10a), mean fold error, sequence
correctness under the ground-truth task grammar (``fixtures/task.json``: the executed
sequence's probability, and its edit distance to the nearest sequence the task can produce),
a utility that stands in for the paper's human rating (:func:`utility`), and a top view of
the final cloth rendered from pybullet (:func:`robot.render.render_cloth`).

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
    CONDITIONS,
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
    if cfg.demos < 1:
        raise StudyError(f"--demos must be at least 1, got {cfg.demos}")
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
    """The seeds with which trial ``i`` of a replication samples its parse graph (every scene alike)."""
    return [int(s) for s in np.random.default_rng([seed, replication, 709]).integers(0, 2**31, trials)]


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


@dataclass(frozen=True)
class SynthJob:
    """One replication's demonstrations of one scene."""

    replication: int
    scene: str
    seed: int
    demos: int
    out: str


def run_synth(job: SynthJob) -> tuple[int, str, VirtualStats, float]:
    """Synthesize one :class:`SynthJob` (a worker's entry point): its virtual-world record and wall time."""
    from teleop_aog.fixtures.synth import SynthConfig, write_episodes

    t0 = time.perf_counter()
    demos = []
    write_episodes(SynthConfig(scenes=(job.scene,), demos=job.demos, seed=job.seed, out=Path(job.out), quiet=True),
                   on_demo=demos.append)
    return job.replication, job.scene, virtual_stats(demos), round(time.perf_counter() - t0, 2)


@dataclass(frozen=True)
class LearnJob:
    """One replication's learning: every scene of ``scenes`` from the files in ``demos``."""

    replication: int
    scenes: tuple[str, ...]
    demos: str
    models: str
    figures: str | None  # where the knowledge figures go (replication 0 only), else None
    study_out: str


def run_learn(job: LearnJob) -> list[ModelSummary]:
    """Learn one :class:`LearnJob` (a worker's entry point): writes ``model_<S>.json`` and the
    figures, returns the summaries. StudyError when a scene has no demonstrations."""
    from teleop_aog.learner.figures import write_figures
    from teleop_aog.learner.learn import LearnOptions, learn_per_scene
    from teleop_aog.learner.model import save_model
    from teleop_aog.robot.garments import garment

    physical = physical_description(garment(TRAINING_GARMENT))
    models = learn_per_scene([job.demos], LearnOptions(physical=physical, physical_source=f"robot.garments {TRAINING_GARMENT}"))
    missing = [s for s in job.scenes if s not in models]
    if missing:
        raise StudyError(f"{job.demos}: no demonstrations of scene(s) {','.join(missing)} (found {','.join(models) or 'none'})")
    out = []
    for s in job.scenes:
        save_model(models[s], Path(job.models) / f"model_{s}.json")
        figures: tuple[str, ...] = ()
        if job.figures is not None:
            figures = tuple(str(p.relative_to(job.study_out)) for p in write_figures(models[s], Path(job.figures)))
        out.append(dataclasses.replace(model_summary(models[s], job.replication, physical), figures=figures))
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
        replication=replication, scene=model.scene, alpha=info.alpha, beta=info.beta, physics=info.physics,
        interaction=info.interaction, features=info.features.to_json(), demos=len(model.demos), actions=tuple(sorted(model.actions)),
        parse=tuple(labels), parse_probability=round(float(p), 6), ketf=round(k.total, 6),
        ketf_per_action={a: round(float(v), 6) for a, v in k.per_action.items()},
        ketf_model=None if model.ketf is None else round(model.ketf.total, 6),
    )


@dataclass(frozen=True)
class TrialSpec:
    """One robot execution: ``kind`` ``scene`` (a study trial, in ``condition`` ``learned`` or
    ``fallback``) or ``generalization``; ``parse_seed`` None takes the most probable parse
    graph; ``image`` where to write the final cloth's top view (absolute), ``image_rel`` the
    same relative to the study's folder (what ``results.json`` keeps)."""

    kind: str
    condition: str
    scene: str
    replication: int
    trial: int
    garment: str
    model_path: str
    perturbation: Perturbation
    parse_seed: int | None
    image: str | None = None
    image_rel: str | None = None
    utility: UtilityConfig = UtilityConfig()
    sim: SimSettings = SimSettings()


_MODELS: dict[str, object] = {}


def _model(path: str):
    from teleop_aog.learner.model import load_model

    if path not in _MODELS:
        _MODELS[path] = load_model(path)
    return _MODELS[path]


def sim_config(garment: str, p: Perturbation, sim: SimSettings = SimSettings()):
    """The simulator configuration of a garment under perturbation ``p``."""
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


def task_sequences(garment_name: str) -> dict[tuple[str, ...], float]:
    """Every valid sequence of the ground-truth task of ``garment_name`` with its probability."""
    from teleop_aog.fixtures.grammar import packaged_task, sequence_probabilities
    from teleop_aog.robot.garments import garment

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


def run_trial(spec: TrialSpec) -> TrialResult:
    """Execute one trial on a fresh simulated Baxter, score it and picture its end (a worker's
    entry point).

    A robot or replay failure (unreachable, the cloth blew up) is a failed trial (utility 0)
    with its message, not an error of the study; so is any other exception (status
    ``error``), so that one broken trial does not lose the others.

    A study trial is perturbed but fault-free, open-loop, and scored against the task grammar
    (:func:`score`); :func:`replay.faults.run_fault_trial` is the other kind of trial: a fault
    injected, open- or closed-loop, scored on the S-AOG's goal (its own
    :class:`replay.faults.FaultTrialResult`).
    """
    from teleop_aog.learner.errors import LearnerError
    from teleop_aog.replay.errors import ReplayError
    from teleop_aog.replay.execute import ReplayOptions, replay_model
    from teleop_aog.replay.plan import LEARNED_PARTS, PlanConfig
    from teleop_aog.robot.errors import RobotError
    from teleop_aog.robot.fold import FoldConfig
    from teleop_aog.robot.sim import PybulletBaxter

    t0 = time.perf_counter()
    image = None
    try:
        model = _model(spec.model_path)
        options = ReplayOptions(sample=spec.parse_seed is not None, seed=spec.parse_seed,
                                fold=FoldConfig(home_after=spec.sim.home_after),
                                plan=PlanConfig(learned=() if spec.condition == "fallback" else LEARNED_PARTS))
        with PybulletBaxter(sim_config(spec.garment, spec.perturbation, spec.sim)) as driver:
            try:
                report = replay_model(model, driver, options)
            finally:
                if spec.image is not None and _image(driver, spec.image):
                    image = spec.image_rel
        outcome = score(report, task_sequences(spec.garment), spec.utility)
    except (RobotError, ReplayError, LearnerError) as exc:
        outcome = _failed("failed", exc)
    except Exception as exc:  # noqa: BLE001 - one broken trial must not sink the study
        outcome = _failed("error", exc)
    return TrialResult(spec.kind, spec.condition, spec.scene, spec.replication, spec.trial, spec.garment, spec.perturbation,
                       spec.parse_seed, outcome, round(time.perf_counter() - t0, 3), image)


def _failed(status: str, exc: Exception) -> TrialOutcome:
    """A trial that did not run through: the first line of the exception (300 characters)."""
    message = f"{type(exc).__name__}: {exc}"
    return TrialOutcome(status, error=message.splitlines()[0][:300])


def trial_specs(cfg: StudyConfig, model_paths: dict[tuple[int, str], Path]) -> list[TrialSpec]:
    """Every execution of the study: per replication and trial, each condition and scene;
    then the generalization runs of replication 0's ``generalize_scene``."""
    out = Path(cfg.out)
    specs = []
    for r in range(cfg.replications):
        perturbs, seeds = perturbations(cfg.seed, r, cfg.trials, cfg.perturb), parse_seeds(cfg.seed, r, cfg.trials)
        for i in range(cfg.trials):
            for c in CONDITIONS if i < cfg.ablation_trials else CONDITIONS[:1]:
                for s in cfg.scenes:
                    rel = f"figures/trials/{c}/r{r}_t{i}_{s}.png"
                    specs.append(TrialSpec("scene", c, s, r, i, TRAINING_GARMENT, str(model_paths[(r, s)]), perturbs[i], seeds[i],
                                           str(out / rel), rel, cfg.utility, cfg.sim))
    if (0, cfg.generalize_scene) in model_paths:
        path = str(model_paths[(0, cfg.generalize_scene)])
        for g in (TRAINING_GARMENT, *cfg.garments):
            rel = f"figures/trials/generalization/{g}.png"
            specs.append(TrialSpec("generalization", "learned", cfg.generalize_scene, 0, 0, g, path, Perturbation(), None,
                                   str(out / rel), rel, cfg.utility, cfg.sim))
    return specs


def _progress_line(result: TrialResult) -> str:
    if result.kind == "scene":
        tag = f"{result.scene} r{result.replication}#{result.trial}{' fallback' if result.condition == 'fallback' else ''}"
    else:
        tag = f"{result.scene}->{result.garment}"
    return f"{tag} {result.outcome.status} U={result.outcome.utility:.2f} ({result.wall_s:.0f} s)"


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


def synthesize(cfg: StudyConfig, pool: JobPool) -> dict[tuple[int, str], VirtualStats]:
    """Every replication's demonstrations into ``out/demos/rep<r>`` (``--from``: nothing to do,
    and no virtual record)."""
    if cfg.from_dir is not None:
        return {}
    from teleop_aog.fixtures.fidelity import SCENES

    dirs = replication_dirs(cfg)
    for d in dirs:
        for old in d.glob("*.mcap"):  # a previous run's files must not mix in
            old.unlink()
    jobs = [SynthJob(r, s, replication_seed(cfg.seed, r), cfg.demos, str(dirs[r]))
            for r in range(cfg.replications) for s in cfg.scenes]
    jobs.sort(key=lambda j: -_SYNTH_COST[SCENES[j.scene].physics])
    done = pool.map(run_synth, jobs, Progress(len(jobs), cfg.quiet, "demonstrations"),
                    lambda r: f"r{r[0]} {r[1]}: {cfg.demos} demos in {r[3]:.0f} s")
    return {(r, s): stats for r, s, stats, _ in done}


def learn_all(cfg: StudyConfig, pool: JobPool) -> list[ModelSummary]:
    """Every replication's knowledge of every scene, into ``out/models/rep<r>``."""
    out = Path(cfg.out)
    jobs = [LearnJob(r, tuple(cfg.scenes), str(d), str(out / "models" / f"rep{r}"),
                     str(out / "figures" / "knowledge") if r == 0 else None, str(out))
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
                          "(replicated studies); run the study again")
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
        specs = trial_specs(cfg, model_paths)
        _say(cfg, f"{len(specs)} robot executions on {pool.description}")
        trials = pool.map(run_trial, specs, Progress(len(specs), cfg.quiet), _progress_line)
    t_trials = time.perf_counter() - t0 - t_synth - t_learn
    results = StudyResults(config=cfg, size_perturbed=size_perturbation_supported(), models=tuple(summaries),
                           trials=tuple(t for t in trials if t.kind == "scene"),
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
