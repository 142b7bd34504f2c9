"""The study's design (issue 24, part 2): information is the independent variable. One set of
full demonstrations per replication and physics level, every level from the same random
numbers; each scene derived from its level's set by deleting information; D's recorded end
where the animation put the grasped point, F's path the fingertips'; one parse graph per trial
for every scene; the minimum detectable effect from the paired SD. Real demonstrations (the
low and median virtual cloths: the high one is the slow one) and the real learner."""

from __future__ import annotations

import numpy as np
import pytest

from teleop_aog.fixtures.fidelity import DEMONSTRATION, DERIVED_FROM, SCENES
from teleop_aog.fixtures.synth import SynthConfig, write_physics_sets
from teleop_aog.learner.learn import learn_from_episodes, load_episodes, split_by_scene
from teleop_aog.study import stats
from teleop_aog.study.experiment import (
    derive,
    goal_error,
    goal_positions,
    parse_seeds,
    perturbations,
    redrawn_perturbation,
    sequence_scores,
    task_sequences,
    trial_parse_graph,
    trial_specs,
)
from teleop_aog.study.results import StudyConfig

DEMOS = 3


@pytest.fixture(scope="module")
def physics_sets(tmp_path_factory):
    """Low and median full demonstrations of one replication (seed 4), as the study writes them."""
    out = tmp_path_factory.mktemp("demos")
    demos = []
    write_physics_sets(SynthConfig(demos=DEMOS, seed=4, out=out, quiet=True), ("low", "median"), on_demo=demos.append)
    return out, demos


def test_every_physics_level_shares_subjects_garment_draws_and_sequences(physics_sets):
    out, demos = physics_sets
    low = [d for d in demos if d.spec.scene.physics == "low"]
    median = [d for d in demos if d.spec.scene.physics == "median"]
    assert len(low) == len(median) == DEMOS
    assert [d.spec.scene.name for d in (low[0], median[0])] == [DEMONSTRATION["low"].name, DEMONSTRATION["median"].name]
    for a, b in zip(low, median):  # common random numbers: only the cloth differs
        assert a.spec.subject == b.spec.subject and a.spec.virtual == b.spec.virtual and a.labels == b.labels
        assert np.allclose(a.spec.layout.vr_from_table.as_matrix(), b.spec.layout.vr_from_table.as_matrix())
        assert np.allclose(a.spec.table_from_garment.as_matrix(), b.spec.table_from_garment.as_matrix())
        assert [x.aimed[0].tolist() for x in a.actions][:1] == [x.aimed[0].tolist() for x in b.actions][:1]
    assert any(x.drag > 0 for d in median for x in d.actions)  # the median cloth is simulated, the low one is not
    assert all(x.drag == 0 for d in low for x in d.actions)


def test_scenes_of_one_level_differ_only_in_the_information_deleted(physics_sets):
    out, _ = physics_sets
    recorded = split_by_scene(load_episodes([out]))
    low = recorded[DEMONSTRATION["low"].name]
    a, d = derive(low, SCENES["A"]), derive(low, SCENES["D"])
    assert [e.source for e in a] == [e.source for e in d] == [e.source for e in low]  # the same demonstrations
    assert all(e.positions is f.positions and e.events is f.events for e, f in zip(a, low))
    ma, md = learn_from_episodes(a), learn_from_episodes(d)
    assert (ma.scene, md.scene) == ("A", "D") and ma.scene_info.features.grasp_point is False
    assert ma.aog == md.aog  # the same sequences: the same T-AOG
    for label, ka in ma.actions.items():
        kd = md.actions[label]
        assert all(p.start is None and p.end is None for p in ka.parts.values())  # A: the areas only
        assert all(p.start is not None and p.trajectory_kind == "straight" for p in kd.parts.values())  # D: points + line
    median = recorded[DEMONSTRATION["median"].name]
    mb, me = learn_from_episodes(derive(median, SCENES["B"])), learn_from_episodes(derive(median, SCENES["E"]))
    for label, kb in mb.actions.items():
        for kp, pb in kb.parts.items():
            pe = me.actions[label].parts[kp]
            np.testing.assert_allclose(pb.start.mean, pe.start.mean)  # the same points, B without the line
            assert pb.trajectory_kind == "default_carry" and pe.trajectory_kind == "straight"
    with pytest.raises(Exception, match="physics"):
        derive(low, SCENES["F"])  # F is derived from the high level's recordings, never the low one's


