"""replay.meshes and replay.rerun_log: real conversions, real .rrd files read back."""

from __future__ import annotations

import io
import re
import subprocess
import sys
import urllib.request
from pathlib import Path

import numpy as np
import pytest
import rerun as rr
import trimesh
from helpers_rerun import blueprint_views, read_blueprint, read_rrd, rgba_u32

from teleop_aog.viewer import meshes
from teleop_aog.viewer.errors import ViewerError
from teleop_aog.viewer.rerun_log import (
    FOV_Y,
    LABEL_CHAR,
    LABEL_PAD,
    SIM_TIME,
    VIEW_ABOVE,
    VIEW_AOG,
    VIEW_OPERATOR,
    Eye,
    Framing,
    LogConfig,
    ReplayLog,
    TreeNode,
    above_eye,
    ellipse_outlines,
    fit_eye,
    leaf_spacing,
    operator_eye,
    vertex_normals,
)

ARM = [f"{side}_{j}" for side in ("left", "right") for j in ("s0", "s1", "e0", "e1", "w0", "w1", "w2")]


@pytest.fixture(scope="module")
def urdf(tmp_path_factory) -> Path:
    return meshes.rerun_urdf(tmp_path_factory.mktemp("cache"))


# ---- meshes ------------------------------------------------------------------------------


def test_description_dir_is_the_installed_package():
    d = meshes.baxter_description_dir()
    assert (d / "urdf" / "baxter.urdf").is_file()
    assert (d / "meshes" / "torso" / "base_link.DAE").is_file()


def test_rerun_urdf_points_at_glb_meshes_and_drops_collisions(urdf):
    text = urdf.read_text()
    assert "<collision" not in text and "package://" not in text and ".DAE" not in text
    files = [Path(f) for f in re.findall(r'filename="([^"]+)"', text)]
    assert len(files) >= 15 and all(f.suffix == ".glb" and f.is_file() for f in files)
    import xml.etree.ElementTree as ET

    visuals = list(ET.parse(urdf).getroot().iter("visual"))
    assert all(v.find("material") is None for v in visuals if v.find("geometry/mesh") is not None)
    assert any(v.find("material") is not None for v in visuals if v.find("geometry/sphere") is not None)
    torso = trimesh.load(urdf.parent / "meshes" / "torso" / "base_link.glb", force="mesh")
    extent = torso.bounds[1] - torso.bounds[0]
    assert len(torso.vertices) > 1000 and extent[2] > 0.8 > extent[0]  # +z up, ~0.94 m tall


def test_rerun_urdf_is_cached(urdf):
    stamp = urdf.stat().st_mtime_ns
    assert meshes.rerun_urdf(urdf.parent.parent) == urdf
    assert urdf.stat().st_mtime_ns == stamp
    assert not [p for p in urdf.parent.parent.iterdir() if p != urdf.parent]  # no temp dirs left


def test_convert_mesh_merges_vertices_and_keeps_colour(tmp_path):
    src = meshes.baxter_description_dir() / "meshes" / "head" / "H0.DAE"
    n = meshes.convert_mesh(src, tmp_path / "h0.glb")
    mesh = trimesh.load(tmp_path / "h0.glb", force="mesh")
    assert n == len(mesh.vertices) > 100
    assert mesh.visual.kind == "vertex"


def test_convert_mesh_rejects_a_non_mesh(tmp_path):
    bad = tmp_path / "bad.dae"
    bad.write_text("not collada")
    with pytest.raises(ViewerError, match="bad.dae"):
        meshes.convert_mesh(bad, tmp_path / "bad.glb")


def test_rewrite_urdf_rejects_bad_xml(tmp_path):
    with pytest.raises(ViewerError, match="not valid XML"):
        meshes.rewrite_urdf("<robot", tmp_path)


# ---- ReplayLog: robot ---------------------------------------------------------------------


