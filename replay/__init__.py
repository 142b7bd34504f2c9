"""Where the pipeline meets the user: executing learned knowledge and raw recordings on the
robot, rerun logging, inspection, the six-scene study, and ``teleop demo``.

Imports learner, recorder, robot and fixtures; nothing imports replay but the front door.
"""
