"""The simulated Baxter behind the Driver seam: lifecycle, grasp/release anchors, state,
the garment frame, and motion limits on a real pybullet client with the cloth loaded."""

import subprocess
import sys

import numpy as np
import pytest

from teleop_aog.robot.driver import CartesianPath
from teleop_aog.robot.errors import RobotError
from teleop_aog.robot.motion import MotionLimits
from teleop_aog.robot.sim import PybulletBaxter, SimConfig
from teleop_aog.robot.workspace import on_table


@pytest.fixture(scope="module")
def sim():
    with PybulletBaxter(SimConfig(garment="towel")) as driver:
        yield driver


def test_not_connected_and_bad_config_are_robot_errors():
    with pytest.raises(RobotError, match="connect"):
        PybulletBaxter().state()
    with pytest.raises(RobotError, match="unknown garment 'sock'; expected one of dress, "):
        PybulletBaxter(SimConfig(garment="sock"))
    with pytest.raises(RobotError, match="world"):
        PybulletBaxter(SimConfig(world="fluid"))
    with pytest.raises(RobotError, match="garment_scale"):
        PybulletBaxter(SimConfig(garment_scale=3.0))


def test_garment_scale_resizes_the_physical_garment():
    from teleop_aog.robot.garments import GARMENTS
    from teleop_aog.robot.metrics import projected_area

    with PybulletBaxter(SimConfig(garment="towel", garment_scale=0.9, settle_s=0.05)) as small:
        base = GARMENTS["towel"]
        assert small.garment.size == pytest.approx((0.9 * base.size[0], 0.9 * base.size[1]))
        assert small.garment.folds[0].landing(small.garment.keypoints["bottom_left"]) == pytest.approx((-0.216, 0.171))
        s = small.state(links=False)
        assert projected_area(s.cloth_vertices, s.cloth_triangles) == pytest.approx(0.81 * base.area(), rel=0.03)


def test_importing_the_simulator_prints_nothing():
    """pybullet's build banner (C-level output) is silenced by the import itself."""
    run = subprocess.run([sys.executable, "-c", "import teleop_aog.robot.sim"], capture_output=True, text=True, timeout=60)
    assert run.returncode == 0, run.stderr
    assert (run.stdout, run.stderr) == ("", "")


def test_garment_frame_maps_onto_the_cloth(sim):
    v = sim.state(links=False).cloth_vertices
    assert np.isfinite(v).all()
    world_from_garment = sim.workspace.world_from_garment
    for name, index in sim.mesh.keypoints.items():
        world = world_from_garment.apply(on_table([sim.garment.keypoints[name]]))[0]
        assert np.linalg.norm(v[index, :2] - world[:2]) < 0.01, name
        # garment +x is the robot's right (world -y): the garment's left is the left arm's side
    left = world_from_garment.apply([-0.2, 0.0, 0.0])
    assert left[1] > 0 and np.allclose(world_from_garment.inv().apply(left)[:2], [-0.2, 0.0])


def test_state_is_plain_numpy(sim):
    s = sim.state()
    assert len(s.joint_names) == len(s.joint_positions) == len(s.joint_velocities) == 19
    assert s.link_poses.shape == (len(s.link_names), 7)
    assert s.cloth_triangles.shape[1] == 3 and s.cloth_triangles.max() < len(s.cloth_vertices)
    assert sim.urdf_path().is_file() and sim.mesh_dir().is_dir()


def test_grasp_anchors_the_nodes_under_the_gripper_and_release_frees_exactly_them(sim):
    kp = sim.mesh.keypoints["bottom_left"]
    p0 = sim.cloth.vertices()[kp]
    above, low = p0 + [0, 0, 0.08], p0 + [0, 0, 0.012]
    sim.move({"left": CartesianPath(np.array([above, low]))})
    v = sim.cloth.vertices()
    nodes = sim.grasp("left")
    tip = sim.tip("left")
    expected = np.flatnonzero(np.linalg.norm(v[:, :2] - tip[:2], axis=1) <= sim.config.grasp_radius)
    assert kp in nodes and sorted(nodes) == sorted(expected.tolist())
    assert len(sim.anchors("left")) == len(nodes)
    with pytest.raises(RobotError, match="already closed"):
        sim.grasp("left")
    sim.move({"left": CartesianPath(np.array([low, low + [0, 0, 0.10]]))})
    lifted = sim.cloth.vertices()
    assert lifted[kp, 2] > p0[2] + 0.07  # the grasped corner came up with the gripper
    assert sim.state(links=False).grasped["left"] == nodes
    released = sim.release("left")
    assert released == nodes and sim.anchors("left") == () and sim.state(links=False).grasped["left"] == ()
    sim.move({"left": CartesianPath(np.array([sim.tip("left"), sim.tip("left") + [0, 0, 0.15]]))})
    sim.wait(0.5)
    after = sim.cloth.vertices()
    assert after[kp, 2] < lifted[kp, 2] - 0.05  # it fell: nothing holds it any more
    assert sim.tip("left")[2] - after[kp, 2] > 0.15
    sim.home(["left"])