def test_robot_meshes_and_joint_motion(tmp_path, urdf):
    t = np.arange(480) / 240.0
    q = np.tile(np.linspace(-0.5, 0.5, 14), (len(t), 1)) * np.sin(t)[:, None]
    gripper = np.linspace(0.0, 0.02, len(t))[:, None]
    path = tmp_path / "robot.rrd"
    with ReplayLog(path, app_id="test") as log:
        log.log_robot_model(urdf, base_position=(0.0, 0.0, 0.1))
        log.log_joint_positions(t, ARM + ["l_gripper_l_finger_joint"], np.hstack([q, gripper]))
    data = read_rrd(path)
    views = blueprint_views(path)  # the world (no framing given: rerun's own eye, no view from above); the joints
    assert {n: (v["class"], v["origin"]) for n, v in views.items()} == {
        VIEW_OPERATOR: ("3D", "/world"), "joints position": ("TimeSeries", "/plots/joints/position"),
        "joints velocity": ("TimeSeries", "/plots/joints/velocity")}
    assert views[VIEW_OPERATOR]["position"] is None

    elbow = data["/world/robot/baxter/visual_geometries/left_upper_elbow/visual_0"]
    mesh = trimesh.load(io.BytesIO(bytes(elbow["Asset3D:blob"][0][0])), file_type="glb", force="mesh")
    assert len(mesh.vertices) > 1000
    colors = {tuple(c) for c in mesh.visual.vertex_colors[:, :3]}
    assert (131, 40, 40) in colors and (40, 40, 40) in colors  # authored red and (floored) black
    assert "Asset3D:albedo_factor" not in elbow  # the URDF's flat colour would darken them
    assert sum(1 for e in data if "/visual_geometries/" in e and "Asset3D:blob" in data[e]) >= 20
    assert not any("collision_geometries" in e for e in data)
    assert data["/world/robot"]["Transform3D:child_frame"] == [["base"]]
    np.testing.assert_allclose(data["/world/robot"]["Transform3D:translation"][0][0], [0.0, 0.0, 0.1], atol=1e-7)

    for j, name in enumerate(ARM):
        joint = data[f"/world/robot/joints/{name}"]
        assert len(joint["step"]) == len(t) and joint["step"][:3] == [0, 1, 2]
        assert len(data[f"/plots/joints/position/{name}"]["Scalars:scalars"]) == len(t)
        assert len(data[f"/plots/joints/velocity/{name}"]["Scalars:scalars"]) == len(t)
    s0 = data["/world/robot/joints/left_s0"]
    assert s0["Transform3D:child_frame"][0] == ["left_upper_shoulder"]
    assert s0["Transform3D:parent_frame"][0] == ["left_arm_mount"]
    quat = np.array([row[0] for row in s0["Transform3D:quaternion"]])
    angle = 2 * np.arctan2(quat[:, 2], quat[:, 3])  # s0 turns about its z axis
    np.testing.assert_allclose(angle, q[:, 0], atol=1e-5)
    velocity = np.array(data["/plots/joints/velocity/left_s0"]["Scalars:scalars"]).ravel()
    np.testing.assert_allclose(velocity[1:-1], (-0.5 * np.cos(t))[1:-1], atol=1e-3)
    # the mimic finger follows its driver, mirrored
    mimic = data["/world/robot/joints/l_gripper_r_finger_joint"]
    assert len(mimic["step"]) == len(t)
    finger_y = np.array([row[0][1] for row in mimic["Transform3D:translation"]])
    driver_y = np.array([row[0][1] for row in data["/world/robot/joints/l_gripper_l_finger_joint"]["Transform3D:translation"]])
    np.testing.assert_allclose(finger_y - finger_y[0], -(driver_y - driver_y[0]), atol=1e-6)


def test_rrd_verifies_with_the_rerun_cli(tmp_path, urdf):
    path = tmp_path / "v.rrd"
    with ReplayLog(path) as log:
        log.log_robot_model(urdf)
        log.log_joint_positions([0.0, 0.1], ["left_e1"], [[0.1], [0.2]])
    cli = Path(sys.executable).parent / "rerun"
    done = subprocess.run([str(cli), "rrd", "verify", str(path)], capture_output=True, text=True, timeout=60)
    assert done.returncode == 0, done.stderr
    assert "verified without error" in done.stdout + done.stderr


def test_joint_errors_and_given_velocities(tmp_path, urdf):
    with ReplayLog(tmp_path / "e.rrd") as log:
        with pytest.raises(ViewerError, match="log_robot_model"):
            log.log_joint_positions([0.0], ["left_s0"], [[0.0]])
        log.log_robot_model(urdf)
        with pytest.raises(ViewerError, match="'left_s9' is not in"):
            log.log_joint_positions([0.0], ["left_s9"], [[0.0]])
        with pytest.raises(ViewerError, match=r"expected shape \(2, 1\)"):
            log.log_joint_positions([0.0, 0.1], ["left_s0"], [[0.0]])
        with pytest.raises(ViewerError, match="must not decrease"):
            log.log_joint_positions([0.1, 0.0], ["left_s0"], [[0.0], [0.0]])
        with pytest.raises(ViewerError, match="joint velocities"):
            log.log_joint_positions([0.0, 0.1], ["left_s0"], [[0.0], [0.1]], velocities=[[1.0]])
        log.log_joint_positions([0.0, 0.1], ["left_w0"], [[0.0], [0.1]], velocities=[[0.5], [0.7]])
    data = read_rrd(tmp_path / "e.rrd")
    assert np.ravel(data["/plots/joints/velocity/left_w0"]["Scalars:scalars"]).tolist() == [0.5, 0.7]


def test_needs_a_sink():
    with pytest.raises(ViewerError, match="nowhere"):
        ReplayLog(None)


# ---- ReplayLog: scene ---------------------------------------------------------------------


def grid(nx: int, ny: int) -> tuple[np.ndarray, np.ndarray]:
    xs, ys = np.meshgrid(np.linspace(0, 0.6, nx), np.linspace(0, 0.4, ny))
    verts = np.stack([xs.ravel(), ys.ravel(), np.zeros(xs.size)], axis=1)
    tris = []
    for r in range(ny - 1):
        for c in range(nx - 1):
            i = r * nx + c
            tris += [(i, i + 1, i + nx), (i + 1, i + nx + 1, i + nx)]
    return verts, np.array(tris)


def test_cloth_mesh_over_time(tmp_path):
    verts, tris = grid(20, 30)
    t = np.arange(45) / 30.0
    frames = verts[None] + np.array([0.0, 0.0, 0.01])[None, None] * np.arange(len(t))[:, None, None]
    path = tmp_path / "cloth.rrd"
    with ReplayLog(path, config=LogConfig(step_hz=240.0)) as log:
        log.log_cloth(t, frames, tris)
    cloth = read_rrd(path)["/world/cloth"]
    assert len(cloth["Mesh3D:vertex_positions"]) == len(t)
    assert {len(v) for v in cloth["Mesh3D:vertex_positions"]} == {600}
    assert len(cloth["Mesh3D:triangle_indices"][0]) == len(tris)
    assert cloth["step"][:3] == [0, 8, 16]  # 30 Hz frames on the 240 Hz step timeline
    np.testing.assert_allclose(cloth["Mesh3D:vertex_positions"][-1][0], [0, 0, 0.44], atol=1e-6)
    np.testing.assert_allclose(np.array(cloth["Mesh3D:vertex_normals"][0]), [[0, 0, 1]] * 600, atol=1e-6)
    assert cloth["Mesh3D:albedo_factor"] == [[rgba_u32(LogConfig().cloth_color)]]


