"""The learned model: :class:`Model`, its parts, and its JSON form ``model.json``.

:class:`Model` is the learner's product and replay's input, plain dataclasses; positions are
in the garment frame of the demonstrated (virtual) garment, m. On disk it is versioned,
human-readable JSON, documented in docs/model.md (``"format": "teleop-aog.model"``,
``"version": 1``). :func:`save_model` writes it (atomically: a temporary file then a rename,
so a failed run leaves nothing half-written); :func:`load_model` reads and validates it and
raises LearnerError("<path>: <problem>") for anything that is not a model of this version.
No pickle.
"""

from __future__ import annotations

import json
import math
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from teleop_aog.learner.aog import AOG, END, Node
from teleop_aog.learner.atomic import Gaussian2
from teleop_aog.learner.causal import CausalEntry
from teleop_aog.learner.errors import LearnerError

FORMAT = "teleop-aog.model"
VERSION = 1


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


@dataclass
class Model:
    """The bi-level knowledge of one scene (docs/model.md)."""

    scene: str
    scene_info: dict  # physics, interaction, alpha, beta, features
    garment: dict  # type, size, keypoints, roles, outline (virtual, garment frame)
    aog: AOG
    pcfg: str
    caog: dict[str, CausalEntry]
    actions: dict[str, ActionKnowledge]
    demos: list[dict]
    ketf: dict | None = None
    created_by: str = ""
    extra: dict = field(default_factory=dict)

    def labels(self) -> list[str]:
        return sorted(self.actions)


def _g(g: Gaussian2 | None) -> dict | None:
    return None if g is None else {"mean": g.mean.tolist(), "cov": g.cov.tolist(), "n": g.n}


def _arr(a: np.ndarray | None):
    return None if a is None else np.round(np.asarray(a, dtype=float), 6).tolist()


