"""Export recordings, or a replay's robot data, as ROS 2 bags or a LeRobotDataset v3.0 (docs/export.md).

    teleop export fixtures/recordings/t-shirt/F_000.mcap --format rosbag2 --out /tmp/bags
    teleop export fixtures/recordings/t-shirt/ --format rosbag2 --out /tmp/bags --quiet
    teleop export fixtures/recordings/t-shirt/ --format lerobot --out /tmp/tshirt-dataset --fps 30
    teleop export out/robot/ --format lerobot --out /tmp/baxter-dataset    # teleop replay --robot-mcap out/robot

``--format rosbag2``: one rosbag2 directory (``metadata.yaml`` and MCAP storage with ros2msg
schemas and CDR payloads) per recording file: ``DIR/<name>`` for a file, the same tree under
``DIR`` for a directory or a session. Poses as geometry_msgs/PoseStamped, controller inputs as
sensor_msgs/Joy, the table's transform on /tf_static, events and the scene as std_msgs/String
JSON. A bad file in a directory is reported on one line after the others are written (exit 2).

``--format lerobot``: every episode of PATH in one dataset at DIR. From a recording this is the
HUMAN's data, a stand-in: observation.state = the head's and controllers' poses and the grips,
action = the controllers' poses and grips of the next frame, observation.environment_state =
the garment's keypoints (one garment per dataset), and per frame the atomic action the
learner's segmentation puts it in (``subtask_index``, meta/subtasks.parquet); no cameras.
Any bad file stops it before anything is written (exit 2).

A replay's robot data (``teleop replay --robot-mcap DIR``: its files carry a ``teleop.robot``
record) is exported as the ROBOT's side: rosbag2 with sensor_msgs/JointState (states and
commands), geometry_msgs/PoseStamped (end effectors), sensor_msgs/CompressedImage and
CameraInfo (cameras), sensor_msgs/PointCloud2 (cloth), tf and the action segments; lerobot with
observation.state = Baxter's 14 arm joints and 2 grippers, action = the commanded targets of
the next frame, observation.images.<camera>, the cloth's keypoints as environment state, and
the action segments as subtasks. A dataset holds recordings or robot data, not both.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

HELP = "export recordings or a replay's robot data (--robot-mcap) as ROS 2 bags (rosbag2) or a LeRobotDataset v3.0 (lerobot)"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("path", nargs="+", metavar="FILE|DIR",
                        help="recordings or robot data, or directories searched for *.mcap")
    parser.add_argument("--format", required=True, choices=("rosbag2", "lerobot"), help="what to write")
    parser.add_argument("--out", required=True, metavar="DIR", type=Path,
                        help="rosbag2: the folder for the bags; lerobot: the dataset's root (new or empty)")
    parser.add_argument("--fps", type=int, default=30, help="lerobot: frames per second (default 30)")
    parser.add_argument("--task", help='lerobot: the task of every episode (default "fold the <garment>")')
    parser.add_argument("--scene-info", metavar="FILE",
                        help="lerobot: a teleop.SceneInfo JSON for recordings made without one (as teleop learn takes)")
    parser.add_argument("--data-file-mb", type=float, metavar="MB", default=None,
                        help="lerobot: start a new data file when an episode would take one past MB (default 100, lerobot's)")
    parser.add_argument("--video-file-mb", type=float, metavar="MB", default=None,
                        help="lerobot: the same for each camera's video files (default 200, lerobot's)")
    parser.add_argument("--quiet", action="store_true", help="no progress lines on stderr")


def _bags(args: argparse.Namespace, say) -> int:
    from teleop_aog.export.errors import ExportError
    from teleop_aog.export.robot import is_robot_data
    from teleop_aog.export.rosbag2 import write_bag, write_robot_bag
    from teleop_aog.recorder.errors import RecorderError
    from teleop_aog.recorder.reader import find_recordings

    jobs, seen = [], set()
    for given in map(Path, args.path):
        try:
            files = find_recordings(given)
        except RecorderError as exc:
            raise ExportError(str(exc)) from None
        for f in files:
            if f.resolve() in seen:  # named twice (a file and its directory): one bag
                continue
            seen.add(f.resolve())
            rel = f.relative_to(given).with_suffix("") if given.is_dir() else Path(f.stem)
            jobs.append((f, args.out / rel))
    problems, written, messages = [], 0, 0
    for i, (f, bag) in enumerate(jobs, 1):
        t = time.monotonic()
        try:
            summary = (write_robot_bag if is_robot_data(f) else write_bag)(f, bag, progress=say)
        except ExportError as exc:
            problems.append(str(exc))
            continue
        written += 1
        messages += summary.messages
        skipped = sum(summary.skipped.values())
        say(f"[{i}/{len(jobs)}] {f} -> {bag}: {summary.messages} messages on {len(summary.topics)} topics"
            f"{f', {skipped} left out' if skipped else ''} ({time.monotonic() - t:.1f} s)")
    if written:
        print(f"wrote {written} bag{'s' * (written != 1)} ({messages} messages) under {args.out}")
    for problem in problems:
        print(f"teleop export: {problem}", file=sys.stderr)
    return 2 if problems else 0


def _dataset(args: argparse.Namespace, say) -> int:
    from teleop_aog.export.errors import ExportError
    from teleop_aog.export.human import episodes_of
    from teleop_aog.export.lerobot import DEFAULT_DATA_FILE_SIZE_IN_MB, DEFAULT_VIDEO_FILE_SIZE_IN_MB, write_dataset
    from teleop_aog.export.robot import episode_of, is_robot_data
    from teleop_aog.recorder.errors import RecorderError
    from teleop_aog.recorder.reader import find_recordings

    if args.fps <= 0:
        raise ExportError(f"--fps {args.fps}: must be a positive number of frames per second")
    sizes = {"--data-file-mb": args.data_file_mb, "--video-file-mb": args.video_file_mb}
    for flag, mb in sizes.items():
        if mb is not None and not mb > 0:
            raise ExportError(f"{flag} {mb:g}: must be a positive size in MB")
    try:
        files = find_recordings(args.path)
    except RecorderError as exc:
        raise ExportError(str(exc)) from None
    robot = {f: is_robot_data(f) for f in files}
    if len(set(robot.values())) > 1:
        one, other = (next(f for f in files if robot[f] == kind) for kind in (True, False))
        raise ExportError(f"{one} is a replay's robot data and {other} a recording: a dataset holds one or the other")
    episodes = []
    for i, f in enumerate(files, 1):
        if robot[f]:
            found = [episode_of(f, fps=args.fps, task=args.task)]
        else:
            found = episodes_of(f, fps=args.fps, task=args.task, scene_info=args.scene_info)
        if episodes and found and list(found[0].env_state_names) != list(episodes[0].env_state_names):
            raise ExportError(f"{f}: another garment than {files[0]}'s: a dataset holds one garment "
                              "(its keypoints are the environment state)")
        episodes += found
        say(f"[{i}/{len(files)}] {f}: {len(found)} episode{'s' * (len(found) != 1)}, {sum(map(len, found))} frames")
    summary = write_dataset(args.out, episodes, progress=say,
                            data_file_mb=args.data_file_mb or DEFAULT_DATA_FILE_SIZE_IN_MB,
                            video_file_mb=args.video_file_mb or DEFAULT_VIDEO_FILE_SIZE_IN_MB)
    cameras = f", cameras {', '.join(summary.cameras)}" if summary.cameras else ""
    print(f"wrote a LeRobotDataset v3.0 at {summary.root}: {summary.episodes} episode{'s' * (summary.episodes != 1)}, {summary.frames} frames "
          f"at {args.fps} fps, {len(summary.tasks)} task{'s' * (len(summary.tasks) != 1)}, "
          f"{len(summary.subtasks)} subtasks{cameras}")
    return 0


def run(args: argparse.Namespace) -> int:
    def say(line: str) -> None:
        if not args.quiet:
            print(f"teleop export: {line}", file=sys.stderr, flush=True)

    return _bags(args, say) if args.format == "rosbag2" else _dataset(args, say)