def test_the_animation_end_is_where_it_put_the_grasped_point(physics_sets):
    """D's release is the mirror image of the point actually grasped (the animation's end),
    also after a first fold has moved the keypoint (a grasp redirected to the folded shape)."""
    _, demos = physics_sets
    for demo in (d for d in demos if d.spec.scene.physics == "low"):
        for act in demo.actions:
            for target, landed in zip(act.target, act.landed):
                assert np.linalg.norm(np.asarray(target) - np.asarray(landed)) < 1e-6
    out, _ = physics_sets
    model = learn_from_episodes(derive(split_by_scene(load_episodes([out]))["D"], SCENES["D"]))
    virtual = demos[0].spec.virtual
    errors = [np.linalg.norm(np.asarray(virtual.fold_for(a.label).landing(tuple(p.start[:2]))) - p.end[:2])
              for demo in model.demos for a in demo.actions for p in a.parts]
    assert errors and max(errors) < 0.005  # within the scatter of the tracked, rounded event points


def test_the_full_path_is_the_fingertips(physics_sets):
    """F's (and the full recordings') hand path starts at the grasped point, not 4 cm above it."""
    out, _ = physics_sets
    median = split_by_scene(load_episodes([out]))[DEMONSTRATION["median"].name]
    model = learn_from_episodes(median)
    parts = [p for demo in model.demos for a in demo.actions for p in a.parts if p.path is not None]
    assert parts
    for p in parts:
        assert abs(p.path[0][2] - p.start[2]) < 0.01 and np.linalg.norm(p.path[0][:2] - p.start[:2]) < 0.02


def test_one_parse_graph_per_trial_for_every_scene(tmp_path):
    cfg = StudyConfig(out=tmp_path, replications=2, trials=2, ablation_trials=1)
    paths = {(r, s): tmp_path / f"m{r}{s}.json" for r in range(2) for s in "ABCDEF"}
    paths.update({(r, "control"): tmp_path / f"c{r}.json" for r in range(2)})
    specs = trial_specs(cfg, paths)
    valid = task_sequences("t-shirt")
    for r in range(2):
        for i in range(2):
            trial = [s for s in specs if s.replication == r and s.trial == i and s.kind in ("scene", "oracle")]
            assert len({s.labels for s in trial}) == 1 and trial[0].labels in valid  # one sequence the task produces
            assert len({s.perturbation for s in trial}) == 1
            kinds = sorted((s.kind, s.condition) for s in trial)
            learned = {s.scene for s in trial if s.condition == "learned"}
            # A learns no part, so it executes as the default: as itself where no default runs, and at r0#0 to check it
            assert learned == (set("ABCDEF") if i >= 1 or (r, i) == (0, 0) else set("BCDEF"))
            assert ("oracle", "scripted") in kinds
            assert (("scene", "default") in kinds) == (i < 1)  # the default: once per trial, not per scene
            assert {c for k, c in kinds} >= {"grasp", "landing", "path", "height"}
    # seeded by (seed, replication, trial) only: the same whatever the number of trials
    assert parse_seeds(0, 1, 2) == parse_seeds(0, 1, 5)[:2] and parse_seeds(0, 1, 2) != parse_seeds(0, 0, 2)
    assert trial_parse_graph(parse_seeds(0, 1, 1)[0]) == trial_parse_graph(parse_seeds(0, 1, 1)[0])
    assert redrawn_perturbation(0, 1, 0, 1) == redrawn_perturbation(0, 1, 0, 1) != redrawn_perturbation(0, 1, 0, 2)
    assert redrawn_perturbation(0, 1, 0, 1) != perturbations(0, 1, 1)[0]


