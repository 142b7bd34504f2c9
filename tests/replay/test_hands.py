"""replay.hands: the one mapping of a hand onto the robot, for live teleoperation (a rig's
vr_world) and the replay of a recording (the garment frame), gives the targets the two
separate mappings gave before it, bit for bit."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import RigidTransform, Rotation

from teleop_aog.fixtures import recordings
from teleop_aog.learner.episode import load_episode
from teleop_aog.replay.hands import (
    DEFAULT_GARMENT_FROM_VR,
    WorkspaceBounds,
    clamp_to_workspace,
    garment_mapping,
    rig_mapping,
)
from teleop_aog.replay.teleop_replay import hand_tracks
from teleop_aog.robot.workspace import Workspace, WorkspaceConfig

WORKSPACE = Workspace(WorkspaceConfig())
TABLE_Z = WORKSPACE.config.table_top_z
BOUNDS = WorkspaceBounds()
#: vr_world hand positions (m): in front of the operator at chest height, far out to each side,
#: high above the table, below it
POSES_VR = np.array([[0.10, 0.20, -0.30], [-0.15, 0.05, 0.10], [0.90, 0.30, -0.40], [-0.90, 1.50, 0.60],
                     [0.0, -0.50, 0.0], [0.02, 0.01, -0.02]])


def _rig(position) -> RigidTransform:
    return RigidTransform.from_components(position, Rotation.from_euler("z", 20, degrees=True))


@pytest.mark.parametrize("garment_from_vr", [None, _rig([0.05, -0.10, 0.02])])
@pytest.mark.parametrize("arm", ["left", "right"])
def test_a_live_hand_maps_as_the_live_follower_mapped_it(garment_from_vr, arm):
    mapping = rig_mapping(WORKSPACE, garment_from_vr, BOUNDS)
    g = DEFAULT_GARMENT_FROM_VR if garment_from_vr is None else garment_from_vr
    world_from_vr = WORKSPACE.world_from_garment * g
    for p in POSES_VR:  # one sample at a time, as the live follower maps them
        world = world_from_vr.apply(p)
        assert np.array_equal(mapping.world(p), world)
        assert np.array_equal(mapping.target(arm, p), clamp_to_workspace(world, arm, TABLE_Z, BOUNDS))
        offset = np.array([0.01, -0.02, 0.03])  # a relative clutch's
        assert np.array_equal(mapping.clamp(arm, mapping.world(p) + offset),
                              clamp_to_workspace(world + offset, arm, TABLE_Z, BOUNDS))
    velocity = np.array([0.1, -0.2, 0.3])
    assert np.array_equal(mapping.world_velocity(velocity), world_from_vr.rotation.apply(velocity))
    # and all at once, as a batch
    assert np.array_equal(mapping.target(arm, POSES_VR), clamp_to_workspace(world_from_vr.apply(POSES_VR), arm, TABLE_Z, BOUNDS))


def test_the_default_operator_frame_faces_the_table_as_the_robot_does():
    # OpenXR x right, y up, -z forward -> garment x, z, y
    mapping = rig_mapping(WORKSPACE, None, BOUNDS)
    assert np.allclose(mapping.world([0.1, 0.2, -0.3]), WORKSPACE.world_from_garment.apply([0.1, 0.3, 0.2]))


def test_every_target_is_inside_its_arms_box_over_the_table():
    mapping = rig_mapping(WORKSPACE, None, BOUNDS)
    for arm, side in (("left", 1.0), ("right", -1.0)):
        t = mapping.target(arm, POSES_VR)
        assert np.all(t[:, 2] >= TABLE_Z + BOUNDS.min_height - 1e-12) and np.all(t[:, 2] <= TABLE_Z + BOUNDS.max_height + 1e-12)
        assert np.all(t[:, 0] <= BOUNDS.x[1]) and np.all(side * t[:, 1] >= -BOUNDS.centre_margin - 1e-12)


def test_a_recording_maps_as_the_teleop_replay_mapped_it():
    episode = load_episode(recordings("towel")[0])
    mapping = garment_mapping(WORKSPACE, BOUNDS)
    tracks = hand_tracks(episode, mapping)
    assert set(tracks) == {"left", "right"}
    for arm, track in tracks.items():
        xyz = np.asarray(episode.positions[arm].values[:, :3], dtype=float)
        assert np.array_equal(mapping.target(arm, xyz), clamp_to_workspace(WORKSPACE.world_from_garment.apply(xyz), arm, TABLE_Z, BOUNDS))
        assert track.targets.shape[1] == 3 and np.all(track.targets[:, 2] >= TABLE_Z + BOUNDS.min_height - 1e-12)
