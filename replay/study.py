"""The ``teleop study`` engine: the paper's six-scene experiment (Section V) and its
generalization test, in simulation.

Per scene A-F: synthetic demonstrations (:mod:`fixtures.synth`, or a folder of recordings),
the scene's knowledge (:func:`learner.learn.learn_per_scene`, with its KETF against the
physical t-shirt), then ``trials`` executions on the simulated Baxter
(:func:`replay.execute.replay_model`). Between trials the physical garment's pose (xy offset,
yaw) and size (uniform scale) are perturbed, seeded, and trial ``i`` gets the *same*
perturbation in every scene: a within-subject design like the paper's 14 raters, which makes
the paired tests of :mod:`replay.stats` meaningful (a trial plays the part of a subject).

Each trial is scored (:func:`score`): size reduction R (Fig. 10a), mean fold error, sequence
correctness under the ground-truth task grammar (``fixtures/task.json``: the executed
sequence's probability, and its edit distance to the nearest sequence the task can produce),
and a utility that stands in for the paper's human rating (:func:`utility`).

Generalization (Fig. 9-10): the scene-F knowledge executed once, unperturbed, on the t-shirt
and on each unseen garment (trousers, shorts, dress, towel).

Trials run in ``workers`` spawned processes, each trial with its own pybullet client; the
models reach the workers as ``model.json`` files (JSON on disk, no pickle). The options and
results are the plain types of :mod:`replay.study_results`.
"""

from __future__ import annotations

import dataclasses
import json
import math
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from teleop_aog.replay.errors import ReplayError
from teleop_aog.replay.plan import physical_description
from teleop_aog.replay.study_results import (
    FORMAT,
    SCENE_ORDER,
    Perturbation,
    PerturbationConfig,
    SceneSummary,
    SimSettings,
    StudyConfig,
    StudyResults,
    StudyTiming,
    TrialOutcome,
    TrialResult,
    UtilityConfig,
)

TRAINING_GARMENT = "t-shirt"


def validate_study_config(cfg: StudyConfig) -> None:
    """Validate ``cfg`` (pure); ReplayError naming the option if bad."""
    unknown = [s for s in cfg.scenes if s not in SCENE_ORDER]
    if unknown or not cfg.scenes:
        raise ReplayError(f"--scenes: unknown scene {','.join(unknown) or '(none)'}; expected some of A-F")
    if cfg.trials < 2:
        raise ReplayError(f"--trials must be at least 2 (paired tests), got {cfg.trials}")
    if cfg.demos < 1:
        raise ReplayError(f"--demos must be at least 1, got {cfg.demos}")
    if cfg.workers < 1:
        raise ReplayError(f"--workers must be at least 1, got {cfg.workers}")
    if cfg.seed < 0:
        raise ReplayError(f"--seed must be >= 0, got {cfg.seed}")
    if (cfg.sim.nodes is not None and cfg.sim.nodes < 20) or (cfg.sim.hz is not None and cfg.sim.hz < 60):
        raise ReplayError(f"--nodes must be >= 20 and --sim-hz >= 60, got {cfg.sim.nodes} and {cfg.sim.hz}")
    from teleop_aog.robot.garments import GARMENTS

    bad = [g for g in cfg.garments if g not in GARMENTS]
    if bad:  # before the run, not at its first generalization trial
        raise ReplayError(f"--garments: unknown garment {','.join(bad)}; expected some of {', '.join(sorted(GARMENTS))}")
    if cfg.from_dir is not None and not Path(cfg.from_dir).is_dir():
        raise ReplayError(f"{cfg.from_dir}: --from is not a directory")


# -- perturbations -------------------------------------------------------------------------


def perturbations(seed: int, trials: int, config: PerturbationConfig = PerturbationConfig()) -> list[Perturbation]:
    """The ``trials`` perturbations of a study, seeded by ``seed`` only (the same in every scene)."""
    rng = np.random.default_rng([seed, 707])
    out = []
    for _ in range(trials):
        dx, dy = rng.uniform(-config.xy_m, config.xy_m, 2)
        yaw = math.radians(rng.uniform(-config.yaw_deg, config.yaw_deg))
        scale = 1.0 + rng.uniform(-config.scale, config.scale)
        out.append(Perturbation(float(dx), float(dy), yaw, float(scale)))
    return out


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


