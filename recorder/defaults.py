"""The recorder's defaults that ``teleop record --help`` shows, in a module that imports
nothing: the verb's parser reads them here so that ``--help`` loads neither zenoh nor the
writer (``recorder.record`` uses the same names)."""

#: Free space below which recording stops cleanly, MB (a full rig writes ~0.1 MB a second).
DEFAULT_MIN_FREE_MB = 100.0
