"""Paper-sized hand examples for Eq. 12-16 (IV-B) and the KETF (Eq. 7-10)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from teleop_aog.learner import atomic
from teleop_aog.learner.causal import induce_caog
from teleop_aog.learner.errors import LearnerError
from teleop_aog.learner.ketf import action_ketf, kl_gaussian, physical_from_dict, total_ketf


def test_gaussian_fit_eq13_by_hand():
    pts = np.array([[0.0, 0.0], [2.0, 0.0], [0.0, 2.0], [2.0, 2.0]])
    g = atomic.fit_gaussian(pts, floor=0.0)
    np.testing.assert_allclose(g.mean, [1.0, 1.0])
    np.testing.assert_allclose(g.cov, [[4 / 3, 0.0], [0.0, 4 / 3]])  # unbiased: sum 4 / (4 - 1)
    # Eq. 13 at the mean: 1 / (2 pi sqrt|S|) = 1 / (2 pi * 4/3)
    assert atomic.gaussian_pdf([[1.0, 1.0]], g)[0] == pytest.approx(1 / (2 * math.pi * 4 / 3))
    # one sd away along x: times exp(-1/2)
    assert atomic.gaussian_pdf([[1.0 + math.sqrt(4 / 3), 1.0]], g)[0] == pytest.approx(math.exp(-0.5) / (2 * math.pi * 4 / 3))


def test_gaussian_of_one_point_uses_the_floor():
    g = atomic.fit_gaussian(np.array([[0.1, 0.2, 0.05]]))
    np.testing.assert_allclose(g.cov, atomic.COV_FLOOR_M2 * np.eye(2))
    assert g.n == 1


def test_interpolation_3_to_5_points_exactly_as_iv_b_2():
    short = np.array([[0.0, 0.0], [4.0, 0.0], [5.0, 0.0]])  # gaps 4 and 1
    out = atomic.interpolate_trajectory(short, 5)
    # 1st insertion: largest gap 0-4 -> 2; gaps now 2, 2, 1; 2nd: first largest (0-2) -> 1
    np.testing.assert_allclose(out, [[0, 0], [1, 0], [2, 0], [4, 0], [5, 0]])


def test_interpolation_keeps_originals_and_leaves_the_longest_alone():
    five = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [1, 1, 3], [0, 0, 0]], dtype=float)
    np.testing.assert_allclose(atomic.interpolate_trajectory(five, 5), five)
    grown = atomic.interpolate_trajectory(five, 7)
    # gaps 1, 1, 3, sqrt(11): the 4th (sqrt 11 = 3.32) then the 3rd (3) are halved
    np.testing.assert_allclose(grown[3], [1, 1, 1.5])
    np.testing.assert_allclose(grown[5], [0.5, 0.5, 1.5])
    assert [tuple(p) for p in grown[[0, 1, 2, 4, 6]]] == [tuple(p) for p in five]
    with pytest.raises(ValueError):
        atomic.interpolate_trajectory(five, 4)


def test_weights_eq14_and_weighted_mean_eq15_by_hand():
    g = atomic.Gaussian2(np.zeros(2), np.eye(2), 2)
    starts = np.array([[0.0, 0.0], [1.0, 0.0]])
    ends = np.array([[0.0, 0.0], [1.0, 0.0]])
    w = atomic.trajectory_weights(starts, ends, g, g)
    # p(T_1) = N(0) = 1/(2 pi); p(T_2) = N(1, 0) = exp(-1/2)/(2 pi); w = p / sum
    e = math.exp(-0.5)
    np.testing.assert_allclose(w, [1 / (1 + e), e / (1 + e)])
    t1 = np.array([[0.0, 0.0], [2.0, 0.0]])  # interpolated to 3 points: midpoint (1, 0)
    t2 = np.array([[0.0, 1.0], [1.0, 1.0], [2.0, 1.0]])
    mean = atomic.weighted_mean_trajectory([t1, t2], w)
    np.testing.assert_allclose(mean, [[0, w[1]], [1, w[1]], [2, w[1]]])


def test_scale_theta_eq12_and_mapping_eq16():
    # virtual fold 0.4 m long (with 0.1 m of lift, ignored on the plane), physical 0.3 m
    assert atomic.scale_theta([0.4, 0.0, 0.1], [0.0, 0.3, 0.0]) == pytest.approx(0.75)
    assert atomic.projected_length([0.3, 0.4]) == pytest.approx(0.5)
    t = np.array([[0.2, 0.0, 0.0], [0.0, 0.0, 0.2], [-0.2, 0.0, 0.0]])
    np.testing.assert_allclose(atomic.map_trajectory(t, 0.75), 0.75 * t)
    np.testing.assert_allclose(atomic.map_trajectory(t, 2.0, origin=np.array([0.2, 0, 0]))[2], [-0.6, 0, 0])
    with pytest.raises(ValueError):
        atomic.scale_theta([0.0, 0.0, 0.1], [0.3, 0.0, 0.0])


def test_default_carry_and_straight_lines():
    line = atomic.straight_trajectory([0, 0, 0], [0.4, 0, 0], n=5)
    np.testing.assert_allclose(line[:, 0], [0, 0.1, 0.2, 0.3, 0.4])
    carry = atomic.default_carry(np.array([0, 0, 0.0]), np.array([0.4, 0, 0.0]), n=5)
    assert carry[2, 2] == pytest.approx(0.1)  # 0.25 x 0.4 m at the middle
    assert carry[0, 2] == pytest.approx(0) and carry[-1, 2] == pytest.approx(0, abs=1e-12)


def test_kl_closed_form_by_hand():
    assert kl_gaussian([0, 0], np.eye(2), [0, 0], np.eye(2)) == pytest.approx(0.0)
    # equal covariances: half the squared Mahalanobis distance
    assert kl_gaussian([0, 0], np.eye(2), [3, 4], np.eye(2)) == pytest.approx(12.5)
    # 1-D check of the log-det and trace terms: KL(N(0,1) || N(0,4)) = 0.5 (1/4 - 1 + ln 4)
    kl = kl_gaussian([0.0], np.eye(1), [0.0], 4 * np.eye(1))
    assert kl == pytest.approx(0.5 * (0.25 - 1 + math.log(4)))


PHYSICAL = {
    "name": "towel-like",
    "keypoints": {"corner": [0.2, -0.2]},
    "roles": {"corner": "bottom_left"},
    "folds": [{"grasp": ["corner"], "line": [[-1.0, 0.0], [1.0, 0.0]]}],
    "sigma_m": 0.01,
}


def test_ketf_per_action_and_total():
    phys = physical_from_dict(PHYSICAL)
    cov = (0.01**2) * np.eye(2)
    parts = {"left_hem": {"start": {"mean": [0.2, -0.2], "cov": cov}, "end": {"mean": [0.2, 0.23], "cov": cov}}}
    # the role maps left_hem -> corner; start matches exactly, the end is 3 sd off: 4.5 nats
    r = action_ketf("left_hem", parts, {"left_hem": "bottom_left"}, (0.5, 0.5), phys)
    assert r.terms["left_hem.start"] == pytest.approx(0.0, abs=1e-9)
    assert r.terms["left_hem.end"] == pytest.approx(4.5)
    assert r.value == pytest.approx(4.5)
    assert total_ketf({"left_hem": r.value}, {"left_hem": 2.0}) == pytest.approx(9.0)
    # scene A knows no points: the uninformative virtual Gaussian is much farther
    a = action_ketf("left_hem", {"left_hem": {"start": None, "end": None}}, {"left_hem": "bottom_left"}, (0.5, 0.5), phys)
    assert a.value > 2 * r.value
    missing = action_ketf("x", {"x": {"start": None, "end": None}}, {"x": "top"}, (0.5, 0.5), phys)
    assert missing.unmatched == ("x",) and missing.value == 0.0


def test_physical_description_is_validated():
    with pytest.raises(LearnerError, match="malformed physical garment"):
        physical_from_dict({"keypoints": {"a": "nope"}}, "g.json")
    with pytest.raises(LearnerError, match="sigma_m"):
        physical_from_dict({"keypoints": {"a": [0, 0]}, "sigma_m": 0}, "g.json")


def test_caog_preconditions_and_states():
    caog = induce_caog([["a", "b", "c+d"], ["b", "a", "c+d"], ["a", "b"]])
    assert caog["c+d"].preconditions == ("a", "b")
    assert caog["c+d"].effect == ("c", "d")
    assert caog["a"].preconditions == ()
    states = dict(caog["b"].pre_states)
    assert states[("a",)] == pytest.approx(2 / 3) and states[()] == pytest.approx(1 / 3)


def test_parse_graph_ketf_with_its_variance_floor():
    from teleop_aog.learner.ketf import floored, parse_graph_ketf

    phys = physical_from_dict(PHYSICAL)
    roles = {"left_hem": "bottom_left"}
    # a pre-defined point (the learner's 1 mm^2 regulariser) 1 cm off the physical landing (0.2, 0.2)
    narrow = {"left_hem": {"left_hem": {"start": {"mean": [0.2, -0.2], "cov": 1e-6 * np.eye(2)},
                                        "end": {"mean": [0.21, 0.2], "cov": 1e-6 * np.eye(2)}}}}
    unfloored = parse_graph_ketf(narrow, {("left_hem",): 1.0}, roles, (0.5, 0.5), phys, floor_m=1e-12)
    k = parse_graph_ketf(narrow, {("left_hem",): 1.0}, roles, (0.5, 0.5), phys)
    # floored: Sigma_V + sigma^2 I ~ sigma^2 I, so each term is |d|^2 / (2 sigma^2) + the small covariance terms
    start_term = kl_gaussian(np.array([0.2, -0.2]), 1e-4 * np.eye(2), np.array([0.2, -0.2]), floored(1e-6 * np.eye(2), 0.01))
    end_term = kl_gaussian(np.array([0.2, 0.2]), 1e-4 * np.eye(2), np.array([0.21, 0.2]), floored(1e-6 * np.eye(2), 0.01))
    assert k.total == pytest.approx(start_term + end_term) and k.floor_m == 0.01 and not k.stateful
    assert end_term == pytest.approx(0.5, abs=0.02)  # (1 cm)^2 / (2 (1 cm)^2)
    assert unfloored.total > 100 * k.total  # the regulariser, not the transfer
    # the expectation over parse graphs: each parse graph's sum over its actions, weighted (renormalised)
    two = parse_graph_ketf(narrow, {("left_hem",): 0.2, ("left_hem", "left_hem"): 0.6}, roles, (0.5, 0.5), phys)
    assert two.total == pytest.approx(0.25 * k.total + 0.75 * 2 * k.total) and two.mean_actions == pytest.approx(1.75)
    assert two.per_action["left_hem"] == pytest.approx(two.total)
    with pytest.raises(LearnerError, match="no complete parse graph"):
        parse_graph_ketf(narrow, {}, roles, (0.5, 0.5), phys)
    with pytest.raises(LearnerError, match="'right_hem', which has no knowledge"):
        parse_graph_ketf(narrow, {("right_hem",): 1.0}, roles, (0.5, 0.5), phys)


def test_parse_graph_ketf_follows_the_folded_garment():
    from teleop_aog.learner.ketf import fold_pieces, grasp_point, parse_graph_ketf

    square = np.array([[-0.25, -0.25], [0.25, -0.25], [0.25, 0.25], [-0.25, 0.25]])
    fold = physical_from_dict(PHYSICAL).folds[0]  # the line y = 0
    pieces = fold_pieces([square], fold, (0.2, -0.2))
    assert len(pieces) == 2 and all(np.all(p[:, 1] >= -1e-12) for p in pieces)  # the bottom half went on top
    np.testing.assert_allclose(grasp_point(pieces, (0.2, 0.1)), (0.2, 0.1))  # cloth lies there: the point itself
    np.testing.assert_allclose(grasp_point(pieces, (0.2, -0.2)), (0.2, 0.0), atol=1e-12)  # folded away: the nearest cloth, 20 cm off
    np.testing.assert_allclose(grasp_point(pieces, (0.2, -0.02)), (0.2, -0.02))  # within 3 cm of the cloth: as aimed
    phys = physical_from_dict({**PHYSICAL, "outline": square.tolist()})
    parts = {"left_hem": {"left_hem": {"start": {"mean": [0.2, -0.2], "cov": 1e-4 * np.eye(2)}, "end": None}}}
    once = parse_graph_ketf(parts, {("left_hem",): 1.0}, {"left_hem": "bottom_left"}, (0.5, 0.5), phys)
    twice = parse_graph_ketf(parts, {("left_hem", "left_hem"): 1.0}, {"left_hem": "bottom_left"}, (0.5, 0.5), phys)
    # the second time the corner lies on the fold line: its grasp is 20 cm from the learned one,
    # about (20 cm)^2 / (2 * 2 (1 cm)^2) = 100 nats more (the floored virtual variance is 2 (1 cm)^2)
    assert once.stateful and 90 < twice.total - 2 * once.total < 110