def test_cloth_colours_by_vertex(tmp_path):
    verts, tris = grid(4, 3)
    colors = np.tile(np.array([[255, 0, 0, 255]], dtype=np.uint8), (len(verts), 1))
    colors[::2] = [0, 0, 255, 255]
    path = tmp_path / "coloured.rrd"
    with ReplayLog(path) as log:
        log.log_cloth([0.0], verts[None], tris, vertex_colors=colors)
    cloth = read_rrd(path)["/world/cloth"]
    assert cloth["Mesh3D:vertex_colors"] == [[rgba_u32(c) for c in colors]] and "Mesh3D:albedo_factor" not in cloth


def test_cloth_errors(tmp_path):
    verts, tris = grid(3, 3)
    with ReplayLog(tmp_path / "c.rrd") as log:
        with pytest.raises(ViewerError, match="cloth vertices"):
            log.log_cloth([0.0, 1.0], verts[None], tris)
        with pytest.raises(ViewerError, match="cloth triangles"):
            log.log_cloth([0.0], verts[None], tris + 9)
        with pytest.raises(ViewerError, match=r"cloth colours: expected shape \(9, 3\)"):
            log.log_cloth([0.0], verts[None], tris, vertex_colors=np.zeros((8, 3)))


def test_paths_poses_series_text_graph_gaussians(tmp_path):
    t = np.linspace(0, 2, 50)
    pts = np.stack([t, np.sin(t), np.zeros_like(t)], axis=1)
    path = tmp_path / "scene.rrd"
    tree = [TreeNode("S", "AND S", "and", 0.5, 0), TreeNode("a", "bottom_left", "terminal", 0, 1, "S"),
            TreeNode("b", "top", "terminal", 1, 1, "S")]
    with ReplayLog(path) as log:
        log.log_path("world/paths/left", t, pts, color=(255, 0, 0))
        log.log_poses("world/table/head", t, pts, np.tile([0, 0, 0, 1.0], (len(t), 1)))
        log.log_scalars("metrics/size_reduction", t, np.linspace(0, 0.5, len(t)))
        log.log_action(0.5, "fold bottom_left")
        log.log_aog(tree, path=["S", "a"], current="a", time_s=0.5)
        log.log_gaussians("world/gaussians", [[0.1, 0.2], [0.3, 0.4]], [np.eye(2) * 1e-4, np.eye(2) * 4e-4],
                          labels=["start", "end"])
        log.log_arrows("world/moves", [[0.1, 0.2, 0.0]], [[0.2, 0.2, 0.0]], labels=["bottom_left"])
        log.log_points("world/keypoints", [[0, 0, 0], [1, 0, 0]], labels=["a", "b"])
        log.log_line("world/outline", [[0, 0, 0], [1, 0, 0], [1, 1, 0]], color=(0, 0, 0))
        log.log_box("world/table", [0.6, 0, -0.2], [0.4, 0.6, 0.05])
        log.log_document("scene", "# Scene F")
        log.log_document("report", "R = 0.5")
        with pytest.raises(ViewerError, match="unknown nodes"):
            log.log_aog([TreeNode("S", "S", "and", 0, 0), TreeNode("x", "x", "terminal", 0, 1, "y")])
        with pytest.raises(ViewerError, match="unknown nodes"):
            log.log_aog(tree, current="z")
        with pytest.raises(ViewerError, match="repeat"):
            log.log_aog(tree + tree[:1])
        with pytest.raises(ViewerError, match="expected 50 values"):
            log.log_scalars("x", t, [1.0])
    data = read_rrd(path)
    assert sorted((v["class"], n) for n, v in blueprint_views(path).items()) == [
        ("3D", VIEW_OPERATOR), ("Graph", VIEW_AOG), ("TextDocument", "report"), ("TextDocument", "scene"),
        ("TextLog", "actions"), ("TimeSeries", "metrics")]
    assert len(data["/world/paths/left/line"]["LineStrips3D:strips"][0][0]) == len(t)
    assert len(data["/world/paths/left/now"]["Points3D:positions"]) == len(t)
    assert len(data["/world/table/head"]["Transform3D:translation"]) == len(t)
    assert len(data["/plots/metrics/size_reduction"]["Scalars:scalars"]) == len(t)
    assert data["/actions"]["TextLog:text"] == [["fold bottom_left"]]
    aog = data["/aog"]
    assert aog["GraphNodes:node_ids"] == [["S", "a", "b"]]
    assert [(e["first"], e["second"]) for e in aog["GraphEdges:edges"][0]] == [("S", "a"), ("S", "b")]
    dx = leaf_spacing(tree)
    np.testing.assert_allclose(aog["GraphNodes:positions"][0], [[0.5 * dx, 0], [0, 80], [dx, 80]])
    assert aog["GraphNodes:labels"][0] == ["AND S", "> bottom_left", "top"]  # the current node is marked
    colors = aog["GraphNodes:colors"][0]
    assert colors[1] != colors[0] != colors[2] != colors[1]  # on the path, current, off the path
    strips = data["/world/gaussians"]["LineStrips3D:strips"][0]
    assert len(strips) == 2 and data["/world/gaussians"]["LineStrips3D:show_labels"] == [[False]]
    np.testing.assert_allclose(np.mean(strips[1][:-1], axis=0), [0.3, 0.4, 0.0], atol=1e-6)
    np.testing.assert_allclose(np.ptp(np.array(strips[1])[:, :2], axis=0), [0.08, 0.08], atol=1e-4)  # 2 sigma x 2
    np.testing.assert_allclose(data["/world/moves"]["Arrows3D:vectors"][0], [[0.2, 0.2, 0.0]])
    assert data["/world/keypoints"]["Points3D:show_labels"] == [[False]]  # labels logged, hidden
    assert data["/scene"]["TextDocument:text"] == [["# Scene F"]]
    assert len(data["/world/outline"]["LineStrips3D:strips"][0][0]) == 3
    np.testing.assert_allclose(data["/world/table"]["Boxes3D:half_sizes"][0][0], [0.4, 0.6, 0.05])


