"""The virtual cloth the virtual demonstrator folds (fixtures.physics, fixtures.fidelity): the
low level's rigid flip by hand, the simulated levels' pinched soft body, the high level being
the study robot's own cloth model, the one virtual asset per seed, and the subject's
trial-by-trial adaptation to what the cloth did."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from teleop_aog.fixtures.demonstrator import DRAG_TOLERANCE, LIFT_STEP, MAX_OFFSET, Adaptation
from teleop_aog.fixtures.fidelity import ASSET_SIZE_SD, PHYSICS, SCENES
from teleop_aog.fixtures.physics import (
    FoldOutcome,
    KinematicSheet,
    PinchTrack,
    SimulatedCloth,
    grasp_target,
    staying,
    virtual_cloth,
)
from teleop_aog.fixtures.synth import scene_asset
from teleop_aog.robot.cloth_world import ClothWorldConfig
from teleop_aog.robot.garments import TSHIRT

FOLD = TSHIRT.fold_for("left_sleeve")  # the line x = -0.10
KP = np.array(TSHIRT.keypoints["left_sleeve"])
TARGET = np.array(FOLD.landing(tuple(KP)))


def carry(height: float, z0: float = 0.005):
    """A pinch path from the sleeve to its mirror image over 1.5 s, ``height`` m at its top."""
    def path(ts):
        s = np.clip((np.asarray(ts) - 0.2) / 1.5, 0.0, 1.0)[:, None]
        return np.column_stack([KP + s * (TARGET - KP), z0 + height * np.sin(np.pi * s[:, 0])])
    return path


def test_low_fidelity_folds_by_a_rigid_flip():
    sheet = KinematicSheet(TSHIRT)
    before = sheet.nodes()
    assert np.all(before[:, 2] == 0.0)
    # the path is ignored: the animation lands the grasped point exactly on its mirror image
    out = sheet.fold([PinchTrack("left", 0.1, 1.9, carry(0.0, 0.0))], FOLD)
    assert out.drag == 0.0 and out.blew_up is None and out.held["left"]
    np.testing.assert_allclose(out.landed["left"][:2], TARGET, atol=1e-12)
    after = sheet.nodes()
    moved = before[:, 0] < -0.10
    np.testing.assert_allclose(after[~moved], before[~moved])  # the staying side does not move
    np.testing.assert_allclose(after[moved, 0], -0.20 - before[moved, 0])  # mirrored about x = -0.10
    assert np.all(after[moved, 2] == pytest.approx(TSHIRT.thickness))  # one layer up
    assert not staying(before, FOLD, KP)[moved].any() and staying(before, FOLD, KP)[~moved].all()
    sheet.start()
    np.testing.assert_allclose(sheet.nodes(), before)  # laid out flat again


def test_a_grasp_aims_at_the_cloth_where_it_lies_now():
    sheet = KinematicSheet(TSHIRT)
    np.testing.assert_allclose(grasp_target(sheet.nodes(), KP), KP)  # cloth lies there: the keypoint itself
    sheet.fold([PinchTrack("left", 0.0, 1.0, carry(0.1))], FOLD)
    aim = grasp_target(sheet.nodes(), KP)  # the sleeve was folded away: the nearest cloth, on the fold line's side
    assert np.linalg.norm(aim - KP) > 0.03 and aim[0] >= -0.10 - 1e-9
    assert np.min(np.linalg.norm(sheet.nodes()[:, :2] - aim, axis=1)) == pytest.approx(0.0)


def test_high_fidelity_is_the_study_robots_cloth():
    from teleop_aog.replay.study_results import SimSettings
    from teleop_aog.robot.sim import SimConfig

    high, median, robot = PHYSICS["high"].world, PHYSICS["median"].world, SimConfig()
    assert PHYSICS["low"].world is None and high == ClothWorldConfig()
    assert high.cloth == robot.cloth and high.table_friction == robot.table_friction and high.grasp_radius == robot.grasp_radius
    assert (SimSettings().nodes, SimSettings().hz) == (high.nodes, 1.0 / high.dt)  # the study's robot folds this cloth
    # the median cloth: coarser, stiffer, more slippery, a coarser step: only physical differences
    assert median.nodes < high.nodes and median.dt > high.dt
    assert median.cloth.bending_stiffness > high.cloth.bending_stiffness and median.cloth.friction < high.cloth.friction
    assert dataclasses.replace(median.cloth, bending_stiffness=high.cloth.bending_stiffness,
                               friction=high.cloth.friction) == high.cloth
    assert [SCENES[s].physics_level.name for s in "ABCDEF"] == ["low", "median", "high"] * 2


def test_a_simulated_fold_lands_where_the_cloth_takes_it():
    errors = {}
    for level in ("median", "high"):
        with virtual_cloth(TSHIRT, PHYSICS[level]) as cloth:
            assert isinstance(cloth, SimulatedCloth)
            out = cloth.fold([PinchTrack("left", 0.1, 1.9, carry(0.1))], FOLD)
            assert out.blew_up is None and out.held["left"]
            errors[level] = float(np.linalg.norm(out.landed["left"][:2] - TARGET))
            after = cloth.nodes()
            assert np.all(np.isfinite(after)) and after[:, 0].min() > -0.25  # the sleeve went over
            cloth.start()
            assert np.abs(cloth.nodes()[:, 2]).max() < 0.02  # flat again for the next demonstration
    # the robot's cloth follows the pinch to within a few cm; the coarse, stiff one lands it farther off
    assert errors["high"] < 0.03 < errors["median"], errors


def test_one_virtual_asset_per_seed_for_every_scene():
    a, b = scene_asset(0, TSHIRT), scene_asset(0, TSHIRT)
    assert a == b and scene_asset(1, TSHIRT) != a
    factors = [scene_asset(s, TSHIRT).size[0] / TSHIRT.size[0] for s in range(60)]
    assert max(abs(f - 1.0) for f in factors) <= 3 * ASSET_SIZE_SD + 1e-6
    assert 0.5 * ASSET_SIZE_SD < np.std(factors) < 1.5 * ASSET_SIZE_SD


def test_adaptation_corrects_a_share_of_the_landing_error():
    landed = {"left": np.array([0.07, 0.165, 0.0])}
    out = FoldOutcome({"left": (1,)}, landed, drag=0.0)
    a = Adaptation().after("left_sleeve", ("left_sleeve",), [TARGET], out, ("left",), rate=0.4, lifted=True)
    np.testing.assert_allclose(a.aim_offset("left_sleeve", "left_sleeve"), [0.4 * 0.03, 0.0], atol=1e-9)
    assert a.lift_gain("left_sleeve") == pytest.approx(1.0 - LIFT_STEP / 2)  # a clean fold: less effort next time
    again = a.after("left_sleeve", ("left_sleeve",), [TARGET], out, ("left",), rate=0.4, lifted=True)
    np.testing.assert_allclose(again.aim_offset("left_sleeve", "left_sleeve"), [0.8 * 0.03, 0.0], atol=1e-9)
    far = FoldOutcome({"left": (1,)}, {"left": np.array([-0.5, 0.165, 0.0])}, drag=0.0)
    big = Adaptation().after("left_sleeve", ("left_sleeve",), [TARGET], far, ("left",), rate=1.0, lifted=False)
    assert np.linalg.norm(big.aim_offset("left_sleeve", "left_sleeve")) == pytest.approx(MAX_OFFSET)
    assert big.lift_gain("left_sleeve") == 1.0  # no lift to adapt (a ray, a pre-defined line)
    # a dragging fold raises the lift; one that dragged worse than the try before reverses the change
    drag1 = FoldOutcome({"left": (1,)}, landed, drag=2 * DRAG_TOLERANCE)
    up = Adaptation().after("left_sleeve", ("left_sleeve",), [TARGET], drag1, ("left",), rate=0.4, lifted=True)
    assert up.lift_gain("left_sleeve") == pytest.approx(1.0 + LIFT_STEP)
    worse = dataclasses.replace(drag1, drag=3 * DRAG_TOLERANCE)
    down = up.after("left_sleeve", ("left_sleeve",), [TARGET], worse, ("left",), rate=0.4, lifted=True)
    assert down.lift_gain("left_sleeve") == pytest.approx((1.0 + LIFT_STEP) * (1.0 - LIFT_STEP))
    lost = FoldOutcome({"left": (1,)}, {}, 0.0, blew_up="runaway")
    assert up.after("left_sleeve", ("left_sleeve",), [TARGET], lost, ("left",), rate=0.4, lifted=True) is up


def test_demonstrations_fold_the_virtual_cloth_closed_loop():
    from teleop_aog.fixtures.grammar import packaged_task
    from teleop_aog.fixtures.synth import SynthConfig, scene_demos, seeded_start_ns

    task = packaged_task(TSHIRT)
    for scene in "AF":
        cfg = SynthConfig(scenes=(scene,), demos=3, subjects=2, seed=0)
        demos = list(scene_demos(cfg, scene, TSHIRT, task, seeded_start_ns(0)))
        assert all(d.spec.virtual == scene_asset(0, TSHIRT) for d in demos)
        actions = [a for d in demos for a in d.actions]
        assert all(a.landed and a.blew_up is None for a in actions)  # every fold was observed
        if scene == "A":  # the animation: exact landings, and nothing for the subject to learn
            assert all(np.linalg.norm(a.landed[0] - a.target[0]) < 0.02 for a in actions)
            assert all(d.adaptation == Adaptation() for d in demos)
        else:
            assert demos[2].spec.adaptation == demos[0].adaptation  # subject S01 carries on from their first demo
            assert demos[0].adaptation.offset and demos[1].spec.adaptation == Adaptation()
