"""What a person sees (issue 27): each kind of rerun file opened in the real rerun web viewer
(served on loopback, headless Chromium on SwiftShader, nothing but loopback reachable),
captured at a few times and checked as a person would look: every panel has data, a
replay's cloth is in its part colours over most of its area from above, at its first frame
and at the end, and every AOG node's label is readable where the layout puts it (none
overlapping, none out of the view). The capturing and the checks are ``docs/screenshots.py``'s, the code that
makes the README's pictures, so the two cannot drift.

A closed-loop replay of a learned towel and the inspection of the model run by default (about
two minutes: a viewer loading a replay on a software renderer is slow); an open-loop
replay, a teleop recording replayed and the inspection of a recording are marked slow.
"""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest
from helpers_rerun import screenshots_module

from teleop_aog.fixtures import recordings

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
pytestmark = pytest.mark.skipif(CHROMIUM is None, reason="needs Chromium (apt-get install -y chromium)")
TOWEL = recordings("towel")[0]
SIZE = (1600, 900)
#: Share of the cloth's area (from above) that must be drawn in part colours.
MIN_COVERAGE = 0.7


S = screenshots_module()


def shoot_and_look(rrd: Path, times, out: Path) -> list:
    """Capture ``rrd`` at each of ``times`` (None: as it opens) and check each picture."""
    shots = [S.Shot(f"{rrd.stem}_{k}", rrd, t, rrd.name) for k, t in enumerate(times)]
    paths = S.shoot(shots, out, SIZE, CHROMIUM, settle_s=20)
    return [S.look(p, rrd, t) for p, t in zip(paths, times)]


def check_replay(rrd: Path, out: Path, min_panels: int = 4) -> None:
    """A replay at its cloth's first frame and at its end: its panels (the two 3D views, the
    AOG with knowledge, plots, texts) all with data, the cloth in part colours from above."""
    times, *_ = S.cloth_frames(rrd)
    for seen, when in zip(shoot_and_look(rrd, [times[0], times[-1]], out), ("first frame", "end")):
        print(f"{rrd.name} at its {when}: {seen}")
        assert len(seen.panels) >= min_panels and not seen.empty, f"{rrd.name} at its {when}: {seen}"
        assert seen.coverage >= MIN_COVERAGE, f"{rrd.name} at its {when}: {seen}"
        assert seen.aog is None or seen.aog[0] == seen.aog[1], f"{rrd.name} at its {when}: {seen}"


def test_a_closed_loop_replay_looks_right(towel_model, tmp_path, teleop):
    rrd = tmp_path / "closed_loop.rrd"
    done = teleop("replay", str(towel_model), "--rrd", str(rrd))
    assert done.returncode == 0, done.stderr
    check_replay(rrd, tmp_path)


def test_the_inspection_of_a_model_looks_right(towel_model, tmp_path, teleop):
    rrd = tmp_path / "model.rrd"
    done = teleop("inspect", str(towel_model), "--out", str(rrd))
    assert done.returncode == 0, done.stderr
    (seen,) = shoot_and_look(rrd, [None], tmp_path)
    assert len(seen.panels) >= 2 and not seen.empty, str(seen)
    assert seen.aog is not None and seen.aog[0] == seen.aog[1] >= 3, str(seen)  # every node readable, none overlapping


@pytest.mark.slow
def test_an_open_loop_replay_looks_right(towel_model, tmp_path, teleop):
    rrd = tmp_path / "open_loop.rrd"
    done = teleop("replay", str(towel_model), "--open-loop", "--rrd", str(rrd))
    assert done.returncode == 0, done.stderr
    check_replay(rrd, tmp_path)


@pytest.mark.slow
def test_a_replayed_teleop_recording_looks_right(tmp_path, teleop):
    rrd = tmp_path / "teleop.rrd"
    done = teleop("replay", str(TOWEL), "--rate", "2", "--rrd", str(rrd))
    assert done.returncode == 0, done.stderr
    check_replay(rrd, tmp_path)


@pytest.mark.slow
def test_a_live_run_looks_right(tmp_path, teleop):
    from teleop_aog.recorder.session import loopback_endpoint
    from teleop_aog.utils.ports import free_port

    rrd, endpoint = tmp_path / "live.rrd", loopback_endpoint(free_port())
    live = teleop.popen("replay", "--live", "--clutch", "off", "--garment", "towel", "--listen", endpoint,
                        "--duration", "22", "--rrd", str(rrd), "--quiet")
    try:
        teleop("stream", TOWEL, "--rate", "0.5", "--connect", endpoint, "--wait", "60", timeout=120)
        _, stderr = live.communicate(timeout=180)
    finally:
        live.kill()
    assert live.returncode == 0, stderr
    check_replay(rrd, tmp_path, min_panels=3)  # no knowledge: the two 3D views and the plots


@pytest.mark.slow
def test_the_inspection_of_a_recording_looks_right(tmp_path, teleop):
    rrd = tmp_path / "recording.rrd"
    done = teleop("inspect", str(TOWEL), "--out", str(rrd))
    assert done.returncode == 0, done.stderr
    times, = [[t for t in (S._last_time(c) for c in __import__("rerun").chunk.RrdReader(rrd).stream()
                          if not c.is_static) if t is not None]]
    (seen,) = shoot_and_look(rrd, [max(times) / 2], tmp_path)
    assert len(seen.panels) >= 3 and not seen.empty, str(seen)
