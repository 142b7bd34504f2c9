"""Figures like the paper's Fig. 3 (grasp points, Gaussians, trajectories) and Fig. 5 (AOG).

Matplotlib with the Agg backend (no display needed). :func:`write_figures` writes
``<scene>_grasp_points.png``, ``<scene>_trajectories.png`` and ``<scene>_aog.png``. Everything
drawn comes from the :class:`~learner.model.Model` (the raw points and paths from
``model.demos``), so a model just learned and the same model loaded from ``model.json`` give
the same figures.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from teleop_aog.learner.aog import AOG
from teleop_aog.learner.model import Model
from teleop_aog.learner.segment import Part


def _ellipse(ax, mean, cov, color, n_sd=2.0) -> None:
    from matplotlib.patches import Ellipse

    vals, vecs = np.linalg.eigh(np.asarray(cov))
    angle = np.degrees(np.arctan2(vecs[1, 1], vecs[0, 1]))
    w, h = 2 * n_sd * np.sqrt(vals[1]), 2 * n_sd * np.sqrt(vals[0])
    ax.add_patch(Ellipse(mean, w, h, angle=angle, fill=False, color=color, lw=1.5))


def _garment_outline(ax, model: Model) -> None:
    outline = model.garment.outline
    if outline:
        pts = np.array(list(outline) + [outline[0]])
        ax.plot(pts[:, 0], pts[:, 1], color="0.6", lw=1)
    for name, (x, y) in model.garment.keypoints.items():
        ax.plot(x, y, "k+", ms=6)
        ax.annotate(name, (x, y), fontsize=6, color="0.3")


def _demonstrated(model: Model, label: str, keypoint: str) -> list[Part]:
    """Every demonstration's part of action ``label`` that grasped ``keypoint``."""
    return [p for demo in model.demos for a in demo.actions if a.label == label for p in a.parts if p.keypoint == keypoint]


def grasp_points_figure(model: Model, path: Path) -> None:
    """Fig. 3a/c/d: raw start (o) and end (x) points per part with 2-sd Gaussian ellipses."""
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 6))
    _garment_outline(ax, model)
    colors = plt.cm.tab10.colors
    for i, (label, ak) in enumerate(sorted(model.actions.items())):
        color = colors[i % len(colors)]
        for kp, pk in ak.parts.items():
            parts = _demonstrated(model, label, kp)
            starts = [p.start for p in parts if p.start is not None]
            ends = [p.end for p in parts if p.end is not None]
            if starts:
                s = np.array(starts)
                ax.scatter(s[:, 0], s[:, 1], s=8, marker="o", color=color, alpha=0.5)
            if ends:
                e = np.array(ends)
                ax.scatter(e[:, 0], e[:, 1], s=10, marker="x", color=color, alpha=0.5)
            if pk.start is not None:
                _ellipse(ax, pk.start.mean, pk.start.cov, color)
                _ellipse(ax, pk.end.mean, pk.end.cov, color)
        ax.plot([], [], color=color, label=label)
    ax.set_aspect("equal")
    ax.set_xlabel("x (m, garment frame)")
    ax.set_ylabel("y (m)")
    ax.set_title(f"Scene {model.scene}: grasp (o) and landing (x) points, 2-sd Gaussians (Eq. 13)")
    ax.legend(fontsize=7, loc="lower right")
    fig.savefig(path, dpi=110)
    plt.close(fig)


