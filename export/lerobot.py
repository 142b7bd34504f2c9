"""A LeRobotDataset v3.0 from plain per-episode arrays, written with pyarrow and PyAV.

The layout is the one ``lerobot`` 0.4.x writes and reads (``LeRobotDatasetMetadata.create``,
``LeRobotDataset.save_episode`` and ``lerobot.datasets.utils`` in its source). Episodes are
packed into data and video files as ``lerobot`` packs them: whole episodes, the next file
(``file-001``, then ``chunk-001`` after ``chunks_size`` files) once the episode would take the
file to its size limit (``data_files_size_in_mb``, ``video_files_size_in_mb``, in info.json):

- ``meta/info.json``: ``codebase_version`` ``v3.0``, fps, totals, the path templates and the
  features (dtype, shape, names; a video's encoding under ``info``);
- ``data/chunk-CCC/file-FFF.parquet``: one row per frame: ``observation.state``, ``action`` and,
  if given, ``observation.environment_state`` (fixed-size float32 lists), ``timestamp`` (float32, ``frame_index / fps``), ``frame_index``,
  ``episode_index``, ``index`` (over the dataset), ``task_index`` and, with subtasks,
  ``subtask_index``;
- ``meta/episodes/chunk-000/file-000.parquet``: one row per episode: ``episode_index``,
  ``tasks``, ``length``, where its rows and video frames are (``data/...``,
  ``dataset_from_index``/``dataset_to_index``, ``videos/<key>/...`` with from/to timestamps in
  the camera's file) and its stats as ``stats/<feature>/<stat>`` columns;
- ``meta/tasks.parquet`` and ``meta/subtasks.parquet``: the strings as the (pandas) index and
  ``task_index``/``subtask_index`` as the column, as ``lerobot`` reads them
  (``LeRobotDataset.__getitem__`` adds ``task`` and ``subtask`` from them);
- ``meta/stats.json``: per feature ``min``, ``max``, ``mean``, ``std``, ``count`` and the
  quantiles ``q01``, ``q10``, ``q50``, ``q90``, ``q99``, over every frame (``lerobot``
  aggregates per-episode stats, and samples images; here both are exact); a camera's stats
  are per channel, shape (3, 1, 1), of pixels scaled to [0, 1];
- ``videos/<key>/chunk-CCC/file-FFF.mp4``: each camera's frames of its file's episodes, one
  after the other, H.264 (``libx264``, yuv420p, a keyframe every 2 frames, crf 30: ``lerobot``'s
  options for its ``h264`` codec), one frame per ``1/fps``; ``lerobot`` decodes it with PyAV or
  torchcodec.

Subtasks: ``lerobot`` 0.4.x reads a per-frame ``subtask_index`` (int64) and the strings of
``meta/subtasks.parquet`` (its docs' "dataset_subtask"); this writer adds both when the
episodes carry subtask labels.
"""

from __future__ import annotations

import json
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from teleop_aog.export.errors import ExportError

if TYPE_CHECKING:
    from teleop_aog.export.frames import JpegFrames

CODEBASE_VERSION = "v3.0"
DEFAULT_CHUNK_SIZE = 1000
DEFAULT_DATA_FILE_SIZE_IN_MB = 100
DEFAULT_VIDEO_FILE_SIZE_IN_MB = 200
DATA_PATH = "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
VIDEO_PATH = "videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4"
EPISODES_PATH = "meta/episodes/chunk-000/file-000.parquet"
QUANTILES = (0.01, 0.10, 0.50, 0.90, 0.99)
#: ``lerobot``'s tolerance for a timestamp off ``k / fps`` (``LeRobotDataset``'s ``tolerance_s``).
TOLERANCE_S = 1e-4
VIDEO_CODEC = "libx264"
VIDEO_OPTIONS = {"g": "2", "crf": "30"}
DEFAULT_FEATURES = ("timestamp", "frame_index", "episode_index", "index", "task_index")


