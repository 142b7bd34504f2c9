"""A replay as a rerun recording: Baxter with its meshes and joint motion, the cloth mesh over
time, fingertip paths, the learned grasp-point Gaussians mapped onto the physical garment, the
AOG with the current action highlighted, the action as text, and R as a time series.

Everything timed is sent in bulk (``send_columns``) after the replay, from the states the
driver's observer sampled, so logging costs the replay nothing while it runs.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from teleop_aog.learner.model import Model
from teleop_aog.replay.inspect import aog_graph
from teleop_aog.replay.rerun_log import ReplayLog
from teleop_aog.robot import metrics
from teleop_aog.robot.driver import Driver, RobotState
from teleop_aog.robot.workspace import on_table


def _to_world_cov(driver: Driver, cov2: np.ndarray) -> np.ndarray:
    """A garment-frame 2x2 covariance as a 3x3 world one (the garment frame's yaw applied)."""
    r = driver.workspace.world_from_garment.rotation.as_matrix()
    c = np.zeros((3, 3))
    c[:2, :2] = cov2
    c[2, 2] = 1e-6  # a flat ellipsoid on the table
    return r @ c @ r.T


def _log_gaussians(log: ReplayLog, model: Model, driver: Driver, planned) -> None:
    means, covs, labels = [], [], []
    for step in planned:
        if step.action is None:
            continue
        knowledge = model.actions[step.label]
        for name, part in knowledge.parts.items():
            theta = step.theta.get(name)
            if part.start is None or theta is None:
                continue
            for which, g in (("start", part.start), ("end", part.end)):
                if step.mapping.get(name) == name:  # same garment: Eq. 16 maps the Gaussian too
                    mean = theta * np.asarray(g.mean)
                else:
                    offset = np.asarray(g.mean) - np.asarray(part.start.mean)
                    mean = np.asarray(driver.garment.keypoints[step.mapping[name]]) + theta * offset
                means.append(driver.workspace.world_from_garment.apply(on_table(mean[None]))[0])
                covs.append(_to_world_cov(driver, theta**2 * np.asarray(g.cov)))
                labels.append(f"{name} {which}")
    if means:
        log.log_gaussians("world/knowledge/grasp_gaussians", np.array(means), np.array(covs), labels=labels)


def _log_world(log: ReplayLog, driver: Driver, states: list[RobotState]) -> None:
    """The robot, the table, and everything the observer sampled: joints, cloth, fingertip
    paths, R over time."""
    log.log_robot_model()
    centre, half = driver.workspace.table_box()
    log.log_box("world/table", centre, half)
    if not states:
        return
    times = np.array([s.time_s for s in states])
    log.log_joint_positions(times, list(states[0].joint_names), np.array([s.joint_positions for s in states]))
    log.log_cloth(times, np.array([s.cloth_vertices for s in states]), states[0].cloth_triangles)
    for arm in states[0].tips:
        log.log_path(f"world/robot/tip_paths/{arm}", times, np.array([s.tips[arm] for s in states]))
    a0 = metrics.projected_area(states[0].cloth_vertices, states[0].cloth_triangles)
    picked = states[:: max(1, len(states) // 200)]  # R needs a raster per sample: a few hundred suffice
    r = [metrics.size_reduction(a0, metrics.projected_area(s.cloth_vertices, s.cloth_triangles)) for s in picked]
    log.log_scalars("metrics/size_reduction", np.array([s.time_s for s in picked]), np.array(r))


def log_replay(path: Path, model: Model, driver: Driver, planned, spans, states: list[RobotState], report) -> Path:
    """Write a knowledge replay to ``path`` (.rrd): the world, the learned Gaussians, the AOG
    with the action being executed highlighted, the actions as text. Returns ``path``."""
    with ReplayLog(path, app_id="teleop-aog replay") as log:
        _log_world(log, driver, states)
        _log_gaussians(log, model, driver, planned)
        nodes, edges, kinds = aog_graph(model.aog)
        log.log_aog(nodes, edges, kinds=kinds, time_s=0.0)
        for t0, _, step in spans:
            log.log_aog(nodes, edges, kinds=kinds, current=step.label if step.label in nodes else None, time_s=t0)
            if step.skipped:
                log.log_action(t0, f"{step.label}: skipped ({step.skipped})", level="WARN")
            else:
                log.log_action(t0, f"{step.label}: " + ", ".join(f"{k} -> {v}" for k, v in step.mapping.items()))
        if spans:
            log.log_aog(nodes, edges, kinds=kinds, time_s=spans[-1][1])
        log.log_document("replay", f"```\n{report.table()}\n```")
    return Path(path)


def log_teleop_replay(path: Path, episode, driver: Driver, segments, states: list[RobotState], report) -> Path:
    """Write a teleop replay to ``path`` (.rrd): the world and the hand targets the arms were
    given (segment by segment, in sim time). Returns ``path``."""
    with ReplayLog(path, app_id="teleop-aog teleop replay") as log:
        _log_world(log, driver, states)
        for arm in segments[0].paths:
            pts = np.concatenate([seg.paths[arm] for seg in segments])
            log.log_line(f"world/hand_targets/{arm}", pts)
        log.log_document("replay", f"```\n{report.summary()}\n```")
    return Path(path)
