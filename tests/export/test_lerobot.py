"""The LeRobotDataset v3.0 export read back by readers this project did not write: pyarrow and
Hugging Face ``datasets`` for the parquet files, pandas for the tasks as lerobot reads them,
PyAV for every video frame; the stats recomputed from the parquet."""

from __future__ import annotations

import json
from pathlib import Path

import av
import datasets
import numpy as np
import pandas as pd
import pyarrow.parquet as pq
import pytest
from helpers_mcap import RIG, T0_NS, event_payload, scene_payload, write_recording

from teleop_aog.cli import main
from teleop_aog.export.human import ACTION_NAMES, IDLE, STATE_NAMES, episodes_of
from teleop_aog.export.lerobot import QUANTILES, LeRobotEpisode, write_dataset
from teleop_aog.fixtures import recordings
from teleop_aog.learner.episode import load_episodes_of
from teleop_aog.learner.segment import segment

SOURCES = [recordings("t-shirt")[i] for i in (0, 3, 15)]  # A_000, B_000, F_000
FPS = 30


@pytest.fixture(scope="module")
def human(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("lerobot") / "human"
    assert main(["export", *map(str, SOURCES), "--format", "lerobot", "--out", str(root), "--quiet"]) == 0
    return root


def _gradient_frames(n: int, h: int, w: int, phase: int) -> np.ndarray:
    """Smooth images (lossy H.264 keeps them close) with a flat blue of their own per frame
    (which tells neighbours apart)."""
    y, x = np.mgrid[0:h, 0:w]
    frames = np.empty((n, h, w, 3), dtype=np.uint8)
    for k in range(n):
        frames[k, ..., 0] = x * 255 // (w - 1)
        frames[k, ..., 1] = y * 255 // (h - 1)
        frames[k, ..., 2] = (37 * k + phase) % 200 + 28
    return frames


@pytest.fixture(scope="module")
def with_cameras(tmp_path_factory) -> tuple[Path, list[LeRobotEpisode]]:
    rng = np.random.default_rng(7)
    episodes = []
    for e, n in enumerate((40, 25, 33)):
        episodes.append(LeRobotEpisode(
            fps=FPS, timestamps=np.arange(n) / FPS, state=rng.normal(size=(n, 4)), state_names=["j0", "j1", "j2", "g"],
            action=rng.normal(size=(n, 2)), action_names=["a0", "a1"], task="fold the towel" if e != 1 else "fold it",
            subtasks=["reach"] * 10 + ["grasp"] * (n - 10),
            images={"head": _gradient_frames(n, 48, 64, 10 * e), "left_wrist": _gradient_frames(n, 32, 32, 7 * e)},
            source=f"ep{e}"))
    root = tmp_path_factory.mktemp("lerobot") / "cams"
    write_dataset(root, episodes, robot_type="baxter")
    return root, episodes


def _data(root: Path) -> datasets.Dataset:
    return datasets.Dataset.from_parquet(str(root / "data" / "chunk-000" / "file-000.parquet"))


def _episodes(root: Path) -> datasets.Dataset:
    return datasets.Dataset.from_parquet(str(root / "meta" / "episodes" / "chunk-000" / "file-000.parquet"))


def test_the_layout_and_info(human):
    info = json.loads((human / "meta" / "info.json").read_text())
    assert info["codebase_version"] == "v3.0" and info["fps"] == FPS
    assert info["total_episodes"] == 3 and info["total_tasks"] == 1 and info["splits"] == {"train": "0:3"}
    assert info["features"]["observation.state"] == {"dtype": "float32", "shape": [23], "names": STATE_NAMES}
    assert info["features"]["action"] == {"dtype": "float32", "shape": [16], "names": ACTION_NAMES}
    env = info["features"]["observation.environment_state"]
    keypoints = sorted(load_episodes_of(SOURCES[0])[0].scene.garment.keypoints)
    assert env["dtype"] == "float32" and env["names"] == [f"{k}.{c}" for k in keypoints for c in "xyz"]
    assert env["shape"] == [3 * len(keypoints)] and "left_sleeve.x" in env["names"]
    assert info["features"]["subtask_index"]["dtype"] == "int64" and info["video_path"] is None
    for rel in ("meta/stats.json", "meta/tasks.parquet", "meta/subtasks.parquet",
                "meta/episodes/chunk-000/file-000.parquet", "data/chunk-000/file-000.parquet"):
        assert (human / rel).is_file(), rel
    table = pq.read_table(human / info["data_path"].format(chunk_index=0, file_index=0))
    assert table.num_rows == info["total_frames"]
    assert set(table.column_names) == {k for k, f in info["features"].items() if f["dtype"] != "video"}


def test_frames_timestamps_and_episode_ranges(human):
    data, eps = _data(human), _episodes(human)
    assert data.features["observation.state"].length == 23 and data.features["action"].length == 16
    ep_index = np.array(data["episode_index"])
    assert len(data) == sum(eps["length"])
    expected = [episodes_of(s)[0] for s in SOURCES]
    assert eps["length"] == [len(e) for e in expected]
    for row in eps:
        i, lo, hi = row["episode_index"], row["dataset_from_index"], row["dataset_to_index"]
        assert hi - lo == row["length"] and np.all(ep_index[lo:hi] == i) and ep_index.tolist().count(i) == row["length"]
        frames = data.select(range(lo, hi))
        k = np.arange(row["length"])
        assert frames["frame_index"] == k.tolist() and frames["index"] == list(range(lo, hi))
        assert np.array_equal(np.array(frames["timestamp"], dtype=np.float32), (k / FPS).astype(np.float32))
        src = expected[i]
        assert np.array_equal(np.array(frames["observation.state"]), src.state.astype(np.float32))
        assert np.array_equal(np.array(frames["action"]), src.action.astype(np.float32))
        assert np.array_equal(np.array(frames["observation.environment_state"]), src.env_state.astype(np.float32))
    assert eps["dataset_from_index"][0] == 0 and eps["dataset_to_index"][-1] == len(data)
    assert all(a == b for a, b in zip(eps["dataset_to_index"][:-1], eps["dataset_from_index"][1:]))


def test_tasks_and_subtasks_as_lerobot_reads_them(human):
    data, eps = _data(human), _episodes(human)
    tasks = pd.read_parquet(human / "meta" / "tasks.parquet")  # lerobot: tasks.iloc[task_index].name
    subtasks = pd.read_parquet(human / "meta" / "subtasks.parquet")
    assert list(tasks.index) == ["fold the t-shirt"] and list(tasks["task_index"]) == [0]
    assert list(subtasks["subtask_index"]) == list(range(len(subtasks)))
    assert eps["tasks"] == [["fold the t-shirt"]] * 3
    names = np.array(subtasks.index)
    for row in eps:
        lo, hi = row["dataset_from_index"], row["dataset_to_index"]
        frames = data.select(range(lo, hi))
        assert {tasks.iloc[t].name for t in frames["task_index"]} == set(row["tasks"])
        labels = names[np.array(frames["subtask_index"])]
        source = SOURCES[row["episode_index"]]
        (episode,) = load_episodes_of(source)
        actions = segment(episode)
        # Frame k is at the latest first sample of the poses + k/fps: each action's middle frame carries its label.
        start_ns = max(int(episode.positions[h].times_ns[0]) for h in ("left", "right"))
        for a in actions:
            k = int(((a.start_ns + a.end_ns) // 2 - start_ns) * FPS // 1_000_000_000)
            if 0 <= k < len(labels):
                assert labels[k] == a.label, (source, a.label)
        assert set(labels) == {a.label for a in actions} | {IDLE}


def _recomputed(values: np.ndarray) -> dict[str, np.ndarray]:
    v = values.reshape(len(values), -1).astype(np.float64)
    return {"min": v.min(0), "max": v.max(0), "mean": v.mean(0), "std": v.std(0)}


def test_stats_equal_the_data(human):
    stats = json.loads((human / "meta" / "stats.json").read_text())
    table = pq.read_table(human / "data" / "chunk-000" / "file-000.parquet")
    eps = _episodes(human)
    for key in table.column_names:
        values = np.array(table[key].to_pylist())
        want = _recomputed(values)
        for name, value in want.items():
            np.testing.assert_allclose(np.ravel(stats[key][name]), value, rtol=1e-9, atol=1e-12, err_msg=f"{key} {name}")
        assert stats[key]["count"] == [len(values)]
        for q in QUANTILES:
            name = f"q{round(q * 100):02d}"
            np.testing.assert_allclose(np.ravel(stats[key][name]), np.quantile(values.reshape(len(values), -1), q, axis=0))
        for row in eps:  # and per episode, in the episodes file
            part = values[row["dataset_from_index"]:row["dataset_to_index"]]
            np.testing.assert_allclose(np.ravel(row[f"stats/{key}/mean"]), _recomputed(part)["mean"], rtol=1e-9, atol=1e-12)
            assert row[f"stats/{key}/count"] == [len(part)]


@pytest.fixture(scope="module")
def split(with_cameras, tmp_path_factory) -> tuple[Path, list[LeRobotEpisode]]:
    """The same episodes with file limits so small that each episode takes a file of its own,
    two files a chunk: data and videos in chunk-000/file-000, chunk-000/file-001, chunk-001/file-000."""
    _, episodes = with_cameras
    root = tmp_path_factory.mktemp("lerobot") / "split"
    write_dataset(root, episodes, robot_type="baxter", data_file_mb=0.001, video_file_mb=0.001, chunks_size=2)
    return root, episodes


def _all_data(root: Path) -> datasets.Dataset:
    return datasets.Dataset.from_parquet(sorted(str(p) for p in (root / "data").glob("*/*.parquet")))


@pytest.mark.parametrize("which", ["with_cameras", "split"])
def test_every_video_frame_decodes_at_its_timestamp(which, request):
    root, episodes = request.getfixturevalue(which)
    info = json.loads((root / "meta" / "info.json").read_text())
    data, eps = _all_data(root), _episodes(root)
    assert info["robot_type"] == "baxter" and info["total_frames"] == len(data) == sum(map(len, episodes))
    for cam in ("head", "left_wrist"):
        key = f"observation.images.{cam}"
        ft = info["features"][key]
        h, w = episodes[0].images[cam].shape[1:3]
        assert ft["dtype"] == "video" and ft["shape"] == [h, w, 3] and ft["names"] == ["height", "width", "channels"]
        assert ft["info"]["video.codec"] == "h264" and ft["info"]["video.pix_fmt"] == "yuv420p"
        assert ft["info"]["video.fps"] == FPS and (ft["info"]["video.height"], ft["info"]["video.width"]) == (h, w)
        decoded = {}  # lerobot's lookup: the episode's file, at from_timestamp + the frame's timestamp
        for path in sorted((root / "videos" / key).glob("*/*.mp4")):
            with av.open(str(path)) as f:
                decoded[path] = [(float(fr.time), fr.to_ndarray(format="rgb24")) for fr in f.decode(video=0)]
        assert sum(map(len, decoded.values())) == len(data)
        source = np.concatenate([ep.images[cam] for ep in episodes])
        for row in eps:
            lo, frm = row["dataset_from_index"], row[f"videos/{key}/from_timestamp"]
            path = root / info["video_path"].format(video_key=key, chunk_index=row[f"videos/{key}/chunk_index"],
                                                    file_index=row[f"videos/{key}/file_index"])
            assert row[f"videos/{key}/to_timestamp"] == pytest.approx(frm + row["length"] / FPS)
            by_time = {round(t * FPS): image for t, image in decoded[path]}
            for k in range(row["length"]):
                image = by_time[round((frm + data[lo + k]["timestamp"]) * FPS)]
                errors = {j: np.abs(image.astype(int) - source[lo + j]).mean() for j in (k - 1, k, k + 1)
                          if 0 <= j < row["length"]}
                assert errors[k] < 6 and min(errors, key=errors.get) == k, "the frame of its own index"
        stats = json.loads((root / "meta" / "stats.json").read_text())[key]
        pixels = source.reshape(-1, 3) / 255.0
        np.testing.assert_allclose(np.array(stats["mean"]).reshape(3), pixels.mean(0))
        np.testing.assert_allclose(np.array(stats["std"]).reshape(3), pixels.std(0))
        for name, f in (("min", np.min), ("max", np.max)):
            np.testing.assert_allclose(np.array(stats[name]).reshape(3), f(pixels, axis=0))
        for q in QUANTILES:  # exact, from the pixel histogram, as np.quantile interpolates them
            np.testing.assert_allclose(np.array(stats[f"q{round(q * 100):02d}"]).reshape(3), np.quantile(pixels, q, axis=0))
        assert np.array(stats["min"]).shape == (3, 1, 1) and stats["count"] == [len(source)]


def test_episodes_are_packed_into_files_as_lerobot_packs_them(split, with_cameras):
    root, episodes = split
    info = json.loads((root / "meta" / "info.json").read_text())
    assert (info["data_files_size_in_mb"], info["video_files_size_in_mb"], info["chunks_size"]) == (0.001, 0.001, 2)
    eps = _episodes(root)
    where = [(0, 0), (0, 1), (1, 0)]  # one episode a file, two files a chunk
    assert [(r["data/chunk_index"], r["data/file_index"]) for r in eps] == where
    for row, (chunk, file) in zip(eps, where):
        part = pq.read_table(root / info["data_path"].format(chunk_index=chunk, file_index=file))
        assert part.column("episode_index").to_pylist() == [row["episode_index"]] * row["length"]
        assert part.column("index").to_pylist() == list(range(row["dataset_from_index"], row["dataset_to_index"]))
        for cam in ("head", "left_wrist"):
            key = f"videos/observation.images.{cam}"
            assert (row[f"{key}/chunk_index"], row[f"{key}/file_index"], row[f"{key}/from_timestamp"]) == (chunk, file, 0.0)
    assert _all_data(root)["observation.state"] == _all_data(with_cameras[0])["observation.state"]  # the same rows


def test_packing_follows_lerobots_rule():
    from teleop_aog.export.lerobot import next_file, pack

    assert pack([40, 40, 40], 100) == [0, 0, 1]  # 40 + 40 + 40 >= 100: the third starts a file
    assert pack([60, 40, 10], 100) == [0, 1, 1]  # 60 + 40 reaches the limit
    assert pack([150, 10], 100) == [0, 1]  # an episode larger than the limit has a file of its own
    assert next_file(0, 998, 1000) == (0, 999) and next_file(0, 999, 1000) == (1, 0)


def test_datasets_loads_the_whole_data_folder(with_cameras):
    root, episodes = with_cameras
    ds = datasets.load_dataset("parquet", data_dir=str(root / "data"), split="train")
    assert len(ds) == sum(map(len, episodes))
    assert ds.features["observation.state"].length == 4
    assert sorted(set(ds["episode_index"])) == [0, 1, 2]
    subtasks = pd.read_parquet(root / "meta" / "subtasks.parquet")
    assert list(subtasks.index) == ["reach", "grasp"]
    tasks = pd.read_parquet(root / "meta" / "tasks.parquet")
    assert list(tasks.index) == ["fold the towel", "fold it"]
    assert [tasks.iloc[t].name for t in sorted(set(ds["task_index"]))] == ["fold the towel", "fold it"]


def test_the_writer_refuses_what_lerobot_could_not_read(tmp_path):
    from teleop_aog.export.errors import ExportError

    good = LeRobotEpisode(fps=10, timestamps=np.arange(5) / 10, state=np.zeros((5, 2)), state_names=["a", "b"],
                          action=np.zeros((5, 1)), action_names=["u"], task="t", source="ep")
    with pytest.raises(ExportError, match="timestamp 4"):
        write_dataset(tmp_path / "a", [LeRobotEpisode(**{**good.__dict__, "timestamps": np.array([0, .1, .2, .3, .5])})])
    with pytest.raises(ExportError, match="NaN"):
        write_dataset(tmp_path / "b", [LeRobotEpisode(**{**good.__dict__, "state": np.full((5, 2), np.nan)})])
    with pytest.raises(ExportError, match="even H and W"):
        write_dataset(tmp_path / "c", [LeRobotEpisode(**{**good.__dict__, "images": {"c": np.zeros((5, 3, 4, 3), np.uint8)}})])
    with pytest.raises(ExportError, match="differ"):
        write_dataset(tmp_path / "d", [good, LeRobotEpisode(**{**good.__dict__, "fps": 20})])


def _one_error_line(capsys, *needles: str) -> None:
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("teleop export: "), err
    for needle in needles:
        assert needle in err[0], err[0]


def test_cli_bad_input_is_one_line_exit_2(tmp_path, capsys):
    bad = tmp_path / "x.mcap"
    bad.write_bytes(b"\x89MCAP0\r\n but no more")
    assert main(["export", str(bad), "--format", "lerobot", "--out", str(tmp_path / "ds")]) == 2
    _one_error_line(capsys, str(bad), "truncated")
    empty = tmp_path / "F_000.mcap"
    write_recording(empty, [(f"teleop/{RIG}/scene", scene_payload(0, T0_NS, rig=RIG), T0_NS),
                            (f"teleop/{RIG}/events", event_payload(0, T0_NS, "episode_start"), T0_NS),
                            (f"teleop/{RIG}/events", event_payload(1, T0_NS + 10**9, "episode_end"), T0_NS + 10**9)])
    assert main(["export", str(empty), "--format", "lerobot", "--out", str(tmp_path / "ds")]) == 2
    _one_error_line(capsys, str(empty), "without poses")
    assert not (tmp_path / "ds").exists()
    assert main(["export", str(SOURCES[0]), "--format", "lerobot", "--out", str(tmp_path), "--quiet"]) == 2
    _one_error_line(capsys, str(tmp_path), "not an empty directory")
    assert main(["export", str(SOURCES[0]), "--format", "lerobot", "--out", str(tmp_path / "z"), "--fps", "0"]) == 2
    _one_error_line(capsys, "--fps 0")
    assert main(["export", str(SOURCES[0]), "--format", "lerobot", "--out", str(tmp_path / "z"), "--video-file-mb", "-1"]) == 2
    _one_error_line(capsys, "--video-file-mb -1")
    towel = recordings("towel")[0]
    assert main(["export", str(SOURCES[0]), str(towel), "--format", "lerobot", "--out", str(tmp_path / "z"), "--quiet"]) == 2
    _one_error_line(capsys, str(towel), "one garment")


def _lerobot_features(info: dict) -> datasets.Features:
    """``lerobot.datasets.utils.get_hf_features_from_features`` (0.4.x) for our dtypes."""
    out = {}
    for key, ft in info["features"].items():
        if ft["dtype"] == "video":
            continue
        value = datasets.Value(dtype=ft["dtype"])
        out[key] = value if ft["shape"] == [1] else datasets.Sequence(length=ft["shape"][0], feature=value)
    return datasets.Features(out)


@pytest.mark.parametrize("which", ["human", "with_cameras", "split"])
def test_the_data_loads_with_the_features_lerobot_builds_from_info(which, request):
    """``LeRobotDataset.load_hf_dataset``: every data file through ``Dataset.from_parquet`` with
    the features made from info.json; the episodes file without its stats columns."""
    fixture = request.getfixturevalue(which)
    root = fixture if isinstance(fixture, Path) else fixture[0]
    info = json.loads((root / "meta" / "info.json").read_text())
    paths = sorted(str(p) for p in (root / "data").glob("*/*.parquet"))
    ds = datasets.Dataset.from_parquet(paths, features=_lerobot_features(info))
    assert len(ds) == info["total_frames"]
    eps = datasets.Dataset.from_parquet(sorted(str(p) for p in (root / "meta" / "episodes").glob("*/*.parquet")))
    eps = eps.select_columns([k for k in eps.features if not k.startswith("stats/")])
    assert len(eps) == info["total_episodes"] and eps[-1]["dataset_to_index"] == info["total_frames"]
    for key in info["features"]:
        if info["features"][key]["dtype"] == "video":
            assert f"videos/{key}/from_timestamp" in eps.column_names


def test_a_recording_without_a_scene_needs_scene_info(tmp_path, capsys):
    from helpers_mcap import small_episode

    path = tmp_path / "F_000.mcap"
    write_recording(path, [m for m in small_episode(1.0) if not m[0].endswith("/scene")])
    assert main(["export", str(path), "--format", "lerobot", "--out", str(tmp_path / "a"), "--quiet"]) == 2
    _one_error_line(capsys, str(path), "--scene-info")
    scene = tmp_path / "scene.json"
    scene.write_bytes(scene_payload(0, T0_NS, rig=RIG))
    assert main(["export", str(path), "--format", "lerobot", "--out", str(tmp_path / "b"), "--quiet",
                 "--scene-info", str(scene)]) == 0
    info = json.loads((tmp_path / "b" / "meta" / "info.json").read_text())
    assert info["total_episodes"] == 1 and info["total_frames"] == 30


def _camera_recording(path: Path, sizes=None) -> list[tuple[int, int, int]]:
    """A 2 s episode with a ``wrist`` camera at 5 Hz beside it, each picture one flat colour
    of its own; the colours in order."""
    from helpers_mcap import small_episode

    from teleop_aog.recorder.messages import camera_key
    from teleop_aog.rig.camera import image_payload
    from teleop_aog.utils.jpeg import encode_jpeg

    colours = [(30 + 20 * i, 220 - 18 * i, 60 + 9 * i) for i in range(10)]
    sizes = sizes or [(48, 64)] * len(colours)
    pictures = [(camera_key(RIG, "wrist"), image_payload(T0_NS + i * 200_000_000, "wrist",
                                                        encode_jpeg(np.full((*hw, 3), c, np.uint8), 95), i),
                 T0_NS + i * 200_000_000 + 5) for i, (c, hw) in enumerate(zip(colours, sizes))]
    write_recording(path, sorted(small_episode(2.0) + pictures, key=lambda m: m[2]))
    return colours


def test_a_recordings_camera_is_a_video_of_its_latest_picture_at_each_frame(tmp_path):
    from teleop_aog.export.frames import JpegFrames

    path = tmp_path / "F_000.mcap"
    colours = _camera_recording(path)
    (episode,) = episodes_of(path)
    frames = episode.images["wrist"]
    assert isinstance(frames, JpegFrames) and frames.shape == (len(episode), 48, 64, 3)  # decoded as read, not held
    want = [colours[min(int(k / FPS / 0.2 + 1e-9), 9)] for k in range(len(episode))]  # the latest picture at or before
    for image, colour in zip(frames, want):
        assert np.abs(image.reshape(-1, 3).mean(0) - colour).max() < 3
    root = tmp_path / "ds"
    assert main(["export", str(path), "--format", "lerobot", "--out", str(root), "--quiet"]) == 0
    info = json.loads((root / "meta" / "info.json").read_text())
    ft = info["features"]["observation.images.wrist"]
    assert ft["dtype"] == "video" and ft["shape"] == [48, 64, 3] and info["total_frames"] == len(episode)
    with av.open(str(root / info["video_path"].format(video_key="observation.images.wrist", chunk_index=0, file_index=0))) as f:
        video = [fr.to_ndarray(format="rgb24") for fr in f.decode(video=0)]
    assert len(video) == len(episode)
    for image, colour in zip(video, want):
        assert np.abs(image.reshape(-1, 3).mean(0) - colour).max() < 6  # H.264 of a flat picture
    stats = json.loads((root / "meta" / "stats.json").read_text())["observation.images.wrist"]
    pixels = np.asarray(frames).reshape(-1, 3) / 255.0  # the decoded JPEGs, as the stats saw them
    np.testing.assert_allclose(np.array(stats["mean"]).reshape(3), pixels.mean(0))
    np.testing.assert_allclose(np.array(stats["q50"]).reshape(3), np.quantile(pixels, 0.5, axis=0))


def test_a_camera_that_changes_size_is_one_line_exit_2(tmp_path, capsys):
    path = tmp_path / "F_000.mcap"
    _camera_recording(path, sizes=[(48, 64)] * 5 + [(32, 32)] * 5)
    assert main(["export", str(path), "--format", "lerobot", "--out", str(tmp_path / "ds"), "--quiet"]) == 2
    _one_error_line(capsys, str(path), "camera wrist", "one size a camera")
