"""KETF, the knowledge error transfer function (the paper's Eq. 4-10), as pure functions.

Eq. 7 defines ``K = D(p^{G^P}(G) || p^{G^V}(G))``; by Eq. 8-9 the parse-graph terms
``p(pg_i | W)`` cancel (the virtual and the physical task share the parse graphs), which
leaves the worlds' attributes, Eq. 10: ``K = num(pg) E log(p^P(W^P) / p^V(W^V))``. The
expectation is the KL divergence of the worlds, by Eq. 4 (objects independent) the sum of the
objects' divergences, and by Eq. 5 only their task-related attributes count.

The task-related attributes (Eq. 5) of an atomic action are, per grasped keypoint ("part"),
its grasp (start) point and its landing (end) point on the table plane:

- **virtual** ``p^V``: the Eq. 13 Gaussians of the demonstrated start and end points, in the
  virtual garment's frame (``model.json`` ``actions.<label>.parts.<kp>.start/end``). A part
  without them (scene A records no grasp points) knows only that the garment was handled:
  its virtual attribute is the uninformative Gaussian over the garment (:func:`uninformative`:
  mean at its centre, covariance ``diag(w^2/12, l^2/12)``, moment-matched to a uniform over the
  garment's extent).
- **physical** ``p^P``: an isotropic Gaussian of standard deviation ``sigma_m`` (default 1 cm:
  how well a robot perceives and places a point) at the physical garment's counterpart
  keypoint for the start, and for the end at that keypoint mirrored about the line of the
  physical fold that grasps the same keypoints (no such fold: no end term). The counterpart
  is the physical keypoint with the virtual one's *role*, else the one with its name
  (:meth:`PhysicalGarment.keypoint_for`), so a model learned on one garment is scored against
  another; a part without a counterpart is skipped and listed as unmatched.

Two totals are computed from these attributes.

**Per model** (:func:`action_ketf`, :func:`total_ketf`; ``model.json``'s ``ketf``):
``K_a = sum over its parts and over {start, end} of KL(p^P || p^V)``, closed form for
Gaussians (:func:`kl_gaussian`), with the physical attributes of the flat garment, and
``K = sum_a nbar_a K_a`` with ``nbar_a`` the mean number of times action ``a`` occurs per
demonstration.

**Over the parse graph** (:func:`parse_graph_ketf`, what the study compares across scenes):
Eq. 8's product runs over the ``num(pg)`` nodes of a parse graph, the atomic actions in their
order, and each is grounded in the world as the actions before it left it. So

.. math:: K = E_{pg \\sim p(pg)} \\sum_{i=1}^{num(pg)} D(p^P(X_i | pg_{<i}) || p^V(X_i))

with ``p(pg)`` the learned T-AOG's distribution over its parse graphs
(``learner.pcfg.language``). The physical attributes of the i-th action are those of the
physical garment *after the physical folds of the actions before it* (:func:`fold_pieces`): its
grasp is the keypoint while cloth still lies within ``SNAP_RADIUS`` of it, else the nearest
point of the folded garment (a hem corner after the sides were folded in: the rule the virtual
demonstrator and the robot's grasp follow too), and its landing is that grasp mirrored about
the fold line. The virtual attribute of an action is the same at every position (the learner
pools an action's demonstrations). This needs the physical outline; without one, the flat
garment's attributes are used.

**The variance floor.** The virtual attribute's covariance is floored by the physical one:
``Sigma_V' = Sigma_V + sigma_m^2 I`` (:func:`floored`), i.e. ``p^V`` convolved with the
physical realisation noise ``N(0, sigma_m^2 I)``. Justification: a learned point acts on the
physical garment only through a robot that places it, and perceives the garment, to within
``sigma_m``; two attribute distributions closer than that are indistinguishable in the
physical world. Without the floor a scene whose points are pre-defined (scene D's landings:
every demonstration the same point, a covariance of the learner's 1 mm^2 regulariser) has a
KL of about ``d^2 / (2 mm^2) + 94`` nats for an offset ``d`` (against a 1 cm physical spread):
hundreds to thousands of nats that measure the regulariser, not the transfer. With the floor a
narrow ``p^V`` (``Sigma_V << sigma_m^2``) gives ``d^2 / (2 sigma_m^2)``, the squared offset in
units of the robot's own precision, and a broad one is barely changed, so the numbers mean the
same thing in every scene.

The physical side is **plain data** (:func:`physical_from_dict`), so the learner never imports
``robot/``: ``{"name", "keypoints": {name: [x, y]}, "roles": {name: role}, "folds": [{"grasp":
[...], "line": [[x0, y0], [x1, y1]]}], "outline": [[x, y], ...] (optional), "sigma_m"}``
(docs/model.md). ``teleop learn --physical GARMENT.json`` reads it from a file, the study builds
it from the robot's garment (``replay.physical.physical_description``).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from teleop_aog.learner.errors import LearnerError
from teleop_aog.utils.geometry import points_in_polygon

DEFAULT_SIGMA_M = 0.01
#: A grasp aims at the keypoint while the garment lies within this distance of it (m), else
#: at the nearest point of the garment (the virtual demonstrator's and the robot's rule).
SNAP_RADIUS = 0.03


def kl_gaussian(mu_p: np.ndarray, cov_p: np.ndarray, mu_v: np.ndarray, cov_v: np.ndarray) -> float:
    """Closed-form ``KL(N(mu_p, cov_p) || N(mu_v, cov_v))`` in nats: the ``D`` of Eq. 4-6 for Gaussians.

    ``0.5 [tr(S_v^-1 S_p) + (mu_v - mu_p)^T S_v^-1 (mu_v - mu_p) - k + ln(|S_v| / |S_p|)]``
    with ``k`` the dimension (2 on the table plane).
    """
    mu_p, mu_v = np.asarray(mu_p, float), np.asarray(mu_v, float)
    cov_p, cov_v = np.asarray(cov_p, float), np.asarray(cov_v, float)
    k = mu_p.shape[0]
    inv_v = np.linalg.inv(cov_v)
    d = mu_v - mu_p
    _, logdet_v = np.linalg.slogdet(cov_v)
    _, logdet_p = np.linalg.slogdet(cov_p)
    return float(0.5 * (np.trace(inv_v @ cov_p) + d @ inv_v @ d - k + logdet_v - logdet_p))


@dataclass(frozen=True)
class PhysicalFold:
    """A fold of the physical garment: the keypoints it grasps and its fold line (garment frame, m)."""

    grasp: tuple[str, ...]
    line: tuple[tuple[float, float], tuple[float, float]]

    def landing(self, point: np.ndarray) -> np.ndarray:
        """``point`` mirrored about the fold line (where a grasped point is laid down)."""
        (x0, y0), (x1, y1) = self.line
        a, d = np.array([x0, y0]), np.array([x1 - x0, y1 - y0])
        foot = a + np.dot(np.asarray(point) - a, d) / np.dot(d, d) * d
        return 2 * foot - np.asarray(point)


@dataclass(frozen=True)
class PhysicalGarment:
    """The physical garment's task-related attributes (garment frame, m)."""

    name: str
    keypoints: dict[str, np.ndarray]
    roles: dict[str, str] = field(default_factory=dict)
    folds: tuple[PhysicalFold, ...] = ()
    sigma_m: float = DEFAULT_SIGMA_M
    outline: np.ndarray | None = None  # (K, 2) counter-clockwise polygon, or None

    def fold_for(self, keypoints) -> PhysicalFold | None:
        """The fold that grasps exactly ``keypoints`` (any order), or None."""
        key = tuple(sorted(keypoints))
        return next((f for f in self.folds if tuple(sorted(f.grasp)) == key), None)

    def keypoint_for(self, virtual_name: str, virtual_role: str | None) -> str | None:
        """The physical keypoint with the virtual one's role (else the same name), or None."""
        if virtual_role is not None:
            for name, role in self.roles.items():
                if role == virtual_role:
                    return name
        return virtual_name if virtual_name in self.keypoints else None


