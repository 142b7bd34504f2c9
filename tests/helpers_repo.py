"""The checkout as tests see it: its root, and the files a clean clone of it holds."""

from __future__ import annotations

import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def tracked_files(*patterns: str) -> list[str]:
    """The tracked files (paths from ROOT) that exist in the work tree, of ``patterns`` (git
    pathspecs, e.g. ``"*.py"``; none: all); skips the test outside a git checkout."""
    out = subprocess.run(["git", "ls-files", *patterns], cwd=ROOT, capture_output=True, text=True)
    if out.returncode != 0:
        pytest.skip("not a git checkout: cannot tell which files a clean clone has")
    return [f for f in out.stdout.splitlines() if (ROOT / f).is_file()]
