"""The learning pipeline: episodes -> segmentation -> T-AOG, C-AOG -> atomic knowledge -> Model.

:func:`learn` (one scene) and :func:`learn_per_scene` (one model per scene) are
:func:`load_episodes` (reading) followed by :func:`learn_from_episodes` (learning); the
halves are separate so tests and the bench can build episodes in memory and time each, and
``teleop learn`` can learn every model before it writes any. :func:`learn_episodes` also
returns a :class:`LearnReport`: the slips merged, the deviating demonstrations (kept as
low-probability branches, or set aside below the minimum support) and, with a held-out share,
the held-out comparison with the memorising baseline (docs/learning.md).

Each scene uses only the features its recording has (SceneInfo.features, docs/design.md "Scenes"): scene A
gives the procedure only; B and C the grasp and landing Gaussians and a default carry; D and
E a straight line between the Gaussian means; F the Eq. 15 weighted mean of the recorded
hand paths.
"""

from __future__ import annotations

import os
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from teleop_aog import __version__
from teleop_aog.learner import atomic, evaluate
from teleop_aog.learner.aog import END, InductionConfig, induce_grammar, memorising_baseline
from teleop_aog.learner.causal import CausalEntry, induce_caog, induce_fluent_causes, parts_of
from teleop_aog.learner.episode import Episode, load_episodes_of
from teleop_aog.learner.errors import LearnerError
from teleop_aog.learner.ketf import action_ketf, physical_from_dict, total_ketf
from teleop_aog.learner.model import ActionKnowledge, Demo, Model, PartKnowledge
from teleop_aog.learner.pcfg import to_pcfg_text
from teleop_aog.learner.saog import (
    SAOG,
    FluentConfig,
    build_saog,
    default_landing,
    fluents,
    grid_points,
    outline_of,
    states_of,
    virtual_fold,
)
from teleop_aog.learner.segment import Action, Segmentation, SegmentConfig, segment_episode
from teleop_aog.recorder.messages import SceneInfo


@dataclass(frozen=True)
class LearnOptions:
    """Options of :func:`learn`.

    ``physical``: the plain-data physical garment to compute the KETF against (learner.ketf),
    None for none; ``physical_source``: where it came from, kept in the model;
    ``carry_points``: the number of points of a straight or default-carry trajectory;
    ``holdout``: the share of demonstrations to hold out and evaluate on (0: none), drawn
    with ``seed`` (:mod:`learner.evaluate`); ``fluents`` / ``fluent_spacing``: how the
    S-AOG's fluents are perceived on the virtual garment (:mod:`learner.saog`; grid spacing, m).
    """

    segment: SegmentConfig = field(default_factory=SegmentConfig)
    induction: InductionConfig = field(default_factory=InductionConfig)
    physical: dict | None = None
    physical_source: str = ""
    carry_points: int = 21
    holdout: float = 0.0
    seed: int = 0
    fluents: FluentConfig = field(default_factory=FluentConfig)
    fluent_spacing: float = 0.02


@dataclass(frozen=True)
class LearnReport:
    """What learning one model found besides the model (``teleop learn`` prints it).

    ``slips``: slip re-grasps merged, by demonstration file (only those with any);
    ``unmatched_releases``: release events without a grasp, ignored, by file; ``bad_points``:
    events whose ``data.point`` was not [x, y, z] (located from the hand instead), by file;
    ``skipped``: payloads that failed their schema, by file; ``deviating``:
    files whose sequence the T-AOG yields only through a deviation branch (kept as
    low-probability branches); ``set_aside``: files whose deviating sequence was below
    ``min_support`` and so not learned from; ``incomplete``: episodes that are no whole
    demonstration (``Episode.incomplete``), file -> why, not learned from; ``labels``: each
    file's action labels; ``holdout``: the held-out comparison, if asked for (indices into the
    episodes learned from).
    """

    demos: int
    actions: int
    slips: dict[str, int]
    unmatched_releases: dict[str, int]
    bad_points: dict[str, int]
    skipped: dict[str, int]
    deviating: tuple[str, ...]
    set_aside: tuple[str, ...]
    labels: dict[str, tuple[str, ...]]
    holdout: evaluate.Holdout | None = None
    incomplete: dict[str, str] = field(default_factory=dict)


