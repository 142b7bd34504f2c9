"""The garment as a pybullet soft body: load a :class:`~robot.mesh.ClothMesh` with settings
found stable (docs/robot.md has the measurements), read its nodes, guard against blow-ups,
and pin / unpin nodes to a body (the grasp).

Two pybullet worlds can hold it. The *deformable* world (``RESET_USE_DEFORMABLE_WORLD``, the
simulator's default) anchors nodes to Baxter's links directly and removes them on release.
The *legacy* soft-body world (``resetSimulation()`` without the flag) steps faster, but its
anchors to a multibody link (a Baxter finger) do nothing and cannot be removed; they do work
to a maximal-coordinates rigid body, so :mod:`robot.sim` pins the grasped nodes to small
collision-free proxy bodies it moves with the fingertip, and releases by :meth:`Cloth.rebuild`.
"""

from __future__ import annotations

import os
from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import RigidTransform

from teleop_aog.robot.errors import RobotError
from teleop_aog.robot.mesh import ClothMesh


@dataclass(frozen=True)
class ClothConfig:
    """Soft-body settings (SI). The defaults are the ones measured stable in docs/robot.md."""

    mass: float = 0.2
    elastic_stiffness: float = 100.0
    damping_stiffness: float = 0.5
    bending_stiffness: float = 0.05
    friction: float = 1.5
    collision_margin: float = 0.006
    self_collision: bool = False
    #: A node farther than this from where the cloth started is a blow-up, m.
    runaway_distance: float = 1.5


class Cloth:
    """A loaded cloth: pybullet body id, its mesh (garment frame), and node access.

    Parameters
    ----------
    client : int
        pybullet client id.
    mesh : ClothMesh
        The flat mesh, garment frame; ``obj_path`` the same mesh written as an OBJ.
    world_from_garment : scipy.spatial.transform.RigidTransform
        Where the garment frame lies in the world (:class:`robot.workspace.Workspace`).
    lift : float
        Height above the garment frame's origin the cloth is dropped from, m.
    """

    def __init__(self, client: int, mesh: ClothMesh, obj_path, world_from_garment: RigidTransform,
                 lift: float, config: ClothConfig = ClothConfig()):
        self.client, self.mesh, self.config = client, mesh, config
        pos = world_from_garment.translation + np.array([0.0, 0.0, lift])
        self.start_centre = pos
        self.body = self._load(obj_path, pos, world_from_garment.rotation.as_quat())
        self.reloads = 0

    def _load(self, obj_path, position, orientation) -> int:
        import pybullet as p

        config, client = self.config, self.client
        body = p.loadSoftBody(
            str(obj_path), basePosition=list(position), baseOrientation=list(orientation),
            mass=config.mass, useMassSpring=1, useBendingSprings=1, useNeoHookean=0,
            springElasticStiffness=config.elastic_stiffness,
            springDampingStiffness=config.damping_stiffness,
            springDampingAllDirections=0,
            springBendingStiffness=config.bending_stiffness,
            useSelfCollision=int(config.self_collision), frictionCoeff=config.friction,
            collisionMargin=config.collision_margin, useFaceContact=1,
            physicsClientId=client,
        )
        if body < 0:
            raise RobotError(f"{obj_path}: pybullet could not load the cloth mesh")
        self.body = body
        n = len(self.vertices())
        if n != len(self.mesh.vertices):
            raise RobotError(f"{obj_path}: soft body has {n} nodes, mesh has {len(self.mesh.vertices)}")
        return body

    def rebuild(self, directory) -> None:
        """Replace the soft body by one whose rest shape is its current shape (legacy world).

        The legacy world cannot remove an anchor (pybullet's removeConstraint only drops
        deformable-world anchors), so a release there reloads the cloth where it lies: every
        anchor goes with the old body. The new rest shape keeps the fold, as cloth does.
        """
        import pybullet as p

        from teleop_aog.robot.mesh import ClothMesh, write_obj

        v = self.check()
        # A fresh name each time: pybullet caches meshes by file name.
        path = directory / f"cloth-{os.getpid()}-{id(self)}-{self.reloads}.obj"
        write_obj(ClothMesh(v[:, :2], self.mesh.triangles, self.mesh.keypoints), path, z=v[:, 2])
        p.removeBody(self.body, physicsClientId=self.client)
        self._load(path, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0, 1.0))
        path.unlink(missing_ok=True)
        self.reloads += 1

    @property
    def triangles(self) -> np.ndarray:
        """Triangle vertex indices (M, 3), the same as the mesh's."""
        return self.mesh.triangles

    def vertices(self) -> np.ndarray:
        """Node positions (N, 3) in the world, m, in mesh order."""
        import pybullet as p

        _, verts = p.getMeshData(self.body, -1, flags=p.MESH_DATA_SIMULATION_MESH, physicsClientId=self.client)
        return np.asarray(verts, dtype=float)

    def check(self, vertices: np.ndarray | None = None) -> np.ndarray:
        """Raise RobotError if any node is NaN or has run away; return the nodes (N, 3)."""
        v = self.vertices() if vertices is None else vertices
        if not np.isfinite(v).all():
            raise RobotError("cloth simulation blew up: NaN node positions (try a smaller time step)")
        far = np.linalg.norm(v - self.start_centre, axis=1).max()
        if far > self.config.runaway_distance:
            raise RobotError(f"cloth simulation blew up: a node ran {far:.2f} m away from the table")
        return v

    def anchor(self, nodes, body: int, link: int = -1) -> list[int]:
        """Pin ``nodes`` to ``body``'s ``link`` where they are now; returns the anchor ids."""
        import pybullet as p

        return [p.createSoftBodyAnchor(self.body, int(n), body, link, physicsClientId=self.client) for n in nodes]

    def release(self, anchor_ids) -> None:
        """Remove exactly the anchors ``anchor_ids``."""
        import pybullet as p

        for a in anchor_ids:
            p.removeConstraint(int(a), physicsClientId=self.client)