def physical_from_dict(obj: dict, where: str = "physical garment") -> PhysicalGarment:
    """Validate and decode the plain-data physical description (module docstring)."""
    try:
        keypoints = {str(k): np.asarray(v, dtype=float)[:2] for k, v in obj["keypoints"].items()}
        folds = tuple(
            PhysicalFold(tuple(str(g) for g in f["grasp"]), (tuple(map(float, f["line"][0])), tuple(map(float, f["line"][1]))))
            for f in obj.get("folds", [])
        )
        sigma = float(obj.get("sigma_m", DEFAULT_SIGMA_M))
        outline = None if obj.get("outline") is None else np.asarray(obj["outline"], dtype=float).reshape(-1, 2)
    except (KeyError, TypeError, ValueError, IndexError, AttributeError) as exc:
        raise LearnerError(f"{where}: malformed physical garment ({type(exc).__name__}: {exc})") from None
    if not keypoints or sigma <= 0:
        raise LearnerError(f"{where}: expected keypoints and sigma_m > 0")
    if outline is not None and len(outline) < 3:
        raise LearnerError(f"{where}: an outline needs at least 3 points, got {len(outline)}")
    roles = {str(k): str(v) for k, v in obj.get("roles", {}).items()}
    return PhysicalGarment(str(obj.get("name", "")), keypoints, roles, folds, sigma, outline)


