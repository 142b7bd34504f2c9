"""replay.inspect and ``teleop inspect``: real recordings in, real .rrd files read back."""

from __future__ import annotations

import json
import signal
import subprocess
import time
import urllib.request
from pathlib import Path

import numpy as np
import pytest
from conftest import wait_until
from helpers_mcap import T0_NS, small_episode, write_recording
from helpers_rerun import blueprint_views, read_rrd, rgba_u32

from teleop_aog.robot.garments import ROLES
from teleop_aog.viewer.errors import ViewerError
from teleop_aog.viewer.inspect import (
    CLOTH_COLOR,
    InspectOptions,
    aog_graph_nodes,
    executed_path,
    inspect_file,
    open_log,
    part_colors,
    role_color,
    source_kind,
)
from teleop_aog.viewer.rerun_log import VIEW_ABOVE, VIEW_AOG, VIEW_OPERATOR

SECONDS = 2.0
N = int(SECONDS * 90)


def inspect_to(tmp_path: Path, messages, name: str = "ep", source: Path | None = None) -> tuple[dict, object]:
    mcap = source or tmp_path / f"{name}.mcap"
    if source is None:
        write_recording(mcap, messages)
    out = tmp_path / f"{name}.rrd"
    log = open_log(InspectOptions(source=mcap, out=out))
    with log:
        summary = inspect_file(mcap, log)
    return read_rrd(out), summary


@pytest.fixture(scope="module")
def episode(tmp_path_factory) -> tuple[dict, object]:
    return inspect_to(tmp_path_factory.mktemp("ep"), small_episode(seconds=SECONDS))


def test_poses_are_in_the_table_frame(episode):
    data, summary = episode
    assert summary.calibrated and summary.counts["poses"] == 3 * N
    for part in ("head", "left", "right"):
        pose = data[f"/world/rig0/{part}"]
        assert len(pose["Transform3D:translation"]) == N
        xyz = np.array([row[0] for row in pose["Transform3D:translation"]])
        # vr_world (0.01 i, 1.0, -0.4), table at (0, 0.8, -0.5) turned -90 deg about x:
        # the hand is 0.2 m above the table, 0.1 m towards the person
        np.testing.assert_allclose(xyz[:, 1:], np.tile([-0.1, 0.2], (N, 1)), atol=1e-6)
        np.testing.assert_allclose(xyz[:, 0], 0.01 * np.arange(N), atol=1e-6)
        quat = np.array([row[0] for row in pose["Transform3D:quaternion"]])
        np.testing.assert_allclose(np.abs(quat[0]), [0.7071068, 0, 0, 0.7071068], atol=1e-6)
        path = data[f"/world/rig0/paths/{part}/line"]["LineStrips3D:strips"][0][0]
        assert len(path) == N
    times = np.array(data["/world/rig0/head"]["sim_time"]) / 1e9
    np.testing.assert_allclose(times[:3], [0.0, 1 / 90, 2 / 90], atol=1e-6)


def test_inputs_events_scene(episode):
    data, summary = episode
    for hand in ("left", "right"):
        grip = np.array(data[f"/plots/input/rig0/{hand}/grip"]["Scalars:scalars"]).ravel()
        trigger = data[f"/plots/input/rig0/{hand}/trigger"]["Scalars:scalars"]
        assert len(grip) == len(trigger) == N
        assert grip.max() == 1.0 and grip[0] == 0.0
    lines = [t[0] for t in data["/events"]["TextLog:text"]]
    assert lines[0] == "episode_start"
    assert any(line.startswith("grasp left") for line in lines)
    assert "scene F episode 0 subject s01" in lines
    assert summary.counts["events"] == 4
    grasps = data["/world/rig0/grasps"]
    assert grasps["Points3D:labels"][0] == ["grasp left", "release left"]
    np.testing.assert_allclose(grasps["Points3D:positions"][0][1], [0.1, -0.3, 0.0], atol=1e-6)
    doc = data["/scene"]["TextDocument:text"][0][0]
    assert "SceneInfo" in doc and '"scene": "F"' in doc and "teleop.session" in doc
    assert data["/world/garment/keypoints"]["Points3D:labels"][0] == ["bottom_left", "bottom_right"]
    np.testing.assert_allclose(data["/world/garment/keypoints"]["Points3D:positions"][0][0], [0.0, 0.0, 0.0], atol=1e-6)
    assert len(data["/world/garment/outline"]["LineStrips3D:strips"][0][0]) == 5


