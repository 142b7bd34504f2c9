"""A replay as a rerun recording: Baxter with its meshes and joint motion, the cloth mesh over
time coloured by part, fingertip paths, the learned grasp-point Gaussians mapped onto the
physical garment as ellipses on the table, the AOG as a tree with the executed parse graph
marked and the current action highlighted, the action as text, and R as a time series.

Everything timed is sent in bulk (``send_columns``) after the replay, from the states the
driver's observer sampled, so logging costs the replay nothing while it runs. The views are
framed on the garment from across the table (:func:`workspace_framing`).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from scipy.spatial.transform import RigidTransform

from teleop_aog.learner.model import Model
from teleop_aog.robot import metrics
from teleop_aog.robot.driver import Driver, RobotState
from teleop_aog.robot.workspace import on_table
from teleop_aog.viewer.inspect import aog_graph_nodes, executed_path, lighter, part_colors, role_color
from teleop_aog.viewer.rerun_log import Framing, ReplayLog

#: How often R (a raster of the cloth per sample) is computed for its plot, Hz of sim time; the
#: action boundaries are added.
R_HZ = 2.0
#: Height of the Gaussian ellipses above the flat cloth's top, m (drawn just over it).
ELLIPSE_CLEARANCE = 0.004
HAND_TARGET_COLOR = (255, 200, 0, 255)
#: Fingertip paths by arm: muted and half transparent, so the cloth under them shows.
TIP_PATH_COLORS = {"left": (110, 110, 230, 150), "right": (230, 110, 110, 150)}


def workspace_framing(driver: Driver, include=()) -> Framing:
    """The views' framing of the robot's workspace: centred on the garment, its extent the
    garment's outline in the world (turned by its yaw), the operator across the table from
    the robot (the direction from the robot's base, the world origin, to the table's centre),
    the table top's corners and the points ``include`` (N, 3) kept in sight."""
    ws = driver.workspace
    outline = ws.world_from_garment.apply(on_table(driver.garment.outline))
    lo, hi = outline.min(axis=0), outline.max(axis=0)
    table_center, table_half = ws.table_box()
    top = table_center + np.array([0.0, 0.0, table_half[2]])
    corners = [tuple(top + np.array([sx * table_half[0], sy * table_half[1], 0.0])) for sx in (-1, 1) for sy in (-1, 1)]
    center = (0.5 * (lo + hi))[:2].tolist() + [float(top[2])]
    robot_base = np.zeros(2)
    return Framing(tuple(center), tuple((hi - lo)[:2]), tuple(table_center[:2] - robot_base),
                   tuple(corners) + tuple(map(tuple, np.asarray(include, dtype=np.float64).reshape(-1, 3))))


def _gaussians_in_garment(model: Model, driver: Driver, planned):
    """Per planned part: ``(label, physical keypoint, start mean, start cov, end mean, end
    cov)`` in the physical garment's frame (m, m^2), as the plan maps them."""
    out = []
    for step in planned:
        if step.action is None:
            continue
        for name, part in model.actions[step.label].parts.items():
            theta = step.theta.get(name)
            if part.start is None or part.end is None or theta is None:
                continue
            means = []
            for g in (part.start, part.end):
                if step.mapping.get(name) == name:  # same garment: Eq. 16 maps the Gaussian too
                    means.append(theta * np.asarray(g.mean))
                else:
                    offset = np.asarray(g.mean) - np.asarray(part.start.mean)
                    means.append(np.asarray(driver.garment.keypoints[step.mapping[name]]) + theta * offset)
            covs = [theta**2 * np.asarray(g.cov) for g in (part.start, part.end)]
            out.append((step.label, step.mapping[name], means[0], covs[0], means[1], covs[1]))
    return out