def test_sequence_correctness_is_the_t_aogs_mass_on_the_task(physics_sets):
    out, _ = physics_sets
    model = learn_from_episodes(split_by_scene(load_episodes([out]))["D"])
    p = sequence_scores(model.aog, task_sequences("t-shirt"))
    assert 0.0 < p <= 1.0 + 1e-9  # the demonstrators follow the task: their T-AOG puts mass on it


def test_goal_positions_flip_the_folded_keypoints():
    from teleop_aog.robot.garments import garment

    shirt = garment("t-shirt")
    fold = shirt.fold_for("left_sleeve")
    goal = goal_positions(shirt, ["left_sleeve"])
    np.testing.assert_allclose(goal["left_sleeve"], fold.landing(shirt.keypoints["left_sleeve"]))
    np.testing.assert_allclose(goal["right_sleeve"], shirt.keypoints["right_sleeve"])
    final = {k: [*v, 0.0] for k, v in goal.items()}
    assert goal_error(shirt, ["left_sleeve"], final) == pytest.approx(0.0)
    final["left_sleeve"] = [*shirt.keypoints["left_sleeve"], 0.0]  # it never moved
    d = np.linalg.norm(np.subtract(goal["left_sleeve"], shirt.keypoints["left_sleeve"]))
    assert goal_error(shirt, ["left_sleeve"], final) == pytest.approx(d / len([k for k in goal if np.linalg.norm(
        goal[k] - np.asarray(shirt.keypoints[k])) > 1e-6]), abs=1e-6)


def test_the_minimum_detectable_effect_has_its_power():
    """The MDE at 80 % power: paired t-tests on simulated differences of that mean detect it
    about 80 % of the time, and half of it far less often."""
    from scipy import stats as st

    sd, n = 0.9, 10
    mde = stats.mde_paired(sd, n)
    assert stats.power_paired(mde, sd, n) == pytest.approx(0.8, abs=1e-6)
    rng = np.random.default_rng(1)
    hits = np.mean([st.ttest_1samp(rng.normal(mde, sd, n), 0.0).pvalue < 0.05 for _ in range(3000)])
    assert hits == pytest.approx(0.8, abs=0.025)
    assert np.mean([st.ttest_1samp(rng.normal(mde / 2, sd, n), 0.0).pvalue < 0.05 for _ in range(1000)]) < 0.45
    need = stats.replications_for(sd, 0.5)
    assert stats.mde_paired(sd, need) <= 0.5 < stats.mde_paired(sd, need - 1)
    c = stats.paired_claim("A", "D", [1.0, 2.0, 3.0, 4.0], [1.5, 2.1, 3.9, 4.2])
    assert c.sd == pytest.approx(np.std([0.5, 0.1, 0.9, 0.2], ddof=1)) and c.mde == pytest.approx(stats.mde_paired(c.sd, 4))


def test_each_scene_is_derived_from_its_physics_level():
    assert DERIVED_FROM == {"A": "low", "D": "low", "B": "median", "E": "median", "C": "high", "F": "high"}
    for level, scene in DEMONSTRATION.items():
        assert scene.physics == level and scene.features == {"procedure": True, "grasp_point": True, "trajectory": "full"}
    assert DEMONSTRATION["low"].how == "animation" and DEMONSTRATION["high"].how == "hand"
    assert [SCENES[s].how for s in "ABCDEF"] == ["area", "ray", "ray", "animation", "hand", "hand"]


def test_a_model_replays_on_a_small_cloth(tmp_path, teleop):
    """``teleop replay model.json --nodes N``: the cloth mesh's node target, as ``--live`` has."""
    from teleop_aog.fixtures import recordings

    model = tmp_path / "model.json"
    src = tmp_path / "demos"
    src.mkdir()
    for p in recordings("t-shirt"):
        if p.name.startswith("F_"):
            (src / p.name).write_bytes(p.read_bytes())
    assert teleop.main("learn", src, "--out", model, "--quiet").returncode == 0
    bad = teleop.main("replay", model, "--nodes", "5", "--no-rrd")
    assert bad.returncode == 2 and "--nodes 5: expected 20..2000 cloth nodes" in bad.stderr
    done = teleop.main("replay", model, "--nodes", "30", "--open-loop", "--no-rrd", "--json")
    assert done.returncode == 0, done.stderr
    import json

    report = json.loads(done.stdout)
    assert report["actions"]


