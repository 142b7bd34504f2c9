"""The committed recordings are what fixtures/README.md's commands make, byte for byte."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

RECORDINGS = Path(__file__).resolve().parent.parent / "fixtures" / "recordings"
OTHER_GARMENTS = ("towel", "trousers", "shorts", "dress")


def _synth(*args: str) -> None:
    res = subprocess.run([sys.executable, "-m", "teleop_aog", "synth", "--quiet", *args], capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr


def test_committed_set_is_complete():
    names = sorted(p.relative_to(RECORDINGS).as_posix() for p in RECORDINGS.rglob("*.mcap"))
    expected = sorted([f"t-shirt/{s}_{e:03d}.mcap" for s in "ABCDEF" for e in range(3)] + [f"{g}/F_000.mcap" for g in OTHER_GARMENTS])
    assert names == expected
    assert sum(p.stat().st_size for p in RECORDINGS.rglob("*.mcap")) < 8e6


def test_first_recording_regenerates_byte_for_byte(tmp_path):
    _synth("--scene", "A", "--demos", "1", "--seed", "0", "--out", str(tmp_path))
    assert (tmp_path / "A_000.mcap").read_bytes() == (RECORDINGS / "t-shirt" / "A_000.mcap").read_bytes()


@pytest.mark.slow
def test_whole_committed_set_regenerates_byte_for_byte(tmp_path):
    _synth("--scene", "all", "--demos", "3", "--seed", "0", "--out", str(tmp_path / "t-shirt"))
    for g in OTHER_GARMENTS:
        _synth("--scene", "F", "--demos", "1", "--garment", g, "--seed", "0", "--out", str(tmp_path / g))
    for path in RECORDINGS.rglob("*.mcap"):
        assert (tmp_path / path.relative_to(RECORDINGS)).read_bytes() == path.read_bytes(), path


def test_recordings_accessor():
    from teleop_aog.fixtures import recordings
    from teleop_aog.fixtures.errors import FixturesError

    assert [p.name for p in recordings()][:3] == ["A_000.mcap", "A_001.mcap", "A_002.mcap"]
    assert [p.name for p in recordings("dress")] == ["F_000.mcap"]
    with pytest.raises(FixturesError, match="no committed recordings; expected one of dress, shorts"):
        recordings("sock")