def test_labels_can_be_shown(tmp_path):
    path = tmp_path / "labels.rrd"
    with ReplayLog(path, config=LogConfig(show_labels=True)) as log:
        log.log_points("world/keypoints", [[0, 0, 0]], labels=["collar"])
    assert read_rrd(path)["/world/keypoints"]["Points3D:show_labels"] == [[True]]


def test_aog_labels_on_a_level_never_overlap():
    rng = np.random.default_rng(5)
    for _ in range(20):
        n = int(rng.integers(2, 9))
        nodes = [TreeNode(f"n{i}", "x" * int(rng.integers(1, 25)), "terminal", float(i) + rng.uniform(0, 0.5), 1.0)
                 for i in range(n)]
        dx = leaf_spacing(nodes)
        for a, b in zip(nodes, nodes[1:]):
            assert (b.x - a.x) * dx >= LABEL_CHAR * (len(a.label) + len(b.label)) / 2 + LABEL_PAD - 1e-9


def test_ellipses_are_the_n_sigma_contours():
    rng = np.random.default_rng(3)
    a = rng.normal(size=(5, 2, 2)) * 0.05
    covs = a @ np.swapaxes(a, 1, 2) + 1e-5 * np.eye(2)
    means = rng.normal(size=(5, 2))
    outlines = ellipse_outlines(means, covs, n_sigma=2.0, points=257)
    assert outlines.shape == (5, 257, 3) and np.all(outlines[:, :, 2] == 0)
    np.testing.assert_allclose(outlines[:, 0], outlines[:, -1])  # closed
    for k in range(5):
        d = outlines[k, :-1, :2] - means[k]
        mahalanobis = np.sqrt(np.einsum("ni,ij,nj->n", d, np.linalg.inv(covs[k]), d))
        np.testing.assert_allclose(mahalanobis, 2.0, atol=1e-9)
        # points evenly spread in the contour's angle: their scatter is (2^2 / 2) x the covariance
        np.testing.assert_allclose(d.T @ d / len(d), 2.0 * covs[k], atol=1e-12)
    with pytest.raises(ViewerError, match="dimension 3"):
        ellipse_outlines(np.zeros((1, 3)), np.eye(3)[None])
    with pytest.raises(ViewerError, match=r"\(1, 2, 2\)"):
        ellipse_outlines(np.zeros((1, 2)), np.eye(3)[None])


def _in_view(eye, points, aspect):
    """Each point's offsets across and up the picture over its depth, as shares of the half
    field of view (1 = on the picture's edge)."""
    forward = np.subtract(eye.look_target, eye.position)
    forward /= np.linalg.norm(forward)
    right = np.cross(forward, eye.up)
    right /= np.linalg.norm(right)
    up = np.cross(right, forward)
    q = np.asarray(points) - eye.position
    depth = q @ forward
    ty = np.tan(FOV_Y / 2)
    return np.abs(q @ right) / depth / (aspect * ty), np.abs(q @ up) / depth / ty


def test_fit_eye_sees_every_point_and_no_further():
    rng = np.random.default_rng(11)
    for _ in range(50):
        points = rng.normal(size=(int(rng.integers(2, 30)), 3)) * rng.uniform(0.1, 2.0, 3)
        direction = rng.normal(size=3)
        up = np.cross(direction, rng.normal(size=3))  # never parallel to the direction
        aspect = rng.uniform(0.5, 2.5)
        eye = fit_eye(points, direction, up, aspect=aspect, margin=1.1)
        across, height = _in_view(eye, points, aspect)
        assert np.all(across <= 1 / 1.1 + 1e-9) and np.all(height <= 1 / 1.1 + 1e-9)  # all in, with the margin
        assert max(across.max(), height.max()) == pytest.approx(1 / 1.1, abs=1e-6)  # and a point on the edge
        np.testing.assert_allclose(np.cross(np.subtract(eye.position, eye.look_target), direction), 0, atol=1e-9)