@dataclass
class LeRobotEpisode:
    """One episode as arrays, N frames at ``fps``.

    ``timestamps`` (N,) seconds from the episode's start, each ``k / fps``; ``state`` (N, S) and
    ``action`` (N, A) with ``state_names`` and ``action_names``; ``images[camera]`` (N, H, W, 3)
    uint8 (H and W even: yuv420p halves them), an array or frames decoded as they are read
    (:class:`export.frames.JpegFrames`); ``subtasks`` N labels or None; ``task`` the
    episode's task; ``env_state`` (N, E) with ``env_state_names`` or None: what ``lerobot``
    calls the environment state (object poses: its policies ACT and diffusion need it or a
    camera); ``source`` names where it came from, for errors.
    """

    fps: int
    timestamps: np.ndarray
    state: np.ndarray
    state_names: Sequence[str]
    action: np.ndarray
    action_names: Sequence[str]
    task: str
    subtasks: Sequence[str] | None = None
    images: dict[str, np.ndarray | JpegFrames] = field(default_factory=dict)
    source: str = ""
    env_state: np.ndarray | None = None
    env_state_names: Sequence[str] = ()

    def __len__(self) -> int:
        return len(self.timestamps)


@dataclass
class DatasetSummary:
    """What :func:`write_dataset` wrote."""

    root: Path
    episodes: int
    frames: int
    tasks: list[str]
    subtasks: list[str]
    cameras: list[str]


def _check(episodes: Sequence[LeRobotEpisode]) -> None:
    if not episodes:
        raise ExportError("no episodes to write")
    first = episodes[0]
    for ep in episodes:
        where = ep.source or "an episode"
        n = len(ep)
        if n == 0:
            raise ExportError(f"{where}: no frames")
        if ep.fps != first.fps or list(ep.state_names) != list(first.state_names) \
                or list(ep.action_names) != list(first.action_names) or set(ep.images) != set(first.images):
            raise ExportError(f"{where}: fps, state or action names or cameras differ from the first episode's")
        if ep.state.shape != (n, len(ep.state_names)) or ep.action.shape != (n, len(ep.action_names)):
            raise ExportError(f"{where}: state {ep.state.shape} or action {ep.action.shape} do not match "
                              f"{n} frames and their names")
        if (ep.env_state is None) != (first.env_state is None) or list(ep.env_state_names) != list(first.env_state_names):
            raise ExportError(f"{where}: environment state names differ from the first episode's")
        env = np.zeros((n, 0)) if ep.env_state is None else ep.env_state
        if env.shape != (n, len(ep.env_state_names if ep.env_state is not None else ())):
            raise ExportError(f"{where}: environment state {env.shape} does not match {n} frames and its names")
        if not (np.isfinite(ep.state).all() and np.isfinite(ep.action).all() and np.isfinite(env).all()):
            raise ExportError(f"{where}: state, action or environment state has a NaN or an infinity")
        off = np.abs(np.asarray(ep.timestamps, dtype=np.float64) - np.arange(n) / ep.fps)
        if off.max() > TOLERANCE_S:
            raise ExportError(f"{where}: timestamp {int(off.argmax())} is {off.max():.6f} s off k/fps")
        if (ep.subtasks is None) != (first.subtasks is None) or (ep.subtasks is not None and len(ep.subtasks) != n):
            raise ExportError(f"{where}: subtasks must be given for every frame of every episode, or for none")
        for key, frames in ep.images.items():
            shape = first.images[key].shape[1:]
            if frames.dtype != np.uint8 or frames.ndim != 4 or frames.shape[0] != n or frames.shape[1:] != shape \
                    or shape[2] != 3 or shape[0] % 2 or shape[1] % 2:
                raise ExportError(f"{where}: camera {key} frames {frames.shape} {frames.dtype}: expected "
                                  f"({n}, H, W, 3) uint8 with even H and W, as the first episode's")


def feature_stats(values: np.ndarray) -> dict[str, np.ndarray]:
    """``lerobot``'s stats of one vector feature over ``values`` (N, ...) (module docstring), per dimension."""
    flat = values.reshape(len(values), -1).astype(np.float64)
    stats = {"min": flat.min(axis=0), "max": flat.max(axis=0), "mean": flat.mean(axis=0), "std": flat.std(axis=0)}
    for q in QUANTILES:
        stats[f"q{round(q * 100):02d}"] = np.quantile(flat, q, axis=0)
    out = {k: v.reshape(flat.shape[1:]) for k, v in stats.items()}
    out["count"] = np.array([len(values)])
    return out


