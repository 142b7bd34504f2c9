"""The recorder's error root: anything raised as a RecorderError is bad input (exit 2)."""


class RecorderError(Exception):
    """Bad input to the recording path: say which file or key, and what is wrong with it."""
