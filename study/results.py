"""The study's plain types and their JSON: the options a study runs with (:class:`StudyConfig`
and its parts) and what it produces (a :class:`TrialResult` per robot execution, a
:class:`ModelSummary` per replication and scene, the :class:`StudyResults` of the whole run),
as :mod:`study.experiment` writes them to ``results.json`` and :mod:`study.report` reads
them.

``results.json`` (``"format": "teleop-aog.study"``, ``"version": 3``) is plain JSON: ``config``
(the options and ``size_perturbed``), ``models`` (one :class:`ModelSummary` per replication
and scene), ``trials`` (every scene, default, mechanism, oracle and positive-control
execution) and ``generalization`` (one flat object per execution: :class:`TrialResult`'s
fields with its :class:`TrialOutcome`'s beside them, ``R`` for the size reduction) and
``timing`` (s). Files of versions 1 and 2 (scenes demonstrated apart, sampled parse graphs)
are refused with a message saying so.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from pathlib import Path

from teleop_aog.robot.cloth_world import ClothWorldConfig

FORMAT = "teleop-aog.study"
VERSION = 3
SCENE_ORDER = ("A", "B", "C", "D", "E", "F")
UNSEEN_GARMENTS = ("trousers", "shorts", "dress", "towel")
#: Trial conditions: the knowledge as learned (the uninformed default only where it lacks a
#: part), the uninformed default alone, or one learned part alone (the mechanism swaps,
#: ``replay.plan.LEARNED_PARTS``); the oracle's is ``scripted``.
CONDITIONS = ("learned", "default", "grasp", "landing", "path", "height")
#: Trial kinds: a scene trial, the positive control, the oracle, a generalization run.
KINDS = ("scene", "control", "oracle", "generalization")

#: The robot's cloth of every trial: the model the high physics fidelity's virtual cloth is
#: (fixtures.fidelity.PHYSICS["high"]).
_ROBOT_CLOTH = ClothWorldConfig()


# -- the options ---------------------------------------------------------------------------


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
    """The rating stand-in (:func:`study.experiment.utility`): ``fold_error_per_m`` R lost per metre
    of mean fold error; ``top`` the score of a perfect fold (the paper's raters scored, higher
    better)."""

    fold_error_per_m: float = 5.0
    top: float = 10.0


@dataclass(frozen=True)
class SimSettings:
    """The simulated robot of every trial: ``nodes`` target mesh nodes and ``hz`` simulation
    (= control) rate, by default those of :class:`robot.cloth_world.ClothWorldConfig` (the
    high-fidelity virtual cloth is the robot's cloth), None keeping ``robot.sim.SimConfig``'s;
    ``home_after``: send the arms home after each action as ``teleop replay`` does, or (the
    study's default) go straight on to the next grasp."""

    nodes: int | None = _ROBOT_CLOTH.nodes
    hz: float | None = round(1.0 / _ROBOT_CLOTH.dt, 6)
    home_after: bool = False


@dataclass(frozen=True)
class StudyConfig:
    """Options of one study run (see ``teleop study --help`` and docs/study.md).

    ``replications`` independent seeds (each its own subjects, virtual asset, demonstrations
    and learning), ``trials`` robot executions per scene and replication (nested in it),
    ``demos`` full demonstrations per physics level and replication (each scene derived from
    its level's by deleting information); ``ablation_trials`` of each replication's trials
    (the first ones) also run with the uninformed default alone (0: none); ``mechanism``
    runs each learned part of scene F alone; ``oracle`` the scripted fold; ``control`` the
    positive control (``control_demos`` demonstrations of the towel's diagonal fold);
    ``quick`` records that ``--quick`` chose the sizes.
    """

    out: Path
    demos: int = 30
    trials: int = 1
    replications: int = 10
    seed: int = 0
    scenes: tuple[str, ...] = SCENE_ORDER
    from_dir: Path | None = None
    workers: int = 2
    generalize_scene: str = "F"
    garments: tuple[str, ...] = UNSEEN_GARMENTS
    ablation_trials: int = 1
    mechanism: bool = True
    oracle: bool = True
    control: bool = True
    control_demos: int = 5
    perturb: PerturbationConfig = field(default_factory=PerturbationConfig)
    utility: UtilityConfig = field(default_factory=UtilityConfig)
    sim: SimSettings = field(default_factory=SimSettings)
    quick: bool = False
    quiet: bool = False

    @classmethod
    def quick_preset(cls, out: str | Path, **changes) -> StudyConfig:
        """What ``teleop study --quick`` runs: 2 replications x 5 demonstrations x 1 trial with
        the default, the mechanism swaps, the oracle and the positive control (3
        demonstrations) but no generalization runs (a check that everything runs: too few
        replications for the tests); ``changes`` replace any other option."""
        return dataclasses.replace(cls(out=Path(out), replications=2, demos=5, trials=1, ablation_trials=1, garments=(),
                                       generalize_scene="", control_demos=3, quick=True), **changes)

    def to_json(self) -> dict:
        """The options as ``results.json`` records them (``out`` and ``quiet`` are not)."""
        return {"demos": self.demos, "trials": self.trials, "replications": self.replications, "seed": self.seed,
                "scenes": list(self.scenes), "from": None if self.from_dir is None else str(self.from_dir),
                "workers": self.workers, "generalize_scene": self.generalize_scene, "garments": list(self.garments),
                "ablation_trials": self.ablation_trials, "mechanism": self.mechanism, "oracle": self.oracle,
                "control": self.control, "control_demos": self.control_demos, "perturbation": dataclasses.asdict(self.perturb),
                "utility": dataclasses.asdict(self.utility), "sim": dataclasses.asdict(self.sim), "quick": self.quick}

    @classmethod
    def from_json(cls, doc: dict, out: str | Path) -> StudyConfig:
        """The options of a recorded run whose files are in ``out``."""
        return cls(out=Path(out), demos=doc["demos"], trials=doc["trials"], replications=doc["replications"],
                   seed=doc["seed"], scenes=tuple(doc["scenes"]), from_dir=None if doc["from"] is None else Path(doc["from"]),
                   workers=doc["workers"], generalize_scene=doc["generalize_scene"], garments=tuple(doc["garments"]),
                   ablation_trials=doc["ablation_trials"], mechanism=doc["mechanism"], oracle=doc["oracle"],
                   control=doc["control"], control_demos=doc["control_demos"], perturb=PerturbationConfig(**doc["perturbation"]),
                   utility=UtilityConfig(**doc["utility"]), sim=SimSettings(**doc["sim"]), quick=doc["quick"])


# -- one trial -----------------------------------------------------------------------------


@dataclass(frozen=True)
class Perturbation:
    """How a trial's physical garment differs from the nominal one: centre offset
    ``(dx_m, dy_m)`` in the table frame (m), ``yaw_rad`` added to its yaw, ``scale`` its size."""

    dx_m: float = 0.0
    dy_m: float = 0.0
    yaw_rad: float = 0.0
    scale: float = 1.0

    def to_json(self) -> dict:
        """Offsets rounded to 0.01 mm, the yaw in degrees (0.001), the scale to 1e-5."""
        return {"dx_m": round(self.dx_m, 5), "dy_m": round(self.dy_m, 5),
                "yaw_deg": round(math.degrees(self.yaw_rad), 3), "scale": round(self.scale, 5)}

    @classmethod
    def from_json(cls, doc: dict) -> Perturbation:
        return cls(doc["dx_m"], doc["dy_m"], math.radians(doc["yaw_deg"]), doc["scale"])


@dataclass(frozen=True)
class TrialOutcome:
    """How one robot execution went (:func:`study.experiment.score`).

    ``status`` ``ok``, ``failed`` (nothing executed, or the robot or the replay refused: with
    ``error`` its one-line message) or ``error`` (an unexpected exception); a trial that did
    not run keeps the defaults (utility 0). ``size_reduction`` R overall (Fig. 10a),
    ``fold_error_m`` the mean fold error (m); ``planned`` the parse graph's labels and
    ``p_aog`` its probability under the learned AOG; ``executed`` the physical fold labels that
    ran, with ``p_task`` their probability under the task grammar, ``valid`` whether it
    produces them, ``nearest`` its closest sequence and ``edit_distance`` to it (Fig. 10b);
    ``areas`` the garment's projected area before the first and after each executed action
    (m^2); ``utility`` the rating stand-in; ``goal_error_m`` how far the moved keypoints
    ended from where the task wants them (m, :func:`study.experiment.goal_error`); ``actions``
    the replay's rows (``ActionOutcome.to_json()``); ``sim_s`` simulated time (s). Status
    ``blew_up``: the cloth blew up in every attempt (left out of the scores).
    """

    status: str
    error: str | None = None
    size_reduction: float | None = None
    fold_error_m: float | None = None
    planned: tuple[str, ...] = ()
    executed: tuple[str, ...] = ()
    p_aog: float | None = None
    p_task: float = 0.0
    valid: bool = False
    nearest: tuple[str, ...] = ()
    edit_distance: int | None = None
    shrinks_every_step: bool | None = None
    areas: tuple[float, ...] = ()
    utility: float = 0.0
    actions: tuple[dict, ...] = ()
    sim_s: float | None = None
    goal_error_m: float | None = None

    @property
    def ok(self) -> bool:
        return self.status == "ok"

    def to_json(self) -> dict:
        return {"status": self.status, "error": self.error, "R": self.size_reduction, "fold_error_m": self.fold_error_m,
                "planned": list(self.planned), "executed": list(self.executed), "p_aog": self.p_aog, "p_task": self.p_task,
                "valid": self.valid, "nearest": list(self.nearest), "edit_distance": self.edit_distance,
                "shrinks_every_step": self.shrinks_every_step, "areas": list(self.areas), "utility": self.utility,
                "actions": list(self.actions), "sim_s": self.sim_s, "goal_error_m": self.goal_error_m}

    @classmethod
    def from_json(cls, doc: dict) -> TrialOutcome:
        return cls(status=doc["status"], error=doc["error"], size_reduction=doc["R"], fold_error_m=doc["fold_error_m"],
                   planned=tuple(doc["planned"]), executed=tuple(doc["executed"]), p_aog=doc["p_aog"], p_task=doc["p_task"],
                   valid=doc["valid"], nearest=tuple(doc["nearest"]), edit_distance=doc["edit_distance"],
                   shrinks_every_step=doc["shrinks_every_step"], areas=tuple(doc["areas"]), utility=doc["utility"],
                   actions=tuple(doc["actions"]), sim_s=doc["sim_s"], goal_error_m=doc["goal_error_m"])


@dataclass(frozen=True)
class TrialResult:
    """One robot execution: ``kind`` ``scene`` (trial ``trial`` of replication
    ``replication``'s scene knowledge on the t-shirt under ``perturbation``, with the parse
    graph drawn with ``parse_seed``, in ``condition`` ``learned`` or ``fallback``) or
    ``generalization`` (the knowledge on ``garment``, unperturbed, its most probable parse
    graph: ``parse_seed`` None); its ``outcome``; ``wall_s`` the wall time it took (s);
    ``image`` the final cloth state rendered from pybullet (a path relative to the study's
    folder, None if it could not be made); ``attempts`` how often it ran (a cloth that blew up
    is re-run with a new perturbation seed; ``perturbation`` is the one of the last attempt),
    ``blow_ups`` how often the cloth blew up; ``blank`` the actions of the parse graph the
    knowledge had none of (executed by the uninformed default)."""

    kind: str
    condition: str
    scene: str
    replication: int
    trial: int
    garment: str
    perturbation: Perturbation
    parse_seed: int | None
    outcome: TrialOutcome
    wall_s: float
    image: str | None = None
    attempts: int = 1
    blow_ups: int = 0
    blank: tuple[str, ...] = ()

    def to_json(self) -> dict:
        """One flat object: the trial's fields with the outcome's beside them."""
        return {"kind": self.kind, "condition": self.condition, "scene": self.scene, "replication": self.replication,
                "trial": self.trial, "garment": self.garment, "perturbation": self.perturbation.to_json(),
                "parse_seed": self.parse_seed, **self.outcome.to_json(), "wall_s": self.wall_s, "image": self.image,
                "attempts": self.attempts, "blow_ups": self.blow_ups, "blank": list(self.blank)}

    @classmethod
    def from_json(cls, doc: dict) -> TrialResult:
        return cls(doc["kind"], doc["condition"], doc["scene"], doc["replication"], doc["trial"], doc["garment"],
                   Perturbation.from_json(doc["perturbation"]), doc["parse_seed"], TrialOutcome.from_json(doc),
                   doc["wall_s"], doc["image"], doc["attempts"], doc["blow_ups"], tuple(doc["blank"]))


# -- the knowledge of one replication and scene --------------------------------------------


@dataclass(frozen=True)
class VirtualStats:
    """What the scene's virtual cloth did in its demonstrations (the demonstrator's own record,
    never seen by the learner): ``actions`` folds done, the mean distance from where the
    subjects meant a grasped point to land to where it did (``landing_error_m``; over the
    folds that held cloth), the mean drag of the part meant to stay (``drag_m``), the mean
    lift gain (``lift``) and the folds the simulator lost (``blow_ups``)."""

    actions: int
    landing_error_m: float | None
    drag_m: float
    lift: float
    blow_ups: int

    def to_json(self) -> dict:
        return dataclasses.asdict(self)

    @classmethod
    def from_json(cls, doc: dict) -> VirtualStats:
        return cls(**doc)


@dataclass(frozen=True)
class ModelSummary:
    """What the report needs of one replication's knowledge of one scene
    (:func:`study.experiment.model_summary`): its fidelities ``alpha``, ``beta`` (and their names),
    the features learned, the number of demonstrations, the action labels, the most probable
    parse graph and its probability, the KETF over the parse graph with the variance floor
    (``ketf``, nats; :func:`learner.ketf.parse_graph_ketf`) and per action, ``model.json``'s own
    per-model KETF (``ketf_model``), the virtual world's record (``virtual``) and the knowledge
    figures (paths relative to the study's folder, replication 0 only); ``p_valid`` its
    sequence correctness (the T-AOG's probability of the task's sequences,
    :func:`study.experiment.sequence_scores`)."""

    replication: int
    scene: str
    alpha: float
    beta: float
    physics: str
    interaction: str
    features: dict
    demos: int
    actions: tuple[str, ...]
    parse: tuple[str, ...]
    parse_probability: float
    ketf: float | None
    ketf_per_action: dict[str, float] | None
    ketf_model: float | None
    virtual: VirtualStats | None = None
    figures: tuple[str, ...] = ()
    p_valid: float | None = None

    def to_json(self) -> dict:
        return {"p_valid": self.p_valid, "replication": self.replication, "scene": self.scene, "alpha": self.alpha, "beta": self.beta,
                "physics": self.physics, "interaction": self.interaction, "features": self.features, "demos": self.demos,
                "actions": list(self.actions), "parse": list(self.parse), "parse_probability": self.parse_probability,
                "ketf": self.ketf, "ketf_per_action": self.ketf_per_action, "ketf_model": self.ketf_model,
                "virtual": None if self.virtual is None else self.virtual.to_json(), "figures": list(self.figures)}

    @classmethod
    def from_json(cls, doc: dict) -> ModelSummary:
        return cls(doc["replication"], doc["scene"], doc["alpha"], doc["beta"], doc["physics"], doc["interaction"],
                   doc["features"], doc["demos"], tuple(doc["actions"]), tuple(doc["parse"]), doc["parse_probability"],
                   doc["ketf"], doc["ketf_per_action"], doc["ketf_model"],
                   None if doc["virtual"] is None else VirtualStats.from_json(doc["virtual"]), tuple(doc["figures"]),
                   doc["p_valid"])


# -- the whole study -----------------------------------------------------------------------


@dataclass(frozen=True)
class StudyTiming:
    """Wall times, s: synthesizing the demonstrations, learning, the robot executions, the
    mean execution (None without any), the report and the whole run; ``load`` the 1-minute
    load average when the run started and ended (other work on the machine slows it)."""

    synth_s: float
    learn_s: float
    trials_s: float
    trial_wall_s_mean: float | None
    report_s: float
    total_s: float
    load: tuple[float, float] = (0.0, 0.0)

    def to_json(self) -> dict:
        return {**dataclasses.asdict(self), "load": list(self.load)}

    @classmethod
    def from_json(cls, doc: dict) -> StudyTiming:
        return cls(doc["synth_s"], doc["learn_s"], doc["trials_s"], doc["trial_wall_s_mean"], doc["report_s"],
                   doc["total_s"], tuple(doc["load"]))


@dataclass(frozen=True)
class StudyResults:
    """Everything a study produced (``results.json``): the options it ran with, whether the
    simulator could resize the garment (``size_perturbed``), each replication's knowledge of
    each scene, the scene trials (in spec order: replication, trial, condition, scene), the
    generalization runs and the timing."""

    config: StudyConfig
    size_perturbed: bool
    models: tuple[ModelSummary, ...]
    trials: tuple[TrialResult, ...]
    generalization: tuple[TrialResult, ...]
    timing: StudyTiming

    def model(self, replication: int, scene: str) -> ModelSummary | None:
        return next((m for m in self.models if m.replication == replication and m.scene == scene), None)

    def to_json(self) -> dict:
        return {"format": FORMAT, "version": VERSION,
                "config": {**self.config.to_json(), "size_perturbed": self.size_perturbed},
                "models": [m.to_json() for m in self.models],
                "trials": [t.to_json() for t in self.trials],
                "generalization": [t.to_json() for t in self.generalization],
                "timing": self.timing.to_json()}

    @classmethod
    def from_json(cls, doc: dict, out: str | Path) -> StudyResults:
        """The results document ``doc`` of a study whose files are in ``out`` (KeyError or
        TypeError if a part is missing or of the wrong kind; format and version are the
        caller's checks)."""
        return cls(config=StudyConfig.from_json(doc["config"], out), size_perturbed=doc["config"]["size_perturbed"],
                   models=tuple(ModelSummary.from_json(m) for m in doc["models"]),
                   trials=tuple(TrialResult.from_json(t) for t in doc["trials"]),
                   generalization=tuple(TrialResult.from_json(t) for t in doc["generalization"]),
                   timing=StudyTiming.from_json(doc["timing"]))
