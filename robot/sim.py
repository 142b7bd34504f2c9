"""The simulated Baxter behind :class:`robot.driver.Driver`: one pybullet client (DIRECT by
default) holding the table, Baxter and the garment's soft body.

The arms are position-controlled kinematically: every control cycle (= simulation step) each
arm's joints are set to ruckig's commanded sample, so the robot is exactly where the commanded
trajectory says and the cloth reacts to it. A grasp pins the cloth nodes under the fingertip
(within ``grasp_radius`` in xy) to a body that follows the fingertip: in the deformable world
(``SimConfig.world``'s default) the gripper link itself, in the legacy soft-body world (faster,
kept for experiments; docs/robot.md) a collision-free maximal-coordinates proxy sphere moved to
the fingertip each step. A third world, ``kinematic``, holds Baxter alone (no table, no cloth,
no physics step): the controller's model of a world stepped in another process
(:mod:`robot.sim_process`).

Importing this module imports pybullet with its build banner silenced (C-level output that
would land in a verb's one-line error or ``--json``), so a process that wants pybullet loaded
quietly imports this module first. Every pybullet call passes ``physicsClientId``: several
drivers can live in one process.
"""

from __future__ import annotations

import time
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from teleop_aog.robot import baxter as baxter_mod
from teleop_aog.robot._quiet import quiet_output, quiet_stdout
from teleop_aog.robot.cloth import Cloth, ClothConfig
from teleop_aog.robot.diffik import DifferentialIk, DiffIkConfig, TrackSolution
from teleop_aog.robot.driver import ARMS, ArmMotion, CartesianPath, ClothModel, Driver, MoveReport, RobotState
from teleop_aog.robot.errors import RobotError
from teleop_aog.robot.garments import Garment, garment, scaled
from teleop_aog.robot.ik import ArmIk, IkConfig, orientations_for
from teleop_aog.robot.mesh import cached_obj, spacing_for, triangulate
from teleop_aog.robot.motion import JointStreamer, MotionConfig, equalize, sample_path, smooth_joint_path, time_path
from teleop_aog.robot.workspace import Workspace, WorkspaceConfig
from teleop_aog.utils.cache import cache_dir

with quiet_output():  # pybullet's build banner (C-level stderr) would corrupt one-line errors
    import pybullet as p

#: Default cloth size in simulation, nodes (the mesh spacing follows from the garment's area):
#: the deformable world's cost grows faster than linearly with nodes (docs/robot.md).
SIM_NODES = 240
_FINGER_OPEN = 0.020833
#: Mass of a grasp proxy, kg (~20 cloth nodes: heavy enough that the node follows it).
_PROXY_MASS = 0.01


