"""`teleop demo`, the README's first command: end to end (slow), its option checks, and the
recorder running in a thread while the synthetic demonstrator publishes into it over real zenoh."""

from __future__ import annotations

import json

import pytest

from teleop_aog.fixtures.synth import SynthConfig, publish
from teleop_aog.recorder.errors import RecorderError
from teleop_aog.recorder.reader import info
from teleop_aog.recorder.record import BackgroundRecorder, RecordOptions
from teleop_aog.recorder.session import ZenohOptions


@pytest.mark.slow
def test_demo_folds_the_tshirt_from_knowledge_learned_live(tmp_path, teleop):
    out = tmp_path / "demo"
    done = teleop("demo", "--out", str(out), "--demos", "4")
    assert done.returncode == 0, done.stderr
    assert sorted(p.name for p in (out / "session").glob("*.mcap")) == [f"F_{i:03d}.mcap" for i in range(4)]
    model = json.loads((out / "model.json").read_text())
    assert set(model["actions"]) >= {"left_sleeve", "right_sleeve", "left_hem+right_hem"}
    report = (out / "report.md").read_text()
    overall = next(line for line in report.splitlines() if line.startswith("overall: R = "))
    assert float(overall.split()[3]) >= 0.5  # the t-shirt folded
    assert "total: 4 files" in report and "KETF against t-shirt" in report
    assert (out / "replay.rrd").stat().st_size > 1_000_000
    assert len(list((out / "figures").glob("*.png"))) == 3
    stages = [line.split()[2] for line in done.stdout.splitlines() if line.startswith("$ teleop ")]
    assert stages == ["record", "synth", "info", "learn", "replay"]


@pytest.mark.parametrize("args, message", [
    (["--demos", "0"], "--demos must be at least 1, got 0"),
    (["--rate", "0"], "--rate must be positive, got 0.0"),
])
def test_bad_demo_options_are_one_line_and_exit_2(args, message, tmp_path, teleop):
    out = tmp_path / "demo"
    done = teleop.main("demo", "--out", str(out), *args)
    assert done.returncode == 2
    assert done.stderr.strip() == f"teleop demo: {message}"
    assert not out.exists()


def test_the_recorder_thread_records_a_demonstration_published_live(tmp_path, zenoh_endpoint):
    options = RecordOptions(out_dir=tmp_path / "session", episodes=1, zenoh=ZenohOptions(listen=(zenoh_endpoint,)))
    with BackgroundRecorder(options) as recorder:
        sent = publish(SynthConfig(scenes=("F",), demos=1, rate=100.0, quiet=True), ZenohOptions(connect=(zenoh_endpoint,))).sent
        result = recorder.finish(30, wait=True)
    assert result.stopped_by == "1 episode(s) recorded"
    assert [f.path.name for f in result.files] == ["F_000.mcap"]
    gaps = sum(len(f.gaps) for f in result.files)  # the demonstrator's dropped tracking samples, written down
    assert result.messages == sent + gaps == info(result.files[0].path).messages
    assert not result.invalid and not result.unknown


def test_the_recorder_thread_raises_the_error_that_stopped_it(tmp_path, zenoh_endpoint):
    not_a_dir = tmp_path / "session"
    not_a_dir.write_text("a file where the session's directory would go")
    options = RecordOptions(out_dir=not_a_dir, episodes=1, zenoh=ZenohOptions(listen=(zenoh_endpoint,)))
    with pytest.raises(RecorderError, match="exists and is not a directory"):
        with BackgroundRecorder(options):
            pass


def test_a_recorder_that_sees_no_episode_end_is_a_clear_error(tmp_path, zenoh_endpoint):
    options = RecordOptions(out_dir=tmp_path / "session", episodes=1, zenoh=ZenohOptions(listen=(zenoh_endpoint,)))
    with pytest.raises(RecorderError, match=r"the recorder did not reach 1 episode\(s\) within 0.2 s"):
        with BackgroundRecorder(options) as recorder:
            recorder.finish(0.2, wait=True)
