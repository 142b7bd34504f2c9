"""The shared test helpers of tests/conftest.py: the ``teleop`` fixture's in-process and
subprocess runs give the same exit code and output; ``wait_until`` returns what it waited for
and fails naming it."""

import pytest
from conftest import wait_until

from teleop_aog import __version__


@pytest.mark.parametrize("argv, code", [(("--version",), 0), (("info", "--no-such-flag"), 2), (("show", "missing.json"), 2)])
def test_main_in_process_is_the_subprocess(tmp_path, monkeypatch, teleop, argv, code):
    monkeypatch.chdir(tmp_path)
    here = teleop.main(*argv)
    apart = teleop(*argv, cwd=tmp_path, timeout=60)
    assert here.returncode == apart.returncode == code
    assert (here.stdout, here.stderr) == (apart.stdout, apart.stderr)
    if argv == ("--version",):
        assert here.stdout == f"teleop-aog {__version__}\n"


def test_check_names_the_run_that_did_not_exit_as_expected(teleop):
    with pytest.raises(AssertionError, match="exit 2, not 0"):
        teleop.main("show", "missing.json", check=0)


def test_wait_until_returns_the_value_and_fails_naming_what_it_waited_for():
    calls = []
    assert wait_until(lambda: calls.append(1) or (len(calls) >= 3 and "ready"), 5, interval=0.001) == "ready"
    with pytest.raises(pytest.fail.Exception, match="waiting for the moon: still dark"):
        wait_until(lambda: False, 0.05, lambda: "the moon: still dark", interval=0.01)