def _log_gaussians(log: ReplayLog, model: Model, driver: Driver, planned, lift_m: float) -> None:
    """Start (role colour) and end (lighter) 2-sigma ellipses on the table, and an arrow from
    each start mean to its end mean, in the colour of the physical keypoint's role."""
    parts = _gaussians_in_garment(model, driver, planned)
    if not parts:
        return
    plane = driver.workspace.world_from_garment * RigidTransform.from_translation([0.0, 0.0, lift_m])
    colors = [role_color(driver.garment.roles.get(kp)) for _, kp, *_ in parts]
    labels = [f"{label}: {kp}" for label, kp, *_ in parts]
    log.log_gaussians("world/knowledge/grasp_gaussians/start", [p[2] for p in parts], [p[3] for p in parts],
                      color=colors, labels=[f"{t} start" for t in labels], plane=plane)
    log.log_gaussians("world/knowledge/grasp_gaussians/end", [p[4] for p in parts], [p[5] for p in parts],
                      color=[lighter(c) for c in colors], labels=[f"{t} end" for t in labels], plane=plane)
    tails = plane.apply(np.array([[*p[2], 0.0] for p in parts]))
    heads = plane.apply(np.array([[*p[4], 0.0] for p in parts]))
    log.log_arrows("world/knowledge/grasp_moves", tails, heads - tails, color=colors, labels=labels)


def _cloth_colors(driver: Driver, state: RobotState, grasped) -> np.ndarray:
    """Vertex colours by part (the ``grasped`` keypoints' parts in their role colours), from
    the cloth's first sampled (flat) state in the garment frame."""
    rest = driver.workspace.world_from_garment.inv().apply(state.cloth_vertices)
    return part_colors(rest[:, :2], driver.garment.keypoints, driver.garment.roles, only=set(grasped))


def _log_world(log: ReplayLog, driver: Driver, states: list[RobotState], boundaries_s=(), grasped=None) -> None:
    """The robot, the table, and everything the observer sampled: joints, the cloth (the parts
    of the ``grasped`` keypoints coloured; None: every part), fingertip paths, R over time (at
    :data:`R_HZ` and at ``boundaries_s``); framed with the fingertips' first positions in sight."""
    log.frame(workspace_framing(driver, [tip for tip in states[0].tips.values()] if states else ()))
    log.log_robot_model()
    centre, half = driver.workspace.table_box()
    log.log_box("world/table", centre, half)
    if not states:
        return
    times = np.array([s.time_s for s in states])
    log.log_joint_positions(times, list(states[0].joint_names), np.array([s.joint_positions for s in states]))
    log.log_cloth(times, np.array([s.cloth_vertices for s in states]), states[0].cloth_triangles,
                  vertex_colors=_cloth_colors(driver, states[0], driver.garment.keypoints if grasped is None else grasped))
    for arm in states[0].tips:
        log.log_path(f"world/robot/tip_paths/{arm}", times, np.array([s.tips[arm] for s in states]),
                     color=TIP_PATH_COLORS.get(arm))
    a0 = metrics.projected_area(states[0].cloth_vertices, states[0].cloth_triangles)
    picked = _r_samples(times, boundaries_s)
    r = [metrics.size_reduction(a0, metrics.projected_area(states[i].cloth_vertices, states[i].cloth_triangles))
         for i in picked]
    log.log_scalars("metrics/size_reduction", times[picked], np.array(r))


def _r_samples(times: np.ndarray, boundaries_s) -> np.ndarray:
    """Indices of the states R is computed at: one per 1/R_HZ of sim time, the last, and the
    ones nearest each action boundary; sorted, unique."""
    grid = np.arange(times[0], times[-1], 1.0 / R_HZ)
    wanted = np.concatenate([grid, np.asarray(boundaries_s, dtype=np.float64), times[-1:]])
    return np.unique(np.clip(np.searchsorted(times, wanted), 0, len(times) - 1))


def _log_plan(log: ReplayLog, model: Model, spans) -> None:
    """The AOG at 0 (the parse graph to execute marked), at each action's start (it current,
    those before it done) and at the end (all done), and one text line per action."""
    nodes, source = aog_graph_nodes(model)
    parse = executed_path(model, nodes, source, [step.label for _, _, step in spans])
    if parse is None:
        log.log_action(0.0, "the executed actions are no parse graph of the AOG: drawn without a path", level="WARN")
    path = parse.nodes if parse else ()
    log.log_aog(nodes, path=path, done=parse.done(0) if parse else (), time_s=0.0)
    for k, (t0, _, step) in enumerate(spans):
        if parse is not None:
            log.log_aog(nodes, path=path, done=parse.done(k), current=parse.terminals[k], time_s=t0)
        if step.skipped:
            log.log_action(t0, f"{step.label}: skipped ({step.skipped})", level="WARN")
        else:
            log.log_action(t0, f"{step.label}: " + ", ".join(f"{a} -> {b}" for a, b in step.mapping.items()))
    if spans:
        log.log_aog(nodes, path=path, done=path, time_s=spans[-1][1])


