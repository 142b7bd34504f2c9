"""One child process and its whole life: :class:`ChildProcess`, what every part of teleop that
starts a process runs it through: a helper program (the rerun web viewer, :class:`ChildProcess`
itself) or a Python function in a fresh interpreter (the simulated world of
:class:`robot.sim_process.ProcessBaxter`, :meth:`ChildProcess.spawn`).

The child gets a session of its own, so a Ctrl-C in the terminal reaches only teleop, which
then stops things in order (the logging SDK flushes while the viewer still listens, then the
viewer goes); on Linux it is also told to die with its parent (``PR_SET_PDEATHSIG``), so even a
SIGKILLed teleop leaves no orphan holding ports. A spawned Python child also ignores SIGINT
(a Ctrl-C sent to its pid, or to a group it was moved into, is the parent's to handle).
:meth:`ChildProcess.stop` sends SIGTERM, then SIGKILL after ``grace_s``, and always reaps the
child; it runs at interpreter exit too.
"""

from __future__ import annotations

import atexit
import ctypes
import os
import signal
import subprocess
import sys
from collections.abc import Callable, Sequence

_PR_SET_PDEATHSIG = 1
_LINUX = sys.platform.startswith("linux")


def _die_with_parent() -> None:  # runs in the child: between fork and exec, or first thing in a spawned one
    libc = ctypes.CDLL(None, use_errno=True)
    libc.prctl(_PR_SET_PDEATHSIG, signal.SIGTERM)


def die_with_parent(parent_pid: int) -> None:
    """Run in a child (a spawned one, a pool's worker): SIGTERM when the parent ``parent_pid``
    dies, and exit at once if it already has (Linux; elsewhere nothing)."""
    if _LINUX:
        _die_with_parent()
        if os.getppid() != parent_pid:
            os._exit(1)


def _spawned_main(parent_pid: int, target: Callable, args: tuple) -> None:
    """A spawned child's entry: its own session, SIGINT ignored, dying with its parent (and
    gone at once if the parent died before it could ask), then ``target(*args)``."""
    os.setsid()
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    die_with_parent(parent_pid)
    target(*args)


class _Program:
    """A program run by ``subprocess.Popen``."""

    def __init__(self, argv: list[str]) -> None:
        self._popen = subprocess.Popen(argv, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                                       stderr=subprocess.DEVNULL, start_new_session=True,
                                       preexec_fn=_die_with_parent if _LINUX else None)
        self.pid = self._popen.pid

    def poll(self) -> int | None:
        return self._popen.poll()

    def wait(self, timeout: float | None) -> int | None:
        try:
            return self._popen.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            return None

    def terminate(self) -> None:
        self._popen.terminate()

    def kill(self) -> None:
        self._popen.kill()


class _Spawned:
    """A Python function run by ``multiprocessing`` in a fresh interpreter (the ``spawn`` start
    method: nothing of this process's state, threads or locks is inherited)."""

    def __init__(self, target: Callable, args: tuple, name: str | None) -> None:
        import multiprocessing

        ctx = multiprocessing.get_context("spawn")
        self._process = ctx.Process(target=_spawned_main, args=(os.getpid(), target, tuple(args)), name=name,
                                    daemon=True)
        self._process.start()
        self.pid = self._process.pid
        self._code: int | None = None

    def poll(self) -> int | None:
        if self._code is None:
            self._code = self._process.exitcode
            if self._code is not None:
                self._process.close()  # reaped: release its sentinel
        return self._code

    def wait(self, timeout: float | None) -> int | None:
        if self._code is None:
            self._process.join(timeout)
        return self.poll()

    def terminate(self) -> None:
        if self.poll() is None:
            self._process.terminate()

    def kill(self) -> None:
        if self.poll() is None:
            self._process.kill()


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
    :meth:`spawn` starts a Python function instead, with the same guarantees.
    """

    def __init__(self, argv: Sequence[str], *, grace_s: float = 3.0) -> None:
        self.argv = [str(a) for a in argv]
        self._start(_Program(self.argv), grace_s)

    @classmethod
    def spawn(cls, target: Callable, args: Sequence = (), *, name: str | None = None,
              grace_s: float = 3.0) -> ChildProcess:
        """Run ``target(*args)`` in a fresh Python interpreter (``multiprocessing``'s ``spawn``
        start method; ``target`` and ``args`` must pickle, ``target`` a module-level function).
        It ignores SIGINT; its output goes where this process's does. A daemonic process: it
        may start no children of its own."""
        child = cls.__new__(cls)
        child.argv = []
        child._start(_Spawned(target, tuple(args), name), grace_s)
        return child

    def _start(self, handle, grace_s: float) -> None:
        self.grace_s = grace_s
        self._handle = handle
        atexit.register(self.stop)

    @property
    def pid(self) -> int:
        return self._handle.pid

    @property
    def running(self) -> bool:
        return self._handle.poll() is None

    @property
    def returncode(self) -> int | None:
        """The exit status once the child has ended (negative: the signal that ended it), else None."""
        return self._handle.poll()

    def wait(self, timeout: float | None = None) -> int | None:
        """Wait up to ``timeout`` s (None: for ever) for the child to end by itself, reaping it;
        its exit status, or None while it still runs."""
        return self._handle.wait(timeout)

    def stop(self) -> int:
        """Stop the child (idempotent): SIGTERM, SIGKILL after ``grace_s``; returns its exit status."""
        if self._handle.poll() is None:
            self._handle.terminate()
            if self._handle.wait(self.grace_s) is None:
                self._handle.kill()
        code = self._handle.wait(None)
        atexit.unregister(self.stop)
        return code

    def __enter__(self) -> ChildProcess:
        return self

    def __exit__(self, *exc) -> None:
        self.stop()
