"""Replay's error root: anything raised as a ReplayError is bad input (exit 2)."""


class ReplayError(Exception):
    """Bad input to replay, inspection or the study."""
