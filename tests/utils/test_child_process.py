"""utils.child_process: one owner for a helper program and for a Python function in a spawned
interpreter; each in a session of its own, dead with its parent, stopped SIGTERM then SIGKILL,
always reaped."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from conftest import wait_until

from teleop_aog.utils.child_process import ChildProcess

linux_only = pytest.mark.skipif(not sys.platform.startswith("linux"), reason="PR_SET_PDEATHSIG and /proc are Linux")


def _state(pid: int) -> str | None:
    """The /proc state letter of ``pid`` (Z: a zombie, not yet reaped), None once it is gone."""
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return None


def _echo(conn) -> None:
    """A spawned child: answer every message with itself until the pipe ends."""
    while True:
        try:
            conn.send(conn.recv())
        except EOFError:
            return


def _stubborn(conn) -> None:
    """A spawned child that ignores SIGTERM, says so, and waits for ever."""
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    conn.send("ready")
    while True:
        time.sleep(1.0)


def _pipe():
    import multiprocessing

    return multiprocessing.get_context("spawn").Pipe()


@linux_only
def test_a_spawned_function_has_its_own_session_ignores_sigint_and_is_reaped_by_stop():
    ours, theirs = _pipe()
    child = ChildProcess.spawn(_echo, (theirs,), name="echo", grace_s=5.0)
    theirs.close()
    ours.send("up")
    assert ours.recv() == "up" and child.running and child.returncode is None
    assert child.pid != os.getpid() and os.getsid(child.pid) == child.pid  # a session of its own
    os.kill(child.pid, signal.SIGINT)  # a Ctrl-C sent to it carries on
    ours.send("still")
    assert ours.recv() == "still" and child.running
    assert child.stop() == -signal.SIGTERM and child.returncode == -signal.SIGTERM
    assert _state(child.pid) is None  # reaped: no zombie left
    assert child.stop() == -signal.SIGTERM  # idempotent


@linux_only
def test_a_spawned_function_that_ignores_sigterm_is_killed_after_the_grace():
    ours, theirs = _pipe()
    with ChildProcess.spawn(_stubborn, (theirs,), grace_s=0.3) as child:
        theirs.close()
        assert ours.recv() == "ready"
    assert child.returncode == -signal.SIGKILL and _state(child.pid) is None


@linux_only
def test_a_spawned_function_that_ends_by_itself_is_waited_for():
    ours, theirs = _pipe()
    child = ChildProcess.spawn(_echo, (theirs,))
    theirs.close()
    assert child.wait(0.05) is None  # still running
    ours.close()  # its pipe ends: it returns
    assert child.wait(60.0) == 0 and not child.running and child.stop() == 0
    assert _state(child.pid) is None


PARENT = """
import sys, time
from teleop_aog.utils.child_process import ChildProcess
kind = sys.argv[1]
if kind == "spawn":
    child = ChildProcess.spawn(time.sleep, (3600,))
else:
    child = ChildProcess([sys.executable, "-c", "import time; time.sleep(3600)"])
print(child.pid, flush=True)
time.sleep(3600)
"""


@linux_only
@pytest.mark.parametrize("kind", ["spawn", "program"])
def test_the_child_dies_with_its_parent_even_a_sigkilled_one(kind):
    parent = subprocess.Popen([sys.executable, "-c", PARENT, kind], stdout=subprocess.PIPE, text=True)
    try:
        pid = int(parent.stdout.readline())
        assert _state(pid) not in (None, "Z")
        parent.kill()  # no atexit, no cleanup: only the parent-death signal is left
        parent.wait(10)
        wait_until(lambda: _state(pid) in (None, "Z"), 10, f"child {pid} to die with its parent")
    finally:
        parent.kill()
        parent.wait()
