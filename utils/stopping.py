"""How a long-running verb is stopped: SIGINT (Ctrl-C), SIGTERM (a supervisor) and SIGHUP (an
SSH session that went away) all mean "finish and exit".

:class:`StopSignals` is what ``record``, ``stream``, ``synth --publish``, ``camera`` and
``inspect --serve`` run under. The first of those signals sets :attr:`StopSignals.event`, which
the verb's engine watches: files are finished (summary and index), zenoh sessions closed,
child processes stopped and reaped. One line on stderr says what stopped it. A second signal
while it finishes ends the process at once (the signal's default action, so even a thread
stuck in a library call cannot delay it); the files then lack their footer but keep every
flushed chunk, which ``teleop recover`` gets back (the writer flushes every 0.5 s).

Finishing is bounded too: a library call that does not return (a zenoh session whose teardown
wedges, seen once in CI after its recorder died of a full disk) would otherwise hold the
process until someone sends that second signal. So ``finish_limit_s`` after the first signal
the process does it itself: one line saying so, the stacks of every thread (where it was
stuck, for the bug report), then the signal's default action.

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
        self._watchdog: threading.Timer | None = None

    def __enter__(self) -> StopSignals:
        for signum in SIGNALS:
            self._previous[signum] = signal.signal(signum, self._handle)
        return self

    def __exit__(self, *exc) -> None:
        if self._watchdog is not None:  # finished in time
            self._watchdog.cancel()
        for signum, handler in self._previous.items():
            signal.signal(signum, handler)

    def _handle(self, signum: int, frame) -> None:
        if self.received is not None:  # two signals were pending at once: this is the second
            os.kill(os.getpid(), signum)  # its default action, installed below, ends the process
            return
        self.received = signal.Signals(signum)
        for other in SIGNALS:  # the next one ends the process by the default action
            signal.signal(other, signal.SIG_DFL)
        print(f"teleop {self.verb}: {self.received.name}: finishing (a second signal stops at once)",
              file=sys.stderr, flush=True)
        self.event.set()
        self._watchdog = threading.Timer(self.finish_limit_s, self._overdue, args=(signum,))
        self._watchdog.daemon = True
        self._watchdog.start()

    def _overdue(self, signum: int) -> None:
        print(f"teleop {self.verb}: still finishing {self.finish_limit_s:g} s after "
              f"{signal.Signals(signum).name} (a library call did not return): stopping now; where each thread was:",
              file=sys.stderr, flush=True)
        faulthandler.dump_traceback(file=sys.stderr, all_threads=True)
        os.kill(os.getpid(), signum)  # the default action, installed by the first signal

    def exit_code(self, *, runs_until_stopped: bool) -> int:
        """0, or 128 + the signal's number for a job with an end of its own that was cut short."""
        if self.received is None or runs_until_stopped:
            return 0
        return 128 + int(self.received)
