"""The export's error root: anything raised as an ExportError is bad input (exit 2)."""


class ExportError(Exception):
    """Bad input to an export: say which file, and what is wrong with it."""
