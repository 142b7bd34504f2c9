"""One import namespace (docs/ARCHITECTURE.md): everything installs under ``teleop_aog``, nothing bare.

The wheel is built from a copy of the checkout and installed into a fresh venv beside PyPI's
``fixtures`` (the test dependency whose name our ``fixtures/`` folder would otherwise take);
both must import and work there. The installed CLI must not import a stage package by its bare
name even when run from the checkout, where ``import recorder`` would find the folder.
"""

from __future__ import annotations

import ast
import json
import os
import re
import shutil
import subprocess
import sys
import sysconfig
import venv
import zipfile
from pathlib import Path

import pytest
from helpers_repo import ROOT, tracked_files

BARE = ("teleop", "recorder", "rig", "learner", "robot", "replay", "fixtures", "viewer", "study", "utils", "export")
RECORDING = ROOT / "fixtures" / "recordings" / "t-shirt" / "F_000.mcap"


def test_no_source_file_imports_a_stage_package_by_its_bare_name():
    offenders = []
    for name in tracked_files():
        if not name.endswith(".py"):
            continue
        tree = ast.parse((ROOT / name).read_text(encoding="utf-8"), filename=name)
        for node in ast.walk(tree):
            if isinstance(node, ast.Import):
                roots = [alias.name.split(".")[0] for alias in node.names]
            elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                roots = [node.module.split(".")[0]]
            else:
                continue
            offenders += [f"{name}:{node.lineno}: {r}" for r in roots if r in BARE]
    assert not offenders, offenders


def test_no_code_in_a_string_or_docstring_names_a_bare_stage_module():
    """Scripts run by tests (``python -c``) and examples in docstrings import through teleop_aog too."""
    pattern = re.compile(r"\b(?:from|import) (?:" + "|".join(BARE) + r")\.[a-z_]+")
    offenders = []
    for name in tracked_files():
        if name.endswith((".py", ".md")):
            for number, line in enumerate((ROOT / name).read_text(encoding="utf-8").splitlines(), 1):
                if pattern.search(line):
                    offenders.append(f"{name}:{number}: {line.strip()}")
    assert not offenders, offenders


def test_cli_run_from_the_checkout_imports_no_bare_stage_module(tmp_path):
    """``python -c`` puts the cwd (the checkout) first on sys.path: a bare import would succeed
    there and load a second copy of a stage package; none may happen."""
    model = tmp_path / "model.json"
    code = (
        "import sys\n"
        "from teleop_aog.cli import main\n"
        f"for argv in ({['info', str(RECORDING)]!r}, {['learn', str(RECORDING), '--out', str(model)]!r},\n"
        f"             {['predict', str(model), '--json']!r},\n"
        f"             {['inspect', str(RECORDING), '--out', str(tmp_path / 'f.rrd')]!r}):\n"
        "    assert main(argv) == 0, argv\n"
        f"bare = sorted(m for m in sys.modules if m.split('.')[0] in {BARE!r})\n"
        "print('BARE', bare)\n"
    )
    done = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-2000:]
    assert "BARE []" in done.stdout, done.stdout[-2000:]


@pytest.fixture(scope="module")
def wheel(tmp_path_factory) -> Path:
    """The wheel of a clean copy of the checkout (tracked files only, no build outputs)."""
    src = tmp_path_factory.mktemp("src")
    for name in tracked_files():
        (src / name).parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(ROOT / name, src / name)
    dist = tmp_path_factory.mktemp("dist")
    built = subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "-q", "-w", str(dist), str(src)],
                           capture_output=True, text=True, timeout=600)
    assert built.returncode == 0, built.stderr[-3000:]
    (path,) = dist.glob("teleop_aog-*.whl")
    return path


def test_wheel_holds_one_top_level_package_with_its_data(wheel):
    names = zipfile.ZipFile(wheel).namelist()
    tops = {n.split("/")[0] for n in names}
    assert {t for t in tops if not t.endswith(".dist-info")} == {"teleop_aog"}
    for needed in ("teleop_aog/recorder/schemas/teleop.SceneInfo.json", "teleop_aog/fixtures/task.json",
                   "teleop_aog/fixtures/recordings/t-shirt/F_000.mcap", "teleop_aog/verbs/record.py"):
        assert needed in names, needed
    entry_points = next(n for n in names if n.endswith(".dist-info/entry_points.txt"))
    text = zipfile.ZipFile(wheel).read(entry_points).decode()
    assert "teleop = teleop_aog.cli:main" in text and "teleop_aog.recorder.pytest_plugin" in text


def test_wheel_installs_beside_pypi_fixtures_and_both_work(wheel, tmp_path):
    env_dir = tmp_path / "venv"
    venv.EnvBuilder(with_pip=True).create(env_dir)
    python = env_dir / "bin" / "python"
    pip = [str(python), "-m", "pip", "install", "-q", "--disable-pip-version-check"]
    got = subprocess.run([*pip, "fixtures"], capture_output=True, text=True, timeout=600)
    if got.returncode != 0 and "No matching distribution" in got.stderr + got.stdout:
        pytest.fail(f"PyPI's fixtures could not be installed (no registry?): {got.stderr[-500:]}")
    assert got.returncode == 0, got.stderr[-2000:]
    got = subprocess.run([*pip, "--no-deps", str(wheel)], capture_output=True, text=True, timeout=600)
    assert got.returncode == 0, got.stderr[-2000:]
    # Our dependencies (numpy, mcap, zenoh, ...) come from this test run's environment, after
    # the new venv's own packages: a .pth line adds a path, it does not run that path's .pth
    # files, so the editable install of the checkout stays out.
    site = Path(subprocess.run([str(python), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
                               capture_output=True, text=True, check=True).stdout.strip())
    (site / "zz_outer_deps.pth").write_text(sysconfig.get_paths()["purelib"] + "\n")
    code = (
        "import json, fixtures, teleop_aog\n"
        "from teleop_aog.fixtures import recordings\n"
        "class Probe(fixtures.Fixture):\n"
        "    def _setUp(self): self.value = 42\n"
        "with fixtures.TempDir() as tmp, Probe() as probe:\n"
        "    pypi_ok = probe.value == 42 and __import__('os').path.isdir(tmp.path)\n"
        "import teleop_aog.recorder._chunk\n"
        "print(json.dumps({'pypi_fixtures': fixtures.__file__, 'pypi_ok': pypi_ok, 'ours': teleop_aog.__file__,\n"
        "                  'version': teleop_aog.__version__, 'recordings': len(recordings())}))\n"
    )
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "VIRTUAL_ENV")}
    done = subprocess.run([str(python), "-c", code], cwd=tmp_path, env=env, capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr[-2000:]
    got = json.loads(done.stdout)
    assert got["pypi_ok"] and got["pypi_fixtures"].startswith(str(site)), got
    assert got["ours"].startswith(str(site)) and got["recordings"] == 18 and got["version"] == "0.1.0", got
    recording = site / "teleop_aog" / "fixtures" / "recordings" / "t-shirt" / "A_000.mcap"
    info = subprocess.run([str(env_dir / "bin" / "teleop"), "info", str(recording)], cwd=tmp_path, env=env,
                          capture_output=True, text=True, timeout=120)
    assert info.returncode == 0 and "scene A" in info.stdout, info.stderr[-2000:]
