"""One child process and its whole life: :class:`ChildProcess`, what every part of replay that
starts a helper program (today the rerun web viewer) runs it through.

The child gets a session of its own, so a Ctrl-C in the terminal reaches only teleop, which
then stops things in order (the logging SDK flushes while the viewer still listens, then the
viewer goes); on Linux it is also told to die with its parent (``PR_SET_PDEATHSIG``), so even a
SIGKILLed teleop leaves no orphan holding ports. :meth:`ChildProcess.stop` sends SIGTERM, then
SIGKILL after ``grace_s``, and always reaps the child; it runs at interpreter exit too.
"""

from __future__ import annotations

import atexit
import ctypes
import signal
import subprocess
import sys
from collections.abc import Sequence

_PR_SET_PDEATHSIG = 1


def _die_with_parent() -> None:  # runs in the child, between fork and exec
    libc = ctypes.CDLL(None, use_errno=True)
    libc.prctl(_PR_SET_PDEATHSIG, signal.SIGTERM)


class ChildProcess:
    """A started child process, stopped and reaped by :meth:`stop` (or ``with``, or at exit).

    Parameters
    ----------
    argv : sequence of str
        The program and its arguments.
    grace_s : float
        Seconds between SIGTERM and SIGKILL when stopping.

    The child's stdout and stderr go to /dev/null: a helper's chatter is not the user's output.
    The parent-death signal is tied to the thread that starts the child: start it from a
    thread that lives as long as the child should (the main thread, in the verbs).
    """

    def __init__(self, argv: Sequence[str], *, grace_s: float = 3.0) -> None:
        self.argv = [str(a) for a in argv]
        self.grace_s = grace_s
        linux = sys.platform.startswith("linux")
        self._process = subprocess.Popen(self.argv, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                                         stderr=subprocess.DEVNULL, start_new_session=True,
                                         preexec_fn=_die_with_parent if linux else None)
        atexit.register(self.stop)

    @property
    def pid(self) -> int:
        return self._process.pid

    @property
    def running(self) -> bool:
        return self._process.poll() is None

    @property
    def returncode(self) -> int | None:
        return self._process.poll()

    def stop(self) -> int:
        """Stop the child (idempotent): SIGTERM, SIGKILL after ``grace_s``; returns its exit status."""
        if self._process.poll() is None:
            self._process.terminate()
            try:
                self._process.wait(timeout=self.grace_s)
            except subprocess.TimeoutExpired:
                self._process.kill()
        code = self._process.wait()
        atexit.unregister(self.stop)
        return code

    def __enter__(self) -> ChildProcess:
        return self

    def __exit__(self, *exc) -> None:
        self.stop()