def sequence_correctness(executed: list[str], valid: dict[tuple[str, ...], float]) -> SequenceCorrectness:
    """Sequence correctness (Fig. 10b) against a task grammar's sequences.

    Parameters
    ----------
    executed : list of str
        The labels of the actions the robot carried out, in order.
    valid : dict
        ``{sequence: probability}`` of every sequence the task produces
        (:func:`fixtures.grammar.sequence_probabilities`).

    Returns
    -------
    SequenceCorrectness
        The edit distance is Levenshtein's over whole labels (insert, delete, substitute: 1
        each; ``nltk.edit_distance``, no transpositions).
    """
    from nltk import edit_distance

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


def executed_labels(actions: list[dict]) -> list[str]:
    """The physical fold labels of the actions that ran (skipped and unreachable ones left out)."""
    return [a["target"] or a["label"] for a in actions if a["skipped"] is None and a["ik_ok"]]


def score(report: dict, valid: dict[tuple[str, ...], float], config: UtilityConfig = UtilityConfig()) -> TrialOutcome:
    """Score one replay, given as its JSON (``ReplayReport.to_json()``: the rounded figures that
    ``results.json`` keeps), against the task's valid sequences. Nothing executed is a failed
    trial."""
    executed = executed_labels(report["actions"])
    seq = sequence_correctness(executed, valid)
    ok = bool(executed)
    areas = [report["area_initial"]] + [a["area_after"] for a in report["actions"] if a["skipped"] is None and a["ik_ok"]]
    return TrialOutcome(
        status="ok" if ok else "failed",
        error=None if ok else "no action could be executed",
        size_reduction=report["size_reduction"],
        fold_error_m=report["fold_error_m"],
        planned=tuple(report["sequence"]),
        executed=tuple(executed),
        p_aog=report["sequence_probability"],
        p_task=seq.p_task,
        valid=seq.valid,
        nearest=seq.nearest,
        edit_distance=seq.edit_distance,
        shrinks_every_step=report["shrinks_every_step"],
        areas=tuple(round(float(a), 6) for a in areas),
        utility=utility(report["size_reduction"], report["fold_error_m"], seq.edit_distance, len(seq.nearest), ok, config),
        actions=tuple(report["actions"]),
        sim_s=report["sim_seconds"],
    )


# -- trials (run in worker processes) ------------------------------------------------------


@dataclass(frozen=True)
class TrialSpec:
    """One robot execution: ``kind`` ``scene`` (a study trial) or ``generalization``."""

    kind: str
    scene: str
    trial: int
    garment: str
    model_path: str
    perturbation: Perturbation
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


def run_trial(spec: TrialSpec) -> TrialResult:
    """Execute one trial on a fresh simulated Baxter and score it (a worker's entry point).

    A robot or replay failure (unreachable, the cloth blew up) is a failed trial (utility 0)
    with its message, not an error of the study; so is any other exception (status
    ``error``), so that one broken trial does not lose the others.
    """
    from teleop_aog.learner.errors import LearnerError
    from teleop_aog.replay.execute import ReplayOptions, replay_model
    from teleop_aog.robot.errors import RobotError
    from teleop_aog.robot.fold import FoldConfig
    from teleop_aog.robot.sim import PybulletBaxter

    t0 = time.perf_counter()
    try:
        model = _model(spec.model_path)
        with PybulletBaxter(sim_config(spec.garment, spec.perturbation, spec.sim)) as driver:
            report = replay_model(model, driver, ReplayOptions(fold=FoldConfig(home_after=spec.sim.home_after)))
        outcome = score(report.to_json(), task_sequences(spec.garment), spec.utility)
    except (RobotError, ReplayError, LearnerError) as exc:
        outcome = _failed("failed", exc)
    except Exception as exc:  # noqa: BLE001 - one broken trial must not sink the study
        outcome = _failed("error", exc)
    return TrialResult(spec.kind, spec.scene, spec.trial, spec.garment, spec.perturbation, outcome,
                       round(time.perf_counter() - t0, 3))


def _failed(status: str, exc: Exception) -> TrialOutcome:
    """A trial that did not run through: the first line of the exception (300 characters)."""
    message = f"{type(exc).__name__}: {exc}"
    return TrialOutcome(status, error=message.splitlines()[0][:300])


