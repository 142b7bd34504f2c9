"""Closed-loop execution of learned knowledge (replay.closed_loop) on the real simulated Baxter,
under faults injected behind the Driver seam (replay.faults): it recovers an injected slip that
open-loop execution does not; the next action comes from Earley prediction among those whose
C-AOG preconditions hold, and the loop stops when P(end) dominates."""

from __future__ import annotations

import numpy as np
import pytest

from teleop_aog.fixtures import recordings
from teleop_aog.learner.learn import learn
from teleop_aog.learner.saog import FLAT
from teleop_aog.replay.closed_loop import choose_next
from teleop_aog.replay.faults import FaultConfig, run_fault_trial
from teleop_aog.robot.sim import SimConfig


@pytest.fixture(scope="module")
def towel_model():
    return learn(recordings("towel")[:1])


@pytest.fixture(scope="module")
def shirt_model():
    return learn([p for p in recordings("t-shirt") if p.name.startswith("F_")])


def test_closed_loop_recovers_an_injected_slip_that_open_loop_does_not(towel_model):
    # both arms' first grasps slip (the cloth drops out 3-5 cm into the carry), later ones hold
    fault = FaultConfig(kind="slip", seed=0, slip_first=2, slip_p=0.0, slip_after_m=(0.03, 0.05))
    sim = SimConfig(garment="towel")
    open_loop = run_fault_trial(towel_model, fault, "open", sim)
    closed = run_fault_trial(towel_model, fault, "closed", sim)
    assert open_loop.error is None and closed.error is None
    assert sum("slipped" in e for e in open_loop.events) == 2 == sum("slipped" in e for e in closed.events)
    assert not open_loop.completed and open_loop.reduction < 0.15  # the towel lies (nearly) flat
    assert closed.completed and closed.reduction > 0.35 and closed.retries >= 1
    assert closed.actions == ["bottom_left+bottom_right"]


def test_the_next_action_is_earley_among_those_whose_preconditions_hold(shirt_model):
    model = shirt_model
    flat = {part: FLAT for part in model.saog.parts}
    label, step, _ = choose_next(model, [], flat)
    assert label == "right_sleeve" and step.predicted == pytest.approx({"right_sleeve": 2 / 3, "left_sleeve": 1 / 3})
    assert step.allowed == ["left_sleeve", "right_sleeve"] and step.expected == {"right_sleeve": "on:left_chest"}
    # both sleeves done, as the C-AOG's effects say: the hem fold is next
    sleeves = {**flat, "right_sleeve": "on:left_chest", "left_sleeve": "on:right_chest"}
    label, step, _ = choose_next(model, ["right_sleeve", "left_sleeve"], sleeves)
    assert label == "left_hem+right_hem" and step.p_end == 0.0
    # the left sleeve did not fold (a grasp that failed for good): the hem fold's precondition
    # is broken, nothing else is predicted, and P(end) is 0
    label, step, why = choose_next(model, ["right_sleeve", "left_sleeve"], {**sleeves, "left_sleeve": FLAT})
    assert label is None and "left_sleeve: wants on:right_chest, is flat" in why
    # after the hem fold two of three demonstrations ended: P(end) dominates the fold in half
    done = {**sleeves, "left_hem": "on:left_chest", "right_hem": "on:right_chest"}
    label, _, why = choose_next(model, ["right_sleeve", "left_sleeve", "left_hem+right_hem"], done)
    assert label is None and why.startswith("P(end) = 0.667 dominates")
    label, _, why = choose_next(model, ["left_hem+right_hem"], flat)
    assert label is None and "not one the T-AOG knows" in why


def test_a_nudged_garment_is_registered_before_the_next_action_is_planned(towel_model):
    from scipy.spatial.transform import RigidTransform, Rotation

    from teleop_aog.replay.closed_loop import perceived, physical_parts
    from teleop_aog.robot.perception import PerceptionConfig
    from teleop_aog.robot.sim import PybulletBaxter

    with PybulletBaxter(SimConfig(garment="towel")) as driver:
        parts = physical_parts(towel_model, driver.garment)
        before, state = perceived(driver, parts, PerceptionConfig())
        assert np.abs(before.shift).max() < 0.003 and set(f.value for f in state.values()) == {FLAT}
        driver.nudge(RigidTransform.from_components([0.04, 0.02, 0.0], Rotation.from_euler("z", 6, degrees=True)))
        driver.wait(0.3)
        after, state = perceived(driver, parts, PerceptionConfig())
        dx, dy, yaw = after.shift
        assert (dx, dy) == pytest.approx((0.04, 0.02), abs=0.004) and np.degrees(yaw) == pytest.approx(6.0, abs=0.5)
        assert set(f.value for f in state.values()) == {FLAT}  # pushed, not folded
        assert after.area == pytest.approx(before.area, rel=0.03)


def test_the_grasp_radius_comes_through_the_driver_seam_not_a_sim_config():
    # robot.fold snaps strokes by Driver.grasp_radius: every driver answers it, the fault
    # injector by asking the driver it wraps, with no sim config of its own to expose
    from teleop_aog.replay.faults import FaultyDriver
    from teleop_aog.robot.sim import PybulletBaxter
    from teleop_aog.robot.sim_process import ProcessBaxter

    config = SimConfig(garment="towel", grasp_radius=0.03)
    sim, apart = PybulletBaxter(config), ProcessBaxter(config)
    faulty = FaultyDriver(sim, FaultConfig())
    assert sim.grasp_radius == apart.grasp_radius == faulty.grasp_radius == 0.03
    assert not hasattr(faulty, "config")