@pytest.mark.slow  # ~2-4 min: high-physics demonstrations and two robot executions
def test_the_positive_control_sees_the_learned_landing(tmp_path):
    """The positive control is reachable under a trial's perturbation, and its learned landing
    puts the corner where it was taught, far nearer than the uninformed default's mirror."""
    from teleop_aog.study.experiment import CONTROL_SCENE, LearnJob, SynthJob, TrialSpec, run_learn, run_synth, run_trial
    from teleop_aog.study.results import SimSettings

    run_synth(SynthJob(0, "high", 7, 3, str(tmp_path / "control"), "control"))
    run_learn(LearnJob(0, (), str(tmp_path / "empty"), str(tmp_path / "models"), None, str(tmp_path), str(tmp_path / "control")))
    p = perturbations(0, 0, 1)[0]
    goal = {}
    for c in ("learned", "default"):
        r = run_trial(TrialSpec("control", c, CONTROL_SCENE, 0, 0, "towel", str(tmp_path / "models" / "model_control.json"), p,
                                None, ("bottom_left",), sim=SimSettings(nodes=60)))
        assert r.outcome.status == "ok", r.outcome.error
        goal[c] = r.outcome.goal_error_m
    assert goal["learned"] < 0.06 and goal["default"] > goal["learned"] + 0.1, goal


def test_a_blow_up_is_re_run_with_a_new_seed_and_counted_not_scored(tmp_path, teleop):
    """A 40-node cloth stepped at 60 Hz blows up (the study refuses --sim-hz below 60 for the
    robot's cloth; the trial function does not check): the trial is run again with redrawn
    perturbations, counted, and left out of the scores."""
    import dataclasses

    from test_study_report import results_table

    from teleop_aog.fixtures import recordings
    from teleop_aog.study.experiment import MAX_ATTEMPTS, TrialSpec, run_trial
    from teleop_aog.study.report import replication_scores
    from teleop_aog.study.results import SimSettings, TrialResult

    src = tmp_path / "demos"
    src.mkdir()
    for p in recordings("t-shirt"):
        if p.name.startswith("F_"):
            (src / p.name).write_bytes(p.read_bytes())
    model = tmp_path / "model.json"
    assert teleop.main("learn", src, "--out", model, "--quiet").returncode == 0
    p0 = perturbations(0, 0, 1)[0]
    spec = TrialSpec("scene", "learned", "F", 0, 0, "t-shirt", str(model), p0, None,
                     trial_parse_graph(parse_seeds(0, 0, 1)[0]), sim=SimSettings(nodes=40, hz=60.0))
    r = run_trial(spec)
    assert r.blow_ups == r.attempts == MAX_ATTEMPTS and r.outcome.status == "blew_up", (r.blow_ups, r.outcome)
    assert r.perturbation == redrawn_perturbation(0, 0, 0, MAX_ATTEMPTS - 1) != p0  # the last attempt's
    assert TrialResult.from_json(r.to_json()).to_json() == r.to_json()  # kept in results.json
    # counted, never scored 0: the replication's score is its other trials' mean
    table = results_table(replications=2)
    i = next(k for k, t in enumerate(table.trials) if t.scene == "F" and t.replication == 0 and t.trial == 0)
    other = next(t for t in table.trials if t.scene == "F" and t.replication == 0 and t.trial == 1 and t.condition == "learned")
    blown = dataclasses.replace(table.trials[i], outcome=r.outcome, blow_ups=r.blow_ups, attempts=r.attempts)
    table = dataclasses.replace(table, trials=table.trials[:i] + (blown,) + table.trials[i + 1:])
    assert replication_scores(table, "F")[0] == pytest.approx(other.outcome.utility)
