"""The learned model: :class:`Model`, its parts, and its JSON form ``model.json``.

:class:`Model` is the learner's product and replay's input, plain dataclasses; positions are
in the garment frame of the demonstrated (virtual) garment, m. On disk it is versioned,
human-readable JSON (``"format": "teleop-aog.model"``, ``"version": 3``), documented in
docs/model.md and checked by the JSON Schema ``learner/model.schema.json``.

:func:`save_model` writes it (atomically: a temporary file then a rename, so a failed run
leaves nothing half-written). :func:`load_model` reads it and raises
``LearnerError("<path>: <problem>")``, the problem naming the offending field, for a file that
is not strict JSON, is not a model of this version, fails the schema, or breaks what a schema
cannot say (node ids unique and every child a node, an acyclic T-AOG, one count per
Or-branch, the T-AOG's terminals = the actions, symmetric positive-definite covariances,
demonstrated labels among the actions). No pickle.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass
from functools import cache
from importlib.resources import files
from pathlib import Path

import fastjsonschema
import jsonschema
import numpy as np

from teleop_aog.learner.aog import AOG, END, Node
from teleop_aog.learner.atomic import Gaussian2
from teleop_aog.learner.causal import CausalEntry, FluentCause
from teleop_aog.learner.errors import LearnerError
from teleop_aog.learner.saog import SAOG, FluentConfig, Relation
from teleop_aog.learner.saog import Part as SPart
from teleop_aog.learner.segment import Action, Part

FORMAT = "teleop-aog.model"
VERSION = 3
SCHEMA_FILE = "model.schema.json"  # beside this module (package data)


@dataclass
class PartKnowledge:
    """One grasped keypoint of an action (one hand's share).

    ``start``/``end``: Eq. 13 Gaussians of grasp and landing points (None in scene A);
    ``trajectory``: (N, 3) garment frame, kind in ``none | default_carry | straight |
    weighted_mean``; ``virtual_scale``: ``q^{V,scale} = mu_end - mu_start`` (3,), the virtual
    input of Eq. 12 (the physical one comes from the robot's garment at replay).
    """

    keypoint: str
    role: str | None
    hands: dict[str, int]
    start: Gaussian2 | None = None
    end: Gaussian2 | None = None
    trajectory: np.ndarray | None = None
    trajectory_kind: str = "none"
    n_trajectories: int = 0
    virtual_scale: np.ndarray | None = None


@dataclass
class ActionKnowledge:
    """An atomic action: its label, how often it was seen, its parts and features used."""

    label: str
    count: int
    mean_count: float
    parts: dict[str, PartKnowledge]
    features_used: list[str]


@dataclass(frozen=True)
class Demo:
    """One demonstration the model was learned from, as segmented (garment frame, m).

    ``actions`` are :func:`learner.segment.segment`'s, in time order: each one's label, time
    span and per hand the grasped keypoint, grasp and landing points (3,) and, in scenes that
    record it, the hand path (N, 3). The figures draw the raw points and paths from them.
    """

    file: str
    subject: str
    episode: int
    actions: tuple[Action, ...]

    @property
    def labels(self) -> list[str]:
        """The demonstration's action labels, in order."""
        return [a.label for a in self.actions]


@dataclass(frozen=True)
class SceneFeatures:
    """Which knowledge the scene's demonstrations carry (``scene_info.features``):
    ``procedure`` the action order, ``grasp_point`` grasp and landing points, ``trajectory``
    how much of the hand's path (``none | predefined | estimated | full``)."""

    procedure: bool
    grasp_point: bool
    trajectory: str

    def to_json(self) -> dict:
        return {"procedure": self.procedure, "grasp_point": self.grasp_point, "trajectory": self.trajectory}

    @classmethod
    def from_json(cls, obj: dict) -> SceneFeatures:
        return cls(bool(obj["procedure"]), bool(obj["grasp_point"]), str(obj["trajectory"]))


@dataclass(frozen=True)
class SceneConditions:
    """The conditions the scene's demonstrations were made under (``scene_info``): the
    virtual garment's ``physics`` and the rig's ``interaction`` fidelity (``low | median |
    high``), the fidelity weights ``alpha`` and ``beta`` (unitless, in [0, 1]) and the
    :class:`SceneFeatures` recorded. The scene's letter is :attr:`Model.scene`."""

    physics: str
    interaction: str
    alpha: float
    beta: float
    features: SceneFeatures

    def to_json(self) -> dict:
        return {"physics": self.physics, "interaction": self.interaction, "alpha": self.alpha, "beta": self.beta,
                "features": self.features.to_json()}

    @classmethod
    def from_json(cls, obj: dict) -> SceneConditions:
        return cls(str(obj["physics"]), str(obj["interaction"]), float(obj["alpha"]), float(obj["beta"]),
                   SceneFeatures.from_json(obj["features"]))


@dataclass(frozen=True)
class VirtualGarment:
    """The demonstrated (virtual) garment (``garment``), in its garment frame: ``type`` its
    name, ``size`` ``(width, length)`` in m, ``keypoints`` name -> ``(x, y)`` in m, ``roles``
    keypoint -> role (the vocabulary of ``robot.garments.ROLES``), ``outline`` its flat
    outline, ``(x, y)`` points in m, or None (then the ``size`` rectangle stands in)."""

    type: str
    size: tuple[float, float]
    keypoints: dict[str, tuple[float, float]]
    roles: dict[str, str]
    outline: tuple[tuple[float, float], ...] | None = None

    def to_json(self) -> dict:
        return {"type": self.type, "size": list(self.size), "keypoints": {k: list(v) for k, v in self.keypoints.items()},
                "roles": dict(self.roles), "outline": None if self.outline is None else [list(p) for p in self.outline]}

    @classmethod
    def from_json(cls, obj: dict) -> VirtualGarment:
        return cls(str(obj["type"]), (float(obj["size"][0]), float(obj["size"][1])),
                   {str(k): (float(v[0]), float(v[1])) for k, v in obj["keypoints"].items()},
                   {str(k): str(v) for k, v in obj["roles"].items()},
                   None if obj["outline"] is None else tuple((float(p[0]), float(p[1])) for p in obj["outline"]))


@dataclass(frozen=True)
class ModelKetf:
    """The model's KETF against a physical garment (``ketf``, Eq. 7-10, :mod:`learner.ketf`):
    ``physical`` that garment's name and ``source`` where its description came from;
    ``sigma_m`` the physical attributes' standard deviation, m; ``per_action`` label -> K_a,
    nats; ``terms`` label -> ``"<keypoint>.start"`` / ``"<keypoint>.end"`` -> KL, nats;
    ``unmatched`` label -> its keypoints without a physical counterpart (only labels that have
    some); ``total`` K, the expected KETF of one parse graph, nats."""

    physical: str
    source: str
    sigma_m: float
    per_action: dict[str, float]
    terms: dict[str, dict[str, float]]
    unmatched: dict[str, tuple[str, ...]]
    total: float

    def to_json(self) -> dict:
        return {"physical": self.physical, "source": self.source, "sigma_m": self.sigma_m,
                "per_action": dict(self.per_action), "terms": {a: dict(t) for a, t in self.terms.items()},
                "unmatched": {a: list(kps) for a, kps in self.unmatched.items()}, "total": self.total}

    @classmethod
    def from_json(cls, obj: dict) -> ModelKetf:
        return cls(str(obj["physical"]), str(obj["source"]), float(obj["sigma_m"]),
                   {str(a): float(v) for a, v in obj["per_action"].items()},
                   {str(a): {str(k): float(v) for k, v in t.items()} for a, t in obj["terms"].items()},
                   {str(a): tuple(str(k) for k in kps) for a, kps in obj["unmatched"].items()}, float(obj["total"]))


@dataclass
class Model:
    """The bi-level knowledge of one scene (docs/model.md)."""

    scene: str
    scene_info: SceneConditions
    garment: VirtualGarment
    aog: AOG
    pcfg: str
    caog: dict[str, CausalEntry]
    actions: dict[str, ActionKnowledge]
    demos: list[Demo]
    ketf: ModelKetf | None = None
    created_by: str = ""
    saog: SAOG | None = None  # the S-AOG and the fluents' goal (learner.saog)


# ---- writing --------------------------------------------------------------------------------


def _gaussian_json(g: Gaussian2 | None) -> dict | None:
    return None if g is None else {"mean": g.mean.tolist(), "cov": g.cov.tolist(), "n": g.n}


def _array_json(a: np.ndarray | None):
    """``a`` as nested lists rounded to 1e-6 (1 um for positions), or None."""
    return None if a is None else np.round(np.asarray(a, dtype=float), 6).tolist()


def _taog_json(aog: AOG) -> dict:
    nodes = []
    for nid in [aog.root] + sorted(n for n in aog.nodes if n != aog.root):
        n = aog.nodes[nid]
        entry: dict = {"id": n.id, "kind": n.kind}
        if n.kind == "terminal":
            entry["label"] = n.label
        else:
            entry["children"] = list(n.children)
        if n.kind == "or":
            entry["counts"] = list(n.counts)
            entry["probabilities"] = [round(p, 6) for p in n.probabilities]
        nodes.append(entry)
    return {"root": aog.root, "end_symbol": END, "nodes": nodes}


def _part_json(pk: PartKnowledge) -> dict:
    return {
        "role": pk.role,
        "hands": dict(pk.hands),
        "start": _gaussian_json(pk.start),
        "end": _gaussian_json(pk.end),
        "trajectory": {"kind": pk.trajectory_kind, "frame": "garment", "n_demos": pk.n_trajectories, "points": _array_json(pk.trajectory)},
        "theta": {"virtual_scale": _array_json(pk.virtual_scale), "normal": [0.0, 0.0, 1.0]},
    }


def _fluents_json(cause: FluentCause | None) -> dict | None:
    if cause is None:
        return None
    return {"parts": list(cause.parts), "pre": dict(cause.pre),
            "effect": {part: {"value": value, "p": round(p, 6)} for part, value, p in cause.effect}}


def _saog_json(saog: SAOG | None) -> dict | None:
    if saog is None:
        return None
    return {
        "garment": saog.garment,
        "parts": {n: {"keypoint": p.keypoint, "role": p.role, "centre": [round(p.centre[0], 6), round(p.centre[1], 6)],
                      "area": round(p.area, 6)} for n, p in saog.parts.items()},
        "relations": [{"kind": r.kind, "a": r.a, "b": r.b} for r in saog.relations],
        "states": {part: dict(values) for part, values in saog.states.items()},
        "goal": dict(saog.goal),
        "fluent": {"move_m": saog.fluent.move_m, "folded_share": saog.fluent.folded_share,
                   "under_m": saog.fluent.under_m, "layer_m": saog.fluent.layer_m},
    }


def _demo_json(demo: Demo) -> dict:
    def part(p: Part) -> dict:
        return {"keypoint": p.keypoint, "hand": p.hand, "start": _array_json(p.start), "end": _array_json(p.end), "path": _array_json(p.path)}

    actions = [{"label": a.label, "start_ns": a.start_ns, "end_ns": a.end_ns, "parts": [part(p) for p in a.parts]} for a in demo.actions]
    return {"file": demo.file, "subject": demo.subject, "episode": demo.episode, "actions": actions}


def model_to_json(model: Model) -> dict:
    """The JSON object of ``model`` (docs/model.md), sharing nothing with ``model``."""
    return {
        "format": FORMAT,
        "version": VERSION,
        "created_by": model.created_by,
        "scene": model.scene,
        "scene_info": model.scene_info.to_json(),
        "garment": model.garment.to_json(),
        "taog": _taog_json(model.aog),
        "pcfg": model.pcfg,
        "caog": {
            label: {
                "effect": list(e.effect),
                "preconditions": list(e.preconditions),
                "pre_states": [{"folded": list(s), "p": round(p, 6)} for s, p in e.pre_states],
                "fluents": _fluents_json(e.fluents),
            }
            for label, e in sorted(model.caog.items())
        },
        "saog": _saog_json(model.saog),
        "actions": {
            label: {
                "count": ak.count,
                "mean_count": ak.mean_count,
                "features_used": list(ak.features_used),
                "parts": {kp: _part_json(pk) for kp, pk in ak.parts.items()},
            }
            for label, ak in sorted(model.actions.items())
        },
        "ketf": None if model.ketf is None else model.ketf.to_json(),
        "demos": [_demo_json(d) for d in model.demos],
    }


def save_model(model: Model, path: str | Path) -> Path:
    """Write ``model`` to ``path`` as indented JSON (atomic replace)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    text = json.dumps(model_to_json(model), indent=1, allow_nan=False)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(text + "\n")
    os.replace(tmp, path)
    return path


# ---- checking -------------------------------------------------------------------------------


@cache
def schema() -> dict:
    """The JSON Schema of ``model.json`` (``learner/model.schema.json``, draft 2020-12)."""
    return json.loads(files("teleop_aog.learner").joinpath(SCHEMA_FILE).read_text())


@cache
def _verdict():
    """The schema compiled to Python by ``fastjsonschema``: quick on the thousands of path points."""
    return fastjsonschema.compile(schema())


@cache
def _explainer() -> jsonschema.Draft202012Validator:
    return jsonschema.Draft202012Validator(schema())


def _field(path) -> str:
    """A JSON location as ``taog.nodes[3].kind`` (empty for the document itself)."""
    out = ""
    for key in path:
        out += f"[{key}]" if isinstance(key, int) else (f".{key}" if out else str(key))
    return out


def _json_type(value) -> str:
    names = {dict: "object", list: "array", str: "string", bool: "boolean", int: "integer", float: "number", type(None): "null"}
    return names.get(type(value), type(value).__name__)


def _describe(error: jsonschema.ValidationError) -> str:
    """One short line: ``<field>: <problem>``."""
    if error.validator == "type":
        expected = error.validator_value if isinstance(error.validator_value, list) else [error.validator_value]
        problem = f"expected {' or '.join(expected)}, got {_json_type(error.instance)}"
    else:
        problem = " ".join(error.message.split())
        problem = problem if len(problem) <= 160 else problem[:157] + "..."
    where = _field(error.absolute_path)
    return f"{where}: {problem}" if where else problem


def _check_schema(obj: dict, where: str) -> None:
    """Raise LearnerError unless ``obj`` passes the schema.

    ``fastjsonschema`` gives the verdict; for a file it refuses, ``jsonschema``'s
    ``best_match`` gives the clearest reason (the constructs used mean the same to both).
    """
    try:
        _verdict()(obj)
    except fastjsonschema.JsonSchemaValueException as exc:
        error = jsonschema.exceptions.best_match(_explainer().iter_errors(obj))
        raise LearnerError(f"{where}: {_describe(error) if error is not None else exc.message}") from None


def _check_acyclic(nodes: dict[str, Node], root: str, where: str) -> None:
    state: dict[str, int] = {}  # 1: on the current path, 2: done

    def visit(nid: str) -> None:
        if state.get(nid) == 1:
            raise LearnerError(f"{where}: taog: the graph has a cycle through {nid!r}")
        if state.get(nid) == 2:
            return
        state[nid] = 1
        for c in nodes[nid].children:
            visit(c)
        state[nid] = 2

    visit(root)


def _check_covariance(cov: np.ndarray, where: str) -> None:
    if not np.allclose(cov, cov.T):
        raise LearnerError(f"{where}.cov: covariance is not symmetric")
    if np.linalg.eigvalsh(cov).min() <= 0:
        raise LearnerError(f"{where}.cov: covariance is not positive definite")


# ---- reading --------------------------------------------------------------------------------


def _taog(obj: dict, where: str) -> AOG:
    nodes: dict[str, Node] = {}
    for i, n in enumerate(obj["nodes"]):
        field = f"{where}: taog.nodes[{i}]"
        if n["id"] in nodes:
            raise LearnerError(f"{field}: duplicate node id {n['id']!r}")
        if n["kind"] == "terminal":
            nodes[n["id"]] = Node(n["id"], "terminal", label=n["label"])
        elif n["kind"] == "and":
            nodes[n["id"]] = Node(n["id"], "and", tuple(n["children"]))
        else:
            if len(n["counts"]) != len(n["children"]):
                raise LearnerError(f"{field}: an Or-node needs one count per child, got {len(n['counts'])} for {len(n['children'])}")
            nodes[n["id"]] = Node(n["id"], "or", tuple(n["children"]), tuple(int(c) for c in n["counts"]))
    root = obj["root"]
    if root not in nodes:
        raise LearnerError(f"{where}: taog.root: root {root!r} is not a node")
    for n in nodes.values():
        missing = [c for c in n.children if c not in nodes]
        if missing:
            raise LearnerError(f"{where}: taog: node {n.id!r} has unknown child {missing[0]!r}")
    _check_acyclic(nodes, root, where)
    return AOG(root, nodes)


def _array(value) -> np.ndarray | None:
    return None if value is None else np.asarray(value, dtype=float)


def _gaussian(obj: dict | None, where: str) -> Gaussian2 | None:
    if obj is None:
        return None
    cov = np.asarray(obj["cov"], dtype=float)
    _check_covariance(cov, where)
    return Gaussian2(np.asarray(obj["mean"], dtype=float), cov, int(obj["n"]))


def _part(keypoint: str, p: dict, where: str) -> PartKnowledge:
    return PartKnowledge(
        keypoint=keypoint,
        role=p["role"],
        hands=dict(p["hands"]),
        start=_gaussian(p["start"], f"{where}.start"),
        end=_gaussian(p["end"], f"{where}.end"),
        trajectory=_array(p["trajectory"]["points"]),
        trajectory_kind=p["trajectory"]["kind"],
        n_trajectories=int(p["trajectory"]["n_demos"]),
        virtual_scale=_array(p["theta"]["virtual_scale"]),
    )


def _actions(obj: dict, where: str) -> dict[str, ActionKnowledge]:
    out = {}
    for label, a in obj.items():
        parts = {kp: _part(kp, p, f"{where}: actions.{label}.parts.{kp}") for kp, p in a["parts"].items()}
        out[label] = ActionKnowledge(label, int(a["count"]), float(a["mean_count"]), parts, list(a["features_used"]))
    return out


def _demo(obj: dict) -> Demo:
    def part(p: dict) -> Part:
        return Part(p["keypoint"], p["hand"], _array(p["start"]), _array(p["end"]), _array(p["path"]))

    actions = tuple(Action(a["label"], int(a["start_ns"]), int(a["end_ns"]), tuple(part(p) for p in a["parts"])) for a in obj["actions"])
    return Demo(obj["file"], obj["subject"], int(obj["episode"]), actions)


def _check_labels(aog: AOG, actions: dict, demos: list[Demo], where: str) -> None:
    known = {n.label for n in aog.nodes.values() if n.kind == "terminal"} - {END}
    if known != set(actions):
        raise LearnerError(f"{where}: actions: the T-AOG's actions {sorted(known)} differ from the knowledge's {sorted(actions)}")
    for i, demo in enumerate(demos):
        for j, label in enumerate(demo.labels):
            if label not in actions:
                raise LearnerError(f"{where}: demos[{i}].actions[{j}].label: {label!r} is not an action of the model")


def model_from_json(obj, where: str) -> Model:
    """Check and decode a model JSON object (module docstring); raises LearnerError naming ``where``."""
    if not isinstance(obj, dict) or obj.get("format") != FORMAT:
        raise LearnerError(f"{where}: not a teleop-aog model (expected \"format\": \"{FORMAT}\")")
    if obj.get("version") != VERSION:
        raise LearnerError(f"{where}: model version {obj.get('version')!r} is not supported (expected {VERSION})")
    _check_schema(obj, where)
    aog = _taog(obj["taog"], where)
    actions = _actions(obj["actions"], where)
    demos = [_demo(d) for d in obj["demos"]]
    _check_labels(aog, actions, demos, where)
    caog = {
        label: CausalEntry(
            label,
            tuple(e["effect"]),
            tuple(e["preconditions"]),
            tuple((tuple(s["folded"]), float(s["p"])) for s in e["pre_states"]),
            _fluent_cause(e["fluents"]),
        )
        for label, e in obj["caog"].items()
    }
    return Model(
        scene=obj["scene"],
        scene_info=SceneConditions.from_json(obj["scene_info"]),
        garment=VirtualGarment.from_json(obj["garment"]),
        aog=aog,
        pcfg=obj["pcfg"],
        caog=caog,
        actions=actions,
        demos=demos,
        ketf=None if obj["ketf"] is None else ModelKetf.from_json(obj["ketf"]),
        created_by=obj["created_by"],
        saog=_saog(obj["saog"], obj["garment"].get("keypoints") or {}, where),
    )


def _fluent_cause(obj: dict | None) -> FluentCause | None:
    if obj is None:
        return None
    effect = tuple(sorted((part, e["value"], float(e["p"])) for part, e in obj["effect"].items()))
    return FluentCause(tuple(obj["parts"]), tuple(sorted(obj["pre"].items())), effect)


def _saog(obj: dict | None, keypoints: dict, where: str) -> SAOG | None:
    """The S-AOG of ``obj``, its parts' keypoints located by the garment's ``keypoints``; every
    part named by a relation, a state or the goal must be a part, and every part's keypoint a
    keypoint of the garment."""
    if obj is None:
        return None
    for name, p in obj["parts"].items():
        if p["keypoint"] not in keypoints:
            raise LearnerError(f"{where}: saog.parts.{name}.keypoint: {p['keypoint']!r} is not a keypoint of the garment")
    parts = {n: SPart(n, p["keypoint"], p["role"], (float(p["centre"][0]), float(p["centre"][1])), float(p["area"]))
             for n, p in obj["parts"].items()}
    for field, names in (("relations", [n for r in obj["relations"] for n in (r["a"], r["b"])]),
                         ("states", list(obj["states"])), ("goal", list(obj["goal"]))):
        unknown = sorted(set(names) - set(parts))
        if unknown:
            raise LearnerError(f"{where}: saog.{field}: {unknown[0]!r} is not a part of the S-AOG")
    f = obj["fluent"]
    return SAOG(obj["garment"], parts, tuple(Relation(r["kind"], r["a"], r["b"]) for r in obj["relations"]),
                {p.keypoint: (float(keypoints[p.keypoint][0]), float(keypoints[p.keypoint][1])) for p in parts.values()},
                {part: {v: int(c) for v, c in values.items()} for part, values in obj["states"].items()},
                dict(obj["goal"]), FluentConfig(float(f["move_m"]), float(f["folded_share"]), float(f["under_m"]), float(f["layer_m"])))


def _refuse_constant(token: str):
    raise ValueError(f"{token} is not a JSON value")


def _finite_float(token: str) -> float:
    value = float(token)
    if not np.isfinite(value):  # Python's json turns 1e999 into inf, which is no JSON value
        raise ValueError(f"{token[:40]} overflows to infinity")
    return value


def load_model(path: str | Path) -> Model:
    """Read and check ``model.json``; raises LearnerError("<path>: <problem>") (module docstring)."""
    path = Path(path)
    try:
        text = path.read_text()
    except FileNotFoundError:
        raise LearnerError(f"{path}: no such file") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise LearnerError(f"{path}: cannot read ({exc.__class__.__name__})") from None
    if not text.strip():
        raise LearnerError(f"{path}: empty file")
    try:
        obj = json.loads(text, parse_constant=_refuse_constant, parse_float=_finite_float)
    except (ValueError, RecursionError) as exc:
        raise LearnerError(f"{path}: not JSON ({exc})") from None
    return model_from_json(obj, str(path))
