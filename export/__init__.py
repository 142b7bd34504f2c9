"""Exports: recordings and a replay's robot data as training sets and ROS 2 bags.

Owns the formats other tools read, written with libraries made for them (docs/export.md):

- :mod:`teleop_aog.export.rosbag2`: a recording as a rosbag2 directory (``metadata.yaml`` and
  MCAP storage with ``ros2msg`` schemas and CDR payloads), written with ``rosbags``.
- :mod:`teleop_aog.export.lerobot`: a LeRobotDataset v3.0 (parquet data and episodes, mp4
  videos per camera, stats, tasks and subtasks) from plain per-episode arrays, written with
  pyarrow and PyAV.
- :mod:`teleop_aog.export.human`: the human's side of a recording as such arrays (a stand-in
  for a robot's data), with the learned segmentation as subtasks.
- :mod:`teleop_aog.export.robot`: a replay's robot data (``teleop replay --robot-mcap``) read
  back, and as such arrays: Baxter's joints, commands and cameras, the executed actions as
  subtasks (its rosbag2 is :func:`teleop_aog.export.rosbag2.write_robot_bag`).

Recordings are read through ``recorder.reader`` and decoded by ``recorder.messages`` only;
the segmentation comes from ``learner.segment``. Bad input raises
:class:`~teleop_aog.export.errors.ExportError` ("<path>: <problem>").
"""
