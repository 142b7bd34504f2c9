"""The picture checks of ``docs/screenshots.py`` (which tests/viewer/test_pictures.py applies
to the real viewer's screenshots) on pictures drawn here, where the answer is known."""

from __future__ import annotations

import numpy as np
import pytest
from helpers_rerun import screenshots_module
from PIL import Image, ImageDraw

S = screenshots_module()
#: A tree's layout, graph-view units (y down, as rerun's graph view): a root, two children,
#: three leaves.
LAYOUT = np.array([[1.0, 0.0], [0.0, 1.0], [2.0, 1.0], [-0.5, 2.0], [0.5, 2.0], [2.0, 2.0]])
PANEL = (0, 0, 800, 500)


def draw_graph(layout, *, width: int = 60, scale=(150.0, 120.0), offset=(250.0, 100.0)) -> np.ndarray:
    """A graph view as the viewer draws it: white, each node an outlined label box with text
    marks inside, edges from parent to child (the first node is every other's parent here)."""
    image = Image.new("RGB", (PANEL[2], PANEL[3]), (255, 255, 255))
    draw = ImageDraw.Draw(image)
    centres = [(offset[0] + scale[0] * x, S.HEADER_PX + offset[1] + scale[1] * y) for x, y in layout]
    for c in centres[1:]:
        draw.line([centres[0], c], fill=(60, 60, 60), width=1)
    for cx, cy in centres:
        draw.rectangle([cx - width / 2, cy - 10, cx + width / 2, cy + 10], outline=(40, 40, 40), fill=(255, 255, 255))
        draw.text((cx - width / 2 + 4, cy - 6), "node", fill=(30, 90, 200))
    return np.asarray(image).astype(int)


def test_every_node_of_a_well_laid_out_graph_is_readable():
    assert len(S.node_boxes(draw_graph(LAYOUT), PANEL)) == len(LAYOUT)
    assert S.aog_seen(draw_graph(LAYOUT), [PANEL], LAYOUT) == len(LAYOUT)


@pytest.mark.parametrize("case", ["overlapping labels", "a node out of the view", "a node missing", "a node out of its place",
                                  "the tree upside down"])
def test_a_graph_a_person_cannot_read_is_caught(case):
    if case == "overlapping labels":  # the three leaves' labels run into each other
        image = draw_graph(LAYOUT, width=170)
    elif case == "a node out of the view":
        image = draw_graph(LAYOUT, offset=(30.0, 100.0))
    elif case == "a node missing":
        image = draw_graph(LAYOUT[:-1])
    elif case == "the tree upside down":
        image = draw_graph(LAYOUT * [1, -1], offset=(250.0, 350.0))
    else:  # the middle leaf drawn beside the last one, not where the layout puts it
        image = draw_graph(np.array([[1.0, 0.0], [0.0, 1.0], [2.0, 1.0], [-0.5, 2.0], [1.5, 2.0], [2.0, 2.0]]))
    assert S.aog_seen(image, [PANEL], LAYOUT) < len(LAYOUT), case