@dataclass(frozen=True)
class SimConfig:
    """Everything the simulated robot needs; the defaults are the measured stable ones.

    ``garment`` a garment of the library (:data:`robot.garments.GARMENTS`) by name, or any
    flat :class:`robot.garments.Garment` (its outline is meshed; it needs no folds);
    ``garment_scale`` scales the garment uniformly (outline, keypoints, fold lines; 0.5-1.5:
    a physical garment of another size than the demonstrated one, the paper's theta);
    ``spacing`` cloth node spacing, m (default: from ``nodes``, the target node count);
    ``world`` is ``"legacy"`` or ``"deformable"`` (see :mod:`robot.cloth`), or ``"kinematic"``
    (Baxter alone: the arms move, nothing is simulated, a grasp holds nothing); ``dt`` the
    simulation step = control period, s; ``workspace`` where the table and the garment lie;
    ``lookahead`` samples ruckig aims ahead; ``grasp_radius`` xy radius of the nodes a closed
    gripper holds, m, of which at most ``grasp_max_nodes``, the closest to the fingertip;
    ``grasp_height`` fingertip height above the table top at a grasp, m;
    ``check_every`` steps between blow-up checks; ``follow_ik`` the IK of online control
    (:meth:`PybulletBaxter.solve_ik`); ``path_spacing`` the Cartesian resampling
    step before IK, m; ``joint_smoothing`` / ``smoothing_tolerance`` see
    :meth:`PybulletBaxter._timed`; ``settle_s`` wait after connecting; ``release_s`` and
    ``rebuild_every_s`` the legacy world's release (:meth:`PybulletBaxter._release_legacy`);
    ``robot_collides`` lets the cloth collide with Baxter; ``table_friction`` the table's
    lateral friction coefficient.
    """

    garment: str | Garment = "towel"
    garment_scale: float = 1.0
    spacing: float | None = None
    nodes: int = SIM_NODES
    world: str = "deformable"
    dt: float = 1.0 / 160.0
    gui: bool = False
    workspace: WorkspaceConfig = field(default_factory=WorkspaceConfig)
    cloth: ClothConfig = field(default_factory=ClothConfig)
    ik: IkConfig = field(default_factory=lambda: IkConfig(tolerance=2e-4))
    #: IK of online control (:meth:`PybulletBaxter.solve_ik`): one solve per arm and cycle.
    follow_ik: DiffIkConfig = field(default_factory=DiffIkConfig)
    lookahead: int = 10
    grasp_radius: float = 0.04
    grasp_max_nodes: int = 10
    grasp_height: float = 0.012
    check_every: int = 24
    path_spacing: float = 0.01
    #: Joint-path smoothing tried in turn (rad, robot.motion.smooth_joint_path) and the
    #: fingertip deviation it may cost, m (docs/robot.md "Timing learned paths").
    joint_smoothing: tuple[float, ...] = (0.02, 0.01, 0.005)
    smoothing_tolerance: float = 0.005
    settle_s: float = 0.3
    release_s: float = 0.5
    rebuild_every_s: float = 0.1
    robot_collides: bool = False
    table_friction: float = 1.5


#: The choices of ``SimConfig.world``.
WORLDS = ("deformable", "legacy", "kinematic")
#: A smoothed joint path is taken only when its timing is at most this fraction of the raw's.
SMOOTHING_GAIN = 0.8


