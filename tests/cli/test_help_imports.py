"""``teleop --help`` and every verb's ``--help`` stay light: parsing the command line imports
none of the heavy libraries (numpy, scipy, pybullet, zenoh), which the verbs load inside ``run``
(teleop_aog/verbs/, docs/ARCHITECTURE.md "Verbs"). Each case is a fresh interpreter, since
``sys.modules`` only grows."""

import json
import subprocess
import sys
from pathlib import Path

import pytest

import teleop_aog.verbs

HEAVY = ("numpy", "scipy", "pybullet", "zenoh")
VERBS = sorted(p.stem for p in Path(teleop_aog.verbs.__file__).parent.glob("*.py") if not p.stem.startswith("_"))

PROBE = f"""
import contextlib, io, json, sys
from teleop_aog.cli import main
with contextlib.redirect_stdout(io.StringIO()) as out:
    try:
        main(sys.argv[1:])
    except SystemExit as exc:
        code = exc.code
    else:
        code = None
heavy = sorted(m for m in sys.modules if m.split(".")[0] in {HEAVY!r})
print(json.dumps({{"code": code, "heavy": heavy, "usage": out.getvalue().startswith("usage: teleop")}}))
"""


def _help(*argv: str) -> dict:
    done = subprocess.run([sys.executable, "-c", PROBE, *argv], capture_output=True, text=True, timeout=60)
    assert done.returncode == 0, done.stderr
    return json.loads(done.stdout)


def test_the_verbs_are_listed():
    assert {"record", "learn", "replay", "xr", "study"} <= set(VERBS)


@pytest.mark.parametrize("argv", [("--help",)] + [(verb, "--help") for verb in VERBS], ids=lambda a: " ".join(a))
def test_help_imports_no_heavy_library(argv):
    shown = _help(*argv)
    assert shown["code"] == 0 and shown["usage"], shown
    assert shown["heavy"] == [], f"teleop {' '.join(argv)} imported {shown['heavy']}"