def _strip(messages, *suffixes):
    return [m for m in messages if not m[0].endswith(suffixes)]


def test_tf_is_the_fallback_calibration(tmp_path):
    data, summary = inspect_to(tmp_path, _strip(small_episode(seconds=1.0), "/scene"))
    assert summary.calibrated
    xyz = data["/world/rig0/head"]["Transform3D:translation"][0][0]
    np.testing.assert_allclose(xyz, [0.0, -0.1, 0.2], atol=1e-6)


def test_without_calibration_vr_world_is_turned_z_up(tmp_path):
    data, summary = inspect_to(tmp_path, _strip(small_episode(seconds=1.0), "/scene", "/tf"))
    assert not summary.calibrated
    np.testing.assert_allclose(data["/world/rig0/head"]["Transform3D:translation"][0][0], [0.0, 0.4, 1.0], atol=1e-6)
    assert data["/events"]["TextLog:level"][0] == ["WARN"]
    assert "no calibration" in data["/events"]["TextLog:text"][0][0]


def test_invalid_messages_are_reported(tmp_path):
    messages = small_episode(seconds=0.5)
    messages.append(("teleop/rig0/head/pose", b'{"pose": 3}', T0_NS + 10))
    data, summary = inspect_to(tmp_path, messages)
    assert summary.counts["invalid"] == 1
    assert any("1 invalid messages on teleop/rig0/head/pose" in t[0] for t in data["/events"]["TextLog:text"])


def test_foreign_file_is_read_by_its_keys_and_malformed_messages_are_counted(tmp_path):
    """A file written by another tool (mcap's Writer, no schemas, no validation): every message
    is decoded by its key's schema; one that fails it is counted and reported, not drawn."""
    from mcap.writer import Writer

    path = tmp_path / "raw.mcap"
    with open(path, "wb") as f:
        w = Writer(f)
        w.start()
        channels = {}
        for key, payload, t_ns in small_episode(seconds=0.5):
            if key not in channels:
                channels[key] = w.register_channel(key, "json", 0)
            w.add_message(channels[key], log_time=t_ns, publish_time=t_ns, data=payload)
        w.add_message(channels["teleop/rig0/left/input"], log_time=T0_NS, publish_time=T0_NS,
                      data=json.dumps({"hand": "left"}).encode())
        w.finish()
    data, summary = inspect_to(tmp_path, [], source=path)
    assert summary.counts["malformed"] == 1 and summary.counts["poses"] > 0 and summary.calibrated
    assert any("1 messages on teleop/rig0/left/input fail its schema" in t[0] for t in data["/events"]["TextLog:text"])


def test_source_errors(tmp_path):
    with pytest.raises(ViewerError, match="no such file"):
        source_kind(tmp_path / "missing.mcap")
    text = tmp_path / "notes.txt"
    text.write_text("hello")
    with pytest.raises(ViewerError, match="neither an MCAP recording nor a model.json"):
        source_kind(text)


