"""robot.render: a top view of the cloth from pybullet's own renderer, face-up and face-down
triangles in their two colours, the scene left as it was."""

from __future__ import annotations

import numpy as np

from teleop_aog.robot.cloth_world import ClothWorld, ClothWorldConfig
from teleop_aog.robot.garments import TOWEL
from teleop_aog.robot.render import FACE_DOWN, FACE_UP, render_cloth


def _hue_close(pixel: np.ndarray, colour) -> bool:
    """The pixel's colour is a shade of ``colour`` (same channel ordering, shaded by the light)."""
    rgb = np.asarray(colour[:3]) * 255.0
    return bool(np.argmax(pixel) == np.argmax(rgb) and np.argmin(pixel) == np.argmin(rgb))


def test_top_view_shows_face_up_and_folded_over_cloth():
    with ClothWorld(TOWEL, ClothWorldConfig(nodes=60)) as world:
        p = world.cloth
        v, tri = world.vertices(), world.triangles
        img = render_cloth(world.client, v, tri, (0.0, 0.0, 0.0), (0.0, 1.0, 0.0), span_m=0.8, size=(80, 60), hide=(p.body,))
        assert img.shape == (60, 80, 3) and img.dtype == np.uint8
        assert _hue_close(img[30, 40], FACE_UP)  # the flat towel, seen from above
        assert not _hue_close(img[2, 2], FACE_UP) and not _hue_close(img[2, 2], FACE_DOWN)  # the table around it
        # the same cloth with every triangle turned over reads as folded over
        flipped = render_cloth(world.client, v, tri[:, ::-1], (0.0, 0.0, 0.0), (0.0, 1.0, 0.0), span_m=0.8, size=(80, 60),
                               hide=(p.body,))
        assert _hue_close(flipped[30, 40], FACE_DOWN)
        # the drawn meshes are gone again and the world steps on
        import pybullet

        assert pybullet.getNumBodies(physicsClientId=world.client) == 2  # the table and the cloth
        world.wait(0.05)