def model_to_json(model: Model) -> dict:
    """The JSON object of ``model`` (docs/model.md)."""
    nodes = []
    for nid in [model.aog.root] + sorted(n for n in model.aog.nodes if n != model.aog.root):
        n = model.aog.nodes[nid]
        entry: dict = {"id": n.id, "kind": n.kind}
        if n.kind == "terminal":
            entry["label"] = n.label
        else:
            entry["children"] = list(n.children)
        if n.kind == "or":
            entry["counts"] = list(n.counts)
            entry["probabilities"] = [round(p, 6) for p in n.probabilities]
        nodes.append(entry)
    return {
        "format": FORMAT,
        "version": VERSION,
        "created_by": model.created_by,
        "scene": model.scene,
        "scene_info": model.scene_info,
        "garment": model.garment,
        "taog": {"root": model.aog.root, "end_symbol": END, "nodes": nodes},
        "pcfg": model.pcfg,
        "caog": {
            label: {
                "effect": list(e.effect),
                "preconditions": list(e.preconditions),
                "pre_states": [{"folded": list(s), "p": round(p, 6)} for s, p in e.pre_states],
            }
            for label, e in sorted(model.caog.items())
        },
        "actions": {
            label: {
                "count": ak.count,
                "mean_count": ak.mean_count,
                "features_used": ak.features_used,
                "parts": {
                    kp: {
                        "role": pk.role,
                        "hands": pk.hands,
                        "start": _g(pk.start),
                        "end": _g(pk.end),
                        "trajectory": {
                            "kind": pk.trajectory_kind,
                            "frame": "garment",
                            "n_demos": pk.n_trajectories,
                            "points": _arr(pk.trajectory),
                        },
                        "theta": {"virtual_scale": _arr(pk.virtual_scale), "normal": [0.0, 0.0, 1.0]},
                    }
                    for kp, pk in ak.parts.items()
                },
            }
            for label, ak in sorted(model.actions.items())
        },
        "ketf": model.ketf,
        "demos": model.demos,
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


def _need(obj, key: str, typ, where: str):
    if not isinstance(obj, dict) or key not in obj:
        raise LearnerError(f"{where}: missing {key!r}")
    value = obj[key]
    if typ is not None and not isinstance(value, typ):
        raise LearnerError(f"{where}: {key!r} should be {typ.__name__ if isinstance(typ, type) else typ}, got {type(value).__name__}")
    return value


def _gaussian(obj, where: str) -> Gaussian2 | None:
    if obj is None:
        return None
    mean = np.asarray(_need(obj, "mean", list, where), dtype=float)
    cov = np.asarray(_need(obj, "cov", list, where), dtype=float)
    if mean.shape != (2,) or cov.shape != (2, 2) or not np.isfinite(cov).all():
        raise LearnerError(f"{where}: expected mean [x, y] and cov 2x2")
    if np.linalg.det(cov) <= 0:
        raise LearnerError(f"{where}: covariance is not positive definite")
    return Gaussian2(mean, cov, int(obj.get("n", 0)))


def _aog(obj, where: str) -> AOG:
    root = _need(obj, "root", str, where)
    nodes: dict[str, Node] = {}
    for i, n in enumerate(_need(obj, "nodes", list, where)):
        w = f"{where}.nodes[{i}]"
        nid, kind = _need(n, "id", str, w), _need(n, "kind", str, w)
        if kind == "terminal":
            nodes[nid] = Node(nid, kind, label=_need(n, "label", str, w))
        elif kind == "and":
            nodes[nid] = Node(nid, kind, tuple(_need(n, "children", list, w)))
        elif kind == "or":
            children, counts = _need(n, "children", list, w), _need(n, "counts", list, w)
            if len(children) != len(counts) or not children or any(not isinstance(c, int) or c <= 0 for c in counts):
                raise LearnerError(f"{w}: an Or-node needs one positive integer count per child")
            nodes[nid] = Node(nid, kind, tuple(children), tuple(counts))
        else:
            raise LearnerError(f"{w}: unknown node kind {kind!r}")
    if root not in nodes:
        raise LearnerError(f"{where}: root {root!r} is not a node")
    for n in nodes.values():
        missing = [c for c in n.children if c not in nodes]
        if missing:
            raise LearnerError(f"{where}: node {n.id!r} has unknown child {missing[0]!r}")
    _check_acyclic(nodes, root, where)
    return AOG(root, nodes)


def _check_acyclic(nodes: dict[str, Node], root: str, where: str) -> None:
    state: dict[str, int] = {}

    def visit(nid: str) -> None:
        if state.get(nid) == 1:
            raise LearnerError(f"{where}: the graph has a cycle through {nid!r}")
        if state.get(nid) == 2:
            return
        state[nid] = 1
        for c in nodes[nid].children:
            visit(c)
        state[nid] = 2

    visit(root)


def model_from_json(obj: dict, where: str) -> Model:
    """Validate and decode a model JSON object; raises LearnerError naming ``where``."""
    if not isinstance(obj, dict) or obj.get("format") != FORMAT:
        raise LearnerError(f"{where}: not a teleop-aog model (expected \"format\": \"{FORMAT}\")")
    if obj.get("version") != VERSION:
        raise LearnerError(f"{where}: model version {obj.get('version')!r} is not supported (expected {VERSION})")
    aog = _aog(_need(obj, "taog", dict, where), f"{where}: taog")
    actions = {}
    for label, a in _need(obj, "actions", dict, where).items():
        w = f"{where}: actions.{label}"
        parts = {}
        for kp, p in _need(a, "parts", dict, w).items():
            pw = f"{w}.parts.{kp}"
            traj = p.get("trajectory") or {}
            pts = traj.get("points")
            virtual = (p.get("theta") or {}).get("virtual_scale")
            parts[kp] = PartKnowledge(
                keypoint=kp,
                role=p.get("role"),
                hands=dict(p.get("hands") or {}),
                start=_gaussian(p.get("start"), f"{pw}.start"),
                end=_gaussian(p.get("end"), f"{pw}.end"),
                trajectory=None if pts is None else np.asarray(pts, dtype=float),
                trajectory_kind=str(traj.get("kind", "none")),
                n_trajectories=int(traj.get("n_demos", 0)),
                virtual_scale=None if virtual is None else np.asarray(virtual, dtype=float),
            )
        actions[label] = ActionKnowledge(label, int(_need(a, "count", int, w)), float(a.get("mean_count", 0.0)), parts, list(a.get("features_used", [])))
    known = {n.label for n in aog.nodes.values() if n.kind == "terminal"} - {END}
    if known != set(actions):
        raise LearnerError(f"{where}: the T-AOG's actions {sorted(known)} differ from the knowledge's {sorted(actions)}")
    caog = {
        label: CausalEntry(
            label,
            tuple(e.get("effect", [])),
            tuple(e.get("preconditions", [])),
            tuple((tuple(s["folded"]), float(s["p"])) for s in e.get("pre_states", [])),
        )
        for label, e in (obj.get("caog") or {}).items()
    }
    return Model(
        scene=_need(obj, "scene", str, where),
        scene_info=_need(obj, "scene_info", dict, where),
        garment=_need(obj, "garment", dict, where),
        aog=aog,
        pcfg=_need(obj, "pcfg", str, where),
        caog=caog,
        actions=actions,
        demos=list(obj.get("demos", [])),
        ketf=obj.get("ketf"),
        created_by=str(obj.get("created_by", "")),
    )


def load_model(path: str | Path) -> Model:
    """Read and validate ``model.json``; raises LearnerError("<path>: <problem>")."""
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
        obj = json.loads(text, parse_constant=lambda c: math.nan)
    except ValueError as exc:
        raise LearnerError(f"{path}: not JSON ({exc})") from None
    try:
        return model_from_json(obj, str(path))
    except LearnerError:
        raise
    except (TypeError, ValueError, KeyError, AttributeError) as exc:
        raise LearnerError(f"{path}: malformed model ({type(exc).__name__}: {exc})") from None