def pixel_histogram(frames: Iterable[np.ndarray]) -> np.ndarray:
    """How often each value 0-255 occurs in each channel of ``frames`` ((H, W, 3) uint8 each),
    (3, 256): all a camera's stats need, read one frame at a time."""
    hist = np.zeros((3, 256), dtype=np.int64)
    for image in frames:
        for c in range(3):
            hist[c] += np.bincount(image[..., c].reshape(-1), minlength=256)
    return hist


def image_stats(hist: np.ndarray, frames: int) -> dict[str, np.ndarray]:
    """``lerobot``'s stats of a camera, per channel (3, 1, 1) of pixels scaled to [0, 1], from
    its :func:`pixel_histogram` over ``frames`` frames: exactly what they are over the
    pixels themselves (the quantiles interpolated between order statistics as ``np.quantile``
    does), with no array of the frames."""
    levels = np.arange(256, dtype=np.float64) / 255.0
    n = hist.sum(axis=1)
    cum = np.cumsum(hist, axis=1)
    mean = (hist * levels).sum(axis=1) / n
    std = np.sqrt(np.maximum((hist * levels**2).sum(axis=1) / n - mean**2, 0.0))
    stats = {"min": np.array([levels[np.flatnonzero(h)[0]] for h in hist]),
             "max": np.array([levels[np.flatnonzero(h)[-1]] for h in hist]), "mean": mean, "std": std}

    def order(c: int, k: int) -> float:  # the k-th smallest value of channel c, 0-based
        return levels[int(np.searchsorted(cum[c], k, side="right"))]

    for q in QUANTILES:
        at = (n - 1) * q
        lo = np.floor(at).astype(np.int64)
        value = []
        for c in range(3):
            a, b = order(c, lo[c]), order(c, min(lo[c] + 1, n[c] - 1))
            value.append(a + (at[c] - lo[c]) * (b - a))
        stats[f"q{round(q * 100):02d}"] = np.array(value)
    out = {k: v.reshape(3, 1, 1) for k, v in stats.items()}
    out["count"] = np.array([frames])
    return out


def _tolist(stats: dict[str, dict[str, np.ndarray]]) -> dict:
    return {key: {k: v.tolist() for k, v in s.items()} for key, s in stats.items()}


def _string_table(strings: list[str], column: str, index_name: str):
    """``strings`` as pandas writes a frame whose index they are (``lerobot``'s tasks file)."""
    import pyarrow as pa

    pandas = {"index_columns": [index_name],
              "column_indexes": [{"name": None, "field_name": None, "pandas_type": "unicode", "numpy_type": "object",
                                  "metadata": {"encoding": "UTF-8"}}],
              "columns": [{"name": column, "field_name": column, "pandas_type": "int64", "numpy_type": "int64",
                           "metadata": None},
                          {"name": index_name, "field_name": index_name, "pandas_type": "unicode",
                           "numpy_type": "object", "metadata": None}],
              "attributes": {}, "creator": {"library": "pyarrow", "version": pa.__version__}}
    schema = pa.schema([(column, pa.int64()), (index_name, pa.string())], metadata={"pandas": json.dumps(pandas)})
    return pa.table({column: list(range(len(strings))), index_name: strings}, schema=schema)


def _hf_metadata(features: dict) -> str:
    """The ``huggingface`` schema metadata ``datasets`` writes, so it reads the columns' types."""
    hf = {}
    for key, ft in features.items():
        if ft["dtype"] == "video":
            continue
        value = {"dtype": ft["dtype"], "_type": "Value"}
        hf[key] = value if ft["shape"] == [1] else {"feature": value, "length": ft["shape"][0], "_type": "List"}
    return json.dumps({"info": {"features": hf}})


def next_file(chunk_index: int, file_index: int, chunks_size: int) -> tuple[int, int]:
    """The (chunk, file) after this one (``lerobot``'s ``update_chunk_file_indices``)."""
    return (chunk_index + 1, 0) if file_index == chunks_size - 1 else (chunk_index, file_index + 1)


