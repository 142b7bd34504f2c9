"""Shared test configuration. Zenoh and fixture-stream fixtures come from the project's own
pytest plugin (``recorder.pytest_plugin``, registered through the ``pytest11`` entry point).

Here: ``teleop``, the one way a test runs the command line (a subprocess of the installed
module, a long-running one as a ``Popen``, or in-process through ``teleop_aog.cli.main``), and
``wait_until``, the one way a test waits for a state instead of sleeping a fixed time."""

from __future__ import annotations

import contextlib
import io
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import TypeVar

import pytest

T = TypeVar("T")


class Teleop:
    """Runs ``teleop`` with the given arguments (each turned to ``str``, so paths and numbers
    pass as they are). ``teleop(*args)`` runs it as a subprocess (``python -m teleop_aog``, the
    installed command's code path) and returns the ``CompletedProcess``; ``popen`` starts one;
    ``main`` runs ``teleop_aog.cli.main`` in this process, capturing stdout and stderr, and
    returns the same ``CompletedProcess`` shape (an argparse error's ``SystemExit`` is its exit
    code). ``check``, when given, is the exit code the run must have."""

    command = (sys.executable, "-m", "teleop_aog")

    def __call__(self, *args, timeout: float = 600, cwd: Path | None = None, env: dict | None = None,
                 check: int | None = None) -> subprocess.CompletedProcess:
        done = subprocess.run([*self.command, *map(str, args)], capture_output=True, text=True, timeout=timeout, cwd=cwd,
                              env=env)
        _check(done, check)
        return done

    def popen(self, *args, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text: bool = True,
              **kwargs) -> subprocess.Popen:
        return subprocess.Popen([*self.command, *map(str, args)], stdout=stdout, stderr=stderr, text=text, **kwargs)

    def main(self, *args, check: int | None = None) -> subprocess.CompletedProcess:
        from teleop_aog.cli import main

        argv = [str(a) for a in args]
        out, err = io.StringIO(), io.StringIO()
        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
            try:
                code = main(argv)
            except SystemExit as exc:  # argparse: --help (0) or a usage error (2)
                code = exc.code if isinstance(exc.code, int) else (0 if exc.code is None else 1)
        done = subprocess.CompletedProcess(["teleop", *argv], code, out.getvalue(), err.getvalue())
        _check(done, check)
        return done


def _check(done: subprocess.CompletedProcess, check: int | None) -> None:
    if check is not None:
        assert done.returncode == check, f"{done.args}: exit {done.returncode}, not {check}\n{done.stderr}{done.stdout}"


@pytest.fixture(scope="session")
def teleop() -> Teleop:
    """The command line, as a subprocess (``teleop(...)``, ``teleop.popen(...)``) or in-process
    (``teleop.main(...)``)."""
    return Teleop()


def own_listen() -> tuple[str, str]:
    """``--listen`` on a free loopback port, for a recorder started with ``--connect``: it also
    listens, on 7447 by default, which another test running beside it may hold."""
    from teleop_aog.recorder.session import loopback_endpoint
    from teleop_aog.utils.ports import free_port

    return "--listen", loopback_endpoint(free_port())


def wait_until(condition: Callable[[], T], timeout: float = 30.0, what: str | Callable[[], str] | None = None,
               interval: float = 0.02) -> T:
    """Poll ``condition`` until it returns something true, and return that; fail the test after
    ``timeout`` seconds, naming ``what`` it waited for (a string, or a function giving one when
    it fails: a process's output so far, say)."""
    deadline = time.monotonic() + timeout
    while True:
        value = condition()
        if value:
            return value
        if time.monotonic() > deadline:
            what = what() if callable(what) else what
            pytest.fail(f"timed out after {timeout:g} s waiting for {what or getattr(condition, '__name__', 'a condition')}")
        time.sleep(interval)


@pytest.fixture(scope="module")
def robot():
    """Baxter loaded into a real pybullet DIRECT client of the test module's own."""
    import pybullet as p

    from teleop_aog.robot import baxter

    client = p.connect(p.DIRECT)
    try:
        yield baxter.load(client)
    finally:
        p.disconnect(physicsClientId=client)


@pytest.fixture(scope="session")
def towel_model(tmp_path_factory, teleop) -> Path:
    """A model learned by ``teleop learn`` from the committed towel recording (its corners
    folded onto the far ones), once per test process."""
    from teleop_aog.fixtures import recordings

    out = tmp_path_factory.mktemp("model") / "towel.json"
    done = teleop("learn", str(recordings("towel")[0]), "--out", str(out), "--quiet")
    assert done.returncode == 0, done.stderr
    return out
