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

Per action (:func:`action_ketf`): ``K_a = sum over its parts and over {start, end} of
KL(p^P || p^V)``, closed form for Gaussians (:func:`kl_gaussian`). Total (:func:`total_ketf`):
``K = sum_a nbar_a K_a`` with ``nbar_a`` the mean number of times action ``a`` occurs per
demonstration: the expected KL of one parse graph's actions, i.e. Eq. 10 divided by
``num(pg)``.

The physical side is **plain data** (:func:`physical_from_dict`), so the learner never imports
``robot/``: ``{"name", "keypoints": {name: [x, y]}, "roles": {name: role}, "folds": [{"grasp":
[...], "line": [[x0, y0], [x1, y1]]}], "sigma_m"}`` (docs/model.md). ``teleop learn --physical
GARMENT.json`` reads it from a file, the study builds it from the robot's garment
(``replay.plan.physical_description``); both go through ``learner.learn.compute_ketf``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from teleop_aog.learner.errors import LearnerError

DEFAULT_SIGMA_M = 0.01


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
    except (KeyError, TypeError, ValueError, IndexError, AttributeError) as exc:
        raise LearnerError(f"{where}: malformed physical garment ({type(exc).__name__}: {exc})") from None
    if not keypoints or sigma <= 0:
        raise LearnerError(f"{where}: expected keypoints and sigma_m > 0")
    return PhysicalGarment(str(obj.get("name", "")), keypoints, {str(k): str(v) for k, v in obj.get("roles", {}).items()}, folds, sigma)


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
