"""Low-level knowledge of atomic actions (the paper's Section IV-B), as pure functions.

- :func:`fit_gaussian` - the 2-D Gaussian of grasp (start) or landing (end) points on the
  table plane, Eq. 13; :func:`gaussian_pdf` evaluates it.
- :func:`interpolate_trajectory` - IV-B-2: insert the midpoint of the largest gap, repeatedly,
  until a trajectory has ``n_max`` points.
- :func:`trajectory_weights` - Eq. 14 and the normalisation of Eq. 15.
- :func:`weighted_mean_trajectory` - Eq. 15.
- :func:`scale_theta` - Eq. 12, the ratio of projected lengths of the physical and virtual
  scale vectors.
- :func:`map_trajectory` - Eq. 16, ``T^P = theta T^V``.
- :func:`straight_trajectory`, :func:`default_carry` - the trajectories of scenes that do
  not record one (D and E: a straight line; B and C: a lifted default carry).

All positions are in the garment frame (metres); arrays are float64.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

#: Variance floor (m^2) added to fitted covariances: a 1 mm standard deviation, so a Gaussian
#: fitted to identical points (or to one point) stays a proper density.
COV_FLOOR_M2 = 1e-6


@dataclass(frozen=True)
class Gaussian2:
    """A 2-D Gaussian on the table plane: ``mean`` (2,) m, ``cov`` (2, 2) m^2, ``n`` samples."""

    mean: np.ndarray
    cov: np.ndarray
    n: int


def fit_gaussian(points: np.ndarray, floor: float = COV_FLOOR_M2) -> Gaussian2:
    """Fit Eq. 13's Gaussian to points projected on the table plane.

    Parameters
    ----------
    points : (N, 2) or (N, 3) array
        Grasp or landing points; only x and y (the table plane) are used.
    floor : float
        Added to the covariance diagonal (m^2), see :data:`COV_FLOOR_M2`.

    Returns
    -------
    Gaussian2
        ``mean`` = sample mean, ``cov`` = unbiased sample covariance (zero for N = 1) plus
        ``floor * I``.
    """
    xy = np.asarray(points, dtype=float)[:, :2]
    if len(xy) == 0:
        raise ValueError("fit_gaussian: expected at least one point, got 0")
    mean = xy.mean(axis=0)
    cov = np.cov(xy.T, ddof=1) if len(xy) > 1 else np.zeros((2, 2))
    return Gaussian2(mean=mean, cov=np.asarray(cov).reshape(2, 2) + floor * np.eye(2), n=len(xy))


def gaussian_pdf(points: np.ndarray, g: Gaussian2) -> np.ndarray:
    """Eq. 13: ``p(q) = exp(-0.5 (q - mu)^T S^-1 (q - mu)) / (2 pi sqrt|S|)`` for (N, 2+) points."""
    d = np.atleast_2d(np.asarray(points, dtype=float))[:, :2] - g.mean
    inv = np.linalg.inv(g.cov)
    mahal = np.einsum("ni,ij,nj->n", d, inv, d)
    return np.exp(-0.5 * mahal) / (2.0 * np.pi * np.sqrt(np.linalg.det(g.cov)))


def interpolate_trajectory(points: np.ndarray, n_max: int) -> np.ndarray:
    """IV-B-2: grow a trajectory to ``n_max`` points by midpoint insertion, exactly as the paper.

    Repeat ``n_max - n`` times: (i) find the neighbouring points q_j, q_{j+1} with the largest
    distance (the first such pair on ties); (ii) insert ``(q_j + q_{j+1}) / 2`` between them.

    Parameters
    ----------
    points : (n, D) array, n >= 2
    n_max : int, >= n

    Returns
    -------
    (n_max, D) array; the original points are kept, in order.
    """
    traj = [np.asarray(p, dtype=float) for p in np.asarray(points, dtype=float)]
    if len(traj) < 2:
        raise ValueError(f"interpolate_trajectory: expected at least 2 points, got {len(traj)}")
    if n_max < len(traj):
        raise ValueError(f"interpolate_trajectory: n_max {n_max} < trajectory length {len(traj)}")
    gaps = [float(np.linalg.norm(b - a)) for a, b in zip(traj, traj[1:])]
    for _ in range(n_max - len(traj)):
        j = int(np.argmax(gaps))
        mid = 0.5 * (traj[j] + traj[j + 1])
        traj.insert(j + 1, mid)
        half = gaps[j] / 2.0
        gaps[j : j + 1] = [half, half]
    return np.array(traj)


def trajectory_weights(starts: np.ndarray, ends: np.ndarray, g_start: Gaussian2, g_end: Gaussian2) -> np.ndarray:
    """Eq. 14-15 weights of the demonstrated trajectories.

    ``p(T_i) = 1/2 (p(q_i^start) + p(q_i^end))`` with the Eq. 13 densities of the start and end
    Gaussians (Eq. 14), normalised ``w_i = p(T_i) / sum_i p(T_i)`` (Eq. 15). If every density
    underflows to 0 the weights are uniform.

    Parameters
    ----------
    starts, ends : (N, 2+) arrays, the trajectories' start and end points.
    """
    p = 0.5 * (gaussian_pdf(starts, g_start) + gaussian_pdf(ends, g_end))
    total = p.sum()
    if not np.isfinite(total) or total <= 0.0:
        return np.full(len(p), 1.0 / len(p))
    return p / total


def weighted_mean_trajectory(trajectories: list[np.ndarray], weights: np.ndarray) -> np.ndarray:
    """Eq. 15: ``T_hat = sum_i w_i T_i`` after interpolating every T_i to the longest length.

    Parameters
    ----------
    trajectories : list of (n_i, D) arrays
    weights : (N,) array summing to 1

    Returns
    -------
    (n_max, D) array.
    """
    n_max = max(len(t) for t in trajectories)
    stacked = np.stack([interpolate_trajectory(t, n_max) for t in trajectories])
    return np.einsum("i,inj->nj", np.asarray(weights, dtype=float), stacked)


def projected_length(scale_vector: np.ndarray, normal: np.ndarray = np.array([0.0, 0.0, 1.0])) -> float:
    """``L^Proj = q^scale . n``: the length of the scale vector projected on the table plane.

    ``n`` is the unit vector along the projection of ``q^scale`` on the plane with normal
    ``normal``, so ``L^Proj`` is the norm of that in-plane component (IV-B-1).
    """
    q = np.asarray(scale_vector, dtype=float)
    if q.shape[0] == 2:
        q = np.append(q, 0.0)
    nrm = np.asarray(normal, dtype=float) / np.linalg.norm(normal)
    in_plane = q - np.dot(q, nrm) * nrm
    length = float(np.linalg.norm(in_plane))
    if length == 0.0:
        return 0.0
    return float(np.dot(q, in_plane / length))


def scale_theta(virtual_scale: np.ndarray, physical_scale: np.ndarray, normal: np.ndarray = np.array([0.0, 0.0, 1.0])) -> float:
    """Eq. 12: ``theta = L^{P,Proj} / L^{V,Proj}``.

    Parameters
    ----------
    virtual_scale : (2,) or (3,) array
        ``q^{V,scale} = q^{V,e} - q^{V,s}``, end minus start of the virtual trajectory (m).
    physical_scale : (2,) or (3,) array
        ``q^{P,scale} = q^{P,e} - q^{P,s}`` on the physical garment (m).
    """
    lv = projected_length(virtual_scale, normal)
    if lv <= 0.0:
        raise ValueError("scale_theta: the virtual scale vector has no extent on the table plane")
    return projected_length(physical_scale, normal) / lv


def map_trajectory(trajectory_v: np.ndarray, theta: float, origin: np.ndarray | None = None) -> np.ndarray:
    """Eq. 16: ``T^P = theta T^V``, scaling about ``origin`` (default: the garment frame's).

    With the trajectory in the garment frame the origin is the garment's centre, so the
    transferred motion keeps its place on a garment ``theta`` times the size.
    """
    t = np.asarray(trajectory_v, dtype=float)
    o = np.zeros(t.shape[1]) if origin is None else np.asarray(origin, dtype=float)
    return o + theta * (t - o)


def straight_trajectory(start: np.ndarray, end: np.ndarray, n: int = 21) -> np.ndarray:
    """The straight line ``start -> end`` as ``n`` evenly spaced points (scenes D and E)."""
    s = np.linspace(0.0, 1.0, n)[:, None]
    return (1 - s) * np.asarray(start, dtype=float) + s * np.asarray(end, dtype=float)


def default_carry(start: np.ndarray, end: np.ndarray, n: int = 21, lift_ratio: float = 0.25) -> np.ndarray:
    """The default carry of scenes B and C, which record no trajectory.

    A straight line ``start -> end`` in the table plane, lifted by a half-sine of height
    ``lift_ratio * |end - start|`` (0.25: half the fold radius, the flat half-ellipse that
    folded cloth without dragging it, docs/robot.md "Cloth").
    """
    line = straight_trajectory(start, end, n)
    if line.shape[1] < 3:
        line = np.column_stack([line, np.zeros(n)])
    span = float(np.linalg.norm(np.asarray(end)[:2] - np.asarray(start)[:2]))
    line[:, 2] += lift_ratio * span * np.sin(np.linspace(0.0, np.pi, n))
    return line