def test_the_operator_looks_across_the_table_and_the_view_from_above_looks_down():
    framing = Framing(center=(0.52, 0.0, -0.15), size=(0.5, 0.64), toward_operator=(1.0, 0.0),
                      include=((0.0, 0.0, 0.0), (0.0, 0.0, 0.8)))
    op = operator_eye(framing, elevation_deg=35.0)
    offset = np.subtract(op.position, op.look_target)
    assert offset[0] > 0 and abs(offset[1]) < 1e-9  # on the operator's side, across from the robot at x = 0
    assert np.degrees(np.arctan2(offset[2], offset[0])) == pytest.approx(35.0)
    above = above_eye(framing, aspect=1.6, margin=1.35)
    np.testing.assert_allclose(above.look_target, [0.52, 0.0, -0.15], atol=1e-9)
    np.testing.assert_allclose(np.subtract(above.position, above.look_target)[:2], 0, atol=1e-9)  # straight down
    np.testing.assert_allclose(above.up, [-1.0, 0.0, 0.0], atol=1e-9)  # the robot at the top, the operator below
    corners = [(0.52 + sx * 0.25, sy * 0.32, -0.15) for sx in (-1, 1) for sy in (-1, 1)]
    across, height = _in_view(above, corners, 1.6)
    assert max(across.max(), height.max()) == pytest.approx(1 / 1.35)
    with pytest.raises(ViewerError, match="non-zero direction"):
        operator_eye(Framing((0, 0, 0), (1, 1), (0.0, 0.0)))


def test_the_layout_frames_the_work_and_opens_on_seconds(tmp_path, urdf):
    path = tmp_path / "framed.rrd"
    framing = Framing(center=(0.52, 0.0, -0.15), size=(0.5, 0.64), toward_operator=(1.0, 0.0))
    with ReplayLog(path) as log:
        log.frame(framing)
        log.log_robot_model(urdf)
        log.log_joint_positions([0.0, 0.5], ["left_s0"], [[0.0], [0.1]])
    views = blueprint_views(path)
    op, above = views[VIEW_OPERATOR], views[VIEW_ABOVE]
    assert op["position"][0] > 0.52 + 0.25 and op["look_target"][2] > -0.15  # across the table; the robot raises the aim
    np.testing.assert_allclose(above["position"][:2], [0.52, 0.0], atol=1e-6)
    assert above["contents"] == ["+ $origin/**", "- /world/robot/baxter/**"]  # the arms do not hide the cloth
    assert read_blueprint(path)["/time_panel"]["TimePanelBlueprint:timeline"] == [SIM_TIME]
    data = read_rrd(path)["/world/robot/joints/left_s0"]
    assert data["sim_time"] == [0, 500_000_000] and data["step"] == [0, 120]  # seconds and steps side by side


def test_a_static_recording_hides_the_time_panel_and_draws_the_aog_still(tmp_path):
    path = tmp_path / "model.rrd"
    with ReplayLog(path) as log:
        log.log_aog([TreeNode("S", "AND S", "and", 0, 0), TreeNode("a", "a", "terminal", 0, 1, "S")])
    aog = blueprint_views(path)[VIEW_AOG]
    assert aog["forces"] == {"ForceLink": False, "ForceManyBody": False, "ForcePosition": False,
                             "ForceCollisionRadius": False, "ForceCenter": False}
    assert aog["bounds"]["y_range"][0] < 0 < 80 < aog["bounds"]["y_range"][1]
    assert read_blueprint(path)["/time_panel"]["TimePanelBlueprint:state"] == [1]  # hidden


def test_a_layout_sent_early_is_sent_again_only_when_new_kinds_of_data_arrive(tmp_path):
    path = tmp_path / "live.rrd"
    with ReplayLog(path) as log:
        log.log_action(0.0, "start")
        log.send_layout()  # what a live stream does once it has logged its first frame
        log.log_action(1.0, "more of the same")
    assert len(rr.chunk.RrdReader(path).blueprints()) == 1  # nothing new: not sent again on close
    with ReplayLog(path) as log:
        log.log_action(0.0, "start")
        log.send_layout()
        log.log_scalars("metrics/size_reduction", [0.0, 1.0], [0.0, 0.5])
    assert len(rr.chunk.RrdReader(path).blueprints()) == 2 and "metrics" in blueprint_views(path)


def test_vertex_normals_of_a_tilted_plane():
    verts, tris = grid(4, 4)
    tilt = verts.copy()
    tilt[:, 2] = tilt[:, 0]  # z = x: normal (-1, 0, 1)/sqrt(2)
    normals = vertex_normals(tilt[None].astype(np.float32), tris)
    np.testing.assert_allclose(normals[0], np.tile([-(0.5**0.5), 0, 0.5**0.5], (16, 1)), atol=1e-5)


def test_served_web_viewer_is_loopback_and_answers(tmp_path):
    log = ReplayLog(tmp_path / "s.rrd", serve=True)
    try:
        assert log.url.startswith("http://127.0.0.1:")
        log.log_action(0.0, "hello")
        log.close()
        with urllib.request.urlopen(log.url, timeout=10) as response:
            assert response.status == 200
    finally:
        log.stop_viewer()
    assert not log.viewer.running
    assert read_rrd(tmp_path / "s.rrd")["/actions"]["TextLog:text"] == [["hello"]]


def test_the_web_viewer_serves_a_file(tmp_path):
    from teleop_aog.viewer.rerun_log import WebViewer

    path = tmp_path / "f.rrd"
    with ReplayLog(path) as log:
        log.log_action(0.0, "hello")
    viewer = WebViewer(sources=[path])
    try:
        assert viewer.running and viewer.url.startswith("http://127.0.0.1:")
        with urllib.request.urlopen(viewer.url, timeout=10) as response:
            assert response.status == 200 and b"re_viewer" in response.read()
    finally:
        viewer.close()
    assert not viewer.running


