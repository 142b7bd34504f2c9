"""What a person sees: rerun logging of replays (:mod:`.rerun_log`: the one object everything logs
to rerun through; :mod:`.replay_log`: a replay's robot, cloth, paths, fluents and AOG),
inspection of recordings and models (:mod:`.inspect`), and Baxter's meshes made readable for
rerun (:mod:`.meshes`).

Imports learner, recorder, robot and utils; replay and the study log through it.
"""
