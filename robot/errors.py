"""The robot's error root: anything raised as a RobotError is bad input or an impossible
request (exit 2): unknown garment, unreachable target, missing robot description."""


class RobotError(Exception):
    """A request the simulated robot cannot carry out, said in one line."""
