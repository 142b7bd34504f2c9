"""The physical side, simulated: garment definitions (pure data), Baxter in pybullet, IK,
ruckig jerk-limited motion, the cloth, and fold metrics, behind a small ``Driver`` seam.

Knows nothing of MCAP, zenoh, the learner or replay. ``robot.garments`` imports no pybullet.
"""