def pack(sizes: Sequence[float], limit: float) -> list[int]:
    """Each episode's file number (0, 1, ...): whole episodes in order, the next file once an
    episode would take the current one to ``limit`` (``lerobot``'s rule: latest + episode >=
    limit), a file never empty. ``sizes`` and ``limit`` in the same unit."""
    files, current, used = [], 0, 0.0
    for size in sizes:
        if used > 0 and used + size >= limit:
            current, used = current + 1, 0.0
        files.append(current)
        used += size
    return files


def _encode_videos(root: Path, key: str, frames: Sequence[np.ndarray], fps: int, limit_mb: float,
                   chunks_size: int) -> list[tuple[int, int, float]]:
    """A camera's episodes into ``VIDEO_PATH`` files of at most about ``limit_mb`` each; per
    episode its (chunk, file, from_timestamp in that file). An episode's size is estimated
    before it is encoded, from the bytes a frame took so far (``lerobot`` encodes each episode
    on its own first and concatenates; one pass here)."""
    import av

    height, width = frames[0].shape[1:3]
    placed: list[tuple[int, int, float]] = []
    where, out, stream, muxed, in_file = (0, 0), None, None, 0, 0
    encoded_bytes, encoded_frames = 0, 0

    def close() -> None:
        for packet in stream.encode():
            out.mux(packet)
        out.close()

    for episode in frames:
        estimate = encoded_bytes / encoded_frames * len(episode) if encoded_frames else 0.0
        if out is not None and muxed > 0 and (muxed + estimate) / 1e6 >= limit_mb:
            close()
            where, out, muxed, in_file = next_file(*where, chunks_size), None, 0, 0
        if out is None:
            path = root / VIDEO_PATH.format(video_key=key, chunk_index=where[0], file_index=where[1])
            path.parent.mkdir(parents=True, exist_ok=True)
            out = av.open(str(path), "w")
            stream = out.add_stream(VIDEO_CODEC, rate=fps, options=dict(VIDEO_OPTIONS))
            stream.pix_fmt = "yuv420p"
            stream.width, stream.height = width, height
        placed.append((*where, in_file / fps))
        for image in episode:
            for packet in stream.encode(av.VideoFrame.from_ndarray(image, format="rgb24")):
                muxed += packet.size
                encoded_bytes += packet.size
                out.mux(packet)
        in_file += len(episode)
        encoded_frames += len(episode)
    close()
    return placed


def _video_info(path: Path) -> dict:
    """``lerobot``'s ``get_video_info`` of a file it would have written."""
    import av

    with av.open(str(path)) as f:
        s = f.streams.video[0]
        return {"video.height": s.height, "video.width": s.width, "video.codec": s.codec_context.name,
                "video.pix_fmt": s.pix_fmt, "video.is_depth_map": False, "video.fps": int(s.base_rate),
                "video.channels": 3, "has_audio": bool(f.streams.audio)}


def _parquet_mb(table) -> float:
    """The size of ``table`` as a snappy parquet file, MB."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    sink = pa.BufferOutputStream()
    pq.write_table(table, sink, compression="snappy")
    return sink.getvalue().size / 1e6


def _indices(files: list[int], chunks_size: int) -> list[tuple[int, int]]:
    """Each episode's (chunk, file) from its file number (:func:`pack`)."""
    where, out = [(0, 0)], []
    for number in files:
        while len(where) <= number:
            where.append(next_file(*where[-1], chunks_size))
        out.append(where[number])
    return out