def trial_specs(cfg: StudyConfig, model_paths: dict[str, Path]) -> list[TrialSpec]:
    """Every execution of the study: scenes x trials, then the generalization runs."""
    perturbs = perturbations(cfg.seed, cfg.trials, cfg.perturb)
    specs = [TrialSpec("scene", s, i, TRAINING_GARMENT, str(model_paths[s]), perturbs[i], cfg.utility, cfg.sim)
             for i in range(cfg.trials) for s in cfg.scenes]
    if cfg.generalize_scene in model_paths:
        path = str(model_paths[cfg.generalize_scene])
        for g in (TRAINING_GARMENT, *cfg.garments):
            specs.append(TrialSpec("generalization", cfg.generalize_scene, 0, g, path, Perturbation(), cfg.utility, cfg.sim))
    return specs


class Progress:
    """A one-line progress display on stderr (``\\r``-updated on a terminal, a line per
    update otherwise); silent when ``quiet``."""

    def __init__(self, total: int, quiet: bool = False):
        self.total, self.done, self.quiet = total, 0, quiet
        self.t0 = time.perf_counter()
        self.tty = sys.stderr.isatty()

    def update(self, what: str) -> None:
        self.done += 1
        if self.quiet:
            return
        elapsed = time.perf_counter() - self.t0
        eta = elapsed / self.done * (self.total - self.done)
        line = f"study: {self.done}/{self.total} {what}  elapsed {_mmss(elapsed)}, eta {_mmss(eta)}"
        end = "\n" if (not self.tty or self.done == self.total) else ""
        print(("\r\x1b[K" if self.tty else "") + line, end=end, file=sys.stderr, flush=True)


def _mmss(seconds: float) -> str:
    return f"{int(seconds // 60)}:{int(seconds % 60):02d}"


def _init_worker() -> None:
    """Load pybullet in a fresh worker, once, before its first trial."""
    # The module, not pybullet itself: importing robot.sim imports pybullet with its build
    # banner silenced, which would otherwise land in the study's output.
    import teleop_aog.robot.sim  # noqa: F401


def _progress_line(result: TrialResult) -> str:
    tag = f"{result.scene}#{result.trial}" if result.kind == "scene" else f"{result.scene}->{result.garment}"
    return f"{tag} {result.outcome.status} U={result.outcome.utility:.2f} ({result.wall_s:.0f} s)"


def run_trials(specs: list[TrialSpec], workers: int, quiet: bool = False) -> list[TrialResult]:
    """Run ``specs`` over ``workers`` spawned processes (in-process for 1); results in spec order."""
    progress = Progress(len(specs), quiet)
    if workers <= 1:
        results = []
        for spec in specs:
            results.append(run_trial(spec))
            progress.update(_progress_line(results[-1]))
        return results
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor, as_completed

    done: list[TrialResult | None] = [None] * len(specs)
    context = multiprocessing.get_context("spawn")
    with ProcessPoolExecutor(max_workers=workers, mp_context=context, initializer=_init_worker) as pool:
        futures = {pool.submit(run_trial, spec): i for i, spec in enumerate(specs)}
        for fut in as_completed(futures):
            done[futures[fut]] = fut.result()
            progress.update(_progress_line(done[futures[fut]]))
    return done  # type: ignore[return-value]


# -- the study -----------------------------------------------------------------------------


def _say(cfg: StudyConfig, line: str) -> None:
    if not cfg.quiet:
        print(f"study: {line}", file=sys.stderr, flush=True)


def demonstrations(cfg: StudyConfig) -> Path:
    """The folder of demonstrations: ``--from`` as given, else synthesized into ``out/demos``."""
    if cfg.from_dir is not None:
        return Path(cfg.from_dir)
    from teleop_aog.fixtures.synth import SynthConfig, write_episodes

    out = Path(cfg.out) / "demos"
    for old in out.glob("*.mcap"):  # a previous run's files must not mix in
        old.unlink()
    t0 = time.perf_counter()
    paths = write_episodes(SynthConfig(scenes=tuple(cfg.scenes), demos=cfg.demos, seed=cfg.seed, out=out, quiet=True))
    _say(cfg, f"{len(paths)} demonstrations synthesized in {time.perf_counter() - t0:.0f} s -> {out}")
    return out


