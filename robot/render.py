"""Pictures of a cloth from pybullet: a top view of the table and the cloth, rendered by
pybullet's own CPU renderer (TinyRenderer, so it works in DIRECT mode without a display).

pybullet's renderer does not draw soft bodies, so the cloth is drawn as a visual-only mesh
made from its current node positions and triangles: triangles facing up in one colour,
those turned face-down by a fold in another, so a fold shows as a patch of the second colour.
Bodies to keep out of the picture (the robot, the soft body itself) are made transparent for
the shot and restored after it.
"""

from __future__ import annotations

import math

import numpy as np

from teleop_aog.robot._quiet import quiet_output

#: Colours (RGBA) of the cloth's face-up and face-down triangles: a blue and a magenta, both
#: far in hue from the simulated table's tan (0.6, 0.45, 0.3) under the renderer's shading.
FACE_UP = (0.20, 0.50, 0.95, 1.0)
FACE_DOWN = (0.90, 0.10, 0.55, 1.0)
#: Height the drawn mesh is raised above the simulated one (m), so the table never hides it.
LIFT = 0.004
_FOV_DEG = 40.0


def _pybullet():
    with quiet_output():
        import pybullet

    return pybullet


def render_cloth(client: int, vertices: np.ndarray, triangles: np.ndarray, centre, up, *, span_m: float = 0.8,
                 size: tuple[int, int] = (200, 150), hide: tuple[int, ...] = ()) -> np.ndarray:
    """A top view of the cloth, (H, W, 3) uint8 RGB.

    Parameters
    ----------
    client : int
        pybullet client id holding the scene.
    vertices : ndarray, shape (N, 3)
        The cloth's node positions in that client's world, m.
    triangles : ndarray, shape (M, 3)
        Vertex indices, counter-clockwise seen from +z on the flat cloth.
    centre : array_like, shape (3,)
        The point the camera looks straight down at (world, m).
    up : array_like, shape (3,)
        The world direction that points up in the picture.
    span_m : float
        The width of ground the picture shows, m.
    size : (int, int)
        ``(width, height)`` in pixels.
    hide : tuple of int
        Bodies made transparent for the shot (every link).
    """
    p = _pybullet()
    v = np.asarray(vertices, dtype=float) + np.array([0.0, 0.0, LIFT])
    tri = np.asarray(triangles, dtype=np.int64)
    normal_z = np.cross(v[tri[:, 1]] - v[tri[:, 0]], v[tri[:, 2]] - v[tri[:, 0]])[:, 2]
    saved = _hide(p, client, hide)
    bodies = []
    try:
        for faces, colour in ((tri[normal_z >= 0], FACE_UP), (tri[normal_z < 0], FACE_DOWN)):
            if len(faces) == 0:
                continue
            indices = np.concatenate([faces, faces[:, ::-1]]).ravel().tolist()  # visible from both sides
            shape = p.createVisualShape(p.GEOM_MESH, vertices=v.tolist(), indices=indices, rgbaColor=list(colour),
                                        physicsClientId=client)
            bodies.append(p.createMultiBody(0, -1, shape, physicsClientId=client))
        c = np.asarray(centre, dtype=float)
        distance = span_m / (2.0 * math.tan(math.radians(_FOV_DEG) / 2.0))
        view = p.computeViewMatrix(cameraEyePosition=(c + [0.0, 0.0, distance]).tolist(), cameraTargetPosition=c.tolist(),
                                   cameraUpVector=list(map(float, up)), physicsClientId=client)
        width, height = size
        proj = p.computeProjectionMatrixFOV(fov=_FOV_DEG, aspect=width / height, nearVal=distance * 0.5,
                                            farVal=distance * 1.5, physicsClientId=client)
        _, _, rgba, _, _ = p.getCameraImage(width, height, view, proj, renderer=p.ER_TINY_RENDERER,
                                            lightDirection=[0.3, 0.2, 1.0], shadow=0, physicsClientId=client)
    finally:
        for body in bodies:
            p.removeBody(body, physicsClientId=client)
        _restore(p, client, saved)
    return np.asarray(rgba, dtype=np.uint8).reshape(height, width, 4)[:, :, :3].copy()


def _hide(p, client: int, bodies: tuple[int, ...]) -> list[tuple[int, int, list]]:
    """Make every link of ``bodies`` transparent; returns what to restore."""
    saved = []
    for body in bodies:
        for shape in p.getVisualShapeData(body, physicsClientId=client):
            link, colour = shape[1], list(shape[7])
            saved.append((body, link, colour))
            p.changeVisualShape(body, link, rgbaColor=[0.0, 0.0, 0.0, 0.0], physicsClientId=client)
        if not any(b == body for b, _, _ in saved):  # a soft body reports no visual shapes
            saved.append((body, -1, [1.0, 1.0, 1.0, 1.0]))
            p.changeVisualShape(body, -1, rgbaColor=[0.0, 0.0, 0.0, 0.0], physicsClientId=client)
    return saved


def _restore(p, client: int, saved: list[tuple[int, int, list]]) -> None:
    for body, link, colour in saved:
        p.changeVisualShape(body, link, rgbaColor=colour, physicsClientId=client)
