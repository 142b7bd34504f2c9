"""The physical garment as plain data for the learner's KETF (:mod:`learner.ketf`, docs/model.md):
a *score* of knowledge against the robot's garment, kept apart from :mod:`replay.plan`, which
never reads a garment's folds."""

from __future__ import annotations

from teleop_aog.robot.garments import Garment


def physical_description(garment: Garment, sigma_m: float = 0.01) -> dict:
    """The physical garment as the plain data the learner's KETF takes (docs/model.md):
    ``robot.garments.Garment`` field by field (its outline too, for the parse-graph KETF of
    :func:`learner.ketf.parse_graph_ketf`), with the physical attributes' spread."""
    return {
        "name": garment.name,
        "keypoints": {k: list(v) for k, v in garment.keypoints.items()},
        "roles": dict(garment.roles),
        "folds": [{"grasp": list(f.grasp), "line": [list(f.line[0]), list(f.line[1])]} for f in garment.folds],
        "outline": [list(p) for p in garment.outline],
        "sigma_m": sigma_m,
    }