def uninformative(size: tuple[float, float]) -> tuple[np.ndarray, np.ndarray]:
    """The virtual attribute of a part without grasp points: mean 0 (the garment's centre), ``diag(w^2/12, l^2/12)``."""
    w, l = size
    return np.zeros(2), np.diag([w * w / 12.0, l * l / 12.0])


@dataclass(frozen=True)
class ActionKETF:
    """One action's KETF ``value`` (nats), its KL terms, and its parts without a physical counterpart."""

    label: str
    value: float
    terms: dict[str, float]  # "<keypoint>.start" / "<keypoint>.end" -> KL
    unmatched: tuple[str, ...] = ()


def action_ketf(label: str, parts: dict, virtual_roles: dict[str, str], virtual_size: tuple[float, float], physical: PhysicalGarment) -> ActionKETF:
    """KETF of one action, ``K_a``: the sum of KL(p^P || p^V) over its parts' start and end (module docstring).

    Parameters
    ----------
    parts : dict
        keypoint -> ``{"start": {"mean", "cov"} | None, "end": ... | None}`` as in model.json;
        None (or a missing entry) stands for the uninformative Gaussian over the garment.
    virtual_roles : dict
        The virtual garment's keypoint -> role, to find the physical counterparts.
    virtual_size : (w, l)
        The virtual garment's size (m), for the uninformative Gaussian.
    physical : PhysicalGarment

    Returns
    -------
    ActionKETF
        ``terms`` has ``"<keypoint>.start"`` for every part with a counterpart and
        ``"<keypoint>.end"`` where a physical fold grasps the action's keypoints.
    """
    sigma2 = physical.sigma_m**2 * np.eye(2)
    mapped = {kp: physical.keypoint_for(kp, virtual_roles.get(kp)) for kp in parts}
    grasp = tuple(sorted(p for p in mapped.values() if p is not None))
    fold = next((f for f in physical.folds if tuple(sorted(f.grasp)) == grasp), None)
    terms, unmatched = {}, []
    for kp, stats in parts.items():
        pkp = mapped[kp]
        if pkp is None:
            unmatched.append(kp)
            continue
        p_start = physical.keypoints[pkp]
        targets = {"start": p_start}
        if fold is not None:
            targets["end"] = fold.landing(p_start)
        for which, mu_p in targets.items():
            g = stats.get(which) if stats else None
            if g is None:
                mu_v, cov_v = uninformative(virtual_size)
            else:
                mu_v, cov_v = np.asarray(g["mean"], float), np.asarray(g["cov"], float)
            terms[f"{kp}.{which}"] = kl_gaussian(mu_p, sigma2, mu_v, cov_v)
    return ActionKETF(label, float(sum(terms.values())), terms, tuple(unmatched))


