"""Where the project keeps files it generates and can regenerate (the patched Baxter URDF,
cloth meshes, replay's rerun meshes): one rule for every package.

``$TELEOP_CACHE`` if set, else ``$XDG_CACHE_HOME/teleop-aog``, else ``~/.cache/teleop-aog``.
Several processes may share it: writers there write a temporary file and rename it.
"""

from __future__ import annotations

import os
from pathlib import Path


def cache_root() -> Path:
    """The project's cache directory (see the module docstring); not created here."""
    if os.environ.get("TELEOP_CACHE"):
        return Path(os.environ["TELEOP_CACHE"])
    return Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "teleop-aog"


def cache_dir(name: str) -> Path:
    """The subdirectory ``name`` of :func:`cache_root`, created if missing."""
    d = cache_root() / name
    d.mkdir(parents=True, exist_ok=True)
    return d
