"""The study's error root: anything raised as a StudyError is bad input (exit 2)."""


class StudyError(Exception):
    """Bad input to the study or the demo: an option out of range, a results file it cannot read."""