def _cloth_top(driver: Driver, states: list[RobotState]) -> float:
    """Height of the flat cloth's highest vertex above the table top, m (0 without states)."""
    if not states:
        return 0.0
    return max(0.0, float(states[0].cloth_vertices[:, 2].max()) - driver.workspace.config.table_top_z)


def log_replay(path: Path, model: Model, driver: Driver, planned, spans, states: list[RobotState], report) -> Path:
    """Write a knowledge replay to ``path`` (.rrd): the world, the learned Gaussians, the AOG
    with the parse graph and the action being executed marked, the actions as text. Returns
    ``path``."""
    with ReplayLog(path, app_id="teleop-aog replay") as log:
        grasped = {kp for step in planned if step.action is not None for kp in step.mapping.values()}
        _log_world(log, driver, states, [t for span in spans for t in span[:2]], grasped)
        _log_gaussians(log, model, driver, planned, _cloth_top(driver, states) + ELLIPSE_CLEARANCE)
        _log_plan(log, model, spans)
        log.log_document("replay", f"```\n{report.table()}\n```")
    return Path(path)


def log_teleop_replay(path: Path, episode, driver: Driver, tracks, states: list[RobotState], report, boundaries_s=()) -> Path:
    """Write a teleop replay to ``path`` (.rrd): the world and the hands' targets the arms
    followed (``tracks``: :class:`replay.teleop_replay.HandTrack` per arm, drawn as lines);
    ``boundaries_s`` the sim times of the grip changes (R is sampled there too). Returns ``path``."""
    with ReplayLog(path, app_id="teleop-aog teleop replay") as log:
        _log_world(log, driver, states, boundaries_s)
        for arm, track in tracks.items():
            log.log_line(f"world/hand_targets/{arm}", track.targets, color=HAND_TARGET_COLOR)
        log.log_document("replay", f"```\n{report.summary()}\n```")
    return Path(path)


def log_closed_loop(path: Path, model: Model, driver: Driver, spans, states: list[RobotState], fluent_log, report) -> Path:
    """Write a closed-loop run to ``path`` (.rrd): what :func:`log_replay` shows (the world,
    the learned Gaussians, the AOG with the executed actions marked), the S-AOG's fluents over
    time (one plot per part: 0 flat, 1 folded; the value, ``on:<part>``, as the action text),
    and per step the predicted distribution, the choice, the effect observed and the attempts.
    ``fluent_log`` holds ``(sim time s, {part: value})`` at every perception. Returns ``path``."""
    with ReplayLog(path, app_id="teleop-aog closed loop") as log:
        planned = [step for _, _, step in spans]
        grasped = {kp for step in planned if step.action is not None for kp in step.mapping.values()}
        _log_world(log, driver, states, [t for span in spans for t in span[:2]], grasped)
        _log_gaussians(log, model, driver, planned, _cloth_top(driver, states) + ELLIPSE_CLEARANCE)
        _log_plan(log, model, spans)
        if fluent_log:
            times = np.array([t for t, _ in fluent_log])
            for part in fluent_log[0][1]:
                values = np.array([0.0 if state.get(part, "flat") == "flat" else 1.0 for _, state in fluent_log])
                log.log_scalars(f"fluents/{part}", times, values)
            for (t, state), (_, previous) in zip(fluent_log[1:], fluent_log[:-1]):
                changed = {p: v for p, v in state.items() if previous.get(p) != v}
                if changed:
                    log.log_action(t, "fluents: " + ", ".join(f"{p} {v}" for p, v in changed.items()))
        for (t0, _, _), step in zip(spans, report.steps):
            top = ", ".join(f"{a} {p:.2f}" for a, p in sorted(step.predicted.items(), key=lambda kv: -kv[1])[:3])
            attempts = "; ".join(f"{a.kind} {'ok' if a.ok else 'failed'}" for a in step.attempts)
            log.log_action(t0, f"chose {step.label} (predicted {top}; end {step.p_end:.2f}): {attempts or step.skipped}",
                           level="INFO" if step.achieved else "WARN")
        log.log_document("replay", f"```\n{report.table()}\n```")
    return Path(path)
