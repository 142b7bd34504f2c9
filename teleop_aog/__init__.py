"""``teleop_aog``: the ``teleop`` command's front door, and the root of the import namespace.

The stage and subsystem folders install beneath it (``teleop_aog.recorder``, ``.rig``,
``.learner``, ``.robot``, ``.fixtures``, ``.viewer``, ``.replay``, ``.study``, ``.utils``;
docs/ARCHITECTURE.md). This folder holds only the command line: each verb lives in
``teleop_aog/verbs/<verb>.py`` and defines ``HELP`` (one line), ``add_arguments(parser)`` and
``run(args) -> int``. Verb modules import their package inside ``run``, so ``teleop --help``
and every verb's ``--help`` load neither numpy, scipy, pybullet nor zenoh.
"""

from importlib.metadata import PackageNotFoundError, version
from pkgutil import extend_path

# Run from the checkout, this folder comes first on sys.path and would hide the subpackages
# that the (strict) editable install links beside it: look in every teleop_aog on the path.
__path__ = extend_path(__path__, __name__)

try:
    #: The installed distribution's version: the one place it is read (files record it too).
    __version__ = version("teleop-aog")
except PackageNotFoundError:  # imported from a source tree that was never installed
    __version__ = "unknown"