def test_grasp_over_bare_table_holds_nothing(sim):
    spot = sim.workspace.world_from_garment.apply([-0.30, 0.30, 0.012])  # beside the towel
    sim.move({"left": CartesianPath(np.array([spot + [0, 0, 0.05], spot]))})
    assert sim.grasp("left") == ()
    assert sim.release("left") == ()
    sim.home(["left"])


def test_move_report_respects_limits_and_tracks_the_requested_path(sim):
    start, end = sim.workspace.world_from_garment.apply([[0.15, -0.10, 0.10], [0.15, 0.15, 0.05]])
    mid = (start + end) / 2 + [0, 0, 0.08]
    report = sim.move({"right": CartesianPath(np.array([start, mid, end]), speed=0.3)})
    motion = report.arms["right"]
    lim = MotionLimits()
    assert (np.abs(motion.dq) <= lim.velocity + 1e-9).all()
    assert (np.abs(motion.ddq) <= lim.acceleration + 1e-9).all()
    assert motion.deviation() < 0.005
    assert np.linalg.norm(sim.tip("right") - end) < 0.002
    sim.home(["right"])


def test_unreachable_path_is_refused_before_moving(sim):
    before = sim.state(links=False).joint_positions
    with pytest.raises(RobotError, match="unreachable"):
        sim.move({"left": CartesianPath(np.array([[1.5, 0.3, -0.1]]))})
    assert np.allclose(sim.state(links=False).joint_positions, before)


def test_observers_see_the_motion_at_their_period(sim):
    seen = []
    sim.add_observer(seen.append, 0.1)  # one state now, then every 0.1 s (and maybe one at removal)
    sim.wait(0.5)
    sim.remove_observer(seen.append)
    sim.wait(0.2)
    times = [s.time_s for s in seen]
    assert len(times) in (6, 7) and np.allclose(np.diff(times[:6]), 0.1, atol=sim.config.dt)
    assert times[-1] <= times[0] + 0.5 + 1e-9  # nothing after removal
    assert seen[0].cloth_vertices.shape == (len(sim.mesh.vertices), 3)
    with pytest.raises(RobotError, match="period"):
        sim.add_observer(seen.append, 0.0)


def test_legacy_world_grasps_through_proxies_and_releases_by_rebuilding():
    with PybulletBaxter(SimConfig(garment="towel", world="legacy")) as legacy:
        kp = legacy.mesh.keypoints["bottom_right"]
        p0 = legacy.cloth.vertices()[kp]
        legacy.move({"right": CartesianPath(np.array([p0 + [0, 0, 0.08], p0 + [0, 0, 0.012]]))})
        nodes = legacy.grasp("right")
        assert kp in nodes and len(legacy.anchors("right")) == len(nodes)
        legacy.move({"right": CartesianPath(np.array([legacy.tip("right"), legacy.tip("right") + [0, 0, 0.1]]))})
        assert legacy.cloth.vertices()[kp, 2] > p0[2] + 0.07
        reloads = legacy.cloth.reloads
        assert legacy.release("right") == nodes and legacy.anchors("right") == ()
        assert legacy.cloth.reloads > reloads  # rebuilt where it lay: the old anchors went with it
        legacy.move({"right": CartesianPath(np.array([legacy.tip("right"), legacy.tip("right") + [0, 0, 0.15]]))})
        legacy.wait(0.3)
        assert legacy.tip("right")[2] - legacy.cloth.vertices()[kp, 2] > 0.15


def test_blow_up_guard_names_the_problem(sim):
    v = sim.cloth.vertices()
    assert sim.cloth.check(v) is v
    bad = v.copy()
    bad[3] = np.nan
    with pytest.raises(RobotError, match="NaN"):
        sim.cloth.check(bad)
    bad = v.copy()
    bad[5] += [0.0, 0.0, 5.0]
    with pytest.raises(RobotError, match="ran 5.0. m away"):
        sim.cloth.check(bad)


def test_a_grasp_over_a_folded_stack_holds_the_top_layer_only():
    """A re-grasp of a corner laid over the other half (closed-loop recovery): the gripper holds
    nodes of the top layer only; pinning both layers together tore the cloth apart."""
    from teleop_aog.robot.fold import execute, scripted_action

    with PybulletBaxter(SimConfig(garment="towel")) as s:
        (fold,) = s.garment.folds
        execute(s, scripted_action(s, s.garment, fold))
        v = s.cloth.vertices()
        table = v[:, 2].min()
        top, bottom = np.flatnonzero(v[:, 2] > table + 0.012), np.flatnonzero(v[:, 2] < table + 0.003)
        # a node of the folded half with the other half under it, on the right arm's side
        gap = np.linalg.norm(v[top, None, :2] - v[None, bottom, :2], axis=2).min(axis=1)
        stacked = top[(gap < 0.01) & (v[top, 1] < 0)]
        point = v[stacked[np.argmin(v[stacked, 2])]]
        s.move({"right": CartesianPath(np.array([point + [0, 0, 0.08], point + [0, 0, 0.005]]))})
        nodes = s.grasp("right")
        z = s.cloth.vertices()[list(nodes), 2]
        assert len(nodes) >= 2 and (z > table + 0.008).all(), z - table
        s.move({"right": CartesianPath(np.array([s.tip("right"), s.tip("right") + [0.03, 0.0, 0.06]]))})
        s.cloth.check(s.cloth.vertices())  # no blow-up
