"""KETF, the knowledge error transfer function (the paper's Eq. 4-10), as pure functions.

Which distributions. The task-related attributes (Eq. 5) of each atomic action are, per
grasped keypoint ("part"), its grasp point and its landing point on the table plane:

- **virtual** ``p^V``: the Eq. 13 Gaussians of the demonstrated start and end points, in the
  virtual garment's frame (``model.json`` ``actions.<label>.parts.<kp>.start/end``). A scene
  without grasp points (A) knows only which area was manipulated: its virtual attribute is
  the uninformative Gaussian over the garment (mean at its centre, covariance
  ``diag(w^2/12, l^2/12)``, moment-matched to a uniform over the garment's extent).
- **physical** ``p^P``: the physical garment's keypoint (and, for the end, its landing point:
  the keypoint mirrored about the fold line of the fold with the same label) with an
  isotropic uncertainty ``sigma_m`` (default 1 cm: where a robot perceives and places a point).
  The physical keypoint is the one with the same *role* as the virtual keypoint, so a model
  learned on one garment is scored against another.

The physical side is **plain data** (:func:`physical_from_dict`): the learner never imports
``robot/``. ``teleop learn --physical GARMENT.json`` passes it in; replay calls
:func:`ketf` with the robot's garment turned into the same dict (docs/model.md gives the format:
``{"name", "keypoints": {name: [x, y]}, "roles": {name: role}, "folds": [{"grasp": [...],
"line": [[x0, y0], [x1, y1]]}], "sigma_m"}``).

Per action (Eq. 4-5, attributes independent): ``K_a = sum over parts and over {start, end} of
KL(p^P || p^V)``, closed form for Gaussians. Total (Eq. 10, ``K = num(pg) E log(p^P/p^V)``):
``K = sum_a nbar_a K_a`` with ``nbar_a`` the mean number of times action ``a`` occurs per
demonstration, i.e. the expected KETF of one parse graph.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from teleop_aog.learner.errors import LearnerError

DEFAULT_SIGMA_M = 0.01


def kl_gaussian(mu_p: np.ndarray, cov_p: np.ndarray, mu_v: np.ndarray, cov_v: np.ndarray) -> float:
    """Closed-form ``KL(N(mu_p, cov_p) || N(mu_v, cov_v))`` in nats (Eq. 7 for Gaussians).

    ``0.5 [tr(S_v^-1 S_p) + (mu_v - mu_p)^T S_v^-1 (mu_v - mu_p) - k + ln(|S_v| / |S_p|)]``.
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
    """The scene-A virtual attribute: mean 0, ``diag(w^2/12, l^2/12)`` (module docstring)."""
    w, l = size
    return np.zeros(2), np.diag([w * w / 12.0, l * l / 12.0])


@dataclass(frozen=True)
class ActionKETF:
    label: str
    value: float
    terms: dict[str, float]  # "<keypoint>.start" / "<keypoint>.end" -> KL
    unmatched: tuple[str, ...] = ()


def action_ketf(label: str, parts: dict, virtual_roles: dict[str, str], virtual_size: tuple[float, float], physical: PhysicalGarment) -> ActionKETF:
    """KETF of one action: sum of KL(p^P || p^V) over its parts' start and end attributes.

    ``parts`` maps keypoint -> ``{"start": {"mean", "cov"} | None, "end": ... | None}`` as in
    model.json.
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
    """Eq. 10: ``K = sum_a nbar_a K_a`` (expected KETF of one parse graph)."""
    return float(sum(mean_counts.get(a, 0.0) * k for a, k in per_action.items()))
