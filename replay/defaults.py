"""The live replay's choices and defaults that ``teleop replay --help`` shows, in a module that
imports nothing: the verb's parser reads them here so that ``--help`` loads neither numpy nor
the robot (``replay.live`` uses the same names)."""

#: What engages an arm: the grip held, a button (A/X) toggling, or off (absolute).
CLUTCHES = ("grip", "button", "off")
#: What closes the gripper.
GRIPPERS = ("trigger", "grip")
#: The live cloth's target node count (131 on the towel): a cloth whose step fits the 1/120 s
#: control cycle, which the offline default's (252 nodes) does not (the step times:
#: docs/benchmarks.md "Robot and live control", docs/replay.md "Live teleoperation").
LIVE_NODES = 120
