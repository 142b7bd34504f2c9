"""Recording path: schemas, the zenoh bridge, streaming a recording, the MCAP recorder,
reading and recovering files.

Knows nothing of the learner, the robot or replay.
"""
