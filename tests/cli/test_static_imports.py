"""Static tools follow the install: pyright (npm, ``tests/pyright``) resolves every ``teleop_aog``
import in the tree, and every module file of a package folder is importable under its
``teleop_aog`` name.

The README installs the checkout as a strict editable install: a link tree of the package
folders under ``build/``, which pyright and IDEs read like any installed package (the default
editable install maps folders through an import hook that no static tool runs). A link tree
holds the files that existed when it was made, so a module added since needs the install run
again; the second test says so by name. ``npm install`` in ``tests/pyright`` (``.ci/run`` does it)
brings pyright; without node and npm the pyright test is skipped, saying why.
"""

from __future__ import annotations

import importlib.util
import json
import shutil
import subprocess
import sys
import warnings
from pathlib import Path

import pytest
from helpers_repo import ROOT, tracked_files

PYRIGHT_DIR = ROOT / "tests" / "pyright"
# Folders that install as teleop_aog's subpackages (pyproject.toml's package-dir), and the root.
PACKAGES = {"teleop_aog": "teleop_aog", "utils": "teleop_aog.utils", "recorder": "teleop_aog.recorder",
            "rig": "teleop_aog.rig", "learner": "teleop_aog.learner", "robot": "teleop_aog.robot",
            "fixtures": "teleop_aog.fixtures", "viewer": "teleop_aog.viewer", "replay": "teleop_aog.replay",
            "study": "teleop_aog.study", "export": "teleop_aog.export"}


def test_every_package_module_is_importable_by_its_teleop_aog_name():
    missing = []
    for name in tracked_files("*.py"):
        folder, _, rest = name.partition("/")
        if folder not in PACKAGES or not rest:
            continue
        parts = Path(rest).with_suffix("").parts
        dotted = ".".join([PACKAGES[folder], *(p for p in parts if p != "__init__")])
        if importlib.util.find_spec(dotted) is None:
            missing.append(f"{name} ({dotted})")
    assert not missing, ("not importable; a strict editable install links only the files that existed "
                         f"when it ran: run the README's install again: {missing}")


def test_pyright_resolves_every_teleop_aog_import(tmp_path):
    pyright = PYRIGHT_DIR / "node_modules" / ".bin" / "pyright"
    if not pyright.exists():
        reason = ("pyright is not installed: `cd tests/pyright && npm install`" if shutil.which("npm")
                  else "node/npm not found on PATH: cannot run pyright")
        warnings.warn(UserWarning(f"static import check skipped: {reason}"))
        pytest.skip(reason)
    # Import resolution only: type errors are not this test's business, so neither libraries'
    # types nor the bodies of unannotated functions are analysed (half the time); an import
    # inside such a body is still resolved, which the probe below proves on every run.
    config = tmp_path / "pyrightconfig.json"
    config.write_text(json.dumps({"typeCheckingMode": "off", "reportMissingImports": "error",
                                  "reportMissingModuleSource": "none", "useLibraryCodeForTypes": False,
                                  "analyzeUnannotatedFunctions": False}))
    probe = tmp_path / "probe.py"
    probe.write_text("def lazy(x):\n    from teleop_aog.no_such_module import y\n    return y\n")
    files = [str(ROOT / f) for f in tracked_files("*.py")] + [str(probe)]
    run = subprocess.run([str(pyright), "-p", str(config), "--pythonpath", sys.executable, "--outputjson", *files],
                         cwd=ROOT, capture_output=True, text=True, timeout=600)
    try:
        report = json.loads(run.stdout)
    except json.JSONDecodeError:
        pytest.fail(f"pyright printed no JSON report (exit {run.returncode}): {run.stderr[-2000:]}")
    assert report["summary"]["filesAnalyzed"] >= len(files) * 0.9, report["summary"]
    missing = [d for d in report["generalDiagnostics"]
               if d.get("rule") == "reportMissingImports" and "teleop_aog" in d["message"]]
    assert any(Path(d["file"]) == probe for d in missing), "the probe's unresolved lazy import went unreported"
    unresolved = [f"{Path(d['file']).relative_to(ROOT)}:{d['range']['start']['line'] + 1}: {d['message']}"
                  for d in missing if Path(d["file"]) != probe]
    assert not unresolved, unresolved
