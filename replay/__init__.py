"""Executing knowledge and recordings on the robot: a learned model open and closed loop
(:mod:`.plan`, :mod:`.execute`, :mod:`.closed_loop`), a recorded teleop session at the
person's pace (:mod:`.teleop_replay`), a live rig (:mod:`.live`), faults behind the driver seam
(:mod:`.faults`), and the one entry that picks among them (:mod:`.run`).

Imports learner, recorder, robot, viewer and utils; nothing imports replay but the study and
the front door.
"""
