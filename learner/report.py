"""Text renderings of a :class:`~learner.model.Model` for a terminal.

:func:`aog_text_lines` draws the T-AOG as an indented tree with Or-branch probabilities;
:func:`knowledge_lines` lists the per-action knowledge (Gaussians, trajectory, theta inputs,
preconditions, the C-AOG on the S-AOG's fluents) and then the S-AOG (:func:`saog_lines`);
:func:`ketf_lines` the KETF; :func:`summary` is what ``teleop learn`` prints for a model, and
:func:`learn_report_lines` what it prints of the learning itself (slips, deviations, the
held-out comparison).
"""

from __future__ import annotations

from teleop_aog.learner.aog import AOG
from teleop_aog.learner.evaluate import BACKOFF
from teleop_aog.learner.learn import LearnReport
from teleop_aog.learner.model import Model


def _flat(aog: AOG, nid: str) -> list[str]:
    """A node's children with And-nodes expanded (the sequence of terminals and Or-nodes)."""
    node = aog.nodes[nid]
    if node.kind != "and":
        return [nid]
    return [x for c in node.children for x in _flat(aog, c)]


def repeat_counts(aog: AOG, nid: str) -> list[int] | None:
    """The counts of a counted repeat (an Or-node whose branches are one unit repeated, as
    :mod:`learner.aog` induces them), else None."""
    node = aog.nodes[nid]
    if node.kind != "or" or len(node.children) < 2:
        return None
    flats = [_flat(aog, c) for c in node.children]
    unit = min(flats, key=len)
    if not unit:
        return None
    counts = []
    for f in flats:
        k, r = divmod(len(f), len(unit))
        if r or f != unit * k:
            return None
        counts.append(k)
    return counts if max(counts) > 1 else None


def aog_text_lines(aog: AOG) -> list[str]:
    """The AOG as indented lines: ``AND``/``OR`` nodes, ``p=`` on Or-branches, shared nodes once.

    A node shared by several parents is written out once, later copies say ``(as above)``: a
    tree for a terminal, not the unfolded one :func:`learner.figures.tree_layout` draws (and the
    rerun view, ``viewer.inspect.aog_graph_nodes``, logs)."""
    lines: list[str] = []
    expanded: set[str] = set()

    def walk(nid: str, depth: int, prob: float | None) -> None:
        node = aog.nodes[nid]
        pre = "  " * depth + (f"[p={prob:.3f}] " if prob is not None else "")
        if node.kind == "terminal":
            lines.append(f"{pre}{node.label}")
            return
        if node.kind == "and" and not node.children:
            lines.append(f"{pre}(skip)")
            return
        kind = "AND" if node.kind == "and" else "OR"
        if nid in expanded and node.children:
            lines.append(f"{pre}{kind} {nid} (as above)")
            return
        expanded.add(nid)
        counts = repeat_counts(aog, nid)
        note = f" (a counted repeat: {', '.join(f'{k}x' for k in sorted(counts))})" if counts else ""
        lines.append(f"{pre}{kind} {nid}{note}")
        probs = node.probabilities if node.kind == "or" else [None] * len(node.children)
        for c, p in zip(node.children, probs):
            walk(c, depth + 1, p)

    walk(aog.root, 0, None)
    return lines


def _fmt(v) -> str:
    return "[" + ", ".join(f"{x:+.3f}" for x in v) + "]"


def knowledge_lines(model: Model) -> list[str]:
    """Per-action knowledge, one block per action."""
    lines = []
    for label, ak in sorted(model.actions.items()):
        lines.append(f"{label}: seen {ak.count}x ({ak.mean_count:.2f} per demo), features {', '.join(ak.features_used)}")
        c = model.caog.get(label)
        if c is not None:
            lines.append(f"  preconditions: {', '.join(c.preconditions) or '(none)'}; folds: {', '.join(c.effect)}")
            if c.fluents is not None:
                pre = ", ".join(f"{p} {v}" for p, v in c.fluents.pre) or "(none)"
                lines.append(f"  C-AOG on the S-AOG's fluents: before: {pre}")
                lines.append("    effect: " + (", ".join(f"{p} {v} ({q:.0%})" for p, v, q in c.fluents.effect) or "(none)"))
        for kp, pk in ak.parts.items():
            hands = ", ".join(f"{h} {n}" for h, n in sorted(pk.hands.items())) or "-"
            lines.append(f"  part {kp} (role {pk.role}, hands: {hands})")
            if pk.start is None:
                lines.append("    no grasp points (procedure only)")
                continue
            sd_s = pk.start.cov.diagonal() ** 0.5
            sd_e = pk.end.cov.diagonal() ** 0.5
            lines.append(f"    start mean {_fmt(pk.start.mean)} m, sd {_fmt(sd_s)} m (n={pk.start.n})")
            lines.append(f"    end   mean {_fmt(pk.end.mean)} m, sd {_fmt(sd_e)} m")
            n_pts = 0 if pk.trajectory is None else len(pk.trajectory)
            lines.append(f"    trajectory {pk.trajectory_kind}, {n_pts} points (garment frame)")
            if pk.virtual_scale is not None:
                lines.append(f"    theta input q^V,scale {_fmt(pk.virtual_scale)} m")
    return lines + saog_lines(model)


