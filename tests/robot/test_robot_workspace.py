"""The workspace frames (robot.workspace): world <- table <- garment as scipy rigid transforms,
checked against the layout docs/design.md and docs/robot.md describe, with seeded round trips."""

import numpy as np
import pytest
from scipy.spatial.transform import RigidTransform

from teleop_aog.robot.workspace import Workspace, WorkspaceConfig, on_table

WS = Workspace(WorkspaceConfig())


def test_default_layout_matches_the_documented_frames():
    assert np.allclose(WS.world_from_table.apply([0.0, 0.0, 0.0]), [0.20, -0.60, -0.15])
    # the garment's centre at world (0.52, 0) on the table top; collar (+y) away from the robot,
    # garment +x to the robot's right
    assert np.allclose(WS.world_from_garment.apply([0.0, 0.0, 0.0]), [0.52, 0.0, -0.15])
    assert np.allclose(WS.world_from_garment.rotation.apply([[0, 1, 0], [1, 0, 0], [0, 0, 1]]),
                       [[1, 0, 0], [0, -1, 0], [0, 0, 1]], atol=1e-12)
    centre, half = WS.table_box()
    assert np.allclose(centre - half, [0.20, -0.60, -0.20]) and np.allclose(centre + half, [1.00, 0.60, -0.15])


def test_round_trips_and_two_routes_agree():
    rng = np.random.default_rng(12)
    for _ in range(20):
        cfg = WorkspaceConfig(table_corner=tuple(rng.uniform(-1, 1, 2)), table_top_z=float(rng.uniform(-0.3, 0)),
                              garment_xy=tuple(rng.uniform(0, 1, 2)), garment_yaw=float(rng.uniform(-np.pi, np.pi)))
        ws = Workspace(cfg)
        p = rng.uniform(-1, 1, (50, 3))
        assert np.allclose(ws.world_from_garment.inv().apply(ws.world_from_garment.apply(p)), p, atol=1e-12)
        step_by_step = ws.world_from_table.apply(ws.table_from_garment.apply(p))
        assert np.allclose(ws.world_from_garment.apply(p), step_by_step, atol=1e-12)
        # a yaw about +z keeps heights: h above the table is h above the table top in the world
        assert np.allclose(ws.world_from_garment.apply(p)[:, 2], p[:, 2] + cfg.table_top_z, atol=1e-12)
        assert isinstance(ws.world_from_garment, RigidTransform)


def test_on_table_gives_height_zero_and_names_a_bad_shape():
    assert on_table([[0.1, 0.2]]).tolist() == [[0.1, 0.2, 0.0]]
    assert on_table([[0.1, 0.2, 0.3]]).tolist() == [[0.1, 0.2, 0.3]]
    with pytest.raises(ValueError, match=r"expected \(N, 2\) or \(N, 3\) points, got shape \(1, 4\)"):
        on_table([[1, 2, 3, 4]])
