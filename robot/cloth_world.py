"""A garment's cloth on a table without a robot: the pybullet soft body of :mod:`robot.cloth` on
a table top, held by kinematic *pinch points* instead of Baxter's grippers.

It is the cloth simulator a virtual demonstrator folds (``fixtures/``: a hand pinches the
cloth, carries it, lets go) and the same cloth model as :class:`robot.sim.PybulletBaxter`'s:
the same mesh builder (:func:`robot.mesh.triangulate` at :func:`robot.mesh.spacing_for` the
node count), the same :class:`robot.cloth.ClothConfig`, the deformable world, a table of the
same lateral friction, and the same grasp rule (every node within ``grasp_radius`` in x-y of
the pinch and at most 2 cm above it is anchored to it). The robot's arm, IK and ruckig are not
part of it.

Frame: the ``garment`` frame of docs/design.md, with the table top at z = 0 (the cloth is laid
there flat, its centre at the origin), so positions in and out are garment-frame metres.

A pinch is a static (zero-mass), collision-free sphere moved by
``resetBasePositionAndOrientation`` each step: the anchored nodes follow it exactly. A pinch
of non-zero mass moved that way blew the cloth up in every setting tried (docs/study.md).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np
from scipy.spatial.transform import RigidTransform

from teleop_aog.robot._quiet import quiet_output, quiet_stdout
from teleop_aog.robot.cloth import Cloth, ClothConfig
from teleop_aog.robot.errors import RobotError
from teleop_aog.robot.garments import Garment
from teleop_aog.robot.mesh import ClothMesh, cached_obj, spacing_for, triangulate
from teleop_aog.utils.cache import cache_dir

#: Half-extents of the table-top box, m (its top face is the garment frame's z = 0).
_TABLE_HALF = (0.8, 0.8, 0.025)


_PYBULLET = None


def _pybullet():
    """pybullet, imported on first use with its build banner (C-level stderr) silenced, so
    that importing this module (for :class:`ClothWorldConfig`) costs nothing."""
    global _PYBULLET
    if _PYBULLET is None:
        with quiet_output():
            import pybullet

        _PYBULLET = pybullet
    return _PYBULLET


@dataclass(frozen=True)
class ClothWorldConfig:
    """The simulated cloth: ``nodes`` the target mesh node count (the mesh spacing follows
    from the garment's area), ``dt`` the step (s), ``cloth`` the soft-body settings,
    ``table_friction`` the table top's lateral friction, ``grasp_radius`` the x-y radius of the
    nodes a pinch holds (m), ``settle_s`` the time the cloth is left to settle after it is
    laid down (s), ``check_every`` steps between blow-up checks."""

    nodes: int = 120
    dt: float = 1.0 / 120.0
    cloth: ClothConfig = field(default_factory=ClothConfig)
    table_friction: float = 1.5
    grasp_radius: float = 0.04
    settle_s: float = 0.3
    check_every: int = 24


class ClothWorld:
    """One garment's cloth on a table, held by pinch points (module docstring).

    ``connect()`` builds the world; :meth:`reset` lays a fresh cloth down again (a new
    demonstration). Use as a context manager. Every pybullet call passes the client id, so
    several worlds (and robots) can live in one process.
    """

    def __init__(self, garment: Garment, config: ClothWorldConfig = ClothWorldConfig()):
        if config.nodes < 20 or not config.dt > 0:
            raise RobotError(f"ClothWorldConfig: expected nodes >= 20 and dt > 0, got {config.nodes} and {config.dt}")
        self.garment, self.config = garment, config
        self.mesh: ClothMesh = triangulate(garment, spacing_for(garment, config.nodes))
        self.client: int | None = None
        self.steps = 0
        self._pinches: dict[str, tuple[int, list[int], tuple[int, ...]]] = {}

    # -- lifecycle -------------------------------------------------------------------------
    def __enter__(self) -> ClothWorld:
        self.connect()
        return self

    def __exit__(self, *exc) -> None:
        self.disconnect()

    def connect(self) -> None:
        p = _pybullet()
        if self.client is None:
            with quiet_stdout():
                self.client = p.connect(p.DIRECT)
            try:
                self.reset()
            except BaseException:
                self.disconnect()
                raise

    def disconnect(self) -> None:
        p = _pybullet()
        if self.client is not None:
            try:
                p.disconnect(physicsClientId=self.client)
            finally:
                self.client = None

    def reset(self) -> None:
        """A fresh world: the table and the flat cloth, settled for ``settle_s``."""
        p = _pybullet()
        c, cfg = self._require(), self.config
        p.resetSimulation(p.RESET_USE_DEFORMABLE_WORLD, physicsClientId=c)
        p.setGravity(0, 0, -9.81, physicsClientId=c)
        p.setTimeStep(cfg.dt, physicsClientId=c)
        half = list(_TABLE_HALF)
        table = p.createMultiBody(0, p.createCollisionShape(p.GEOM_BOX, halfExtents=half, physicsClientId=c), -1,
                                  basePosition=[0.0, 0.0, -half[2]], useMaximalCoordinates=True, physicsClientId=c)
        p.changeDynamics(table, -1, lateralFriction=cfg.table_friction, physicsClientId=c)
        obj = cached_obj(self.mesh, cache_dir("robot"), self.garment.name)
        self.cloth = Cloth(c, self.mesh, obj, RigidTransform.identity(), cfg.cloth.collision_margin + 0.002, cfg.cloth)
        self.steps = 0
        self._pinches = {}
        self.wait(cfg.settle_s)

    def _require(self) -> int:
        if self.client is None:
            raise RobotError("ClothWorld: not connected; call connect() first")
        return self.client

    # -- state -----------------------------------------------------------------------------
    @property
    def time_s(self) -> float:
        """Simulated time since the last :meth:`reset`, s."""
        return self.steps * self.config.dt

    def vertices(self) -> np.ndarray:
        """Node positions (N, 3), garment frame (table top z = 0), m, in mesh order."""
        self._require()
        return self.cloth.vertices()

    @property
    def triangles(self) -> np.ndarray:
        return self.mesh.triangles

    def held(self, name: str) -> tuple[int, ...]:
        """The nodes pinch ``name`` holds (empty when it is open)."""
        return self._pinches[name][2] if name in self._pinches else ()

    # -- pinches ---------------------------------------------------------------------------
    def grasp(self, name: str, position) -> tuple[int, ...]:
        """Close pinch ``name`` at ``position`` (3,): anchor every node within ``grasp_radius``
        in x-y and at most 2 cm above it (a hand closing on cloth catches the nearest node
        when none is that close). Returns the nodes held."""
        p = _pybullet()
        c = self._require()
        if name in self._pinches:
            raise RobotError(f"ClothWorld: pinch {name!r} is already closed; release it first")
        pos = np.asarray(position, dtype=float)
        v = self.cloth.vertices()
        d = np.linalg.norm(v[:, :2] - pos[:2], axis=1)
        near = np.flatnonzero((d <= self.config.grasp_radius) & (v[:, 2] <= pos[2] + 0.02))
        if len(near) == 0:
            near = np.array([int(np.argmin(d))])
        body = p.createMultiBody(0, p.createCollisionShape(p.GEOM_SPHERE, radius=0.002, physicsClientId=c), -1,
                                 basePosition=pos.tolist(), physicsClientId=c)
        p.setCollisionFilterGroupMask(body, -1, 0, 0, physicsClientId=c)
        anchors = self.cloth.anchor(near, body)
        nodes = tuple(int(n) for n in near)
        self._pinches[name] = (body, anchors, nodes)
        return nodes

    def release(self, name: str) -> tuple[int, ...]:
        """Open pinch ``name``: its anchors go, the nodes fall free. Returns the nodes let go."""
        p = _pybullet()
        c = self._require()
        body, anchors, nodes = self._pinches.pop(name)
        self.cloth.release(anchors)
        p.removeBody(body, physicsClientId=c)
        return nodes

    def step(self, positions: Mapping[str, np.ndarray] | None = None) -> None:
        """One simulation step with the closed pinches at ``positions`` (name -> (3,), m);
        a pinch not named stays where it is."""
        p = _pybullet()
        c = self._require()
        for name, pos in (positions or {}).items():
            if name in self._pinches:
                p.resetBasePositionAndOrientation(self._pinches[name][0], np.asarray(pos, dtype=float).tolist(),
                                                  [0.0, 0.0, 0.0, 1.0], physicsClientId=c)
        p.stepSimulation(physicsClientId=c)
        self.steps += 1
        if self.steps % self.config.check_every == 0:
            self.cloth.check()

    def wait(self, seconds: float) -> None:
        """Step for ``seconds`` with the pinches still."""
        for _ in range(int(round(seconds / self.config.dt))):
            self.step()
