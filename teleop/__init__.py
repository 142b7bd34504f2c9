"""The ``teleop`` command's front door: argument parsing that hands off to the stage packages.

Each verb lives in ``teleop/verbs/<verb>.py`` and defines ``HELP`` (one line),
``add_arguments(parser)`` and ``run(args) -> int``. Verb modules import their stage package
inside ``run`` so that ``teleop info`` never pays for importing pybullet.
"""

__version__ = "0.1.0"