@dataclass(frozen=True)
class Learned:
    """A learned :class:`Model` and its :class:`LearnReport`."""

    model: Model
    report: LearnReport


#: How each scene's trajectory is obtained, by SceneInfo.features.trajectory (docs/design.md "Scenes").
TRAJECTORY_KINDS = {
    "none": "default_carry",  # B, C: grasp points only -> straight line with a default lift
    "predefined": "straight",  # D: the pre-defined straight line start-mean -> end-mean
    "estimated": "straight",  # E: the straight line estimated from the grasp points
    "full": "weighted_mean",  # F: Eq. 15 over the recorded hand paths
}


def episode_files(paths: list[str | Path]) -> list[Path]:
    """The MCAP episodes named by ``paths`` (``recorder.reader.find_recordings``), as LearnerError."""
    from teleop_aog.recorder.errors import RecorderError
    from teleop_aog.recorder.reader import find_recordings

    try:
        return find_recordings(paths)
    except RecorderError as exc:
        raise LearnerError(str(exc)) from None


def load_episodes(paths: list[str | Path], workers: int | None = None, progress=None, scene: SceneInfo | None = None) -> list[Episode]:
    """Read every episode under ``paths`` (files or directories), in order; a file that holds
    several episodes gives each (:func:`learner.episode.decode_episodes`).

    Reading (MCAP decompression and decoding) is most of the work of learning, so with 8 files
    or more it runs in ``workers`` processes (default: the CPUs available, at most 4); the
    episodes come back as plain data, in the files' order. ``progress(done, total)`` is
    called after each file, if given. ``scene``: the SceneInfo of recordings made without one
    (``teleop learn --scene-info``, :func:`learner.episode.load_scene_info`).
    """
    files = episode_files(paths)
    if workers is None:
        workers = min(4, len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1)
    report = progress or (lambda done, total: None)
    out: list[Episode] = []
    if workers <= 1 or len(files) < 8:
        for i, p in enumerate(files):
            out += load_episodes_of(p, scene)
            report(i + 1, len(files))
        return out
    import functools
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor

    context = multiprocessing.get_context("fork") if "fork" in multiprocessing.get_all_start_methods() else None
    with ProcessPoolExecutor(max_workers=workers, mp_context=context) as pool:
        load = functools.partial(load_episodes_of, scene=scene)
        for i, episodes in enumerate(pool.map(load, files, chunksize=max(1, len(files) // (8 * workers)))):
            out += episodes
            report(i + 1, len(files))
    return out


def segment_all(episodes: list[Episode], config: SegmentConfig) -> list[Segmentation]:
    """Segment every episode; an episode without actions, or with a label the model cannot
    hold (empty, or the end symbol), is bad input."""
    out = []
    for ep in episodes:
        seg = segment_episode(ep, config)
        if not seg.actions:
            raise LearnerError(f"{ep.source}: no atomic actions found (no grasps, releases or action events)")
        for a in seg.actions:
            if not a.label or a.label == END or any(not p.keypoint for p in a.parts):
                raise LearnerError(f"{ep.source}: action label {a.label!r} at {a.start_ns} ns is empty or the model's "
                                   f"end-of-task symbol {END!r}: rename that keypoint or area")
        out.append(seg)
    return out


def _part_knowledge(keypoint: str, role: str | None, parts: list, kind: str, options: LearnOptions) -> PartKnowledge:
    """The knowledge of one grasped keypoint from its demonstrated ``parts`` (IV-B).

    Without grasp and landing points only the hands are counted. Otherwise: the Eq. 13
    Gaussians, ``virtual_scale = mu_end - mu_start`` and the trajectory of ``kind``; a
    ``weighted_mean`` (Eq. 14-15) needs recorded paths, else it falls back to ``straight``.
    """
    hands = Counter(p.hand for p in parts if p.hand)
    with_points = [p for p in parts if p.start is not None and p.end is not None]
    pk = PartKnowledge(keypoint=keypoint, role=role, hands=dict(hands))
    if not with_points:
        return pk
    starts = np.array([p.start for p in with_points])
    ends = np.array([p.end for p in with_points])
    pk.start, pk.end = atomic.fit_gaussian(starts), atomic.fit_gaussian(ends)
    s3 = np.append(pk.start.mean, 0.0)  # on the table plane
    e3 = np.append(pk.end.mean, 0.0)
    pk.virtual_scale = e3 - s3
    pk.trajectory_kind = kind
    if kind == "weighted_mean":
        paths = [(p, p.path) for p in with_points if p.path is not None and len(p.path) >= 2]
        if paths:
            w = atomic.trajectory_weights(
                np.array([p.start for p, _ in paths]), np.array([p.end for p, _ in paths]), pk.start, pk.end
            )
            pk.trajectory = atomic.weighted_mean_trajectory([t for _, t in paths], w)
            pk.n_trajectories = len(paths)
            return pk
        pk.trajectory_kind = "straight"
    if pk.trajectory_kind == "straight":
        pk.trajectory = atomic.straight_trajectory(s3, e3, options.carry_points)
    else:
        pk.trajectory = atomic.default_carry(s3, e3, options.carry_points)
    return pk


def _features_used(features: dict) -> list[str]:
    used = ["procedure"]
    if features.get("grasp_point"):
        used.append("grasp_point")
    if features.get("trajectory", "none") != "none" and features.get("grasp_point"):
        used.append(f"trajectory:{features['trajectory']}")
    return used


def _check_one(episodes: list[Episode], what: str, get) -> str:
    values = sorted({get(ep) for ep in episodes})
    if len(values) > 1:
        raise LearnerError(f"{episodes[0].source}: episodes mix {what}s {', '.join(values)}; learn one {what} at a time (teleop learn --per-scene splits by scene)")
    return values[0]


def learn_from_episodes(episodes: list[Episode], options: LearnOptions = LearnOptions()) -> Model:
    """Learn one scene's :class:`Model` from decoded episodes (:func:`learn_episodes`)."""
    return learn_episodes(episodes, options).model


def learn_episodes(episodes: list[Episode], options: LearnOptions = LearnOptions()) -> Learned:
    """Learn one scene's :class:`Model` from decoded episodes, and report what it took.

    The episodes are segmented (slips merged), the T-AOG is induced from the label sequences
    (deviating demonstrations kept as low-probability branches, or set aside below
    ``options.induction.min_support``), and the atomic knowledge is fitted from the
    demonstrations learned from. With ``options.holdout``, that share of the episodes is held
    out first: the model is learned on the rest and both it and the memorising baseline are
    scored on the held-out sequences (:mod:`learner.evaluate`).
    """
    if not episodes:
        raise LearnerError("no episodes to learn from")
    incomplete = {ep.source: ep.incomplete for ep in episodes if ep.incomplete}
    if len(incomplete) == len(episodes):
        raise LearnerError(f"{episodes[0].source}: no whole demonstration to learn from ({incomplete[episodes[0].source]})")
    episodes = [ep for ep in episodes if not ep.incomplete]
    scene = _check_one(episodes, "scene", lambda ep: ep.scene.scene)
    _check_one(episodes, "garment", lambda ep: ep.scene.garment.type)
    segmented = segment_all(episodes, options.segment)
    train, held = list(range(len(episodes))), []
    if options.holdout:
        try:
            train, held = evaluate.split(len(episodes), options.holdout, options.seed)
        except ValueError as exc:
            raise LearnerError(f"{episodes[0].source}: {exc}") from None
    sequences = [[a.label for a in segmented[i].actions] for i in train]
    try:
        found = induce_grammar(sequences, options.induction)
    except ValueError as exc:  # the labels were checked by segment_all
        raise LearnerError(f"{episodes[0].source}: {exc}") from None
    aside = set(found.set_aside)
    kept = [i for j, i in enumerate(train) if j not in aside]
    model = _model(scene, [episodes[i] for i in kept], [segmented[i].actions for i in kept], found.aog, options)
    holdout = None
    if held:
        held_sequences = [[a.label for a in segmented[i].actions] for i in held]
        mine, memo = evaluate.compare(found.aog, memorising_baseline(sequences), sequences, held_sequences)
        holdout = evaluate.Holdout(options.seed, tuple(held), len(train), mine, memo)
    report = LearnReport(
        demos=len(episodes),
        actions=sum(len(seg.actions) for seg in segmented),
        slips={ep.source: seg.slips for ep, seg in zip(episodes, segmented) if seg.slips},
        unmatched_releases={ep.source: seg.unmatched_releases for ep, seg in zip(episodes, segmented) if seg.unmatched_releases},
        bad_points={ep.source: ep.bad_points for ep in episodes if ep.bad_points},
        skipped={ep.source: ep.skipped for ep in episodes if ep.skipped},
        deviating=tuple(episodes[train[j]].source for j in found.deviating),
        set_aside=tuple(episodes[train[j]].source for j in found.set_aside),
        labels={ep.source: tuple(a.label for a in seg.actions) for ep, seg in zip(episodes, segmented)},
        holdout=holdout,
        incomplete=incomplete,
    )
    return Learned(model, report)


def _model(scene: str, episodes: list[Episode], segmented: list[list[Action]], aog, options: LearnOptions) -> Model:
    """The :class:`Model` of the demonstrations learned from and their T-AOG."""
    first = episodes[0].scene
    features = {"procedure": first.features.procedure, "grasp_point": first.features.grasp_point, "trajectory": first.features.trajectory}
    sequences = [[a.label for a in acts] for acts in segmented]
    garment = first.garment
    counts = Counter(label for seq in sequences for label in seq)
    kind = TRAJECTORY_KINDS.get(features["trajectory"], "default_carry") if features["grasp_point"] else "none"
    actions: dict[str, ActionKnowledge] = {}
    keypoints: dict[str, tuple[str, ...]] = {}
    for label in sorted(counts):
        by_kp: dict[str, list] = {}
        for acts in segmented:
            for a in acts:
                if a.label == label:
                    for p in a.parts:
                        by_kp.setdefault(p.keypoint, []).append(p)
        if not by_kp:  # scene A: no parts; the label names the area's keypoints
            by_kp = {kp: [] for kp in parts_of(label)}
        keypoints[label] = tuple(by_kp)
        parts = {kp: _part_knowledge(kp, garment.roles.get(kp), ps, kind, options) for kp, ps in by_kp.items()}
        actions[label] = ActionKnowledge(label, counts[label], counts[label] / len(sequences), parts, _features_used(features))
    caog = induce_caog(sequences, keypoints)
    saog, causes = demonstrated_fluents(garment, segmented, keypoints, options)
    caog = {label: CausalEntry(e.label, e.effect, e.preconditions, e.pre_states, causes.get(label)) for label, e in caog.items()}
    model = Model(
        scene=scene,
        scene_info={
            "physics": first.physics,
            "interaction": first.interaction,
            "alpha": first.alpha,
            "beta": first.beta,
            "features": features,
        },
        garment={
            "type": garment.type,
            "size": list(garment.size),
            "keypoints": {k: list(v) for k, v in garment.keypoints.items()},
            "roles": dict(garment.roles),
            "outline": [list(p) for p in garment.outline] if garment.outline else None,
        },
        aog=aog,
        pcfg=to_pcfg_text(aog),
        caog=caog,
        saog=saog,
        actions=actions,
        created_by=f"teleop-aog {__version__}",
        demos=[Demo(ep.source, ep.scene.subject, ep.scene.episode, tuple(acts)) for ep, acts in zip(episodes, segmented)],
    )
    if options.physical is not None:
        model.ketf = compute_ketf(model, options.physical, options.physical_source)
    return model


def demonstrated_fluents(garment, segmented: list[list[Action]], keypoints: dict[str, tuple[str, ...]],
                         options: LearnOptions) -> tuple[SAOG, dict]:
    """The S-AOG of the demonstrated garment and the fluent C-AOG (learner.saog,
    learner.causal.induce_fluent_causes): each demonstration replayed on the virtual garment
    (points on an ``options.fluent_spacing`` grid of its outline; each action folds the part on
    its grasp side over the line its grasp and landing points define, or, without points (scene
    A), the named area over the garment's centre line), its fluents perceived before and after
    every action. The S-AOG keeps the fluent values seen and the goal: the folded parts at the
    end of every demonstration (their most frequent value)."""
    outline = outline_of(garment.size, garment.outline if garment.outline else None)
    saog = build_saog(garment.type, dict(garment.keypoints), dict(garment.roles), outline)
    rest = grid_points(outline, options.fluent_spacing)
    demos, seen, finals = [], Counter(), []
    for acts in segmented:
        now = np.column_stack([rest, np.zeros(len(rest))])
        state = states_of(fluents(saog, rest, now, config=options.fluents))
        seen.update(state.items())
        rows = []
        for a in acts:
            grasps = [(p.start, p.end) for p in a.parts if p.start is not None and p.end is not None]
            if not grasps:
                grasps = [(np.asarray(garment.keypoints[k]), default_landing(garment.keypoints[k]))
                          for k in keypoints.get(a.label, parts_of(a.label)) if k in garment.keypoints]
            if grasps:
                try:
                    now = virtual_fold(now, grasps)
                except ValueError:  # the action moved nothing
                    pass
            after = states_of(fluents(saog, rest, now, config=options.fluents))
            seen.update(after.items())
            rows.append((a.label, tuple(keypoints.get(a.label, parts_of(a.label))), state, after))
            state = after
        demos.append(rows)
        finals.append(state)
    states: dict[str, dict[str, int]] = {}
    for (part, value), n in sorted(seen.items()):
        states.setdefault(part, {})[value] = n
    goal = {}
    for part in saog.parts:
        ends = [f.get(part, "flat") for f in finals]
        if ends and all(v != "flat" for v in ends):
            goal[part] = Counter(ends).most_common(1)[0][0]
    saog = SAOG(saog.garment, saog.parts, saog.relations, saog.keypoints, states, goal, options.fluents)
    return saog, induce_fluent_causes(demos)


def compute_ketf(model: Model, physical: dict, source: str = "physical garment") -> dict:
    """KETF of ``model`` against a plain-data physical garment (learner.ketf), as JSON data."""
    garment = physical_from_dict(physical, source or "physical garment")
    size = tuple(model.garment["size"])
    per_action = {}
    for label, ak in model.actions.items():
        parts = {
            kp: {
                "start": None if pk.start is None else {"mean": pk.start.mean, "cov": pk.start.cov},
                "end": None if pk.end is None else {"mean": pk.end.mean, "cov": pk.end.cov},
            }
            for kp, pk in ak.parts.items()
        }
        per_action[label] = action_ketf(label, parts, model.garment["roles"], size, garment)
    values = {a: r.value for a, r in per_action.items()}
    return {
        "physical": garment.name,
        "source": source,
        "sigma_m": garment.sigma_m,
        "per_action": values,
        "terms": {a: r.terms for a, r in per_action.items()},
        "unmatched": {a: list(r.unmatched) for a, r in per_action.items() if r.unmatched},
        "total": total_ketf(values, {a: ak.mean_count for a, ak in model.actions.items()}),
    }


def learn(paths: list[str | Path], options: LearnOptions = LearnOptions()) -> Model:
    """Read the episodes under ``paths`` and learn one scene's model."""
    return learn_from_episodes(load_episodes(paths), options)


def split_by_scene(episodes: list[Episode]) -> dict[str, list[Episode]]:
    """The episodes grouped by scene, scenes sorted, each group in the given order."""
    by_scene: dict[str, list[Episode]] = {}
    for ep in episodes:
        by_scene.setdefault(ep.scene.scene, []).append(ep)
    return dict(sorted(by_scene.items()))


def learn_per_scene(paths: list[str | Path], options: LearnOptions = LearnOptions()) -> dict[str, Model]:
    """One model per scene found under ``paths``."""
    return {scene: learn_from_episodes(eps, options) for scene, eps in split_by_scene(load_episodes(paths)).items()}
