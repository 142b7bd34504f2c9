"""The study's plain types and their JSON: the options a study runs with (:class:`StudyConfig`
and its parts) and what it produces (a :class:`TrialResult` per robot execution, the
:class:`StudyResults` of the whole run), as :mod:`replay.study` writes them to ``results.json``
and :mod:`replay.study_report` reads them.

``results.json`` (``"format": "teleop-aog.study"``, ``"version": 1``) is plain JSON: ``config``
(the options and ``size_perturbed``), ``scenes`` (:class:`SceneSummary` per scene), ``trials``
and ``generalization`` (one flat object per execution: :class:`TrialResult`'s fields with its
:class:`TrialOutcome`'s beside them, ``R`` for the size reduction) and ``timing`` (s).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from pathlib import Path

FORMAT = "teleop-aog.study"
VERSION = 1
SCENE_ORDER = ("A", "B", "C", "D", "E", "F")
UNSEEN_GARMENTS = ("trousers", "shorts", "dress", "towel")

#: What the robot ran with in results files older than a setting: no ``sim`` (the robot's own
#: cloth and rate), no ``home_after`` (the arms sent home after every action).
_OLDER_SIM = {"nodes": None, "hz": None, "home_after": True}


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
    """The rating stand-in (:func:`replay.study.utility`): ``fold_error_per_m`` R lost per metre
    of mean fold error; ``top`` the score of a perfect fold (the paper's raters scored, higher
    better)."""

    fold_error_per_m: float = 5.0
    top: float = 10.0


@dataclass(frozen=True)
class SimSettings:
    """The simulated robot of every trial: ``nodes`` target mesh nodes, ``hz`` simulation
    (= control) rate, None keeping ``robot.sim.SimConfig``'s default (a finer cloth at a higher
    rate: the study's are coarser, to keep its many executions short). ``home_after``: send
    the arms home after each action as ``teleop replay`` does, or (the study's default) go
    straight on to the next grasp."""

    nodes: int | None = 120
    hz: float | None = 120.0
    home_after: bool = False


@dataclass(frozen=True)
class StudyConfig:
    """Options of one study run (see ``teleop study --help``). ``trials`` defaults to the
    paper's N = 14; 5 is the fewest with which a Wilcoxon test can reach p < .05."""

    out: Path
    demos: int = 30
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

    def to_json(self) -> dict:
        """The options as ``results.json`` records them (``out`` and ``quiet`` are not)."""
        return {"demos": self.demos, "trials": self.trials, "seed": self.seed, "scenes": list(self.scenes),
                "from": None if self.from_dir is None else str(self.from_dir), "workers": self.workers,
                "generalize_scene": self.generalize_scene, "garments": list(self.garments),
                "perturbation": dataclasses.asdict(self.perturb), "utility": dataclasses.asdict(self.utility),
                "sim": dataclasses.asdict(self.sim)}

    @classmethod
    def from_json(cls, doc: dict, out: str | Path) -> StudyConfig:
        """The options of a recorded run whose files are in ``out``; a file older than a
        setting gets what that version ran with (:data:`_OLDER_SIM`)."""
        return cls(out=Path(out), demos=doc["demos"], trials=doc["trials"], seed=doc["seed"], scenes=tuple(doc["scenes"]),
                   from_dir=None if doc["from"] is None else Path(doc["from"]), workers=doc["workers"],
                   generalize_scene=doc["generalize_scene"], garments=tuple(doc["garments"]),
                   perturb=PerturbationConfig(**doc["perturbation"]), utility=UtilityConfig(**doc["utility"]),
                   sim=SimSettings(**{**_OLDER_SIM, **doc.get("sim", {})}))


# -- one trial -----------------------------------------------------------------------------


@dataclass(frozen=True)
class Perturbation:
    """How trial ``i``'s physical garment differs from the nominal one: centre offset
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
    """How one robot execution went (:func:`replay.study.score`).

    ``status`` ``ok``, ``failed`` (nothing executed, or the robot or the replay refused: with
    ``error`` its one-line message) or ``error`` (an unexpected exception); a trial that did
    not run keeps the defaults (utility 0). ``size_reduction`` R overall (Fig. 10a),
    ``fold_error_m`` the mean fold error (m); ``planned`` the parse graph's labels and
    ``p_aog`` its probability under the learned AOG; ``executed`` the physical fold labels that
    ran, with ``p_task`` their probability under the task grammar, ``valid`` whether it
    produces them, ``nearest`` its closest sequence and ``edit_distance`` to it (Fig. 10b);
    ``areas`` the garment's projected area before the first and after each executed action
    (m^2); ``utility`` the rating stand-in; ``actions`` the replay's rows
    (``ActionOutcome.to_json()``); ``sim_s`` simulated time (s).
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

    @property
    def ok(self) -> bool:
        return self.status == "ok"

    def to_json(self) -> dict:
        return {"status": self.status, "error": self.error, "R": self.size_reduction, "fold_error_m": self.fold_error_m,
                "planned": list(self.planned), "executed": list(self.executed), "p_aog": self.p_aog, "p_task": self.p_task,
                "valid": self.valid, "nearest": list(self.nearest), "edit_distance": self.edit_distance,
                "shrinks_every_step": self.shrinks_every_step, "areas": list(self.areas), "utility": self.utility,
                "actions": list(self.actions), "sim_s": self.sim_s}

    @classmethod
    def from_json(cls, doc: dict) -> TrialOutcome:
        return cls(status=doc["status"], error=doc["error"], size_reduction=doc["R"], fold_error_m=doc["fold_error_m"],
                   planned=tuple(doc["planned"]), executed=tuple(doc["executed"]), p_aog=doc["p_aog"], p_task=doc["p_task"],
                   valid=doc["valid"], nearest=tuple(doc["nearest"]), edit_distance=doc["edit_distance"],
                   shrinks_every_step=doc["shrinks_every_step"], areas=tuple(doc["areas"]), utility=doc["utility"],
                   actions=tuple(doc["actions"]), sim_s=doc["sim_s"])


@dataclass(frozen=True)
class TrialResult:
    """One robot execution: ``kind`` ``scene`` (trial ``trial`` of a scene's knowledge on the
    t-shirt under ``perturbation``) or ``generalization`` (the knowledge on ``garment``,
    unperturbed); its ``outcome``; ``wall_s`` the wall time it took (s)."""

    kind: str
    scene: str
    trial: int
    garment: str
    perturbation: Perturbation
    outcome: TrialOutcome
    wall_s: float

    def to_json(self) -> dict:
        """One flat object: the trial's fields with the outcome's beside them."""
        return {"kind": self.kind, "scene": self.scene, "trial": self.trial, "garment": self.garment,
                "perturbation": self.perturbation.to_json(), **self.outcome.to_json(), "wall_s": self.wall_s}

    @classmethod
    def from_json(cls, doc: dict) -> TrialResult:
        return cls(doc["kind"], doc["scene"], doc["trial"], doc["garment"], Perturbation.from_json(doc["perturbation"]),
                   TrialOutcome.from_json(doc), doc["wall_s"])


# -- the whole study -----------------------------------------------------------------------


@dataclass(frozen=True)
class SceneSummary:
    """What the report needs of a scene's knowledge (:func:`replay.study.model_summary`): its
    fidelities ``alpha``, ``beta`` (and their names), the features learned, the number of
    demonstrations, the action labels, the most probable parse graph and its probability, the
    KETF against the physical t-shirt (nats, total and per action; None without one) and the
    knowledge figures (paths relative to the study's folder)."""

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
    figures: tuple[str, ...] = ()

    def to_json(self) -> dict:
        return {"alpha": self.alpha, "beta": self.beta, "physics": self.physics, "interaction": self.interaction,
                "features": self.features, "demos": self.demos, "actions": list(self.actions), "parse": list(self.parse),
                "parse_probability": self.parse_probability, "ketf": self.ketf, "ketf_per_action": self.ketf_per_action,
                "figures": list(self.figures)}

    @classmethod
    def from_json(cls, doc: dict) -> SceneSummary:
        return cls(doc["alpha"], doc["beta"], doc["physics"], doc["interaction"], doc["features"], doc["demos"],
                   tuple(doc["actions"]), tuple(doc["parse"]), doc["parse_probability"], doc["ketf"], doc["ketf_per_action"],
                   tuple(doc["figures"]))


@dataclass(frozen=True)
class StudyTiming:
    """Wall times, s: demonstrations + learning, the robot executions, the mean execution
    (None without any) and the whole run."""

    prepare_s: float
    trials_s: float
    trial_wall_s_mean: float | None
    total_s: float

    def to_json(self) -> dict:
        return dataclasses.asdict(self)

    @classmethod
    def from_json(cls, doc: dict) -> StudyTiming:
        return cls(doc["prepare_s"], doc["trials_s"], doc["trial_wall_s_mean"], doc["total_s"])


@dataclass(frozen=True)
class StudyResults:
    """Everything a study produced (``results.json``): the options it ran with, whether the
    simulator could resize the garment (``size_perturbed``), each scene's knowledge, the scene
    trials (in spec order: trial by trial, the scenes within each), the generalization runs
    and the timing."""

    config: StudyConfig
    size_perturbed: bool
    scenes: dict[str, SceneSummary]
    trials: tuple[TrialResult, ...]
    generalization: tuple[TrialResult, ...]
    timing: StudyTiming

    def to_json(self) -> dict:
        return {"format": FORMAT, "version": VERSION,
                "config": {**self.config.to_json(), "size_perturbed": self.size_perturbed},
                "scenes": {s: v.to_json() for s, v in self.scenes.items()},
                "trials": [t.to_json() for t in self.trials],
                "generalization": [t.to_json() for t in self.generalization],
                "timing": self.timing.to_json()}

    @classmethod
    def from_json(cls, doc: dict, out: str | Path) -> StudyResults:
        """The results document ``doc`` of a study whose files are in ``out`` (KeyError or
        TypeError if a part is missing or of the wrong kind; the format is the caller's check)."""
        return cls(config=StudyConfig.from_json(doc["config"], out), size_perturbed=doc["config"]["size_perturbed"],
                   scenes={s: SceneSummary.from_json(v) for s, v in doc["scenes"].items()},
                   trials=tuple(TrialResult.from_json(t) for t in doc["trials"]),
                   generalization=tuple(TrialResult.from_json(t) for t in doc["generalization"]),
                   timing=StudyTiming.from_json(doc["timing"]))
