"""A replay as a rerun recording: Baxter with its meshes and joint motion, the cloth mesh over
time coloured by part, fingertip paths, the learned grasp-point Gaussians mapped onto the
physical garment as ellipses on the table, the AOG as a tree with the executed parse graph
marked and the current action highlighted, the action as text, and R as a time series.

A replay hands its log one :class:`ReplayTrace` (what it ran on, what the driver's observer
sampled, what it did); :func:`log_replay` writes it. Everything timed is sent in bulk
(``send_columns``) after the replay, so logging costs the replay nothing while it runs.
:class:`WorldLog` is the one way the robot's world is drawn: here, and in batches while live
teleoperation runs (``replay/live.py``). The views are framed on the garment from across the
table (:func:`workspace_framing`).
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import rerun as rr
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
#: The drawn cloth mesh is lifted this much, m, over the table top, so a flat garment lying in
#: the table's plane wins the depth test (a solid sheet, not slivers, in a software renderer
#: too). Only the drawing: the states, R and every metric use the simulated vertices.
CLOTH_DRAW_LIFT = 0.0025


def drawn_cloth(vertices: np.ndarray, table_centre: np.ndarray, table_half: np.ndarray) -> np.ndarray:
    """The cloth's vertices (..., 3) as drawn: :data:`CLOTH_DRAW_LIFT` above the simulated
    ones, and never below the table top over the table (a soft body rests a few millimetres
    inside its collision margin, which hid a flat cloth under the table); a part hanging over
    the edge keeps its height."""
    drawn = np.array(vertices, dtype=np.float64)
    top = table_centre[2] + table_half[2]
    over = np.all(np.abs(drawn[..., :2] - table_centre[:2]) <= table_half[:2], axis=-1)
    drawn[..., 2] = np.where(over, np.maximum(drawn[..., 2], top), drawn[..., 2]) + CLOTH_DRAW_LIFT
    return drawn
HAND_TARGET_COLOR = (255, 200, 0, 255)
#: Fingertip paths by arm: muted and half transparent, so the cloth under them shows.
TIP_PATH_COLORS = {"left": (110, 110, 230, 150), "right": (230, 110, 110, 150)}


def workspace_framing(driver: Driver, include=()) -> Framing:
    """The views' framing of the robot's workspace: centred on the garment, its extent the
    garment's outline in the world (turned by its yaw), the operator across the table from
    the robot (the direction from the robot's base, the world origin, to the table's centre),
    the table top's corners and the points ``include`` (N, 3) kept in sight; the view from
    above keeps the table top, the garment's outline (whatever its size and pose) and
    ``include`` (where the hands' paths start) in sight."""
    ws = driver.workspace
    outline = ws.world_from_garment.apply(on_table(driver.garment.outline))
    lo, hi = outline.min(axis=0), outline.max(axis=0)
    table_center, table_half = ws.table_box()
    top = table_center + np.array([0.0, 0.0, table_half[2]])
    corners = [tuple(top + np.array([sx * table_half[0], sy * table_half[1], 0.0])) for sx in (-1, 1) for sy in (-1, 1)]
    center = (0.5 * (lo + hi))[:2].tolist() + [float(top[2])]
    robot_base = np.zeros(2)
    return Framing(tuple(center), tuple((hi - lo)[:2]), tuple(table_center[:2] - robot_base),
                   tuple(corners) + tuple(map(tuple, np.asarray(include, dtype=np.float64).reshape(-1, 3))),
                   above=tuple(corners) + tuple(map(tuple, outline))
                   + tuple(map(tuple, np.asarray(include, dtype=np.float64).reshape(-1, 3))))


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


def cloth_colors(rest_xy, garment) -> np.ndarray:
    """Vertex colours by part of a cloth whose flat vertices are ``rest_xy`` (N, 2) in the
    garment frame, m: every keypoint's part in its role's colour (:func:`viewer.inspect.part_colors`).
    ``garment`` is anything with ``keypoints`` (name -> (x, y)) and ``roles`` (name -> role):
    a library garment or a model's own (:class:`learner.model.VirtualGarment`); no lookup by name."""
    return part_colors(rest_xy, dict(getattr(garment, "keypoints", None) or {}), dict(getattr(garment, "roles", None) or {}))


def _cloth_colors(driver: Driver, state: RobotState) -> np.ndarray:
    """:func:`cloth_colors` of the driver's garment, from the cloth's first sampled (flat)
    state in the garment frame."""
    rest = driver.workspace.world_from_garment.inv().apply(state.cloth_vertices)
    return cloth_colors(rest[:, :2], driver.garment)


class WorldLog:
    """The robot's world on a :class:`ReplayLog`: framed on the workspace with the points
    ``include`` (N, 3) in sight (a run's first fingertip positions), Baxter's model and the
    table at once, then the sampled states batch by batch (:meth:`log_states`)."""

    def __init__(self, log: ReplayLog, driver: Driver, include: Iterable = ()) -> None:
        self.log, self.driver = log, driver
        self._colors: np.ndarray | None = None
        log.frame(workspace_framing(driver, list(include)))
        log.log_robot_model()
        centre, half = driver.workspace.table_box()
        log.log_box("world/table", centre, half)

    def log_states(self, states: Sequence[RobotState], *, vertex_colors=None) -> None:
        """The joints, the cloth (``vertex_colors`` (N, 3) or (N, 4), 0-255; None: by part,
        from the first batch's first state, :func:`cloth_colors`; placed by :func:`drawn_cloth`)
        and the fingertip paths of ``states`` (each batch draws its stretch of the paths)."""
        if not states:
            return
        log = self.log
        if vertex_colors is None:
            if self._colors is None:
                self._colors = _cloth_colors(self.driver, states[0])
            vertex_colors = self._colors
        times = np.array([s.time_s for s in states])
        log.log_joint_positions(times, list(states[0].joint_names), np.array([s.joint_positions for s in states]))
        drawn = drawn_cloth(np.array([s.cloth_vertices for s in states]), *self.driver.workspace.table_box())
        log.log_cloth(times, drawn, states[0].cloth_triangles, vertex_colors=vertex_colors)
        for arm in states[0].tips:
            log.log_path(f"world/robot/tip_paths/{arm}", times, np.array([s.tips[arm] for s in states]),
                         color=TIP_PATH_COLORS.get(arm))

    def log_hand_targets(self, arm: str, times_s, points) -> None:
        """The targets (T, 3) ``arm`` followed at ``times_s`` (T,), s of sim time, as a path."""
        self.log.log_path(f"world/hand_targets/{arm}", times_s, points, color=HAND_TARGET_COLOR)

    def log_size_reduction(self, states: Sequence[RobotState], boundaries_s=()) -> None:
        """R over ``states`` (at :data:`R_HZ` and at ``boundaries_s``), from the first one's area."""
        if not states:
            return
        times = np.array([s.time_s for s in states])
        a0 = metrics.projected_area(states[0].cloth_vertices, states[0].cloth_triangles)
        picked = _r_samples(times, boundaries_s)
        r = [metrics.size_reduction(a0, metrics.projected_area(states[i].cloth_vertices, states[i].cloth_triangles))
             for i in picked]
        self.log.log_scalars("metrics/size_reduction", times[picked], np.array(r))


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


@dataclass
class ReplayTrace:
    """What a replay hands to its rerun log (:func:`log_replay`), filled by the replay
    (``replay/execute.py``, ``replay/closed_loop.py``, ``replay/teleop_replay.py``).

    ``kind`` names it (the rerun application id is ``teleop-aog <kind>``); ``driver`` the robot
    it ran on (its workspace and garment frame the views); ``states`` what the driver's
    observer sampled; ``summary`` the report as text (the ``replay`` document). Learned
    knowledge adds ``model`` and ``spans``, per action in order ``(t0, t1, step)`` (sim s; the
    planned action: ``label``, ``action``, ``mapping``, ``theta``, ``skipped``); a closed loop
    ``choices`` (its steps, one per span: ``label``, ``predicted``, ``p_end``, ``attempts``,
    ``achieved``, ``skipped``) and ``fluents`` (``(sim s, {part: value})`` at every
    perception); a teleop replay ``hand_targets`` (per arm, (N, 3) world targets the arm
    followed) and ``boundaries_s`` (its grip changes, sim s). R is sampled at the boundaries
    and at the spans' ends. ``images``: the robot's camera frames (camera -> [(sim s, JPEG
    bytes)], ``replay.robot_data.RobotData.images``), logged as ``cameras/<camera>``.
    """

    kind: str
    driver: Driver
    states: list[RobotState]
    summary: str
    model: Model | None = None
    spans: list[tuple[float, float, Any]] = field(default_factory=list)
    choices: list[Any] = field(default_factory=list)
    fluents: list[tuple[float, dict[str, str]]] = field(default_factory=list)
    hand_targets: dict[str, np.ndarray] = field(default_factory=dict)
    boundaries_s: list[float] = field(default_factory=list)
    images: dict[str, list[tuple[float, bytes]]] = field(default_factory=dict)


def log_camera_images(log: ReplayLog, images: dict[str, list[tuple[float, bytes]]]) -> None:
    """Each camera's JPEG frames as ``cameras/<camera>`` (rerun ``EncodedImage``) at their sim times."""
    for camera, frames in sorted(images.items()):
        if frames:
            log.log_images(f"cameras/{camera}", [t for t, _ in frames], [data for _, data in frames])


def log_replay(path: Path, trace: ReplayTrace) -> Path:
    """Write a replay to ``path`` (.rrd): the world (the cloth coloured by part, every
    keypoint's; R over time); with learned knowledge,
    the learned Gaussians, the AOG with the parse graph and the action being executed marked,
    the actions as text; the hands' targets the arms followed (lines); a closed loop's fluents
    over time (one plot per part: 0 flat, 1 folded, held as steps until perceived again; their
    changes as action text) and per step
    the predicted distribution, the choice and the attempts; the report. Returns ``path``."""
    driver, states = trace.driver, trace.states
    with ReplayLog(path, app_id=f"teleop-aog {trace.kind}") as log:
        planned = [step for _, _, step in trace.spans]
        world = WorldLog(log, driver, states[0].tips.values() if states else ())
        if states:
            world.log_states(states)
            world.log_size_reduction(states, list(trace.boundaries_s) + [t for span in trace.spans for t in span[:2]])
        if trace.model is not None:
            _log_gaussians(log, trace.model, driver, planned, _cloth_top(driver, states) + CLOTH_DRAW_LIFT + ELLIPSE_CLEARANCE)
            _log_plan(log, trace.model, trace.spans)
        for arm, targets in trace.hand_targets.items():
            log.log_line(f"world/hand_targets/{arm}", targets, color=HAND_TARGET_COLOR)
        _log_fluents(log, trace.fluents, states[-1].time_s if states else None, [s.time_s for s in states])
        for (t0, _, _), step in zip(trace.spans, trace.choices):
            top = ", ".join(f"{a} {p:.2f}" for a, p in sorted(step.predicted.items(), key=lambda kv: -kv[1])[:3])
            attempts = "; ".join(f"{a.kind} {'ok' if a.ok else 'failed'}" for a in step.attempts)
            log.log_action(t0, f"chose {step.label} (predicted {top}; end {step.p_end:.2f}): {attempts or step.skipped}",
                           level="INFO" if step.achieved else "WARN")
        log_camera_images(log, trace.images)
        log.log_document("replay", f"```\n{trace.summary}\n```")
    return Path(path)


#: A fluent's old value is logged again this long before its change, s: the plot's line holds
#: it (a step), instead of ramping from one perception to the next.
STEP_BEFORE_S = 1e-3


def step_series(times, values, end_s: float | None = None, grid=()) -> tuple[np.ndarray, np.ndarray]:
    """A value that holds until it is perceived again, as points a line plot draws as steps:
    before each change the old value once more, :data:`STEP_BEFORE_S` earlier (or halfway
    back to the previous sample, if nearer), the held value at every time of ``grid`` (e.g.
    the sampled states' times: no long segment is left for a plot to draw as a ramp) and the
    last value again at ``end_s`` (if later). Sorted by time."""
    times, values = np.asarray(times, dtype=np.float64), np.asarray(values, dtype=np.float64)
    out_t, out_v = [], []
    for k, (t, v) in enumerate(zip(times, values)):
        if k and v != values[k - 1]:
            out_t.append(max(t - STEP_BEFORE_S, 0.5 * (t + times[k - 1])))
            out_v.append(values[k - 1])
        out_t.append(t)
        out_v.append(v)
    if not out_t:
        return np.zeros(0), np.zeros(0)
    grid = np.asarray(grid, dtype=np.float64).reshape(-1)
    extra = list(grid[(grid > times[0]) & ~np.isin(grid, times)])
    if end_s is not None and end_s > max([out_t[-1], *extra]):
        extra.append(end_s)
    if extra:
        extra = np.array(extra)
        held = values[np.searchsorted(times, extra, side="right") - 1]
        t_all, v_all = np.concatenate([out_t, extra]), np.concatenate([out_v, held])
        order = np.argsort(t_all, kind="stable")
        return t_all[order], v_all[order]
    return np.array(out_t), np.array(out_v)


def _log_fluents(log: ReplayLog, fluents, end_s: float | None = None, grid=()) -> None:
    """One plot per part (0 flat, 1 folded) as a step series held at every ``grid`` time and
    to ``end_s`` (:func:`step_series`: it shows when the part was folded), and each change as
    action text."""
    if not fluents:
        return
    times = np.array([t for t, _ in fluents])
    for part in fluents[0][1]:
        values = np.array([0.0 if state.get(part, "flat") == "flat" else 1.0 for _, state in fluents])
        log.log_scalars(f"fluents/{part}", *step_series(times, values, end_s, grid))
    for (t, state), (_, previous) in zip(fluents[1:], fluents[:-1]):
        changed = {p: v for p, v in state.items() if previous.get(p) != v}
        if changed:
            log.log_action(t, "fluents: " + ", ".join(f"{p} {v}" for p, v in changed.items()))
