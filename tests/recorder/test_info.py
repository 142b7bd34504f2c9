"""teleop info: one file, a directory with a total, --json, and bad files (exit 2, one line)."""

import json
from pathlib import Path

import pytest
from helpers_mcap import T0_NS, input_payload, pose_payload, small_episode, write_recording

from teleop_aog.recorder import reader

RECORDINGS = Path(__file__).resolve().parents[2] / "fixtures" / "recordings"


def test_info_describes_topics_episodes_and_scene(tmp_path, teleop):
    path = tmp_path / "ep.mcap"
    msgs = small_episode(seconds=2.0, episode=3, scene="E")
    msgs.append(("teleop/rig0/left/pose", b"{broken", T0_NS + 5))
    msgs.append(("teleop/rig0/right/input", input_payload(500, T0_NS + 6, hand="right"), T0_NS + 6))
    msgs.sort(key=lambda m: m[2])
    write_recording(path, msgs)
    fi = reader.info(path)
    head = next(t for t in fi.topics if t.topic == "teleop/rig0/head/pose")
    assert head.count == 180 and head.rate_hz == pytest.approx(90.0, rel=0.01)
    assert fi.duration_s == pytest.approx(2.0, abs=0.02)
    assert [(e.episode, round(e.duration_s, 2)) for e in fi.episodes] == [(3, 2.0)]
    assert fi.scenes[0]["scene"] == "E" and fi.scenes[0]["garment"] == "towel" and fi.scenes[0]["subject"] == "s01"
    assert fi.invalid == {"teleop/rig0/left/pose": 1}
    right = next(t for t in fi.topics if t.topic == "teleop/rig0/right/input")
    assert right.restarts == 1  # seq 500 early, then 0.. again

    res = teleop("info", str(path))
    assert res.returncode == 0, res.stderr
    assert "teleop/rig0/head/pose" in res.stdout and "90.0" in res.stdout
    assert "episode 3: 2.00 s" in res.stdout and "scene E" in res.stdout
    assert "invalid: 1 on teleop/rig0/left/pose" in res.stdout

    res = teleop("info", str(path), "--json")
    doc = json.loads(res.stdout)
    (f,) = doc["files"]
    assert f["messages"] == len(msgs) and doc["total"]["invalid"] == 1
    assert {t["topic"]: t["count"] for t in f["topics"]}["teleop/rig0/tf"] == 2
    assert f["metadata"]["teleop.session"]["scene"] == "E"


def test_info_on_a_directory_totals_every_file(tmp_path, teleop):
    write_recording(tmp_path / "s" / "A_000.mcap", small_episode(seconds=1.0, scene="A"))
    write_recording(tmp_path / "s" / "A_001.mcap", small_episode(seconds=0.5, scene="A", episode=1))
    res = teleop("info", str(tmp_path / "s"))
    assert res.returncode == 0, res.stderr
    assert "A_000.mcap" in res.stdout and "A_001.mcap" in res.stdout
    assert "total: 2 files" in res.stdout and "2 episodes" in res.stdout
    doc = json.loads(teleop("info", str(tmp_path / "s"), "--json").stdout)
    assert doc["total"]["files"] == 2
    assert doc["total"]["messages"] == sum(f["messages"] for f in doc["files"])


def _truncated(tmp_path):
    write_recording(tmp_path / "full.mcap", [("teleop/r/head/pose", pose_payload(i, T0_NS + i), T0_NS + i) for i in range(50)])
    return (tmp_path / "full.mcap").read_bytes()[:-30]


@pytest.mark.parametrize(
    ("name", "content", "problem"),
    [
        ("empty.mcap", b"", "empty file"),
        ("text.mcap", b"just some text\n", "not an MCAP file"),
        ("cut.mcap", None, "truncated"),
    ],
)
def test_bad_files_exit_2_with_one_line_naming_the_file(tmp_path, name, content, problem, teleop):
    path = tmp_path / name
    path.write_bytes(_truncated(tmp_path) if content is None else content)
    res = teleop.main("info", str(path))
    assert res.returncode == 2
    assert res.stdout == ""
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and str(path) in lines[0] and problem in lines[0], res.stderr


def test_a_directory_with_a_bad_file_describes_the_others_then_names_it(tmp_path, teleop):
    """A session being recorded: its open file has no footer yet."""
    write_recording(tmp_path / "s" / "A_000.mcap", small_episode(seconds=0.5, scene="A"))
    (tmp_path / "s" / "A_001.mcap").write_bytes(_truncated(tmp_path))
    res = teleop.main("info", str(tmp_path / "s"))
    assert res.returncode == 2
    assert "A_000.mcap" in res.stdout and "scene A" in res.stdout and "total" not in res.stdout
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and "A_001.mcap" in lines[0] and "truncated" in lines[0] and "teleop recover" in lines[0]
    res = teleop.main("info", str(tmp_path / "s"), "--json")
    assert res.returncode == 2 and [f["path"].endswith("A_000.mcap") for f in json.loads(res.stdout)["files"]] == [True]


def test_missing_path_and_empty_directory_exit_2(tmp_path, teleop):
    res = teleop.main("info", str(tmp_path / "nothing"))
    assert res.returncode == 2 and "no such file" in res.stderr
    (tmp_path / "emptydir").mkdir()
    res = teleop.main("info", str(tmp_path / "emptydir"))
    assert res.returncode == 2 and "no .mcap files" in res.stderr


def test_every_verb_finds_recordings_the_same_way(tmp_path, teleop):
    """One expansion (recorder.reader.find_recordings): files as given, directories recursively."""
    from teleop_aog.recorder.errors import RecorderError
    from teleop_aog.recorder.reader import find_recording, find_recordings

    committed = find_recordings(RECORDINGS)
    assert len(committed) == 22 and committed == sorted(committed)
    one = RECORDINGS / "towel" / "F_000.mcap"
    assert find_recordings([one, RECORDINGS / "towel", one]) == [one]  # each file once, in order
    assert find_recording(RECORDINGS / "towel") == one
    with pytest.raises(RecorderError, match="holds 18 recordings; give one file"):
        find_recording(RECORDINGS / "t-shirt")
    with pytest.raises(RecorderError, match="no recordings given"):
        find_recordings([])
    # the verbs that take recordings agree on a directory of directories
    res = teleop.main("stream", str(RECORDINGS), "--rate", "-1")
    assert res.returncode == 2 and "--rate" in res.stderr  # past discovery: the folder held recordings
    res = teleop.main("learn", str(tmp_path / "none"), "--out", str(tmp_path / "m.json"))
    assert res.returncode == 2 and f"{tmp_path / 'none'}: no such file or directory" in res.stderr
    res = teleop.main("inspect", str(RECORDINGS / "t-shirt"), "--out", str(tmp_path / "x.rrd"))
    assert res.returncode == 2 and "holds 18 recordings" in res.stderr
