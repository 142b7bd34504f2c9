"""``teleop learn``, ``teleop predict`` and ``teleop show`` as real subprocesses.

End to end on the synthetic demonstrator's files (``teleop synth``), and the bad-input cases:
exit 2, one line on stderr, nothing written.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from test_learner_episodes import episode_messages

from teleop_aog.recorder.writer import EpisodeWriter


def write_episode(path: Path, msgs) -> Path:
    with EpisodeWriter(path, metadata={"rig": "rig", "scene": "F"}) as w:
        for m in msgs:
            w.write(m.topic, m.data, m.log_time_ns)
    return path


@pytest.fixture(scope="module")
def synth_dir(tmp_path_factory, teleop):
    out = tmp_path_factory.mktemp("synth")
    teleop("synth", "--scene", "B,F", "--demos", "6", "--seed", "3", "--out", out, "--quiet", check=0)
    return out


def test_synth_learn_predict_show(synth_dir, tmp_path, teleop):
    model = tmp_path / "model.json"
    figs = tmp_path / "figs"
    done = teleop("learn", *sorted(synth_dir.glob("F_*.mcap")), "--out", model, "--figures", figs, check=0)
    assert "actions found:" in done.stdout and "T-AOG:" in done.stdout and "OR" in done.stdout
    assert sorted(p.name for p in figs.iterdir()) == ["F_aog.png", "F_grasp_points.png", "F_trajectories.png"]
    obj = json.loads(model.read_text())
    assert obj["format"] == "teleop-aog.model" and obj["scene"] == "F" and len(obj["demos"]) == 6
    assert obj["version"] == 3 and all(p["path"] for d in obj["demos"] for a in d["actions"] for p in a["parts"])  # F records paths
    first = json.loads(teleop("predict", model, "--json", check=0).stdout)
    assert set(first) == {"next", "end"}
    assert sum(first["next"].values()) + first["end"] == pytest.approx(1.0)
    assert set(first["next"]) <= {"left_sleeve", "right_sleeve"}  # the task starts with a sleeve
    # follow the most likely action to the end: P(end) reaches 1 along a demonstrated path
    # (in process on the written model; the command's output is the same call's, checked above)
    from teleop_aog.learner.model import load_model
    from teleop_aog.learner.pcfg import predict_next

    aog = load_model(model).aog
    prefix = []
    for _ in range(10):
        p = predict_next(aog, prefix)
        if p.end == pytest.approx(1.0):
            break
        prefix.append(max(p.next, key=p.next.get))
    assert p.end == pytest.approx(1.0) and "left_hem+right_hem" in prefix
    last = json.loads(teleop("predict", model, *prefix, "--json", check=0).stdout)
    assert last == {"next": {}, "end": pytest.approx(1.0)}
    human = teleop("predict", model, prefix[0], check=0).stdout
    assert "<task complete>" in human
    shown = teleop("show", model, check=0).stdout
    assert "AND S" in shown and "start mean" in shown and "weighted_mean" in shown


def test_per_scene_and_physical(synth_dir, tmp_path, teleop):
    garment = tmp_path / "tshirt.json"
    from teleop_aog.robot.garments import TSHIRT

    garment.write_text(json.dumps({
        "name": TSHIRT.name, "keypoints": TSHIRT.keypoints, "roles": TSHIRT.roles,
        "folds": [{"grasp": list(f.grasp), "line": f.line} for f in TSHIRT.folds],
    }))
    out = tmp_path / "m" / "model.json"
    done = teleop("learn", synth_dir, "--per-scene", "--out", out, "--physical", garment, check=0)
    assert "KETF against t-shirt" in done.stdout
    for scene in "BF":
        obj = json.loads((tmp_path / "m" / f"model_{scene}.json").read_text())
        assert obj["scene"] == scene and obj["ketf"]["total"] > 0


def test_mixed_scenes_without_per_scene_is_exit_2(synth_dir, tmp_path, teleop):
    out = tmp_path / "model.json"
    proc = teleop.main("learn", synth_dir, "--out", out, check=2)
    assert "mix scenes B, F" in proc.stderr and len(proc.stderr.strip().splitlines()) == 1
    assert not out.exists()


@pytest.mark.parametrize("kind", ["missing", "empty", "not_mcap", "no_actions", "empty_dir"])
def test_bad_inputs_exit_2_and_write_nothing(tmp_path, kind, teleop):
    if kind == "missing":
        bad = tmp_path / "nope.mcap"
    elif kind == "empty":
        bad = tmp_path / "empty.mcap"
        bad.write_bytes(b"")
    elif kind == "not_mcap":
        bad = tmp_path / "junk.mcap"
        bad.write_bytes(b"hello world, not an mcap file at all")
    elif kind == "no_actions":
        bad = write_episode(tmp_path / "idle.mcap", episode_messages([], scene="F"))
    else:
        bad = tmp_path / "nothing_here"
        bad.mkdir()
    out = tmp_path / "model.json"
    proc = teleop.main("learn", bad, "--out", out, check=2)
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and str(bad.name) in lines[0], proc.stderr
    assert "Traceback" not in proc.stderr
    assert not out.exists()


def test_predict_bad_input_exit_2(tmp_path, teleop):
    from teleop_aog.learner.learn import learn
    from teleop_aog.learner.model import save_model

    good = write_episode(tmp_path / "F_000.mcap", episode_messages(["left_sleeve", "right_sleeve"], scene="F"))
    model = save_model(learn([good]), tmp_path / "model.json")  # the verb's own writing is tested above
    proc = teleop.main("predict", model, "left_sleeve", "fold_in_three", check=2)
    assert "unknown action 'fold_in_three'" in proc.stderr and str(model) in proc.stderr
    proc = teleop.main("predict", model, "right_sleeve", check=2)
    assert "impossible" in proc.stderr
    junk = tmp_path / "junk.json"
    junk.write_text("[]")
    proc = teleop.main("predict", junk, check=2)
    assert "not a teleop-aog model" in proc.stderr
    assert teleop.main("show", tmp_path / "missing.json", check=2).stderr.count("\n") == 1


@pytest.mark.slow
def test_learned_probabilities_match_the_demonstrators_task(tmp_path, teleop):
    """300 scene-A demos of fixtures/task.json: orders 0.7/0.3, the optional step 0.4."""
    teleop("synth", "--scene", "A", "--demos", "300", "--seed", "9", "--out", tmp_path / "a", "--quiet", check=0)
    model = tmp_path / "a.json"
    teleop("learn", tmp_path / "a", "--out", model, "--quiet", check=0)
    first = json.loads(teleop("predict", model, "--json", check=0).stdout)
    assert first["next"]["left_sleeve"] == pytest.approx(0.7, abs=0.05)
    after = json.loads(teleop("predict", model, "right_sleeve", "left_sleeve", "left_hem+right_hem", "--json", check=0).stdout)
    assert after["next"]["left_chest"] == pytest.approx(0.4, abs=0.05)
    assert after["end"] == pytest.approx(0.6, abs=0.05)


def test_grip_alone_segments_synth_episodes_like_their_events(synth_dir):
    """A live rig sends no grasp/release events: grip + hand poses must give the same actions."""
    from teleop_aog.learner.episode import decode_messages
    from teleop_aog.learner.segment import segment
    from teleop_aog.recorder.reader import read_messages

    for path in sorted(synth_dir.glob("F_*.mcap")):
        msgs = list(read_messages(path))
        with_events = [a.label for a in segment(decode_messages(msgs, str(path)))]
        grip_only = [a.label for a in segment(decode_messages([m for m in msgs if not m.topic.endswith("/events")], str(path)))]
        assert grip_only == with_events and len(with_events) >= 3
