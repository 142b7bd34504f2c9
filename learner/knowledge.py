"""The learned knowledge as plain dataclasses: what ``model.json`` holds (docs/model.md).

:class:`Model` is the learner's product and replay's input; :mod:`learner.model` turns it into
JSON and back. Positions are in the garment frame of the demonstrated (virtual) garment, m.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from teleop_aog.learner.aog import AOG
from teleop_aog.learner.atomic import Gaussian2
from teleop_aog.learner.causal import CausalEntry

#: How each scene's trajectory is obtained, by SceneInfo.features.trajectory (DESIGN.md table).
TRAJECTORY_KINDS = {
    "none": "default_carry",  # B, C: grasp points only -> straight line with a default lift
    "predefined": "straight",  # D: the pre-defined straight line start-mean -> end-mean
    "estimated": "straight",  # E: the straight line estimated from the grasp points
    "full": "weighted_mean",  # F: Eq. 15 over the recorded hand paths
}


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
