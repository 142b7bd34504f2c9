"""``teleop replay FILE.mcap``: drive the simulated Baxter from a recorded teleop session.

The mapping (documented for users in README "teleop replay"):

- **Hands -> arms.** Each hand's position is taken through the recorded calibration
  (``vr_world -> table -> garment``, :func:`learner.episode.load_episode`) into the garment
  frame, then onto the robot's garment (:attr:`robot.workspace.Workspace.world_from_garment`): the
  robot's hand is where the person's hand was *relative to the garment*, so a grasp on the
  virtual sleeve is a grasp on the simulated one. The left hand drives the left arm.
- **Grip = gripper.** The debounced grip signal (:func:`learner.segment.grip_intervals`, the
  learner's segmentation) closes and opens the gripper.
- **No relative clutch.** DROID and GELLO teleoperate *live* with a clutch: the robot follows
  the controller's motion relative to where it was when the clutch was pressed. A recording
  made in a calibrated rig needs none: the calibration already registers the hand to the
  garment, and a relative clutch would leave the arm wherever it stood until the first grasp,
  which would then close on air. So replay maps absolutely; the clutch's safety role (no jump
  when the robot starts following) is taken by the safe start below.
- **Workspace bounds.** Targets are clamped to a box over the table (each arm its own half,
  fingertip between the grasp height and ``max_height`` above the top).
- **Smoothing and a safe start.** Motion is cut at every grip change into grip spans
  (:class:`GripSpan`); each is a Cartesian path through IK and ruckig (jerk-limited, within
  Baxter's joint limits), timed by the recording (``--rate``); the first span starts from the
  robot's current pose with a joint-space transfer, so there is no jump.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from teleop_aog.learner.episode import Episode
from teleop_aog.learner.segment import SegmentConfig, grip_intervals
from teleop_aog.replay.errors import ReplayError
from teleop_aog.robot import metrics
from teleop_aog.robot.driver import ARMS, CartesianPath, Driver
from teleop_aog.robot.errors import RobotError


@dataclass(frozen=True)
class TeleopReplayOptions:
    """``rate`` playback speed (2 = twice as fast); ``start_offset_s`` skip the first seconds;
    ``control_hz`` how densely hand paths are sampled; heights in m above the table top;
    ``workspace_x`` world x range of the fingertips, m; ``centre_margin`` how far an arm may
    cross the table's centre line, m; ``rrd`` the rerun file (None: no logging); ``log_hz`` how
    often the robot and cloth state is logged, Hz."""

    rate: float = 1.0
    start_offset_s: float = 0.0
    control_hz: float = 20.0
    min_height: float = 0.012
    max_height: float = 0.35
    workspace_x: tuple[float, float] = (0.30, 0.85)
    centre_margin: float = 0.05
    rrd: Path | None = None
    log_hz: float = 20.0


@dataclass(frozen=True)
class GripSpan:
    """A stretch of the recording with no grip change, from ``t0_s`` to ``t1_s`` (s since the
    recording's first hand pose): per-arm fingertip targets (K, 3) in the world, m, and the grip
    state of each arm at its end (True = closed)."""

    t0_s: float
    t1_s: float
    paths: dict[str, np.ndarray]
    grip_after: dict[str, bool]


@dataclass
class TeleopReplayReport:
    """What the replay did: ``segments`` the number of grip spans, those ``skipped`` (unreachable),
    grasps per arm, the largest fingertip deviation (m), cloth area (m^2), times (s)."""

    source: str
    garment: str
    segments: int
    skipped: list[str] = field(default_factory=list)
    grasps: dict[str, int] = field(default_factory=dict)
    max_deviation_m: float = 0.0
    area_initial: float = 0.0
    area_final: float = 0.0
    recording_s: float = 0.0
    sim_seconds: float = 0.0
    wall_seconds: float = 0.0
    rrd: str | None = None

    @property
    def size_reduction(self) -> float:
        return metrics.size_reduction(self.area_initial, self.area_final)

    def to_json(self) -> dict:
        out = {k: v for k, v in self.__dict__.items()}
        out["size_reduction"] = round(self.size_reduction, 6)
        return out

    def summary(self) -> str:
        lines = [
            f"{self.source}: {self.segments} segments over {self.recording_s:.1f} s of recording, "
            f"{self.sim_seconds:.1f} s simulated in {self.wall_seconds:.1f} s",
            "grasps: " + ", ".join(f"{arm} {n}" for arm, n in self.grasps.items()),
            f"cloth ({self.garment}): area {self.area_initial:.4f} -> {self.area_final:.4f} m2, R = {self.size_reduction:.3f}",
            f"largest fingertip deviation from the requested path: {self.max_deviation_m * 1000:.1f} mm",
        ]
        lines += [f"skipped: {s}" for s in self.skipped]
        return "\n".join(lines)


def _closed_at(intervals: list[tuple[int, int]], t_ns: int) -> bool:
    return any(a <= t_ns < b for a, b in intervals)


def clamp_to_workspace(points: np.ndarray, arm: str, table_z: float, options: TeleopReplayOptions) -> np.ndarray:
    """World fingertip targets (N, 3) clamped to ``arm``'s workspace box over the table."""
    p = np.array(points, dtype=float)
    p[:, 0] = np.clip(p[:, 0], *options.workspace_x)
    if arm == "left":
        p[:, 1] = np.clip(p[:, 1], -options.centre_margin, 0.55)
    else:
        p[:, 1] = np.clip(p[:, 1], -0.55, options.centre_margin)
    p[:, 2] = np.clip(p[:, 2], table_z + options.min_height, table_z + options.max_height)
    return p


def grip_spans(episode: Episode, to_world, table_z: float, options: TeleopReplayOptions) -> list[GripSpan]:
    """Cut the recording at every grip change of either hand into :class:`GripSpan` s (pure).

    ``to_world`` maps garment-frame points (N, 3) to the robot's world.
    """
    hands = [h for h in ARMS if h in episode.positions and len(episode.positions[h]) > 1]
    if not hands:
        raise ReplayError(f"{episode.source}: no hand poses to replay")
    intervals = {h: grip_intervals(episode.grips[h], SegmentConfig()) if h in episode.grips else [] for h in hands}
    t_first = min(int(episode.positions[h].times_ns[0]) for h in hands)
    t_last = max(int(episode.positions[h].times_ns[-1]) for h in hands)
    t_start = t_first + int(options.start_offset_s * 1e9)
    if t_start >= t_last:
        raise ReplayError(f"{episode.source}: --start-offset {options.start_offset_s} s is past the end "
                          f"({(t_last - t_first) / 1e9:.1f} s)")
    cuts = sorted({t for ivs in intervals.values() for a, b in ivs for t in (a, b) if t_start < t < t_last})
    bounds = [t_start] + cuts + [t_last]
    step_ns = int(1e9 / options.control_hz)
    out = []
    for a, b in zip(bounds[:-1], bounds[1:]):
        times = np.arange(a, b, step_ns).tolist() + [b]
        paths = {}
        for h in hands:
            track = episode.positions[h]
            xyz = np.column_stack([np.interp(times, track.times_ns, track.values[:, k]) for k in range(3)])
            paths[h] = clamp_to_workspace(to_world(xyz), h, table_z, options)
        grip_after = {h: _closed_at(intervals[h], b) for h in hands}
        out.append(GripSpan((a - t_first) / 1e9, (b - t_first) / 1e9, paths, grip_after))
    return out


def replay_recording(episode: Episode, driver: Driver, options: TeleopReplayOptions = TeleopReplayOptions()) -> TeleopReplayReport:
    """Drive a connected ``driver`` from a decoded recording (module docstring)."""
    table_z = driver.workspace.config.table_top_z
    spans = grip_spans(episode, driver.workspace.world_from_garment.apply, table_z, options)
    report = TeleopReplayReport(source=episode.source, garment=driver.garment.name, segments=len(spans),
                                grasps={h: 0 for h in spans[0].paths})
    start = driver.state(links=False)
    report.area_initial = metrics.projected_area(start.cloth_vertices, start.cloth_triangles)
    report.recording_s = spans[-1].t1_s - spans[0].t0_s
    closed = {h: False for h in spans[0].paths}
    states = []
    if options.rrd is not None:
        driver.add_observer(states.append, 1.0 / options.log_hz)
    wall0 = time.perf_counter()
    for span in spans:
        duration = max((span.t1_s - span.t0_s) / options.rate, 1e-3)
        paths = {}
        for arm, pts in span.paths.items():
            length = float(np.linalg.norm(np.diff(pts, axis=0), axis=1).sum()) if len(pts) > 1 else 0.0
            paths[arm] = CartesianPath(pts, speed=float(np.clip(length / duration, 0.02, 0.6)))
        try:
            move = driver.move(paths)
            report.max_deviation_m = max([report.max_deviation_m] + [m.deviation() for m in move.arms.values()])
        except RobotError as exc:  # unreachable: report it, hold still for the span (at most 1 s)
            report.skipped.append(f"{span.t0_s:.1f}-{span.t1_s:.1f} s: {exc}")
            driver.wait(min(duration, 1.0))
        for arm, want in span.grip_after.items():
            if want and not closed[arm]:
                driver.grasp(arm)
                report.grasps[arm] += 1
            elif not want and closed[arm]:
                driver.release(arm)
            closed[arm] = want
    for arm, is_closed in closed.items():
        if is_closed:
            driver.release(arm)
    if options.rrd is not None:
        driver.remove_observer(states.append)
    end = driver.state(links=False)
    report.area_final = metrics.projected_area(end.cloth_vertices, end.cloth_triangles)
    report.sim_seconds = end.time_s - start.time_s
    report.wall_seconds = time.perf_counter() - wall0
    if options.rrd is not None:
        from teleop_aog.replay.replay_log import log_teleop_replay

        report.rrd = str(log_teleop_replay(options.rrd, episode, driver, spans, states, report))
    return report
