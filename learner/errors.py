"""The learner's error root: anything raised as a LearnerError is bad input (exit 2)."""


class LearnerError(Exception):
    """Bad input to the learner (unreadable episodes, no actions, unknown labels, bad model)."""
