"""The viewer's error root: anything raised as a ViewerError is bad input (exit 2)."""


class ViewerError(Exception):
    """Bad input to rerun logging or inspection: a file it cannot show, data of the wrong shape."""
