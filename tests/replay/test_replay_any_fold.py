"""Any garment, any fold (issue 24, part 1): folds that no garment definition of the robot's
library contains, demonstrated by the synthetic demonstrator, learned with ``teleop learn``
and replayed closed loop on the simulated Baxter: each grasped keypoint ends (the report's
``final_keypoints``) within a few cm of where the demonstrations put it, and far from where
the uninformed default (``replay.plan.default_landings``) would have put it.

The demonstrator's garment is the *human's* intent: its :class:`robot.garments.Fold` says what
the virtual human does; the robot sees only the recordings (and, for the napkin, which the
library does not define, the garment's SceneInfo)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from teleop_aog.robot.garments import GARMENTS, TOWEL, Fold, Garment

NS = 1_000_000_000


def _bisector(a, b) -> tuple[tuple[float, float], tuple[float, float]]:
    """The fold line that lays point ``a`` onto ``b``: their perpendicular bisector."""
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    mid, d = (a + b) / 2, b - a
    along = np.array([-d[1], d[0]]) / np.linalg.norm(d)
    return tuple(map(float, mid - along)), tuple(map(float, mid + along))


#: The towel, its bottom-left corner laid on its top-right corner (the library's towel folds in half).
TOWEL_DIAGONAL = Garment(
    name="towel", outline=TOWEL.outline, keypoints=dict(TOWEL.keypoints), roles=dict(TOWEL.roles),
    folds=(Fold(("bottom_left",), _bisector(TOWEL.keypoints["bottom_left"], TOWEL.keypoints["top_right"])),),
)
_C = 0.19
#: A 40 x 40 cm napkin (not in the library), its bottom-left corner laid on its centre.
NAPKIN = Garment(
    name="napkin", outline=((-0.2, -0.2), (0.2, -0.2), (0.2, 0.2), (-0.2, 0.2)),
    keypoints={"bottom_left": (-_C, -_C), "bottom_right": (_C, -_C), "top_left": (-_C, _C), "top_right": (_C, _C)},
    roles={"bottom_left": "bottom_left", "bottom_right": "bottom_right", "top_left": "top_left", "top_right": "top_right"},
    folds=(Fold(("bottom_left",), _bisector((-_C, -_C), (0.0, 0.0))),),
)


def write_demos(garment: Garment, out: Path, scene: str = "D", demos: int = 3, seed: int = 5) -> list[Path]:
    """``demos`` synthetic demonstrations of ``garment``'s folds in scene ``scene``, written as
    MCAP episodes the way ``teleop synth`` writes them (fixtures/synth.py), for a garment of
    one's own (no library lookup, no virtual size perturbation)."""
    from teleop_aog.fixtures.demonstrator import DemoSpec, make_demo
    from teleop_aog.fixtures.fidelity import SCENES
    from teleop_aog.fixtures.geometry import sample_garment_pose, sample_layout
    from teleop_aog.fixtures.grammar import default_task
    from teleop_aog.fixtures.human import sample_subject
    from teleop_aog.fixtures.messages import SeqCounters, demo_messages
    from teleop_aog.fixtures.physics import virtual_cloth
    from teleop_aog.fixtures.synth import episode_name, seeded_start_ns, session_metadata
    from teleop_aog.recorder.writer import EpisodeWriter, WriterConfig

    out.mkdir(parents=True, exist_ok=True)
    spec_scene, task, seq = SCENES[scene], default_task(garment), SeqCounters()
    t, paths = seeded_start_ns(seed), []
    with virtual_cloth(garment, spec_scene.physics_level) as cloth:
        for episode in range(demos):
            spec = DemoSpec(scene=spec_scene, virtual=garment, task=task, subject=sample_subject(seed, episode),
                            layout=sample_layout(np.random.default_rng([seed, 13, episode])),
                            table_from_garment=sample_garment_pose(np.random.default_rng([seed, 17, episode])),
                            episode=episode, start_ns=t, seed=(seed, 19, episode))
            demo = make_demo(spec, cloth)
            path = out / episode_name(demo)
            with EpisodeWriter(path, metadata=session_metadata(demo, "rig0"), config=WriterConfig(flush_interval_s=0)) as w:
                for m in demo_messages(demo, "rig0", seq):
                    w.write(m.key, m.payload, m.time_ns, m.time_ns)
            paths.append(path)
            t = demo.end_ns + 5 * NS
    return paths


