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
models reach the workers as ``model.json`` files (JSON on disk, no pickle).
"""

from __future__ import annotations

import dataclasses
import math
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from teleop_aog.replay.errors import ReplayError
from teleop_aog.replay.plan import physical_description

SCENE_ORDER = ("A", "B", "C", "D", "E", "F")
TRAINING_GARMENT = "t-shirt"
UNSEEN_GARMENTS = ("trousers", "shorts", "dress", "towel")


@dataclass(frozen=True)
class PerturbationConfig:
    """Ranges of the between-trial perturbation, drawn uniformly: garment centre offset up to
    ``xy_m`` along each table axis (m), yaw up to ``yaw_deg`` either way, size scale within
    ``1 +- scale``."""

    xy_m: float = 0.03
    yaw_deg: float = 5.0
    scale: float = 0.05


@dataclass(frozen=True)
class UtilityConfig:
    """The rating stand-in (:func:`utility`): ``fold_error_per_m`` R lost per metre of mean
    fold error; ``top`` the score of a perfect fold (the paper's raters scored, higher better)."""

    fold_error_per_m: float = 5.0
    top: float = 10.0


@dataclass(frozen=True)
class SimSettings:
    """The simulated robot of every trial: ``nodes`` target mesh nodes, ``hz`` simulation
    (= control) rate. The study's defaults (120 nodes at 120 Hz) run a t-shirt trial ~3x faster
    than ``robot.sim.SimConfig``'s (~240 nodes at 160 Hz) for a similar fold (scene F, one trial:
    R 0.81 vs 0.83, fold error 3.7 cm); None keeps the robot's default. ``home_after``: send the
    arms home after each action as ``teleop replay`` does, or (the study's default) go straight
    on to the next grasp: ~2.5 s simulated less per action, the fold itself unchanged."""

    nodes: int | None = 120
    hz: float | None = 120.0
    home_after: bool = False


@dataclass(frozen=True)
class StudyConfig:
    """Options of one study run (see ``teleop study --help``)."""

    out: Path
    demos: int = 30
    #: The paper's N. 6 x 14 + 5 executions took 15 min 46 s on 2 cores (scene A's trials 36 s
    #: a worker, the others 17-20 s; 17.5 min with the arms sent home between actions), and 5 is
    #: the fewest trials with which a Wilcoxon test can reach p < .05.
    trials: int = 14
    seed: int = 0
    scenes: tuple[str, ...] = SCENE_ORDER
    from_dir: Path | None = None
    workers: int = 2
    generalize_scene: str = "F"
    garments: tuple[str, ...] = UNSEEN_GARMENTS
    perturb: PerturbationConfig = field(default_factory=PerturbationConfig)
    utility: UtilityConfig = field(default_factory=UtilityConfig)
    sim: SimSettings = field(default_factory=SimSettings)
    quiet: bool = False


def check_config(cfg: StudyConfig) -> None:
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
    if bad:
        raise ReplayError(f"--garments: unknown garment {','.join(bad)}; expected some of {', '.join(sorted(GARMENTS))}")
    if cfg.from_dir is not None and not Path(cfg.from_dir).is_dir():
        raise ReplayError(f"{cfg.from_dir}: --from is not a directory")


# -- perturbations -------------------------------------------------------------------------


@dataclass(frozen=True)
class Perturbation:
    """How trial ``i``'s physical garment differs from the nominal one: centre offset
    ``(dx_m, dy_m)`` in the table frame (m), ``yaw_rad`` added to its yaw, ``scale`` its size."""

    dx_m: float = 0.0
    dy_m: float = 0.0
    yaw_rad: float = 0.0
    scale: float = 1.0

    def to_json(self) -> dict:
        return {"dx_m": round(self.dx_m, 5), "dy_m": round(self.dy_m, 5),
                "yaw_deg": round(math.degrees(self.yaw_rad), 3), "scale": round(self.scale, 5)}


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


def edit_distance(a: list[str] | tuple[str, ...], b: list[str] | tuple[str, ...]) -> int:
    """Levenshtein distance between two label sequences (insert, delete, substitute: 1 each)."""
    prev = list(range(len(b) + 1))
    for i, x in enumerate(a, 1):
        cur = [i]
        for j, y in enumerate(b, 1):
            cur.append(min(prev[j] + 1, cur[j - 1] + 1, prev[j - 1] + (x != y)))
        prev = cur
    return prev[-1]


def sequence_correctness(executed: list[str], valid: dict[tuple[str, ...], float]) -> dict:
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
    dict
        ``p_task`` the executed sequence's probability under the task, ``valid`` whether it is
        one the task produces, ``nearest`` the closest such sequence (most probable on ties) and
        ``edit_distance`` to it.
    """
    seq = tuple(executed)
    nearest = min(valid, key=lambda s: (edit_distance(seq, s), -valid[s]))
    return {"p_task": float(valid.get(seq, 0.0)), "valid": seq in valid, "nearest": list(nearest),
            "edit_distance": edit_distance(seq, nearest)}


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


def score(report: dict, valid: dict[tuple[str, ...], float], config: UtilityConfig = UtilityConfig()) -> dict:
    """Score one replay (``ReplayReport.to_json()``) against the task's valid sequences."""
    executed = executed_labels(report["actions"])
    seq = sequence_correctness(executed, valid)
    ok = bool(executed)
    areas = [report["area_initial"]] + [a["area_after"] for a in report["actions"] if a["skipped"] is None and a["ik_ok"]]
    return {
        "status": "ok" if ok else "failed",
        "error": None if ok else "no action could be executed",
        "R": report["size_reduction"],
        "fold_error_m": report["fold_error_m"],
        "planned": report["sequence"],
        "executed": executed,
        "p_aog": report["sequence_probability"],
        **seq,
        "shrinks_every_step": report["shrinks_every_step"],
        "areas": [round(float(a), 6) for a in areas],
        "utility": utility(report["size_reduction"], report["fold_error_m"], seq["edit_distance"],
                           len(seq["nearest"]), ok, config),
        "actions": report["actions"],
        "sim_s": report["sim_seconds"],
    }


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
    from teleop_aog.robot.scene import SceneConfig
    from teleop_aog.robot.sim import SimConfig

    base = SceneConfig()
    scene = dataclasses.replace(base, garment_xy=(base.garment_xy[0] + p.dx_m, base.garment_xy[1] + p.dy_m),
                                garment_yaw=base.garment_yaw + p.yaw_rad)
    extra = {"garment_scale": p.scale} if size_perturbation_supported() else {}
    if sim.nodes is not None:
        extra["nodes"] = sim.nodes
    if sim.hz is not None:
        extra["dt"] = 1.0 / sim.hz
    return SimConfig(garment=garment, scene=scene, **extra)


def task_sequences(garment_name: str) -> dict[tuple[str, ...], float]:
    """Every valid sequence of the ground-truth task of ``garment_name`` with its probability."""
    from teleop_aog.fixtures.grammar import packaged_task, sequence_probabilities
    from teleop_aog.robot.garments import garment

    return sequence_probabilities(packaged_task(garment(garment_name)))


def run_trial(spec: TrialSpec) -> dict:
    """Execute one trial on a fresh simulated Baxter and score it (a worker's entry point).

    A robot or replay failure (unreachable, the cloth blew up) is a failed trial (utility 0)
    with its message, not an error of the study.
    """
    from teleop_aog.learner.errors import LearnerError
    from teleop_aog.replay.execute import ReplayOptions, replay_model
    from teleop_aog.robot.errors import RobotError
    from teleop_aog.robot.fold import FoldConfig
    from teleop_aog.robot.sim import PybulletBaxter

    t0 = time.perf_counter()
    row = {"kind": spec.kind, "scene": spec.scene, "trial": spec.trial, "garment": spec.garment,
           "perturbation": spec.perturbation.to_json()}
    try:
        model = _model(spec.model_path)
        with PybulletBaxter(sim_config(spec.garment, spec.perturbation, spec.sim)) as driver:
            report = replay_model(model, driver, ReplayOptions(fold=FoldConfig(home_after=spec.sim.home_after)))
        row.update(score(report.to_json(), task_sequences(spec.garment), spec.utility))
    except (RobotError, ReplayError, LearnerError) as exc:
        row.update(_failed("failed", f"{type(exc).__name__}: {exc}"))
    except Exception as exc:  # noqa: BLE001 - one broken trial must not sink a 15-minute study
        row.update(_failed("error", f"{type(exc).__name__}: {exc}"))
    row["wall_s"] = round(time.perf_counter() - t0, 3)
    return row


def _failed(status: str, message: str) -> dict:
    return {"status": status, "error": message.splitlines()[0][:300], "R": None, "fold_error_m": None,
            "planned": [], "executed": [], "p_aog": None, "p_task": 0.0, "valid": False, "nearest": [],
            "edit_distance": None, "shrinks_every_step": None, "areas": [], "utility": 0.0, "actions": [],
            "sim_s": None}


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
    """Import pybullet with stdout silenced: its build banner would land in the study's output."""
    from teleop_aog.robot._quiet import quiet_stdout

    with quiet_stdout():
        import pybullet  # noqa: F401  (imported once per worker, quietly, before the first trial)


def run_trials(specs: list[TrialSpec], workers: int, quiet: bool = False) -> list[dict]:
    """Run ``specs`` over ``workers`` spawned processes (in-process for 1); rows in spec order."""
    progress = Progress(len(specs), quiet)

    def tell(row: dict) -> None:
        tag = f"{row['scene']}#{row['trial']}" if row["kind"] == "scene" else f"{row['scene']}->{row['garment']}"
        progress.update(f"{tag} {row['status']} U={row['utility']:.2f} ({row['wall_s']:.0f} s)")

    if workers <= 1:
        rows = []
        for spec in specs:
            rows.append(run_trial(spec))
            tell(rows[-1])
        return rows
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor, as_completed

    rows: list[dict | None] = [None] * len(specs)
    context = multiprocessing.get_context("spawn")
    with ProcessPoolExecutor(max_workers=workers, mp_context=context, initializer=_init_worker) as pool:
        futures = {pool.submit(run_trial, spec): i for i, spec in enumerate(specs)}
        for fut in as_completed(futures):
            rows[futures[fut]] = fut.result()
            tell(rows[futures[fut]])
    return rows  # type: ignore[return-value]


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


def scene_summary(model) -> dict:
    """What the report needs of a scene's knowledge: fidelities, features, KETF, parse graph."""
    from teleop_aog.learner.aog import most_probable_parse

    labels, p = most_probable_parse(model.aog)
    info = model.scene_info
    return {
        "alpha": info["alpha"], "beta": info["beta"], "physics": info["physics"], "interaction": info["interaction"],
        "features": info["features"], "demos": len(model.demos), "actions": sorted(model.actions),
        "parse": labels, "parse_probability": round(float(p), 6),
        "ketf": None if model.ketf is None else round(float(model.ketf["total"]), 6),
        "ketf_per_action": None if model.ketf is None else {k: round(float(v), 6) for k, v in model.ketf["per_action"].items()},
    }


def load_results(path: Path) -> dict:
    """Read a study's ``results.json``; ReplayError naming the file if it is not one."""
    import json

    try:
        doc = json.loads(Path(path).read_text())
    except FileNotFoundError:
        raise ReplayError(f"{path}: no such file (run the study first)") from None
    except (OSError, ValueError) as exc:
        raise ReplayError(f"{path}: not a readable JSON results file ({exc})") from None
    if not isinstance(doc, dict) or doc.get("format") != "teleop-aog.study":
        raise ReplayError(f"{path}: not a teleop study results file (format {doc.get('format') if isinstance(doc, dict) else None!r})")
    return doc


def run_study(cfg: StudyConfig) -> dict:
    """The whole study: demonstrations, knowledge, trials, statistics, ``report.md``.

    Writes into ``cfg.out``: ``demos/`` (unless ``--from``), ``models/model_<S>.json``,
    ``figures/``, ``results.json`` (every trial, plain JSON) and ``report.md``. Returns the
    results document.
    """
    from teleop_aog.learner.figures import write_figures
    from teleop_aog.learner.model import save_model
    from teleop_aog.replay.study_report import write_report

    check_config(cfg)
    out = Path(cfg.out)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    models = learn_scenes(cfg, demonstrations(cfg))
    model_paths = {s: save_model(m, out / "models" / f"model_{s}.json") for s, m in models.items()}
    model_figures = {s: [str(p.relative_to(out)) for p in write_figures(m, out / "figures" / "knowledge")]
                     for s, m in models.items()}
    t_prep = time.perf_counter() - t0
    specs = trial_specs(cfg, model_paths)
    _say(cfg, f"{len(specs)} robot executions on {cfg.workers} worker(s)")
    rows = run_trials(specs, cfg.workers, cfg.quiet)
    results = {
        "format": "teleop-aog.study", "version": 1,
        "config": {"demos": cfg.demos, "trials": cfg.trials, "seed": cfg.seed, "scenes": list(cfg.scenes),
                   "from": None if cfg.from_dir is None else str(cfg.from_dir), "workers": cfg.workers,
                   "generalize_scene": cfg.generalize_scene, "garments": list(cfg.garments),
                   "perturbation": dataclasses.asdict(cfg.perturb), "utility": dataclasses.asdict(cfg.utility),
                   "sim": dataclasses.asdict(cfg.sim),
                   "size_perturbed": size_perturbation_supported()},
        "scenes": {s: {**scene_summary(m), "figures": model_figures[s]} for s, m in models.items()},
        "trials": [r for r in rows if r["kind"] == "scene"],
        "generalization": [r for r in rows if r["kind"] == "generalization"],
        "timing": {"prepare_s": round(t_prep, 1), "trials_s": round(time.perf_counter() - t0 - t_prep, 1),
                   "trial_wall_s_mean": round(float(np.mean([r["wall_s"] for r in rows])), 2) if rows else None},
    }
    results["timing"]["total_s"] = round(time.perf_counter() - t0, 1)
    import json

    (out / "results.json").write_text(json.dumps(results, indent=1) + "\n")
    write_report(results, out)
    _say(cfg, f"report: {out / 'report.md'}")
    return results
