"""The rig's error root: anything raised as a RigError is bad input (exit 2)."""


class RigError(Exception):
    """Bad input to the rig: a calibration it cannot solve, a page message it cannot take, bad options."""
