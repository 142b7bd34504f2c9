"""The paper's Section V in simulation (``teleop study``): scenes A-F demonstrated by the
synthetic demonstrator, learned, executed on the simulated Baxter, and judged with statistics
(:mod:`.experiment`, :mod:`.results`, :mod:`.stats`, :mod:`.report`); and ``teleop demo``, the
whole pipeline on the embedded fixtures (:mod:`.demo`).

Drives fixtures, recorder, learner, robot and replay from above; only the front door
imports it.
"""