def write_dataset(root: str | Path, episodes: Sequence[LeRobotEpisode], *, robot_type: str | None = None,
                  progress: Callable[[str], None] | None = None,
                  data_file_mb: float = DEFAULT_DATA_FILE_SIZE_IN_MB, video_file_mb: float = DEFAULT_VIDEO_FILE_SIZE_IN_MB,
                  chunks_size: int = DEFAULT_CHUNK_SIZE) -> DatasetSummary:
    """Write ``episodes`` as a LeRobotDataset v3.0 at ``root`` (which must not exist, or be empty),
    packed into data files of about ``data_file_mb`` and video files of about ``video_file_mb``
    (module docstring), ``chunks_size`` files a chunk folder.

    Raises
    ------
    ExportError
        For no episodes, episodes that disagree (fps, names, cameras), arrays of the wrong shape,
        non-finite values, timestamps off ``k / fps``, or a non-empty ``root``.
    """
    import pyarrow as pa
    import pyarrow.parquet as pq

    root = Path(root)
    if root.exists() and (not root.is_dir() or any(root.iterdir())):
        raise ExportError(f"{root}: exists and is not an empty directory; remove it or choose another --out")
    _check(episodes)
    if not (data_file_mb > 0 and video_file_mb > 0 and chunks_size >= 1):
        raise ExportError(f"file sizes must be > 0 MB and chunks hold >= 1 file (got data {data_file_mb:g} MB, "
                          f"video {video_file_mb:g} MB, {chunks_size} a chunk)")
    first = episodes[0]
    fps = int(first.fps)
    cameras = sorted(first.images)
    say = progress or (lambda line: None)

    tasks = list(dict.fromkeys(ep.task for ep in episodes))
    subtasks = list(dict.fromkeys(s for ep in episodes for s in (ep.subtasks or ())))
    with_subtasks = first.subtasks is not None

    features: dict[str, dict] = {
        "observation.state": {"dtype": "float32", "shape": [len(first.state_names)], "names": list(first.state_names)},
        "action": {"dtype": "float32", "shape": [len(first.action_names)], "names": list(first.action_names)},
    }
    if first.env_state is not None:
        features["observation.environment_state"] = {"dtype": "float32", "shape": [len(first.env_state_names)],
                                                     "names": list(first.env_state_names)}
    for key in cameras:
        h, w, c = first.images[key].shape[1:]
        features[f"observation.images.{key}"] = {"dtype": "video", "shape": [h, w, c],
                                                 "names": ["height", "width", "channels"]}
    if with_subtasks:
        features["subtask_index"] = {"dtype": "int64", "shape": [1], "names": None}
    features["timestamp"] = {"dtype": "float32", "shape": [1], "names": None}
    for key in DEFAULT_FEATURES[1:]:
        features[key] = {"dtype": "int64", "shape": [1], "names": None}

    # Frames: every episode's rows, in order.
    lengths = [len(ep) for ep in episodes]
    starts = np.concatenate([[0], np.cumsum(lengths)[:-1]]).astype(np.int64)
    total = int(sum(lengths))
    frame_index = np.concatenate([np.arange(n, dtype=np.int64) for n in lengths])
    columns = {
        "observation.state": np.concatenate([ep.state for ep in episodes]).astype(np.float32),
        "action": np.concatenate([ep.action for ep in episodes]).astype(np.float32),
        **({"observation.environment_state": np.concatenate([ep.env_state for ep in episodes]).astype(np.float32)}
           if first.env_state is not None else {}),
        "timestamp": (frame_index / fps).astype(np.float32),
        "frame_index": frame_index,
        "episode_index": np.concatenate([np.full(n, i, dtype=np.int64) for i, n in enumerate(lengths)]),
        "index": np.arange(total, dtype=np.int64),
        "task_index": np.concatenate([np.full(n, tasks.index(ep.task), dtype=np.int64)
                                      for ep, n in zip(episodes, lengths)]),
    }
    if with_subtasks:
        number = {s: i for i, s in enumerate(subtasks)}
        columns["subtask_index"] = np.array([number[s] for ep in episodes for s in ep.subtasks], dtype=np.int64)

    root.mkdir(parents=True, exist_ok=True)
    arrays, fields = [], []
    for key, ft in features.items():
        if ft["dtype"] == "video":
            continue
        values = columns[key]
        if values.ndim == 2:
            arr = pa.FixedSizeListArray.from_arrays(pa.array(values.reshape(-1)), values.shape[1])
        else:
            arr = pa.array(values)
        arrays.append(arr)
        fields.append(pa.field(key, arr.type))
    schema = pa.schema(fields, metadata={"huggingface": _hf_metadata(features)})
    table = pa.Table.from_arrays(arrays, schema=schema)
    sizes = [_parquet_mb(table.slice(int(start), n)) for start, n in zip(starts, lengths)]
    data_files = pack(sizes, data_file_mb)
    data_where = _indices(data_files, chunks_size)
    for number in range(data_files[-1] + 1):
        rows = [i for i, f in enumerate(data_files) if f == number]
        lo, hi = int(starts[rows[0]]), int(starts[rows[-1]] + lengths[rows[-1]])
        data_path = root / DATA_PATH.format(chunk_index=data_where[rows[0]][0], file_index=data_where[rows[0]][1])
        data_path.parent.mkdir(parents=True, exist_ok=True)
        pq.write_table(table.slice(lo, hi - lo), data_path, compression="snappy")

    # Videos: per camera, its episodes one after the other in files of about video_file_mb.
    videos = {}
    for key in cameras:
        say(f"encoding camera {key}: {total} frames")
        video_key = f"observation.images.{key}"
        videos[key] = _encode_videos(root, video_key, [ep.images[key] for ep in episodes], fps, video_file_mb, chunks_size)
        features[video_key]["info"] = _video_info(root / VIDEO_PATH.format(video_key=video_key, chunk_index=0, file_index=0))

    # Stats: per episode (the episodes file) and over the dataset (stats.json).
    hists = {key: [pixel_histogram(ep.images[key]) for ep in episodes] for key in cameras}

    def stats_of(rows: slice, eps: range) -> dict:
        out = {key: feature_stats(columns[key][rows]) for key in columns}
        for key in cameras:
            out[f"observation.images.{key}"] = image_stats(sum(hists[key][i] for i in eps), sum(lengths[i] for i in eps))
        return out

    episode_rows: dict[str, list] = {}
    for i, (ep, n, start) in enumerate(zip(episodes, lengths, starts)):
        row = {"episode_index": i, "tasks": [ep.task], "length": n,
               "data/chunk_index": data_where[i][0], "data/file_index": data_where[i][1],
               "dataset_from_index": int(start), "dataset_to_index": int(start + n)}
        for key in cameras:
            chunk, file, from_s = videos[key][i]
            row.update({f"videos/observation.images.{key}/chunk_index": chunk,
                        f"videos/observation.images.{key}/file_index": file,
                        f"videos/observation.images.{key}/from_timestamp": from_s,
                        f"videos/observation.images.{key}/to_timestamp": from_s + n / fps})
        row.update({"meta/episodes/chunk_index": 0, "meta/episodes/file_index": 0})
        for key, s in stats_of(slice(int(start), int(start + n)), range(i, i + 1)).items():
            for name, value in s.items():
                row[f"stats/{key}/{name}"] = value.tolist()
        for k, v in row.items():
            episode_rows.setdefault(k, []).append(v)
    episodes_path = root / EPISODES_PATH
    episodes_path.parent.mkdir(parents=True, exist_ok=True)
    pq.write_table(pa.Table.from_pydict(episode_rows), episodes_path, compression="snappy")

    pq.write_table(_string_table(tasks, "task_index", "task"), root / "meta" / "tasks.parquet")
    if with_subtasks:
        pq.write_table(_string_table(subtasks, "subtask_index", "subtask"), root / "meta" / "subtasks.parquet")
    stats = stats_of(slice(0, total), range(len(episodes)))
    (root / "meta" / "stats.json").write_text(json.dumps(_tolist(stats), indent=4))

    info = {
        "codebase_version": CODEBASE_VERSION,
        "robot_type": robot_type,
        "total_episodes": len(episodes),
        "total_frames": total,
        "total_tasks": len(tasks),
        "chunks_size": chunks_size,
        "data_files_size_in_mb": data_file_mb,
        "video_files_size_in_mb": video_file_mb,
        "fps": fps,
        "splits": {"train": f"0:{len(episodes)}"},
        "data_path": DATA_PATH,
        "video_path": VIDEO_PATH if cameras else None,
        "features": features,
    }
    (root / "meta" / "info.json").write_text(json.dumps(info, indent=4, ensure_ascii=False))
    return DatasetSummary(root, len(episodes), total, tasks, subtasks, cameras)
