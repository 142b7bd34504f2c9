"""How a long-running verb is stopped: SIGINT (Ctrl-C), SIGTERM (a supervisor) and SIGHUP (an
SSH session that went away) all mean "finish and exit".

:class:`StopSignals` is what ``record``, ``stream``, ``synth --publish``, ``camera`` and
``inspect --serve`` run under. The first of those signals sets :attr:`StopSignals.event`, which
the verb's engine watches: files are finished (summary and index), zenoh sessions closed,
child processes stopped and reaped. One line on stderr says what stopped it. A second signal
while it finishes ends the process at once (the signal's default action, so even a thread
stuck in a library call cannot delay it); the files then lack their footer but keep every
flushed chunk, which ``teleop recover`` gets back (the writer flushes every 0.5 s).

The handler itself only notes the signal and writes its number to a pipe: a thread of the
context's own reads it, prints the line and sets the event. Setting a ``threading.Event`` in
the handler deadlocks when the signal lands while the main thread holds that event's lock
(inside ``event.wait()``, which a paced stream calls ~1,800 times a second at ``--rate 20``),
and printing there can meet a write to stderr under way in the same way.

Finishing is bounded too: a library call that does not return would otherwise hold the process
until someone sends that second signal. So ``finish_limit_s`` after the first signal the
process does it itself: one line saying so, the stacks of every thread (where it was stuck, for
the bug report), then the signal's default action. Should even that thread not run (a call
holding the GIL), faulthandler's own thread, which needs no GIL, dumps the stacks and exits 1
a few seconds later.

Exit codes (docs/cli.md "Exit codes and stopping"): 0 when the verb finished its job, or when it is one that runs
until stopped (``record`` without ``--duration``/``--episodes``, ``stream --loop``, ``camera`` on a device
or a generated source, ``inspect --serve``) and was stopped; 128 + the signal's number (130 SIGINT, 143 SIGTERM,
129 SIGHUP) when a job with an end of its own was cut short; killed by that signal (the shell
shows the same 128 + N) after a second signal.
"""

from __future__ import annotations

import faulthandler
import os
import signal
import sys
import threading

SIGNALS = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)
#: Seconds a verb may take to finish after the first signal before it ends itself: above the
#: longest legitimate finish of a stopped verb (a stream's three end-of-data queries, 5 s each).
FINISH_LIMIT_S = 30.0
#: Seconds after that limit at which faulthandler ends a process whose watchdog could not run.
BACKSTOP_S = 5.0


def _fault_file():
    """Where faulthandler writes: stderr, or the process's own fd 2 when stderr was replaced by
    an object without a file descriptor (a test capturing it)."""
    try:
        sys.stderr.fileno()
        return sys.stderr
    except (AttributeError, OSError, ValueError):  # io.UnsupportedOperation is both of the last two
        return sys.__stderr__


class StopSignals:
    """Context manager: while inside, SIGINT, SIGTERM and SIGHUP set :attr:`event`.

    Parameters
    ----------
    verb : str
        Named in the line printed when a signal arrives (``teleop record: SIGTERM: ...``).
    finish_limit_s : float
        How long finishing may take before the process ends itself (module docstring).
    """

    def __init__(self, verb: str, *, finish_limit_s: float = FINISH_LIMIT_S) -> None:
        self.verb = verb
        self.finish_limit_s = finish_limit_s
        self.event = threading.Event()
        self.received: signal.Signals | None = None
        self._previous: dict[int, object] = {}
        self._finished = threading.Event()
        self._pipe: tuple[int, int] | None = None
        self._thread: threading.Thread | None = None

    def __enter__(self) -> StopSignals:
        self._pipe = os.pipe()
        self._thread = threading.Thread(target=self._watch, name="teleop-stop", daemon=True)
        self._thread.start()
        for signum in SIGNALS:
            self._previous[signum] = signal.signal(signum, self._handle)
        return self

    def __exit__(self, *exc) -> None:
        for signum, handler in self._previous.items():
            signal.signal(signum, handler)
        self._finished.set()  # finished in time: no watchdog
        os.write(self._pipe[1], b"\0")  # wakes the thread if no signal came
        self._thread.join(5)
        faulthandler.cancel_dump_traceback_later()
        for fd in self._pipe:
            os.close(fd)

    def _handle(self, signum: int, frame) -> None:
        """The signal handler: no lock, no print (module docstring)."""
        if self.received is not None:  # two signals were pending at once: this is the second
            os.kill(os.getpid(), signum)  # its default action, installed below, ends the process
            return
        self.received = signal.Signals(signum)
        for other in SIGNALS:  # the next one ends the process by the default action
            signal.signal(other, signal.SIG_DFL)
        os.write(self._pipe[1], bytes([signum]))

    def _watch(self) -> None:
        """The context's thread: on a signal, the line, the event, then the finish watchdog."""
        signum = os.read(self._pipe[0], 1)[0]
        if signum == 0:  # the context ended without a signal
            return
        print(f"teleop {self.verb}: {signal.Signals(signum).name}: finishing (a second signal stops at once)",
              file=sys.stderr, flush=True)
        self.event.set()
        if self._finished.is_set():
            return
        # the backstop, from faulthandler's own thread: stacks and exit 1 (it needs no GIL)
        faulthandler.dump_traceback_later(self.finish_limit_s + BACKSTOP_S, exit=True, file=_fault_file())
        if self._finished.wait(self.finish_limit_s):
            faulthandler.cancel_dump_traceback_later()  # __exit__ may have cancelled before it was armed
            return
        print(f"teleop {self.verb}: still finishing {self.finish_limit_s:g} s after "
              f"{signal.Signals(signum).name} (a library call did not return): stopping now; where each thread was:",
              file=sys.stderr, flush=True)
        faulthandler.dump_traceback(file=_fault_file(), all_threads=True)
        os.kill(os.getpid(), signum)  # the default action, installed by the first signal

    def exit_code(self, *, runs_until_stopped: bool) -> int:
        """0, or 128 + the signal's number for a job with an end of its own that was cut short."""
        if self.received is None or runs_until_stopped:
            return 0
        return 128 + int(self.received)
