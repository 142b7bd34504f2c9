"""The C extension under AddressSanitizer and UndefinedBehaviorSanitizer.

Builds ``recorder/_chunk.c`` with ``-fsanitize=address,undefined`` into a copy of the
``teleop_aog`` package tree (the recorder copied, the other stage folders linked), then runs
its tests (the chunk writer's byte identity with mcap's, the episode writer) in a subprocess
with the sanitizer runtime preloaded: an out-of-bounds read or write, a use after free or an
undefined shift fails the run. About 5 s; skipped where gcc or its sanitizer runtimes are
missing.
"""

import os
import shutil
import subprocess
import sys
import sysconfig
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
TESTS = ["tests/recorder/test_chunk_writer.py", "tests/recorder/test_writer.py"]


def _runtime(name: str) -> str | None:
    """The path of gcc's ``lib<name>.so``, or None (gcc prints the bare name when it has none)."""
    out = subprocess.run(["gcc", f"-print-file-name=lib{name}.so"], capture_output=True, text=True).stdout.strip()
    return out if os.path.isabs(out) and os.path.exists(out) else None


def test_c_extensions_are_clean_under_asan_and_ubsan(tmp_path):
    if shutil.which("gcc") is None:
        pytest.skip("no gcc here")
    runtimes = [_runtime("asan"), _runtime("ubsan")]
    if None in runtimes:
        pytest.skip("gcc has no AddressSanitizer / UndefinedBehaviorSanitizer runtime here")
    root = tmp_path / "teleop_aog"  # cwd first on sys.path: this copy is the teleop_aog imported
    shutil.copytree(ROOT / "teleop_aog", root, ignore=shutil.ignore_patterns("__pycache__"))
    package = root / "recorder"
    shutil.copytree(ROOT / "recorder", package, ignore=shutil.ignore_patterns("*.so", "__pycache__"))
    for stage in ("utils", "rig", "learner", "robot", "fixtures", "viewer", "replay", "study"):
        (root / stage).symlink_to(ROOT / stage)
    (tmp_path / "fixtures").symlink_to(ROOT / "fixtures")  # the tests open fixtures by relative path
    suffix = sysconfig.get_config_var("EXT_SUFFIX")
    subprocess.run(["gcc", "-fsanitize=address,undefined", "-fno-sanitize-recover=undefined",
                    "-fno-omit-frame-pointer", "-g", "-O1", "-fPIC", "-shared",
                    f"-I{sysconfig.get_paths()['include']}", str(package / "_chunk.c"),
                    "-o", str(package / f"_chunk{suffix}")], check=True)
    env = {**os.environ, "LD_PRELOAD": " ".join(runtimes), "ASAN_OPTIONS": "detect_leaks=0",
           "UBSAN_OPTIONS": "print_stacktrace=1"}
    where = subprocess.run([sys.executable, "-c", "import teleop_aog.recorder._chunk as c; print(c.__file__)"],
                           cwd=tmp_path, env=env, capture_output=True, text=True)
    assert where.returncode == 0, where.stderr
    assert where.stdout.strip().startswith(str(package)), where.stdout
    run = subprocess.run([sys.executable, "-m", "pytest", "-q", "-s", "-p", "no:cacheprovider", "-m", "not slow", "-n", "0",
                          *(str(ROOT / t) for t in TESTS)],
                         cwd=tmp_path, env=env, capture_output=True, text=True, timeout=600)
    tail = (run.stdout + run.stderr)[-3000:]
    assert run.returncode == 0, tail
    assert "passed" in run.stdout and "skipped" not in run.stdout.splitlines()[-1], tail