def _chain(frames: dict[str, tuple[str, np.ndarray, np.ndarray]], child: str, root: str = "base") -> np.ndarray:
    """World position of ``child``'s origin by composing parent <- child transforms up to ``root``."""
    from scipy.spatial.transform import Rotation

    p = np.zeros(3)
    while child != root:
        parent, t, q = frames[child]
        p = Rotation.from_quat(q).apply(p) + t
        child = parent
    return p


def test_logged_transforms_agree_with_pybullet_forward_kinematics(tmp_path, urdf):
    """The frames rerun composes (static URDF joints + logged joint transforms) put the gripper
    where pybullet's own forward kinematics puts it, for random arm configurations."""
    import pybullet as p

    rng = np.random.default_rng(7)
    q = rng.uniform(-0.8, 0.8, size=(3, len(ARM)))
    path = tmp_path / "fk.rrd"
    with ReplayLog(path) as log:
        log.log_robot_model(urdf)
        log.log_joint_positions([0.0, 1.0, 2.0], ARM, q)
    data = read_rrd(path)
    static = data["/tf_static"]
    frames = {c[0]: (pa[0], np.array(t[0]), np.array(r[0])) for c, pa, t, r in zip(
        static["Transform3D:child_frame"], static["Transform3D:parent_frame"],
        static["Transform3D:translation"], static["Transform3D:quaternion"])}

    import xml.etree.ElementTree as ET

    tree = ET.parse(urdf)  # kinematics only: pybullet reads neither GLB nor the link colours
    for element in tree.getroot().iter("link"):
        for visual in element.findall("visual"):
            element.remove(visual)
    bare = tmp_path / "bare.urdf"
    tree.write(bare)
    client = p.connect(p.DIRECT)
    try:
        body = p.loadURDF(str(bare), useFixedBase=True, physicsClientId=client)
        index = {p.getJointInfo(body, i, physicsClientId=client)[1].decode(): i
                 for i in range(p.getNumJoints(body, physicsClientId=client))}
        link = {p.getJointInfo(body, i, physicsClientId=client)[12].decode(): i for i in index.values()}
        for k in range(len(q)):
            for j, name in enumerate(ARM):
                p.resetJointState(body, index[name], q[k, j], physicsClientId=client)
                row = data[f"/world/robot/joints/{name}"]
                child = row["Transform3D:child_frame"][k][0]
                frames[child] = (row["Transform3D:parent_frame"][k][0], np.array(row["Transform3D:translation"][k][0]),
                                 np.array(row["Transform3D:quaternion"][k][0]))
            for side in ("left", "right"):
                expected = p.getLinkState(body, link[f"{side}_gripper"], computeForwardKinematics=True,
                                          physicsClientId=client)[4]
                np.testing.assert_allclose(_chain(frames, f"{side}_gripper"), expected, atol=1e-4)
    finally:
        p.disconnect(client)


def test_a_forgotten_viewer_stops_with_the_process():
    script = ("from teleop_aog.viewer.rerun_log import ReplayLog\n"
              "log = ReplayLog(None, serve=True)\n"
              "print(log.viewer.pid, flush=True)\n")
    done = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=60)
    assert done.returncode == 0, done.stderr
    pid = int(done.stdout.split()[0])
    assert not Path(f"/proc/{pid}").exists() or "zombie" in Path(f"/proc/{pid}/status").read_text().lower()


def test_a_missing_description_is_reported(tmp_path, monkeypatch):
    from teleop_aog.robot.errors import RobotError

    monkeypatch.setenv("TELEOP_ROBOT_DESCRIPTION", str(tmp_path))
    with pytest.raises(RobotError, match="baxter.urdf"):
        meshes.rerun_urdf(tmp_path / "cache")
    assert not (tmp_path / "cache").exists() or not any((tmp_path / "cache").iterdir())