def test_cli_writes_the_default_file(tmp_path, teleop):
    write_recording(tmp_path / "F_000.mcap", small_episode(seconds=1.0))
    done = teleop("inspect", "F_000.mcap", cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    out = tmp_path / "out" / "inspect" / "F_000.rrd"
    assert f"wrote {Path('out/inspect/F_000.rrd')}" in done.stdout and "table frame" in done.stdout
    assert len(read_rrd(out)["/world/rig0/left"]["Transform3D:translation"]) == 90


def test_cli_bad_input_is_one_line_and_exit_2(tmp_path, teleop):
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(b"\x89MCAP0\r\nno footer")
    done = teleop.main("inspect", str(bad), "--out", str(tmp_path / "x.rrd"))
    assert done.returncode == 2
    assert done.stderr.strip().count("\n") == 0 and "bad.mcap" in done.stderr and "truncated" in done.stderr
    assert not (tmp_path / "x.rrd").exists()


def test_cli_serve_prints_a_loopback_url_until_interrupted(tmp_path, teleop):
    write_recording(tmp_path / "s.mcap", small_episode(seconds=0.5))
    proc = teleop.popen("inspect", tmp_path / "s.mcap", "--serve")
    try:
        url = None
        deadline = time.monotonic() + 60
        while url is None and time.monotonic() < deadline:
            line = proc.stdout.readline()
            if not line:
                break
            if line.startswith("web viewer: "):
                url = line.split()[2]
        assert url is not None and url.startswith("http://127.0.0.1:"), proc.stderr.read() if proc.poll() else url
        with urllib.request.urlopen(url, timeout=10) as response:
            assert response.status == 200
        proc.send_signal(signal.SIGINT)
        code = proc.wait(timeout=20)
        assert code == 0, proc.stderr.read()
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert not (tmp_path / "out").exists()


def _rows_saved(path: Path, entity: str, column: str) -> int:
    """Rows of ``entity`` in a file still being written (no footer yet), 0 if unreadable."""
    import warnings

    if not path.exists():
        return 0
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # "no footer": the server has not closed it
        try:
            return len(read_rrd(path)[entity][column])
        except Exception:  # a partly written last chunk
            return 0


@pytest.mark.filterwarnings("ignore:RRD file has no footer")
def test_cli_connect_streams_to_a_running_server(tmp_path, teleop):
    """A rerun server on loopback that saves what it receives stands in for a running viewer."""
    import socket

    import rerun_cli

    from teleop_aog.utils.ports import free_port

    write_recording(tmp_path / "c.mcap", small_episode(seconds=0.5))
    port = free_port()
    received = tmp_path / "received.rrd"
    server = subprocess.Popen([str(Path(rerun_cli.__file__).parent / "rerun"), "--bind", "127.0.0.1", "--port",
                               str(port), "--save", str(received)], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    def listening() -> bool:
        try:
            socket.create_connection(("127.0.0.1", port), timeout=0.2).close()
            return True
        except OSError:
            return False

    try:
        wait_until(listening, 30, "the rerun server to listen")
        done = teleop("inspect", str(tmp_path / "c.mcap"), "--connect", f"rerun+http://127.0.0.1:{port}/proxy", cwd=tmp_path)
        assert done.returncode == 0, done.stderr
        # the server writes as it receives: all 45 rows in the end, and never more
        wait_until(lambda: _rows_saved(received, "/world/rig0/head", "Transform3D:translation") >= 45, 20,
                   "the server to save the 45 head poses", interval=0.2)
        rows = _rows_saved(received, "/world/rig0/head", "Transform3D:translation")
    finally:
        server.terminate()
        server.wait(timeout=10)
    assert rows == 45
    assert not (tmp_path / "out").exists()  # --connect alone writes no file


# ---- models ---------------------------------------------------------------------------------


def _part(start, end, trajectory=None, role=None) -> dict:
    cov = [[4e-4, 1e-4], [1e-4, 2e-4]]
    return {"role": role, "hands": {"left": 1},
            "start": {"mean": start, "cov": cov, "n": 3}, "end": {"mean": end, "cov": cov, "n": 3},
            "trajectory": {"kind": "weighted_mean" if trajectory else "none", "frame": "garment",
                           "n_demos": 3 if trajectory else 0, "points": trajectory},
            "theta": {"virtual_scale": None, "normal": [0.0, 0.0, 1.0]}}


def model_json() -> dict:
    """A small model in docs/model.md's format: an Or-node over two orders of two actions."""
    from teleop_aog.learner.aog import END

    nodes = [{"id": "S", "kind": "and", "children": ["O", "t_end"]},
             {"id": "O", "kind": "or", "children": ["ab", "ba"], "counts": [2, 1]},
             {"id": "ab", "kind": "and", "children": ["t_a", "t_b"]},
             {"id": "ba", "kind": "and", "children": ["t_b", "t_a"]},
             {"id": "t_a", "kind": "terminal", "label": "bottom_left"},
             {"id": "t_b", "kind": "terminal", "label": "bottom_right+top_right"},
             {"id": "t_end", "kind": "terminal", "label": END}]
    arc = [[-0.3, -0.2, 0.0], [-0.2, -0.05, 0.05], [-0.1, 0.05, 0.05], [0.0, 0.1, 0.0]]
    return {
        "format": "teleop-aog.model", "version": 3, "created_by": "test", "scene": "F",
        "scene_info": {"physics": "high", "interaction": "high", "alpha": 1.0, "beta": 1.0,
                       "features": {"procedure": True, "grasp_point": True, "trajectory": "full"}},
        "garment": {"type": "towel", "size": [0.6, 0.4], "keypoints": {"bottom_left": [-0.3, -0.2]},
                    "roles": {}, "outline": [[-0.3, -0.2], [0.3, -0.2], [0.3, 0.2], [-0.3, 0.2]]},
        "taog": {"root": "S", "end_symbol": END, "nodes": nodes},
        "pcfg": "S -> O '<end>' [1.0]",
        "caog": {},
        "saog": None,
        "actions": {
            "bottom_left": {"count": 3, "mean_count": 1.0, "features_used": ["grasp_point", "trajectory"],
                            "parts": {"bottom_left": _part([-0.3, -0.2], [0.0, 0.1], arc, role="bottom_left")}},
            "bottom_right+top_right": {"count": 3, "mean_count": 1.0, "features_used": ["grasp_point"],
                                       "parts": {"bottom_right": _part([0.3, -0.2], [0.3, 0.0]),
                                                 "top_right": _part([0.3, 0.2], [0.3, 0.0])}},
        },
        "ketf": None,
        "demos": [{"file": "F_000.mcap", "subject": "s1", "episode": 0,
                   "actions": [{"label": "bottom_left", "start_ns": 0, "end_ns": 1, "parts": []}]}],
    }


def test_model_becomes_a_tree_ellipses_arrows_and_trajectories(tmp_path, teleop):
    model = tmp_path / "model.json"
    model.write_text(json.dumps(model_json()))
    done = teleop("inspect", str(model), "--out", str(tmp_path / "m.rrd"))
    assert done.returncode == 0, done.stderr
    assert "model" in done.stdout and "gaussians 6" in done.stdout
    data = read_rrd(tmp_path / "m.rrd")
    aog = data["/aog"]
    ids = aog["GraphNodes:node_ids"][0]  # the tree: a terminal under both orders is drawn under each
    assert ids == ["S", "O", "ab", "t_a", "t_b", "ba", "t_b#1", "t_a#1", "t_end"]
    labels = dict(zip(ids, aog["GraphNodes:labels"][0]))
    assert labels["t_a"] == labels["t_a#1"] == "bottom_left" and labels["O"] == "OR O"
    assert labels["ab"] == "AND ab (0.67)" and labels["ba"] == "AND ba (0.33)" and labels["S"] == "AND S"
    edges = [(e["first"], e["second"]) for e in aog["GraphEdges:edges"][0]]
    assert len(edges) == len(ids) - 1 and ("ba", "t_a#1") in edges
    xy = dict(zip(ids, map(tuple, aog["GraphNodes:positions"][0])))
    assert all(xy[parent][1] < xy[child][1] for parent, child in edges)  # parents above their children
    assert xy["t_a"][0] < xy["t_b"][0] < xy["t_b#1"][0] < xy["t_a#1"][0] < xy["t_end"][0]  # leaves in order
    assert xy["O"][0] == pytest.approx((xy["ab"][0] + xy["ba"][0]) / 2)  # a parent over its children's mean
    start = data["/world/actions/bottom_left/bottom_left/start"]
    outline = np.array(start["LineStrips3D:strips"][0][0])
    np.testing.assert_allclose(outline[:-1].mean(axis=0), [-0.3, -0.2, 0.0], atol=1e-6)
    assert start["LineStrips3D:labels"][0] == ["bottom_left: bottom_left start"]
    assert start["LineStrips3D:show_labels"] == [[False]]
    end = data["/world/actions/bottom_left/bottom_left/end"]["LineStrips3D:colors"][0][0]
    assert start["LineStrips3D:colors"][0][0] == rgba_u32(role_color("bottom_left")) != end  # the end lighter
    move = data["/world/actions/bottom_left/bottom_left/move"]
    np.testing.assert_allclose(move["Arrows3D:origins"][0][0], [-0.3, -0.2, 0.0], atol=1e-6)
    np.testing.assert_allclose(move["Arrows3D:vectors"][0][0], [0.3, 0.3, 0.0], atol=1e-6)
    assert "/world/actions/bottom_right_top_right/top_right/end" in data
    assert len(data["/world/actions/bottom_left/bottom_left/trajectory"]["LineStrips3D:strips"][0][0]) == 4
    assert not any(e.endswith("bottom_right/trajectory") for e in data)  # no trajectory learned there
    assert "## PCFG" in data["/scene"]["TextDocument:text"][0][0]
    views = blueprint_views(tmp_path / "m.rrd")
    assert {VIEW_OPERATOR, VIEW_ABOVE, VIEW_AOG, "scene"} == set(views)
    assert views[VIEW_ABOVE]["eye_up"] == pytest.approx([0.0, 1.0, 0.0])  # the hem side below, as drawn in the figures


def test_the_tree_is_the_learner_figures_tree(tmp_path):
    """The rerun AOG and the PNG figure are the same layout (learner.figures)."""
    from teleop_aog.learner.figures import tree_layout
    from teleop_aog.learner.model import load_model

    path = tmp_path / "model.json"
    path.write_text(json.dumps(model_json()))
    model = load_model(path)
    nodes, source = aog_graph_nodes(model)
    assert [(source[n.id], n.x, -n.y) for n in nodes] == [(nid, x, y) for nid, x, y, _, _ in tree_layout(model.aog)]


def test_the_executed_parse_graph_on_the_tree(tmp_path):
    from teleop_aog.learner.model import load_model

    path = tmp_path / "model.json"
    path.write_text(json.dumps(model_json()))
    model = load_model(path)
    nodes, source = aog_graph_nodes(model)
    parse = executed_path(model, nodes, source, ["bottom_right+top_right", "bottom_left"])
    assert parse.terminals == ["t_b#1", "t_a#1", "t_end"]  # the second order, under "ba"
    assert parse.nodes == sorted(["S", "O", "ba", "t_b#1", "t_a#1", "t_end"])
    assert parse.done(0) == [] and parse.done(1) == ["t_b#1"]
    assert parse.done(2) == sorted(["O", "ba", "t_b#1", "t_a#1"])  # the Or-node is done with its branch
    assert parse.done(3) == parse.nodes
    assert executed_path(model, nodes, source, ["bottom_left"]) is None  # no parse: one action is missing


def test_part_colours_are_the_nearest_keypoints_roles():
    keypoints = {"left_sleeve": (-0.3, 0.1), "right_sleeve": (0.3, 0.1), "collar": (0.0, 0.2)}
    roles = {"left_sleeve": "left_side", "right_sleeve": "right_side", "collar": "top"}
    xy = np.array([[-0.25, 0.0], [0.28, 0.12], [0.01, 0.19]])
    colors = part_colors(xy, keypoints, roles)
    assert [tuple(c) for c in colors] == [role_color("left_side"), role_color("right_side"), role_color("top")]
    only = part_colors(xy, keypoints, roles, only={"collar"})
    assert [tuple(c) for c in only] == [CLOTH_COLOR, CLOTH_COLOR, role_color("top")]
    assert len({role_color(r) for r in ROLES}) == len(ROLES)  # every role its own colour


def test_part_colours_need_no_known_roles():
    """A model's own garment (keypoints whose roles are not in the vocabulary, or none) is
    coloured by part as well: one colour per keypoint, none of them the plain cloth's."""
    keypoints = {"a": (-0.2, 0.0), "b": (0.2, 0.0), "c": (0.0, 0.3)}
    xy = np.array([[-0.19, 0.0], [0.19, 0.0], [0.0, 0.29]])
    colors = [tuple(c) for c in part_colors(xy, keypoints, {"a": "left_side", "b": "mystery"})]
    assert colors[0] == role_color("left_side") and len(set(colors)) == 3
    assert CLOTH_COLOR not in colors and role_color(None) not in colors


def test_a_recording_is_framed_from_the_demonstrators_side(episode, tmp_path):
    inspect_to(tmp_path, small_episode(seconds=SECONDS), name="framed")
    views = blueprint_views(tmp_path / "framed.rrd")
    assert {VIEW_OPERATOR, VIEW_ABOVE, "input rig0 left", "input rig0 right", "events", "scene"} == set(views)
    op, above = views[VIEW_OPERATOR], views[VIEW_ABOVE]
    head_side = np.array([0.9, -0.1]) - [0.3, 0.2]  # the head's median (table frame) from the garment's centre
    assert np.dot(np.subtract(op["position"], op["look_target"])[:2], head_side) > 0
    data, _ = episode
    # from above: the towel (centred at [0.3, 0.2] on the table) and the hands' paths in sight
    from teleop_aog.viewer.rerun_log import Eye, _aspect, in_view

    eye = Eye(tuple(above["position"]), tuple(above["look_target"]), tuple(above["eye_up"]))
    towel = np.array(data["/world/garment/keypoints"]["Points3D:positions"][0], dtype=np.float64).reshape(-1, 3)
    assert np.abs(in_view(eye, np.vstack([towel, [[0.3, 0.2, 0.0]]]), aspect=_aspect(2 / 5, 5 / 11))).max() < 1.0
    keypoints = data["/world/garment/keypoints"]
    assert keypoints["Points3D:colors"][0] == [rgba_u32(role_color("bottom_left")), rgba_u32(role_color("bottom_right"))]
    assert data["/world/rig0/grasps"]["Points3D:show_labels"] == [[False]]


def test_bad_model_is_one_line_and_exit_2(tmp_path, teleop):
    bad = model_json()
    bad["version"] = 99
    model = tmp_path / "model.json"
    model.write_text(json.dumps(bad))
    done = teleop.main("inspect", str(model), "--out", str(tmp_path / "m.rrd"))
    assert done.returncode == 2 and "model.json" in done.stderr and "version" in done.stderr
    assert not (tmp_path / "m.rrd").exists()


def test_a_learned_model_from_synthetic_demonstrations(tmp_path, teleop):
    """The real chain: the synthetic demonstrator's episodes -> teleop learn -> inspect."""
    for cmd in (["synth", "--scene", "F", "--demos", "3", "--seed", "2", "--out", str(tmp_path), "--quiet"],
                ["learn", str(tmp_path), "--out", str(tmp_path / "model.json"), "--quiet"]):
        teleop(*cmd, timeout=120, check=0)
    from teleop_aog.learner.figures import tree_layout
    from teleop_aog.learner.model import load_model

    model = load_model(tmp_path / "model.json")
    log = open_log(InspectOptions(source=tmp_path / "model.json", out=tmp_path / "m.rrd"))
    with log:
        summary = inspect_file(tmp_path / "model.json", log)
    data = read_rrd(tmp_path / "m.rrd")
    assert summary.kind == "model" and summary.counts["actions"] == len(model.actions)
    _, source = aog_graph_nodes(model)
    assert [source[i] for i in data["/aog"]["GraphNodes:node_ids"][0]] == [row[0] for row in tree_layout(model.aog)]
    assert set(source.values()) == set(model.aog.nodes)  # every AOG node drawn
    for label, action in model.actions.items():
        for keypoint, part in action.parts.items():
            if part.start is not None:
                entity = f"/world/actions/{label.replace('+', '_')}/{keypoint}/start"
                outline = np.array(data[entity]["LineStrips3D:strips"][0][0])[:-1, :2]
                np.testing.assert_allclose(outline.mean(axis=0), part.start.mean, atol=1e-6)


def test_a_recordings_views_keep_the_hands_paths_in_sight(tmp_path):
    """From above and from the operator's side, the hands' whole paths of a fixture recording
    (the hands start and rest by the demonstrator's body, off the garment) are in the picture."""
    from teleop_aog.fixtures import recordings
    from teleop_aog.viewer.rerun_log import Eye, _aspect, in_view

    data, _ = inspect_to(tmp_path, None, source=recordings("towel")[0])
    views = blueprint_views(tmp_path / "ep.rrd")
    paths = [e for e in data if e.endswith(("/paths/left/line", "/paths/right/line"))]
    assert len(paths) >= 2, sorted(data)
    points = np.vstack([np.array(strip, dtype=np.float64).reshape(-1, 3) for e in paths
                        for strips in data[e]["LineStrips3D:strips"] for strip in strips])
    for name, aspect in ((VIEW_ABOVE, _aspect(2 / 5, 5 / 11)), (VIEW_OPERATOR, _aspect(3 / 5, 1.0))):
        v = views[name]
        seen = in_view(Eye(tuple(v["position"]), tuple(v["look_target"]), tuple(v["eye_up"])), points, aspect=aspect)
        inside = np.all(np.abs(seen) <= 1.0, axis=1)
        assert inside.mean() >= 0.98, (name, inside.mean())


def test_a_recordings_camera_is_shown_as_its_pictures(tmp_path):
    from helpers_mcap import RIG

    from teleop_aog.recorder.messages import camera_key
    from teleop_aog.rig.camera import image_payload
    from teleop_aog.utils.jpeg import encode_jpeg

    jpegs = [encode_jpeg(np.full((24, 32, 3), 20 * i, np.uint8), 90) for i in range(6)]
    pictures = [(camera_key(RIG, "wrist"), image_payload(T0_NS + i * 250_000_000, "wrist", jpeg, i),
                 T0_NS + i * 250_000_000 + 5) for i, jpeg in enumerate(jpegs)]
    odd = json.loads(image_payload(T0_NS, "wrist", b"\x00\x01", 99))
    odd["format"] = "webp"
    pictures.append((camera_key(RIG, "wrist"), json.dumps(odd).encode(), T0_NS + 7))
    rrd, summary = inspect_to(tmp_path, sorted(small_episode(seconds=SECONDS) + pictures, key=lambda m: m[2]))
    entity = f"/cameras/{RIG}/wrist"
    logged = rrd[entity]
    assert [bytes(bytearray(blob[0])) for blob in logged["EncodedImage:blob"]] == jpegs  # the recorded bytes, in order
    assert summary.counts["camera pictures"] == 6
    assert any("1 picture(s) in a format" in str(v) for v in rrd["/events"]["TextLog:text"])  # the webp one, said
    views = blueprint_views(tmp_path / "ep.rrd")
    assert views["wrist"]["class"] == "2D" and views["wrist"]["origin"] == entity, views