def trajectories_figure(model: Model, path: Path) -> None:
    """Fig. 3b/e: raw hand paths (thin) and the estimated trajectory (thick), x-y and x-z."""
    import matplotlib.pyplot as plt

    fig, (ax, az) = plt.subplots(1, 2, figsize=(11, 5))
    _garment_outline(ax, model)
    colors = plt.cm.tab10.colors
    for i, (label, ak) in enumerate(sorted(model.actions.items())):
        color = colors[i % len(colors)]
        for kp, pk in ak.parts.items():
            for p in _demonstrated(model, label, kp):
                if p.path is not None:
                    ax.plot(p.path[:, 0], p.path[:, 1], color=color, lw=0.4, alpha=0.4)
                    az.plot(p.path[:, 0], p.path[:, 2], color=color, lw=0.4, alpha=0.4)
            if pk.trajectory is not None:
                t = pk.trajectory
                ax.plot(t[:, 0], t[:, 1], color=color, lw=2.5, label=f"{label}/{kp} ({pk.trajectory_kind})")
                az.plot(t[:, 0], t[:, 2], color=color, lw=2.5)
    ax.set_aspect("equal")
    ax.set_title(f"Scene {model.scene}: raw (thin) and estimated (thick) trajectories")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    az.set_xlabel("x (m)")
    az.set_ylabel("height z (m)")
    if ax.get_legend_handles_labels()[0]:
        ax.legend(fontsize=6, loc="lower right")
    fig.savefig(path, dpi=110)
    plt.close(fig)


def tree_layout(aog: AOG) -> list[tuple[str, float, float, int | None, float | None]]:
    """The AOG unfolded as a tree for drawing: (node id, x, y, parent index, branch probability)
    rows, leaves one unit apart, each parent above the mean of its children, depth down.

    A node shared by several parents (a reused sub-task) is drawn under each of them. The
    figure here and the rerun AOG view (``viewer.inspect.aog_graph_nodes``) both use it.
    """
    rows: list = []
    next_x = [0.0]

    def place(nid: str, depth: int, parent: int | None, prob: float | None) -> float:
        index = len(rows)
        rows.append([nid, 0.0, -float(depth), parent, prob])
        node = aog.nodes[nid]
        if not node.children:
            x = next_x[0]
            next_x[0] += 1.0
        else:
            probs = node.probabilities if node.kind == "or" else [None] * len(node.children)
            xs = [place(c, depth + 1, index, p) for c, p in zip(node.children, probs)]
            x = sum(xs) / len(xs)
        rows[index][1] = x
        return x

    place(aog.root, 0, None, None)
    return [tuple(r) for r in rows]


def aog_figure(model: Model, path: Path) -> None:
    """Fig. 5-like: the T-AOG, And-nodes as boxes, Or-nodes as ellipses, branch probabilities."""
    import matplotlib.pyplot as plt

    aog = model.aog
    rows = tree_layout(aog)
    width = max(6.0, 1.2 * (max(r[1] for r in rows) + 1))
    fig, ax = plt.subplots(figsize=(width, 1.4 * (1 - min(r[2] for r in rows)) + 1))
    for nid, x, y, parent, p in rows:
        if parent is None:
            continue
        _, x0, y0, _, _ = rows[parent]
        ax.plot([x0, x], [y0, y], color="0.5", lw=1, zorder=1)
        if p is not None:
            ax.text(0.4 * x0 + 0.6 * x, 0.4 * y0 + 0.6 * y, f"{p:.2f}", fontsize=8, color="tab:red", ha="center", zorder=3)
    for nid, x, y, _, _ in rows:
        node = aog.nodes[nid]
        if node.kind == "terminal":
            text, style = node.label.replace("+", "+\n"), dict(boxstyle="round", fc="lightyellow")
        elif node.kind == "or":
            text, style = f"OR\n{nid}", dict(boxstyle="ellipse", fc="lightblue")
        else:
            text, style = ("skip" if not node.children else f"AND\n{nid}"), dict(boxstyle="square", fc="lightgreen")
        ax.text(x, y, text, ha="center", va="center", fontsize=7, bbox=style, zorder=2)
    ax.set_axis_off()
    ax.set_title(f"Scene {model.scene}: T-AOG with Or-branch probabilities (MLE, IV-A-4)")
    ax.margins(0.1)
    fig.savefig(path, dpi=110, bbox_inches="tight")
    plt.close(fig)


def write_figures(model: Model, out_dir: str | Path) -> list[Path]:
    """Write the scene's three PNGs into ``out_dir``; returns their paths."""
    import matplotlib

    matplotlib.use("Agg")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths = [out / f"{model.scene}_grasp_points.png", out / f"{model.scene}_trajectories.png", out / f"{model.scene}_aog.png"]
    grasp_points_figure(model, paths[0])
    trajectories_figure(model, paths[1])
    aog_figure(model, paths[2])
    return paths
