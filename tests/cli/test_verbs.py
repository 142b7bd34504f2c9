"""Every verb once as a subprocess of its own (``python -m teleop_aog``, the installed command's
code path): a bad input is one line on stderr naming the verb, and exit code 2
(teleop_aog/cli.py). The verbs' tables of bad inputs run in-process through
``teleop_aog.cli.main`` (the ``teleop`` fixture's ``main``, tests/conftest.py)."""

from pathlib import Path

import pytest

import teleop_aog.verbs

VERBS = sorted(p.stem for p in Path(teleop_aog.verbs.__file__).parent.glob("*.py") if not p.stem.startswith("_"))

#: One bad input per verb, and a word of the line it gives.
BAD = {
    "camera": (("missing.mp4",), "missing.mp4: cannot open as a camera or video"),
    "certs": (("--days", "0", "--dir", "d"), "--days 0: must be at least 1"),
    "demo": (("--demos", "0", "--out", "d"), "--demos must be at least 1"),
    "export": (("missing.mcap", "--format", "rosbag2", "--out", "d"), "missing.mcap: no such file"),
    "fold": (("sock",), "unknown garment 'sock'"),
    "info": (("missing.mcap",), "missing.mcap: no such file"),
    "inspect": (("missing.mcap",), "missing.mcap: no such file"),
    "learn": (("missing", "--out", "m.json"), "missing: no such file"),
    "predict": (("missing.json",), "missing.json: no such file"),
    "record": (("--listen", "nope", "--out", "d"), "--listen nope: Endpoints must be of the form"),
    "recover": (("nope.mcap",), "nope.mcap: no such file"),
    "replay": (("missing.json",), "missing.json: no such file"),
    "router": (("--listen", "nope"), "--listen nope: Endpoints must be of the form"),
    "show": (("missing.json",), "missing.json: no such file"),
    "stream": (("missing.mcap",), "missing.mcap: no such file"),
    "study": (("--report-only", "--out", "d"), "results.json: no such file"),
    "synth": (("--scene", "Z", "--out", "d"), "--scene Z: unknown scene"),
    "xr": (("--scene", "Z", "--calibration", "c.json"), "--scene Z: expected one of"),
}


def test_every_verb_has_a_bad_input():
    assert sorted(BAD) == VERBS


@pytest.mark.parametrize("verb", VERBS)
def test_the_verb_as_a_subprocess_gives_one_line_and_exit_2(tmp_path, teleop, verb):
    args, words = BAD[verb]
    res = teleop(verb, *args, cwd=tmp_path, timeout=120)
    assert res.returncode == 2, res.stderr
    assert res.stderr.startswith(f"teleop {verb}: ") and res.stderr.count("\n") == 1 and words in res.stderr, res.stderr
    assert sorted(p.name for p in tmp_path.iterdir()) == []  # refused before writing anything
