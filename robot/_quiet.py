"""Silence pybullet's C-level output, which Python's own redirection cannot catch: its build
banner (stderr, printed once when pybullet is imported) and its URDF warnings (stdout, when a
model loads) would otherwise land in a verb's one-line errors and ``--json`` output."""

from __future__ import annotations

import contextlib
import os
import sys
from collections.abc import Iterator


@contextlib.contextmanager
def quiet_stdout() -> Iterator[None]:
    """Redirect file descriptor 1 (stdout) to /dev/null for the duration of the block."""
    with _to_devnull(sys.stdout):
        yield


@contextlib.contextmanager
def quiet_output() -> Iterator[None]:
    """Redirect file descriptors 1 and 2 (stdout and stderr) to /dev/null for the block."""
    with _to_devnull(sys.stdout), _to_devnull(sys.stderr):
        yield


@contextlib.contextmanager
def _to_devnull(stream) -> Iterator[None]:
    """Point ``stream``'s file descriptor at /dev/null, then back; a stream without one
    (captured by pytest, say) has nothing C code could write to, so it is left alone."""
    try:
        fd = stream.fileno()
    except (AttributeError, OSError, ValueError):
        yield
        return
    stream.flush()
    saved = os.dup(fd)
    devnull = os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(devnull, fd)
        yield
    finally:
        stream.flush()
        os.dup2(saved, fd)
        os.close(saved)
        os.close(devnull)
