"""Learning bi-level knowledge from recorded episodes (the paper's Sections III-IV):
segmentation into atomic actions, T-AOG induction and Earley prediction, per-action
Gaussians and mean trajectories, scale theta and KETF, and ``model.json``.

Reads recordings through ``recorder``; knows nothing of pybullet, the robot or replay.
"""
