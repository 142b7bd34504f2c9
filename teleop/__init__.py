"""``teleop_aog``: the ``teleop`` command's front door, and the root of the import namespace.

The stage packages install beneath it (``teleop_aog.recorder``, ``.learner``, ``.robot``,
``.replay``, ``.fixtures``; DESIGN.md "One import namespace"). This folder holds only the
command line: each verb lives in ``teleop/verbs/<verb>.py`` and defines ``HELP`` (one line),
``add_arguments(parser)`` and ``run(args) -> int``. Verb modules import their stage package
inside ``run`` so that ``teleop info`` never pays for importing pybullet.
"""

from importlib.metadata import PackageNotFoundError, version

try:
    #: The installed distribution's version: the one place it is read (files record it too).
    __version__ = version("teleop-aog")
except PackageNotFoundError:  # imported from a source tree that was never installed
    __version__ = "unknown"
