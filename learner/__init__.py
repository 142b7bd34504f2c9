"""Learning bi-level knowledge from recorded episodes (the paper's Sections III-IV):
segmentation into atomic actions, T-AOG induction and Earley prediction, per-action
Gaussians and mean trajectories, scale theta and KETF, ``model.json``, and the held-out
evaluation against a memorising baseline (docs/learning.md).

Reads recordings through ``recorder``; knows nothing of pybullet, the robot or replay.
"""
