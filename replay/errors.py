"""Replay's error root: anything raised as a ReplayError is bad input (exit 2)."""


class ReplayError(Exception):
    """Bad input to replay: a model it cannot execute, a recording it cannot follow, bad options."""