def test_a_replay_trace_is_written_as_one_recording(tmp_path):
    # viewer.replay_log.log_replay takes one ReplayTrace: here a teleop-style one with a
    # closed loop's fluents, on a driver that need not be connected (its workspace and garment
    # frame the views), the states made by hand: a flat two-triangle cloth rising
    from teleop_aog.robot.driver import RobotState
    from teleop_aog.robot.sim import PybulletBaxter, SimConfig
    from teleop_aog.viewer.inspect import CLOTH_COLOR
    from teleop_aog.viewer.replay_log import CLOTH_DRAW_LIFT, HAND_TARGET_COLOR, STEP_BEFORE_S, ReplayTrace, log_replay

    driver = PybulletBaxter(SimConfig(garment="towel"))
    corners = driver.workspace.world_from_garment.apply([[-0.2, -0.2, 0.0], [0.2, -0.2, 0.0], [0.2, 0.2, 0.0], [-0.2, 0.2, 0.0]])
    triangles = np.array([[0, 1, 2], [0, 2, 3]])
    states = [RobotState(0.1 * k, tuple(ARM), np.full(14, 0.01 * k), np.zeros(14), (), np.zeros((0, 7)),
                         {"left": corners[0] + [0, 0, 0.1], "right": corners[1] + [0, 0, 0.1]},
                         corners + [0.0, 0.0, 0.01 * k], triangles, {"left": (), "right": ()}) for k in range(6)]
    targets = {"left": corners[:2] + [0, 0, 0.05]}
    trace = ReplayTrace("teleop replay", driver, states, "the report", hand_targets=targets, boundaries_s=[0.25],
                        fluents=[(0.0, {"bottom": "flat"}), (0.3, {"bottom": "folded"})])
    assert log_replay(tmp_path / "t.rrd", trace) == tmp_path / "t.rrd"
    data = read_rrd(tmp_path / "t.rrd")
    assert len(data["/world/cloth"]["sim_time"]) == 6 == len(data["/world/robot/tip_paths/left/now"]["sim_time"])
    # the flat cloth is drawn just above the table (it wins the depth test), the data untouched
    drawn = np.array(data["/world/cloth"]["Mesh3D:vertex_positions"][0])
    np.testing.assert_allclose(drawn[:, 2], corners[:, 2] + CLOTH_DRAW_LIFT, atol=1e-6)
    assert CLOTH_DRAW_LIFT >= 0.001 and states[0].cloth_vertices[0, 2] == corners[0, 2]

    # coloured by part, every keypoint's (the corners' parts), none plain cloth
    colors = set(data["/world/cloth"]["Mesh3D:vertex_colors"][0])
    assert len(colors) == 4 and rgba_u32(CLOTH_COLOR) not in colors
    assert data["/world/hand_targets/left"]["LineStrips3D:colors"] == [[rgba_u32(HAND_TARGET_COLOR)]]
    assert "/world/table" in data and any(e.startswith("/world/robot/baxter/") for e in data)
    r_times = np.array(data["/plots/metrics/size_reduction"]["sim_time"]) / 1e9
    assert np.allclose(r_times, [0.0, 0.3, 0.5])  # at 2 Hz, the end, and the boundary (0.25: the state at or after it)
    # a step: flat held until just before the change, folded from it to the end
    fluent_t = np.array(data["/plots/fluents/bottom"]["sim_time"]) / 1e9
    fluent_v = np.array([v[0] for v in data["/plots/fluents/bottom"]["Scalars:scalars"]])
    assert np.all(np.diff(fluent_t) >= 0) and fluent_t[-1] == pytest.approx(0.5)
    assert np.all(fluent_v == (fluent_t >= 0.3 - 1e-9)) and np.isclose(fluent_t, 0.3 - STEP_BEFORE_S).any()
    assert np.max(np.diff(fluent_t)) <= 0.1 + 1e-9  # held at every state: no long segment to ramp
    assert data["/replay"]["TextDocument:text"] == [["```\nthe report\n```"]]
    assert "/world/knowledge/grasp_moves" not in data and "/aog" not in data  # no model: no knowledge, no AOG


def test_a_step_series_holds_each_value_until_it_changes():
    from teleop_aog.viewer.replay_log import STEP_BEFORE_S, step_series

    t, v = step_series([0.0, 2.0, 5.0, 5.0005], [0.0, 0.0, 1.0, 0.0], end_s=9.0)
    np.testing.assert_allclose(t, [0.0, 2.0, 5.0 - STEP_BEFORE_S, 5.0, 5.00025, 5.0005, 9.0])
    assert v.tolist() == [0.0, 0.0, 0.0, 1.0, 1.0, 0.0, 0.0]
    assert np.all(np.diff(t) >= 0)
    t, v = step_series([1.0], [1.0], end_s=0.5)  # an end before the last sample adds nothing
    assert t.tolist() == [1.0] and v.tolist() == [1.0]
    t, v = step_series([0.0, 1.0], [0.0, 1.0], end_s=2.0, grid=[0.0, 0.5, 1.5])  # held at the grid's times
    np.testing.assert_allclose(t, [0.0, 0.5, 1.0 - STEP_BEFORE_S, 1.0, 1.5, 2.0])
    assert v.tolist() == [0.0, 0.0, 0.0, 1.0, 1.0, 1.0]


@pytest.mark.parametrize("garment, xy, yaw, scale", [
    ("towel", (0.32, 0.60), -np.pi / 2, 1.0),  # the default pose
    ("towel", (0.45, 0.35), 0.4, 1.3),  # a bigger towel, turned, off centre
    ("t-shirt", (0.32, 0.60), -np.pi / 2, 1.0),
    ("t-shirt", (0.40, 0.80), 2.6, 1.2),
])
def test_the_views_frame_the_table_the_garment_and_both_arms(tmp_path, garment, xy, yaw, scale):
    """Read back from the blueprint: from above, the table top and the garment's outline (as
    it lies, whatever its size and pose) are inside the view with a margin; from the operator's
    side, the table, both arms' shoulders and elbows, the head and the fingertips."""
    from teleop_aog.robot.sim import PybulletBaxter, SimConfig
    from teleop_aog.robot.workspace import WorkspaceConfig, on_table
    from teleop_aog.viewer.replay_log import WorldLog
    from teleop_aog.viewer.rerun_log import ARM_LINKS, _aspect, _link_origin_map, in_view

    driver = PybulletBaxter(SimConfig(garment=garment, garment_scale=scale,
                                      workspace=WorkspaceConfig(garment_xy=xy, garment_yaw=yaw)))
    tips = [[0.6, 0.3, 0.0], [0.6, -0.3, 0.0]]
    with ReplayLog(tmp_path / "v.rrd") as log:  # a replay's views: world, plots, texts
        WorldLog(log, driver, tips)
        log.log_scalars("metrics/size_reduction", [0.0, 1.0], [0.0, 0.5])
        log.log_action(0.0, "start")
        log.log_document("replay", "report")
        urdf = log._urdf
    views = blueprint_views(tmp_path / "v.rrd")

    def eye(name):
        v = views[name]
        return Eye(tuple(v["position"]), tuple(v["look_target"]), tuple(v["eye_up"]))

    ws = driver.workspace
    outline = ws.world_from_garment.apply(on_table(driver.garment.outline))
    centre, half = ws.table_box()
    table = np.array([[centre[0] + sx * half[0], centre[1] + sy * half[1], centre[2] + half[2]]
                      for sx in (-1, 1) for sy in (-1, 1)])
    seen = in_view(eye(VIEW_ABOVE), np.vstack([outline, table]), aspect=_aspect(2 / 5, 5 / 11))
    assert np.abs(seen).max() < 1 / 1.2  # a margin all round
    assert np.abs(in_view(eye(VIEW_ABOVE), outline, aspect=_aspect(2 / 5, 5 / 11))).max() > 0.2  # not a speck
    origins = _link_origin_map(urdf)
    arms = [p for name, p in origins.items() if name.endswith(ARM_LINKS)]
    assert len(arms) == 2 * len(ARM_LINKS)
    head = [0.0, 0.0, max(p[2] for p in origins.values())]
    seen = in_view(eye(VIEW_OPERATOR), np.vstack([table, outline, arms, [head], tips]), aspect=_aspect(3 / 5, 1.0))
    assert np.abs(seen).max() < 1 / 1.1