class PybulletBaxter(Driver):
    """Baxter folding a garment in pybullet. See :class:`SimConfig`.

    ``garment`` is the garment on the table (scaled by ``garment_scale``), ``workspace`` its
    frames; after :meth:`connect`, ``steps`` counts simulation steps, :attr:`time_s` is the
    simulated time and ``wall_seconds`` the wall time spent stepping (moves and waits), so
    ``time_s / wall_seconds`` is the real-time factor.
    """

    def __init__(self, config: SimConfig = SimConfig()):
        if config.world not in WORLDS:
            raise RobotError(f"SimConfig.world: expected one of {', '.join(WORLDS)}, got {config.world!r}")
        self.config = config
        base = config.garment if isinstance(config.garment, Garment) else garment(config.garment)
        if not 0.5 <= config.garment_scale <= 1.5:
            raise RobotError(f"SimConfig.garment_scale: expected 0.5..1.5, got {config.garment_scale}")
        self.garment = scaled(base, config.garment_scale)
        self.workspace = Workspace(config.workspace)
        self.motion = MotionConfig(dt=config.dt, lookahead=config.lookahead)
        self.client: int | None = None
        self.steps = 0
        self.wall_seconds = 0.0

    # -- lifecycle -----------------------------------------------------------------------
    @property
    def connected(self) -> bool:
        return self.client is not None

    def connect(self) -> None:
        if self.connected:
            return
        with quiet_stdout():
            self.client = p.connect(p.GUI if self.config.gui else p.DIRECT)
        try:
            self._build()
        except BaseException:
            self.disconnect()
            raise

    def disconnect(self) -> None:
        if self.client is not None:
            try:
                p.disconnect(physicsClientId=self.client)
            finally:
                self.client = None

    def _build(self) -> None:
        c, cfg = self.client, self.config
        if cfg.world == "deformable":
            p.resetSimulation(p.RESET_USE_DEFORMABLE_WORLD, physicsClientId=c)
        else:
            p.resetSimulation(physicsClientId=c)
        p.setGravity(0, 0, -9.81, physicsClientId=c)
        p.setTimeStep(cfg.dt, physicsClientId=c)
        self.mesh = triangulate(self.garment, cfg.spacing or spacing_for(self.garment, cfg.nodes))
        self.cloth: Cloth | None = None
        if cfg.world != "kinematic":
            self._build_table()
        self.robot = baxter_mod.load(c)
        if not cfg.robot_collides:
            # The arms are placed kinematically: a link teleported into the cloth would inject
            # energy (a 0.1 N m/s^2 spring at 1/240 s cannot absorb it); the grasp uses anchors.
            for link in [-1] + list(self.robot.links.values()):
                p.setCollisionFilterGroupMask(self.robot.body, link, 0, 0, physicsClientId=c)
        self.ik = {arm: ArmIk(self.robot, arm, cfg.ik) for arm in ARMS}
        self._follow_ik = {arm: DifferentialIk(self.robot, arm, self.ik[arm].neutral(), cfg.follow_ik) for arm in ARMS}
        self._q = {arm: self.ik[arm].neutral() for arm in ARMS}
        self._dq = {arm: np.zeros(7) for arm in ARMS}
        self._orientation = {arm: orientations_for(arm)[0] for arm in ARMS}
        self.streamers = {arm: JointStreamer(self._q[arm], self.motion) for arm in ARMS}
        self._closed = {arm: False for arm in ARMS}
        self._grasp_nodes: dict[str, tuple[int, ...]] = {arm: () for arm in ARMS}
        self._anchors: dict[str, list[int]] = {arm: [] for arm in ARMS}
        self._apply()
        if cfg.world != "kinematic":
            obj = cached_obj(self.mesh, cache_dir("robot"), self.garment.name)
            self.cloth = Cloth(c, self.mesh, obj, self.workspace.world_from_garment,
                               cfg.cloth.collision_margin + 0.002, cfg.cloth)
        self._proxies: dict[str, list[tuple[int, np.ndarray]]] = {arm: [] for arm in ARMS}
        self._tip_prev = {arm: self.tip(arm) for arm in ARMS}
        self.wait(cfg.settle_s)

    def _build_table(self) -> None:
        c, cfg = self.client, self.config
        centre, half = self.workspace.table_box()
        self.table = p.createMultiBody(
            0, p.createCollisionShape(p.GEOM_BOX, halfExtents=half.tolist(), physicsClientId=c),
            p.createVisualShape(p.GEOM_BOX, halfExtents=half.tolist(), rgbaColor=[0.6, 0.45, 0.3, 1], physicsClientId=c),
            basePosition=centre.tolist(),
            # A rigid body, not a one-link multibody: cloth-table contact, most of a step's
            # cost, is cheaper against a btRigidBody (docs/robot.md "Benchmark figures").
            useMaximalCoordinates=True, physicsClientId=c,
        )
        p.changeDynamics(self.table, -1, lateralFriction=cfg.table_friction, physicsClientId=c)

    def _proxy(self, position: np.ndarray) -> int:
        """A tiny collision-free sphere that carries one grasp anchor (legacy world)."""
        c = self.client
        body = p.createMultiBody(
            _PROXY_MASS, p.createCollisionShape(p.GEOM_SPHERE, radius=0.002, physicsClientId=c),
            basePosition=position.tolist(), useMaximalCoordinates=True, physicsClientId=c,
        )
        p.setCollisionFilterGroupMask(body, -1, 0, 0, physicsClientId=c)
        return body

    # -- low level -----------------------------------------------------------------------
    def _apply(self) -> None:
        """Put every arm joint and finger at its commanded value (kinematic control)."""
        c, rb = self.client, self.robot.body
        for arm in ARMS:
            for joint, q, dq in zip(self.robot.arm_joints[arm], self._q[arm], self._dq[arm]):
                p.resetJointState(rb, joint.index, float(q), float(dq), physicsClientId=c)
            opening = 0.0 if self._closed[arm] else _FINGER_OPEN
            left, right = self.robot.finger_joints[arm]
            p.resetJointState(rb, left.index, opening, physicsClientId=c)
            p.resetJointState(rb, right.index, -opening, physicsClientId=c)

    def tip(self, arm: str) -> np.ndarray:
        """The fingertip position (3,) of ``arm`` in the world now, m."""
        s = p.getLinkState(self.robot.body, self.robot.ee_link[arm], computeForwardKinematics=True,
                           physicsClientId=self.client)
        return np.array(s[4])

    def _step(self) -> None:
        self._apply()
        tips = {arm: self.tip(arm) for arm in ARMS}
        for arm, held in self._proxies.items():
            if not held:
                continue
            vel = ((tips[arm] - self._tip_prev[arm]) / self.config.dt).tolist()
            for body, offset in held:
                p.resetBasePositionAndOrientation(body, (tips[arm] + offset).tolist(), [0, 0, 0, 1],
                                                  physicsClientId=self.client)
                p.resetBaseVelocity(body, vel, [0, 0, 0], physicsClientId=self.client)
        self._tip_prev = tips
        if self.cloth is not None:
            p.stepSimulation(physicsClientId=self.client)
        self.steps += 1
        if self.cloth is not None and self.steps % self.config.check_every == 0:
            self.cloth.check()
        self._notify(self.time_s)

    @property
    def time_s(self) -> float:
        """Simulated time since connect, s."""
        return self.steps * self.config.dt

    # -- Driver --------------------------------------------------------------------------
    def wait(self, seconds: float) -> None:
        self._require()
        t0 = time.perf_counter()
        for arm in ARMS:
            self._dq[arm] = np.zeros(7)
        for _ in range(int(round(seconds / self.config.dt))):
            self._step()
        self.wall_seconds += time.perf_counter() - t0

    def move(self, paths: Mapping[str, CartesianPath]) -> MoveReport:
        self._require()
        for arm in paths:
            if arm not in ARMS:
                raise RobotError(f"unknown arm {arm!r}; expected one of {ARMS}")
        plans = {arm: self._plan(arm, path) for arm, path in paths.items()}
        transfer = {arm: np.array([self._q[arm], plan[1][0]]) for arm, plan in plans.items()
                    if np.abs(plan[1][0] - self._q[arm]).max() > 1e-3}
        speed = min(path.speed for path in paths.values())
        if transfer:
            self._stream({arm: (None, q) for arm, q in transfer.items()}, speed=speed)
        return MoveReport(arms=self._stream(plans, speed=speed))

    def _plan(self, arm: str, path: CartesianPath) -> tuple[np.ndarray, np.ndarray]:
        """Dense Cartesian points (K, 3) and their IK joint path (K, 7) for ``path``."""
        points = resample(path.points, self.config.path_spacing)
        options = orientations_for(arm)
        current = self._orientation[arm]
        options = (current,) + tuple(o for o in options if o != current)
        sol = self.ik[arm].solve_path(points, seed=self._q[arm], orientations=options)
        self._orientation[arm] = (sol.yaw, sol.tilt)
        return points, sol.q

    def _timed(self, arm: str, points: np.ndarray | None, q: np.ndarray, config: MotionConfig) -> tuple[np.ndarray, float]:
        """The equalized joint path to stream and its duration: the IK's, or a smoothed one
        (robot.motion.smooth_joint_path, the smoothest of ``SimConfig.joint_smoothing``) when
        that is at least ``SMOOTHING_GAIN`` faster and keeps the fingertip within
        ``smoothing_tolerance`` of the IK's path. Smooth paths (the scripted arcs, straight
        lifts) stay as they are; kinked ones (a yaw drift) stop setting a crawl."""
        path = equalize(q, points, config)
        duration = time_path(path, None, config)
        reached = None
        for sigma in self.config.joint_smoothing:
            smooth = smooth_joint_path(q, sigma)
            candidate = equalize(smooth, points, config)
            t = time_path(candidate, None, config)
            if t > SMOOTHING_GAIN * duration:
                break  # a lighter smoothing gains less still: keep the IK's path
            if reached is None:
                reached = self.ik[arm].forward_path(q)
            off = np.linalg.norm(self.ik[arm].forward_path(smooth) - reached, axis=1).max()
            if off <= self.config.smoothing_tolerance:
                return candidate, t
        return path, duration

    def _stream(self, plans, speed: float) -> dict[str, ArmMotion]:
        """Stream joint paths of several arms through ruckig together; one shared duration."""
        t0 = time.perf_counter()
        cfg = self.motion
        durations = {}
        c = MotionConfig(dt=cfg.dt, lookahead=cfg.lookahead, cartesian_speed=speed)
        paths = {}
        for arm, (points, q) in plans.items():
            paths[arm], durations[arm] = self._timed(arm, points, q, c)
        duration = max(durations.values())
        gens = {}
        for arm, q in paths.items():
            self.streamers[arm].reset(self._q[arm])
            gens[arm] = self.streamers[arm].follow(sample_path(q, duration, cfg.dt))
        logs = {arm: ([], [], [], [], []) for arm in plans}
        while gens:
            for arm in list(gens):
                try:
                    q, dq, ddq = next(gens[arm])
                except StopIteration:
                    del gens[arm]
                    self._dq[arm] = np.zeros(7)
                    continue
                self._q[arm], self._dq[arm] = q, dq
                log = logs[arm]
                log[0].append(self.time_s + cfg.dt)
                log[1].append(q)
                log[2].append(dq)
                log[3].append(ddq)
            if not gens:
                break
            self._step()
            for arm in plans:
                if len(logs[arm][4]) < len(logs[arm][0]):
                    logs[arm][4].append(self._tip_prev[arm])
        self.wall_seconds += time.perf_counter() - t0
        out = {}
        for arm, (points, _) in plans.items():
            t, q, dq, ddq, tip = (np.array(x) for x in logs[arm])
            requested = points if points is not None else np.array([self._tip_prev[arm]])
            out[arm] = ArmMotion(requested, t, q, dq, ddq, tip)
        return out

    def home(self, arms=ARMS) -> None:
        self._require()
        plans = {arm: (None, np.array([self._q[arm], self.ik[arm].neutral()])) for arm in arms
                 if np.abs(self._q[arm] - self.ik[arm].neutral()).max() > 1e-3}
        if plans:
            self._stream(plans, speed=0.5)

    def grasp(self, arm: str) -> tuple[int, ...]:
        self._require()
        if self._closed[arm]:
            raise RobotError(f"{arm} gripper is already closed; release first")
        tip = self.tip(arm)
        if self.cloth is None:
            self._closed[arm] = True
            return ()
        v = self.cloth.vertices()
        flat = np.linalg.norm(v[:, :2] - tip[:2], axis=1)
        near = np.flatnonzero((flat <= self.config.grasp_radius) & (v[:, 2] <= tip[2] + 0.02))
        # the top layer only, and the closest of it: over a stack of folded layers the disc holds
        # nodes of every layer, and pinning layers together tears the stack's springs apart (the
        # cloth blows up). A folded layer lies 1.5-5 cm over the one beneath (the towel's half
        # fold), a flat cloth's nodes within a few mm of each other (up to 6 in the legacy world)
        if len(near):
            near = near[v[near, 2] >= v[near, 2].max() - self.config.cloth.collision_margin]
        near = near[np.argsort(np.linalg.norm(v[near] - tip, axis=1))[: self.config.grasp_max_nodes]]
        nodes = tuple(sorted(int(i) for i in near))
        self._closed[arm] = True
        self._grasp_nodes[arm] = nodes
        if nodes:
            self._anchor(arm, v)
        return nodes

    def _anchor(self, arm: str, vertices: np.ndarray) -> None:
        nodes, tip = self._grasp_nodes[arm], self.tip(arm)
        if self.config.world == "deformable":
            self._anchors[arm] = self.cloth.anchor(nodes, self.robot.body, self.robot.ee_link[arm])
            return
        if not self._proxies[arm]:  # one proxy per node: nodes stay free to move relative to each other
            self._proxies[arm] = [(self._proxy(vertices[n]), vertices[n] - tip) for n in nodes]
        self._anchors[arm] = [self.cloth.anchor([n], body)[0] for n, (body, _) in zip(nodes, self._proxies[arm])]

    def release(self, arm: str) -> tuple[int, ...]:
        self._require()
        nodes = self._grasp_nodes[arm]
        if self.cloth is not None:
            self.cloth.release(self._anchors[arm])
        self._anchors[arm], self._grasp_nodes[arm] = [], ()
        self._closed[arm] = False
        if self.config.world == "legacy" and nodes:
            self._release_legacy(arm)
        return nodes

    def _release_legacy(self, arm: str) -> None:
        """Let go in the legacy world, where anchors cannot be removed (pybullet's
        removeConstraint only drops deformable-world anchors).

        The proxies stop following the gripper and become weightless riders (mass 1e-6 kg,
        no collision), so the nodes fall free; while the cloth settles for ``release_s`` it is
        rebuilt every ``rebuild_every_s`` where it lies (:meth:`Cloth.rebuild`: the rest shape
        becomes the current one, which drops every anchor). That makes the legacy cloth
        plastic while it settles - without it the cloth's stiff bending links unfold the fold
        again (docs/robot.md) - and leaves the fold as the new rest shape.
        """
        c = self.client
        held, self._proxies[arm] = self._proxies[arm], []
        for body, _ in held:
            p.changeDynamics(body, -1, mass=1e-6, physicsClientId=c)
        every = max(1, int(round(self.config.rebuild_every_s / self.config.dt)))
        total = max(every, int(round(self.config.release_s / self.config.dt)))
        for k in range(1, total + 1):
            self._step()
            if k % every == 0 or k == total:
                self.cloth.rebuild(cache_dir("robot"))
                if k == every or k == total:
                    for body, _ in held:  # their anchors went with the old body
                        p.removeBody(body, physicsClientId=c)
                    held = []
                v = self.cloth.vertices()
                for other in ARMS:
                    if self._grasp_nodes[other]:
                        self._anchor(other, v)

    def cloth_model(self) -> ClothModel:
        self._require()
        return ClothModel(self.mesh.vertices.copy(), self.mesh.triangles.copy(), dict(self.mesh.keypoints))

    # -- online control -------------------------------------------------------------------
    @property
    def control_period(self) -> float:
        return self.config.dt

    @property
    def grasp_radius(self) -> float:
        return self.config.grasp_radius

    def joint_state(self, arm: str) -> tuple[np.ndarray, np.ndarray]:
        self._require()
        return self._q[arm].copy(), self._dq[arm].copy()

    def joint_limits(self, arm: str) -> tuple[np.ndarray, np.ndarray]:
        self._require()
        return self.ik[arm].lower.copy(), self.ik[arm].upper.copy()

    def motion_limits(self, arm: str):
        return self.motion.limits

    def solve_ik(self, arm: str, position, seed: np.ndarray | None = None):
        """See :meth:`Driver.solve_ik`. With a ``seed`` (warm: the last answer, a control cycle
        old) a few differential steps from it (:meth:`robot.diffik.DifferentialIk.track`, gripper
        down, its yaw free; ``SimConfig.follow_ik``), the closest pose they reach when the target
        is out of reach: the arm never jumps between IK branches while it follows. Without
        one (cold) the same steps run to convergence from the commanded joints, then from the
        neutral pose; failing both, the full solve of a path's first point (several seeds, every
        orientation of :func:`robot.ik.orientations_for`)."""
        self._require()
        position = np.asarray(position, dtype=float)
        ik = self._follow_ik[arm]
        if seed is not None:
            return ik.track(position, seed)
        for start in (self._q[arm], ik.neutral):
            sol = ik.track(position, start, iterations=300)
            if sol.error <= self.config.ik.report_limit:
                return sol
        options = (self._orientation[arm],) + tuple(o for o in orientations_for(arm) if o != self._orientation[arm])
        try:
            path = self.ik[arm].solve_path(np.atleast_2d(position), seed=self._q[arm], orientations=options)
        except RobotError:
            return sol
        self._orientation[arm] = (path.yaw, path.tilt)
        tip = self.ik[arm].forward(path.q[0])
        return TrackSolution(path.q[0], float(np.linalg.norm(tip - position)), 0, tip)

    def servo(self, commands: Mapping[str, tuple[np.ndarray, np.ndarray]]) -> None:
        self._require()
        t0 = time.perf_counter()
        for arm, (q, dq) in commands.items():
            if arm not in ARMS:
                raise RobotError(f"unknown arm {arm!r}; expected one of {ARMS}")
            self._q[arm] = np.asarray(q, dtype=float)
            self._dq[arm] = np.asarray(dq, dtype=float)
        self._step()
        self.wall_seconds += time.perf_counter() - t0

    def drop(self, arm: str) -> tuple[int, ...]:
        """Let the cloth slip out of ``arm``'s closed gripper (fault injection, replay.faults):
        its anchors go, the gripper stays closed and knows nothing of it. Returns the nodes lost."""
        self._require()
        nodes = self._grasp_nodes[arm]
        if self.config.world != "deformable":
            raise RobotError("drop: only the deformable world can remove a grasp's anchors")
        self.cloth.release(self._anchors[arm])
        self._anchors[arm], self._grasp_nodes[arm] = [], ()
        return nodes

    def nudge(self, garment_from_moved) -> None:
        """Move the whole cloth rigidly where it lies (fault injection, replay.faults):
        ``garment_from_moved`` is a :class:`~scipy.spatial.transform.RigidTransform` in the garment
        frame (a shift and a yaw on the table); the nodes are placed anew (pybullet's
        ``resetMeshData``), anchors of closed grippers are kept."""
        self._require()
        if self.cloth is None:
            raise RobotError("nudge: the kinematic world has no cloth")
        ws = self.workspace.world_from_garment
        v = self.cloth.vertices()
        moved = (ws * garment_from_moved * ws.inv()).apply(v)
        p.resetMeshData(self.cloth.body, vertices=moved.tolist(), physicsClientId=self.client)

    def anchors(self, arm: str) -> tuple[int, ...]:
        """pybullet constraint ids of ``arm``'s grasp anchors (empty when open)."""
        return tuple(self._anchors[arm])

    def state(self, links: bool = True) -> RobotState:
        self._require()
        c, rb = self.client, self.robot.body
        joints = self.robot.joints
        js = p.getJointStates(rb, [j.index for j in joints], physicsClientId=c)
        names = tuple(self.robot.links)
        poses = np.zeros((0, 7))
        if links:
            ls = p.getLinkStates(rb, list(self.robot.links.values()), computeForwardKinematics=True, physicsClientId=c)
            poses = np.array([list(s[4]) + list(s[5]) for s in ls])
        return RobotState(
            time_s=self.time_s,
            joint_names=tuple(j.name for j in joints),
            joint_positions=np.array([s[0] for s in js]),
            joint_velocities=np.array([s[1] for s in js]),
            link_names=names if links else (),
            link_poses=poses,
            tips={arm: self.tip(arm) for arm in ARMS},
            cloth_vertices=np.zeros((0, 3)) if self.cloth is None else self.cloth.vertices(),
            cloth_triangles=np.zeros((0, 3), dtype=int) if self.cloth is None else self.cloth.triangles.copy(),
            grasped=dict(self._grasp_nodes),
        )

    # -- files for loggers ------------------------------------------------------------
    @staticmethod
    def urdf_path() -> Path:
        """The patched Baxter URDF (absolute mesh paths) this driver loads."""
        return baxter_mod.urdf_path()

    @staticmethod
    def mesh_dir() -> Path:
        """Directory of Baxter's COLLADA meshes."""
        return baxter_mod.mesh_dir()


def resample(points: np.ndarray, spacing: float) -> np.ndarray:
    """The polyline ``points`` (N, 3) with extra points so no segment is longer than ``spacing``."""
    pts = np.asarray(points, dtype=float)
    out = [pts[0]]
    for a, b in zip(pts[:-1], pts[1:]):
        n = max(1, int(np.ceil(np.linalg.norm(b - a) / spacing)))
        out.extend(a + (b - a) * (k / n) for k in range(1, n + 1))
    return np.array(out)
