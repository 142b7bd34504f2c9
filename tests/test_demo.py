"""`teleop demo`, the README's first command, end to end (slow: about 2-3 minutes)."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest


@pytest.mark.slow
def test_demo_folds_the_tshirt_from_knowledge_learned_live(tmp_path):
    out = tmp_path / "demo"
    done = subprocess.run([sys.executable, "-m", "teleop_aog", "demo", "--out", str(out), "--demos", "4"],
                          capture_output=True, text=True, timeout=900)
    assert done.returncode == 0, done.stderr
    assert sorted(p.name for p in (out / "session").glob("*.mcap")) == [f"F_{i:03d}.mcap" for i in range(4)]
    model = json.loads((out / "model.json").read_text())
    assert set(model["actions"]) >= {"left_sleeve", "right_sleeve", "left_hem+right_hem"}
    report = (out / "report.md").read_text()
    overall = next(line for line in report.splitlines() if line.startswith("overall: R = "))
    assert float(overall.split()[3]) >= 0.5  # the t-shirt folded
    assert (out / "replay.rrd").stat().st_size > 1_000_000
    assert len(list((out / "figures").glob("*.png"))) == 3