def test_a_models_own_garment_is_coloured_by_part():
    """The cloth's colours take the garment's keypoints and roles as data: a model's own
    garment (a VirtualGarment, no library entry) is coloured part by part like a library one."""
    from teleop_aog.learner.model import VirtualGarment
    from teleop_aog.robot.garments import TOWEL
    from teleop_aog.viewer.inspect import CLOTH_COLOR, role_color
    from teleop_aog.viewer.replay_log import cloth_colors

    scarf = VirtualGarment("scarf", (0.8, 0.2), {"end_a": (-0.38, 0.0), "end_b": (0.38, 0.0), "knot": (0.0, 0.0)},
                           {"end_a": "left_side", "end_b": "right_side", "knot": "not_a_role"},
                           ((-0.4, -0.1), (0.4, -0.1), (0.4, 0.1), (-0.4, 0.1)))
    xy = np.array([[-0.35, 0.05], [0.36, -0.05], [0.02, 0.0]])
    colors = [tuple(c) for c in cloth_colors(xy, scarf)]
    assert colors[:2] == [role_color("left_side"), role_color("right_side")] and len(set(colors)) == 3
    assert CLOTH_COLOR not in colors
    towel = cloth_colors(np.array(list(TOWEL.keypoints.values())), TOWEL)  # a library garment: one colour a part
    assert len({tuple(c) for c in towel}) == len(TOWEL.keypoints)


def test_a_cloth_resting_inside_the_table_is_drawn_on_it_and_one_hanging_off_keeps_its_height():
    # a soft body rests a few millimetres inside its collision margin (a live run's towel: 5 mm),
    # which hid the flat cloth under the table top; over the edge it hangs as simulated
    from teleop_aog.viewer.replay_log import CLOTH_DRAW_LIFT, drawn_cloth

    centre, half = np.array([0.5, 0.0, -0.175]), np.array([0.3, 0.4, 0.025])  # top at -0.15
    vertices = np.array([[0.5, 0.0, -0.155], [0.5, 0.1, -0.10], [0.9, 0.0, -0.30], [0.79, 0.39, -0.1501]])
    drawn = drawn_cloth(vertices, centre, half)
    np.testing.assert_allclose(drawn[:, 2], [-0.15 + CLOTH_DRAW_LIFT, -0.10 + CLOTH_DRAW_LIFT,
                                             -0.30 + CLOTH_DRAW_LIFT, -0.15 + CLOTH_DRAW_LIFT])
    np.testing.assert_array_equal(drawn[:, :2], vertices[:, :2])
    assert drawn_cloth(vertices[None].repeat(3, 0), centre, half).shape == (3, 4, 3)  # a batch of frames


def test_a_streamed_log_is_written_in_merged_chunks_with_all_its_data(tmp_path):
    # a live run's log: many small batches; the finished file holds them in far fewer chunks
    def log_in_batches(path: Path, streamed: bool) -> None:
        with ReplayLog(path, streamed=streamed) as log:
            for k in range(60):
                t = (np.arange(4) + 4 * k) / 120.0
                log.log_path("world/path", t, np.column_stack([t, t, t]))
                log.recording.flush()

    def chunks(path: Path) -> int:
        return sum(1 for _ in rr.chunk.RrdReader(path).stream())

    log_in_batches(tmp_path / "as_sent.rrd", streamed=False)
    log_in_batches(tmp_path / "merged.rrd", streamed=True)
    assert chunks(tmp_path / "merged.rrd") * 5 < chunks(tmp_path / "as_sent.rrd")
    assert not list(tmp_path.glob("*.optimizing"))
    as_sent, merged = read_rrd(tmp_path / "as_sent.rrd"), read_rrd(tmp_path / "merged.rrd")
    assert set(merged) == set(as_sent)
    for entity in as_sent:
        assert sorted(t for t in merged[entity].get("sim_time", []) if t is not None) == \
            sorted(t for t in as_sent[entity].get("sim_time", []) if t is not None), entity
    assert len(as_sent["/world/path/now"]["sim_time"]) == 240