def learn_and_replay(garment: Garment, tmp_path: Path, teleop, nodes: int = 110) -> tuple[dict, object]:
    """Demonstrate, ``teleop learn`` (in-process), then replay closed loop on a small cloth;
    returns the report's JSON and the model."""
    from teleop_aog.learner.model import load_model
    from teleop_aog.replay.closed_loop import run_closed_loop
    from teleop_aog.replay.run import physical_garment
    from teleop_aog.robot.sim import PybulletBaxter, SimConfig

    write_demos(garment, tmp_path / "demos")
    model_path = tmp_path / "model.json"
    done = teleop.main("learn", str(tmp_path / "demos"), "--out", str(model_path), "--quiet")
    assert done.returncode == 0, done.stderr
    model = load_model(model_path)
    with PybulletBaxter(SimConfig(garment=physical_garment(None, model.garment), nodes=nodes)) as driver:
        report = run_closed_loop(model, driver)
    return json.loads(json.dumps(report.to_json())), model


def _check_fold(report: dict, grasped: str, target, default) -> None:
    assert [a["label"] for a in report["actions"]] == [grasped], report["stopped"]
    end = np.asarray(report["final_keypoints"][grasped][:2])
    assert np.linalg.norm(end - target) < 0.04, (end, target)  # where the demonstrations put it
    assert np.linalg.norm(end - default) > 0.15  # not where the uninformed default would have


def test_a_corner_to_corner_fold_of_the_towel_is_done_as_taught(tmp_path, teleop):
    report, model = learn_and_replay(TOWEL_DIAGONAL, tmp_path, teleop)
    assert report["garment"] == "towel" and report["mode"] == "closed-loop"
    assert "bottom_left+bottom_right" not in model.actions  # the library's fold was never taught
    target = np.asarray(TOWEL_DIAGONAL.folds[0].landing(TOWEL.keypoints["bottom_left"]))
    np.testing.assert_allclose(target, TOWEL.keypoints["top_right"], atol=1e-9)
    _check_fold(report, "bottom_left", target, default=np.asarray(TOWEL.keypoints["bottom_right"]))
    assert set(report["final_keypoints"]) == set(TOWEL.keypoints)
    assert all(len(v) == 3 for v in report["final_keypoints"].values())


@pytest.mark.slow  # ~40-70 s: the towel's fold above is the default suite's end-to-end test
def test_a_napkin_outside_the_library_is_replayed_from_its_own_recorded_garment(tmp_path, teleop):
    assert "napkin" not in GARMENTS
    report, model = learn_and_replay(NAPKIN, tmp_path, teleop)
    assert model.garment.type == "napkin" and report["garment"] == "napkin"
    _check_fold(report, "bottom_left", target=np.zeros(2), default=np.array([_C, -_C]))


def test_the_napkin_model_builds_a_garment_with_no_folds(tmp_path):
    from teleop_aog.learner.model import VirtualGarment
    from teleop_aog.replay.errors import ReplayError
    from teleop_aog.replay.run import model_garment, physical_garment
    from teleop_aog.robot.mesh import triangulate

    virtual = VirtualGarment("napkin", (0.4, 0.4), dict(NAPKIN.keypoints), dict(NAPKIN.roles), None)
    g = physical_garment(None, virtual)
    assert g.name == "napkin" and g.folds == () and g.size == pytest.approx((0.4, 0.4))
    assert g.area() == pytest.approx(0.16)
    mesh = triangulate(g, 0.04)
    assert set(mesh.keypoints) == set(NAPKIN.keypoints)
    assert physical_garment("trousers", virtual) == "trousers"  # --garment still picks the library's
    assert physical_garment(None, VirtualGarment("towel", (0.5, 0.4), {}, {}, None)) == "towel"
    # clockwise outlines are turned; roles outside the shared vocabulary are bad input
    cw = model_garment(VirtualGarment("napkin", (0.4, 0.4), {}, {}, tuple(reversed(NAPKIN.outline))))
    assert cw.area() == pytest.approx(0.16) and cw.outline[0] == NAPKIN.outline[0]
    with pytest.raises(ReplayError, match="cannot be replayed"):
        model_garment(VirtualGarment("napkin", (0.4, 0.4), {"x": (0.0, 0.0)}, {"x": "elbow"}, None))