def total_ketf(per_action: dict[str, float], mean_counts: dict[str, float]) -> float:
    """``K = sum_a nbar_a K_a``: the expected KETF of one parse graph (Eq. 10 over ``num(pg)``).

    ``mean_counts`` gives ``nbar_a``, the mean number of times action ``a`` occurs per
    demonstration; an action without one counts 0 times.
    """
    return float(sum(mean_counts.get(a, 0.0) * k for a, k in per_action.items()))


# -- the KETF over the parse graph -----------------------------------------------------------


def floored(cov_v: np.ndarray, sigma_m: float) -> np.ndarray:
    """The variance floor (module docstring): ``cov_v + sigma_m^2 I``."""
    cov = np.asarray(cov_v, dtype=float)
    return cov + sigma_m**2 * np.eye(cov.shape[0])


def clip_half_plane(polygon: np.ndarray, line, keep_sign: float) -> np.ndarray:
    """Sutherland-Hodgman: the part of ``polygon`` (K, 2) on the side of ``line`` (two points)
    whose signed side (:meth:`PhysicalFold.side` convention) has the sign of ``keep_sign``."""
    (x0, y0), (x1, y1) = line
    poly = np.asarray(polygon, dtype=float)
    side = (x1 - x0) * (poly[:, 1] - y0) - (y1 - y0) * (poly[:, 0] - x0)
    keep = side * np.sign(keep_sign) >= 0
    out = []
    for i in range(len(poly)):
        j = (i + 1) % len(poly)
        if keep[i]:
            out.append(poly[i])
        if keep[i] != keep[j]:
            t = side[i] / (side[i] - side[j])
            out.append(poly[i] + t * (poly[j] - poly[i]))
    return np.array(out).reshape(-1, 2)


def fold_pieces(pieces: list[np.ndarray], fold: PhysicalFold, grasp) -> list[np.ndarray]:
    """An ideal fold of a (possibly already folded) flat garment given as polygon ``pieces``:
    every piece's part on ``grasp``'s side of the fold line is mirrored about it (a rigid
    flip, no drape), the rest stays."""
    (x0, y0), (x1, y1) = fold.line
    g = np.asarray(grasp, dtype=float)
    sign = (x1 - x0) * (g[1] - y0) - (y1 - y0) * (g[0] - x0)
    out = []
    for piece in pieces:
        stay = clip_half_plane(piece, fold.line, -sign)
        move = clip_half_plane(piece, fold.line, sign)
        if len(stay) >= 3:
            out.append(stay)
        if len(move) >= 3:
            out.append(np.array([fold.landing(q) for q in move])[::-1])
    return out


def _nearest_on_boundary(point: np.ndarray, polygon: np.ndarray) -> np.ndarray:
    a, b = polygon, np.roll(polygon, -1, axis=0)
    ab = b - a
    t = np.clip(((point - a) * ab).sum(axis=1) / np.maximum((ab * ab).sum(axis=1), 1e-18), 0.0, 1.0)
    closest = a + t[:, None] * ab
    return closest[int(np.argmin(np.linalg.norm(closest - point, axis=1)))]


def grasp_point(pieces: list[np.ndarray], keypoint, radius: float = SNAP_RADIUS) -> np.ndarray:
    """Where ``keypoint`` is picked up on the garment ``pieces``: the keypoint while the garment
    lies within ``radius`` of it, else the nearest point of the garment."""
    kp = np.asarray(keypoint, dtype=float)
    if any(points_in_polygon(kp.reshape(1, 2), piece)[0] for piece in pieces):
        return kp
    nearest = [_nearest_on_boundary(kp, piece) for piece in pieces]
    best = min(nearest, key=lambda q: float(np.linalg.norm(q - kp)))
    return kp if np.linalg.norm(best - kp) <= radius else best