def saog_lines(model: Model) -> list[str]:
    """The S-AOG: garment -> parts -> keypoints, the parts' relations, the fluent values seen
    in the demonstrations and the goal (learner.saog); one line saying so for a model without."""
    s = model.saog
    if s is None:
        return ["S-AOG: none in this model"]
    lines = [f"S-AOG: {s.garment} -> {len(s.parts)} parts -> keypoints (a part: the flat garment nearest its keypoint); "
             f"fluents flat | on:<part> (displaced > {s.fluent.move_m * 100:.0f} cm over >= {s.fluent.folded_share:.0%} "
             "of its area)"]
    for name, part in s.parts.items():
        near = sorted({r.b if r.a == name else r.a for r in s.relations if r.kind == "adjacent" and name in (r.a, r.b)})
        seen = ", ".join(f"{v} {n}x" for v, n in sorted(s.states.get(name, {}).items(), key=lambda kv: -kv[1]))
        lines.append(f"  part {name} (keypoint {part.keypoint}, role {part.role}, {part.area * 1e4:.0f} cm2 at "
                     f"{_fmt(part.centre)}): next to {', '.join(near) or '-'}; seen {seen or '-'}")
    lines.append("  goal (every demonstration ends so): " + (", ".join(f"{p} {v}" for p, v in s.goal.items()) or "(none)"))
    return lines


def ketf_lines(model: Model) -> list[str]:
    """KETF per action and total, or why there is none."""
    if model.ketf is None:
        return ["KETF: not computed (give the physical garment: teleop learn --physical GARMENT.json)"]
    k = model.ketf
    lines = [f"KETF against {k.physical or k.source} (sigma {k.sigma_m} m): total {k.total:.3f} nats"]
    for a, v in sorted(k.per_action.items()):
        lines.append(f"  {a}: {v:.3f}")
    for a, missing in sorted(k.unmatched.items()):
        lines.append(f"  {a}: no physical counterpart for {', '.join(missing)}")
    return lines


def summary(model: Model, path: str) -> str:
    """What ``teleop learn`` prints for one model."""
    f = model.scene_info.features
    head = [
        f"scene {model.scene}: {len(model.demos)} demos of a {model.garment.type}, "
        f"features: grasp_point={f.grasp_point}, trajectory={f.trajectory} -> {path}",
        "actions found: " + ", ".join(f"{a} ({ak.count})" for a, ak in sorted(model.actions.items())),
        "T-AOG:",
    ]
    return "\n".join(head + ["  " + l for l in aog_text_lines(model.aog)] + knowledge_lines(model) + ketf_lines(model))


def _by_file(counts: dict[str, int], limit: int = 10) -> str:
    """``file: n, file: n`` (at most ``limit`` files, then how many more)."""
    items = [f"{f}: {n}" for f, n in counts.items()]
    return ", ".join(items[:limit]) + (f" and {len(items) - limit} more" if len(items) > limit else "")


def learn_report_lines(report: LearnReport) -> list[str]:
    """What learning found besides the model: segmentation, slips, deviations, holdout."""
    slips = sum(report.slips.values())
    lines = [
        f"segmentation: {report.actions} actions in {report.demos} demos; "
        + (f"{slips} slip re-grasp(s) merged ({_by_file(report.slips)})" if slips else "no slips merged")
    ]
    unmatched = sum(report.unmatched_releases.values())
    if unmatched:
        lines.append(f"release events without a grasp, ignored: {unmatched} ({_by_file(report.unmatched_releases)})")
    bad = sum(report.bad_points.values())
    if bad:
        lines.append(f"events whose data.point is not [x, y, z], located from the hand instead: {bad} ({_by_file(report.bad_points)})")
    skipped = sum(report.skipped.values())
    if skipped:
        lines.append(f"payloads that fail their schema, not used: {skipped} ({_by_file(report.skipped)})")
    if report.deviating:
        lines.append(f"deviations: {len(report.deviating)} demo(s) outside the dominant structure, kept as low-probability branches:")
        lines += [f"  {f}: {' '.join(report.labels[f])}" for f in report.deviating[:10]]
    if report.incomplete:
        lines.append(f"incomplete: {len(report.incomplete)} episode(s) that are no whole demonstration, not learned from:")
        lines += [f"  {f}: {why}" for f, why in list(report.incomplete.items())[:10]]
    if report.set_aside:
        lines.append(f"set aside (deviating, below the minimum support): {len(report.set_aside)} demo(s), not learned from:")
        lines += [f"  {f}: {' '.join(report.labels[f])}" for f in report.set_aside[:10]]
    h = report.holdout
    if h is not None:
        lines.append(f"holdout (seed {h.seed}): {len(h.held_out)} of {report.demos} demos held out, learned on {h.trained_on}")
        for name, fig in (("T-AOG", h.model), ("memorising baseline", h.baseline)):
            lines.append(f"  {name + ':':<21} mean log-likelihood {fig.mean_loglik:8.3f} nats/demo, "
                         f"accepts {fig.accepted}/{fig.total} ({100 * fig.coverage:.0f}%)")
        lines.append(f"  (log-likelihood with a {BACKOFF:g} uniform back-off, so a rejected demo counts finitely: docs/learning.md)")
    return lines