def learn_scenes(cfg: StudyConfig, demo_dir: Path) -> dict:
    """Learn every scene's knowledge from ``demo_dir`` (KETF against the physical t-shirt)."""
    from teleop_aog.learner.learn import LearnOptions, learn_per_scene
    from teleop_aog.robot.garments import garment

    t0 = time.perf_counter()
    options = LearnOptions(physical=physical_description(garment(TRAINING_GARMENT)), physical_source="robot.garments t-shirt")
    models = learn_per_scene([demo_dir], options)
    missing = [s for s in cfg.scenes if s not in models]
    if missing:
        raise ReplayError(f"{demo_dir}: no demonstrations of scene(s) {','.join(missing)} (found {','.join(models) or 'none'})")
    _say(cfg, f"learned scenes {','.join(cfg.scenes)} in {time.perf_counter() - t0:.0f} s")
    return {s: models[s] for s in cfg.scenes}


def model_summary(model) -> SceneSummary:
    """What the report needs of a scene's knowledge: fidelities, features, KETF, parse graph
    (no figures: the study adds their paths)."""
    from teleop_aog.learner.aog import most_probable_parse

    labels, p = most_probable_parse(model.aog)
    info = model.scene_info
    ketf = model.ketf
    return SceneSummary(
        alpha=info["alpha"], beta=info["beta"], physics=info["physics"], interaction=info["interaction"],
        features=info["features"], demos=len(model.demos), actions=tuple(sorted(model.actions)),
        parse=tuple(labels), parse_probability=round(float(p), 6),
        ketf=None if ketf is None else round(float(ketf["total"]), 6),
        ketf_per_action=None if ketf is None else {k: round(float(v), 6) for k, v in ketf["per_action"].items()},
    )


def load_results(path: Path) -> StudyResults:
    """Read a study's ``results.json``; ReplayError naming the file if it is not one."""
    path = Path(path)
    try:
        doc = json.loads(path.read_text())
    except FileNotFoundError:
        raise ReplayError(f"{path}: no such file (run the study first)") from None
    except (OSError, ValueError) as exc:
        raise ReplayError(f"{path}: not a readable JSON results file ({exc})") from None
    if not isinstance(doc, dict) or doc.get("format") != FORMAT:
        raise ReplayError(f"{path}: not a teleop study results file (format {doc.get('format') if isinstance(doc, dict) else None!r})")
    try:
        return StudyResults.from_json(doc, path.parent)
    except (KeyError, TypeError, ValueError, AttributeError) as exc:
        raise ReplayError(f"{path}: an incomplete study results file ({type(exc).__name__}: {exc})") from None


def run_study(cfg: StudyConfig) -> StudyResults:
    """The whole study: demonstrations, knowledge, trials, statistics, ``report.md``.

    Writes into ``cfg.out``: ``demos/`` (unless ``--from``), ``models/model_<S>.json``,
    ``figures/``, ``results.json`` (every trial, plain JSON) and ``report.md``. Returns the
    results.
    """
    from teleop_aog.learner.figures import write_figures
    from teleop_aog.learner.model import save_model
    from teleop_aog.replay.study_report import write_report

    validate_study_config(cfg)
    out = Path(cfg.out)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    models = learn_scenes(cfg, demonstrations(cfg))
    model_paths = {s: save_model(m, out / "models" / f"model_{s}.json") for s, m in models.items()}
    scenes = {}
    for s, m in models.items():
        figures = tuple(str(p.relative_to(out)) for p in write_figures(m, out / "figures" / "knowledge"))
        scenes[s] = dataclasses.replace(model_summary(m), figures=figures)
    t_prep = time.perf_counter() - t0
    specs = trial_specs(cfg, model_paths)
    _say(cfg, f"{len(specs)} robot executions on {cfg.workers} worker(s)")
    trials = run_trials(specs, cfg.workers, cfg.quiet)
    t_trials = time.perf_counter() - t0 - t_prep
    timing = StudyTiming(prepare_s=round(t_prep, 1), trials_s=round(t_trials, 1),
                         trial_wall_s_mean=round(float(np.mean([t.wall_s for t in trials])), 2) if trials else None,
                         total_s=round(time.perf_counter() - t0, 1))
    results = StudyResults(config=cfg, size_perturbed=size_perturbation_supported(), scenes=scenes,
                           trials=tuple(t for t in trials if t.kind == "scene"),
                           generalization=tuple(t for t in trials if t.kind == "generalization"), timing=timing)
    (out / "results.json").write_text(json.dumps(results.to_json(), indent=1) + "\n")
    write_report(results, out)
    _say(cfg, f"report: {out / 'report.md'}")
    return results