@dataclass(frozen=True)
class ParseGraphKETF:
    """The KETF over the parse graph (module docstring), nats: ``total`` K; ``per_action``
    each action's expected contribution to it (summed over its positions and weighted by the
    parse graphs' probabilities); ``per_parse`` K of each parse graph with its probability;
    ``mean_actions`` E[num(pg)]; ``floor_m`` the variance floor's sigma; ``stateful`` whether
    the physical attributes followed the folded garment (an outline was given)."""

    total: float
    per_action: dict[str, float]
    per_parse: tuple[tuple[tuple[str, ...], float, float], ...]
    mean_actions: float
    floor_m: float
    stateful: bool
    unmatched: tuple[str, ...] = ()


def _virtual(g: dict | None, size: tuple[float, float], floor_m: float) -> tuple[np.ndarray, np.ndarray]:
    mu, cov = uninformative(size) if g is None else (np.asarray(g["mean"], float), np.asarray(g["cov"], float))
    return mu, floored(cov, floor_m)


def parse_graph_ketf(parts: dict[str, dict], language: dict[tuple[str, ...], float], virtual_roles: dict[str, str],
                     virtual_size: tuple[float, float], physical: PhysicalGarment, floor_m: float | None = None) -> ParseGraphKETF:
    """The KETF over the parse graph with the variance floor (module docstring).

    Parameters
    ----------
    parts : dict
        label -> {keypoint -> ``{"start": {"mean", "cov"} | None, "end": ... | None}``}, the
        learned Gaussians as in model.json (None: the uninformative Gaussian).
    language : dict
        The T-AOG's parse graphs as action sequences -> probability (``learner.pcfg.language``);
        renormalised over the sequences given.
    virtual_roles, virtual_size
        The virtual garment's keypoint roles and size (m).
    physical : PhysicalGarment
    floor_m : float, optional
        The floor's standard deviation (m); default ``physical.sigma_m``.

    Raises
    ------
    LearnerError
        An empty language, or a parse graph naming an action ``parts`` has no knowledge of.
    """
    floor = physical.sigma_m if floor_m is None else float(floor_m)
    mass = float(sum(language.values()))
    if not language or mass <= 0:
        raise LearnerError("parse_graph_ketf: the T-AOG has no complete parse graph")
    sigma2 = physical.sigma_m**2 * np.eye(2)
    stateful = physical.outline is not None
    per_action: dict[str, float] = {}
    per_parse, unmatched = [], set()
    mean_actions = 0.0
    for seq, prob in sorted(language.items()):
        w = prob / mass
        pieces = [physical.outline] if stateful else []
        k_pg = 0.0
        for label in seq:
            if label not in parts:
                raise LearnerError(f"parse_graph_ketf: the parse graph names {label!r}, which has no knowledge")
            mapped = {kp: physical.keypoint_for(kp, virtual_roles.get(kp)) for kp in parts[label]}
            unmatched.update(kp for kp, pkp in mapped.items() if pkp is None)
            fold = physical.fold_for([p for p in mapped.values() if p is not None])
            d_a, grasps = 0.0, []
            for kp, stats in parts[label].items():
                pkp = mapped[kp]
                if pkp is None:
                    continue
                q = grasp_point(pieces, physical.keypoints[pkp]) if stateful else physical.keypoints[pkp]
                grasps.append(q)
                targets = {"start": q} if fold is None else {"start": q, "end": fold.landing(q)}
                for which, mu_p in targets.items():
                    mu_v, cov_v = _virtual((stats or {}).get(which), virtual_size, floor)
                    d_a += kl_gaussian(mu_p, sigma2, mu_v, cov_v)
            if stateful and fold is not None and grasps:
                pieces = fold_pieces(pieces, fold, grasps[0])
            k_pg += d_a
            per_action[label] = per_action.get(label, 0.0) + w * d_a
        per_parse.append((tuple(seq), float(w), float(k_pg)))
        mean_actions += w * len(seq)
    total = float(sum(w * k for _, w, k in per_parse))
    return ParseGraphKETF(total, per_action, tuple(per_parse), float(mean_actions), floor, stateful, tuple(sorted(unmatched)))
