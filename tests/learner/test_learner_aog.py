"""T-AOG induction, PCFG export and prediction against known generating grammars.

Each true grammar is a sampler plus its exact distribution over complete sequences; the
learned Or-branch probabilities must be within 0.05 of the truth and the prediction after
every prefix must equal the true conditional next-action distribution (within 0.06).
"""

from __future__ import annotations

import itertools
import random

import pytest

from teleop_aog.learner.aog import END, induce
from teleop_aog.learner.errors import LearnerError
from teleop_aog.learner.pcfg import (
    predict_next,
    prefix_probability,
    sequence_probability,
    to_pcfg,
    to_pcfg_text,
    viterbi_probability,
)

P_ORDER, P_OPT = 0.7, 0.4


def tshirt_truth():
    """(LS RS | RS LS) H [C]: orders with p, an optional step."""
    dist = {}
    for first, p1 in ((("LS", "RS"), P_ORDER), (("RS", "LS"), 1 - P_ORDER)):
        dist[first + ("H",)] = p1 * (1 - P_OPT)
        dist[first + ("H", "C")] = p1 * P_OPT
    return dist


def reversed_truth():
    """A different task: H first, then the sleeves, C never optional."""
    return {("H", "LS", "RS", "C"): 0.2, ("H", "RS", "LS", "C"): 0.8}


def repeated_truth():
    """A repeated sub-task: S -> T L T R, T -> a b (0.7) | b a (0.3)."""
    sub = {("a", "b"): 0.7, ("b", "a"): 0.3}
    return {t1 + ("L",) + t2 + ("R",): p1 * p2 for (t1, p1), (t2, p2) in itertools.product(sub.items(), repeat=2)}


def optional_truth():
    """A [B] C [D] E with P(B) = 0.3, P(D) = 0.8."""
    dist = {}
    for b, d in itertools.product((0, 1), repeat=2):
        seq = ("A",) + (("B",) if b else ()) + ("C",) + (("D",) if d else ()) + ("E",)
        dist[seq] = (0.3 if b else 0.7) * (0.8 if d else 0.2)
    return dist


TRUTHS = {"tshirt": tshirt_truth, "reversed": reversed_truth, "repeated": repeated_truth, "optional": optional_truth}


def sample(dist, n, seed):
    rng = random.Random(seed)
    seqs, probs = zip(*dist.items())
    return [list(s) for s in rng.choices(seqs, weights=probs, k=n)]


def true_conditional(dist, prefix):
    prefix = tuple(prefix)
    mass = sum(p for s, p in dist.items() if s[: len(prefix)] == prefix)
    out = {}
    for s, p in dist.items():
        if s[: len(prefix)] == prefix:
            nxt = s[len(prefix)] if len(s) > len(prefix) else END
            out[nxt] = out.get(nxt, 0.0) + p / mass
    return out


def or_nodes(aog):
    return [n for n in aog.nodes.values() if n.kind == "or"]


def branch_of(aog, node, first_terminal):
    """Probability of the Or-branch whose yield starts with ``first_terminal``."""
    for child, p in zip(node.children, node.probabilities):
        c = aog.nodes[child]
        head = c if c.kind == "terminal" else aog.nodes[c.children[0]] if c.children else None
        if head is not None and head.label == first_terminal:
            return p
    raise AssertionError(f"no branch starting with {first_terminal}")


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_orders_and_optional_step_probabilities(seed):
    aog = induce(sample(tshirt_truth(), 300, seed))
    ors = or_nodes(aog)
    assert len(ors) == 2, ors
    order = next(n for n in ors if len(n.children) == 2 and "EMPTY" not in n.children)
    optional = next(n for n in ors if "EMPTY" in n.children)
    assert branch_of(aog, order, "LS") == pytest.approx(P_ORDER, abs=0.05)
    assert dict(zip(optional.children, optional.probabilities))["C"] == pytest.approx(P_OPT, abs=0.05)
    root = aog.nodes[aog.root]
    assert root.kind == "and" and root.children[-1] == END and "H" in root.children


def test_repeated_subtask_is_one_shared_or_node():
    aog = induce(sample(repeated_truth(), 400, 3))
    root = aog.nodes[aog.root]
    ors = or_nodes(aog)
    assert len(ors) == 1
    assert root.children.count(ors[0].id) == 2  # the same sub-task node used twice
    assert branch_of(aog, ors[0], "a") == pytest.approx(0.7, abs=0.05)


def test_optional_steps_become_skip_branches():
    # BIC rejects a true independence by chance in ~3 of 100 seeds at n = 400 (seed 4 is
    # one): the graph then keeps the slots joint, still exact for prediction
    aog = induce(sample(optional_truth(), 400, 5))
    probs = {}
    for n in or_nodes(aog):
        assert "EMPTY" in n.children
        real = [c for c in n.children if c != "EMPTY"][0]
        probs[real] = dict(zip(n.children, n.probabilities))[real]
    assert probs["B"] == pytest.approx(0.3, abs=0.05)
    assert probs["D"] == pytest.approx(0.8, abs=0.05)


def test_differently_ordered_data_gives_a_different_grammar():
    a = induce(sample(tshirt_truth(), 200, 5))
    b = induce(sample(reversed_truth(), 200, 5))
    assert to_pcfg_text(a) != to_pcfg_text(b)
    assert a.nodes[a.root].children[0] != "H" and b.nodes[b.root].children[0] == "H"


def test_dependent_choices_are_not_factorised():
    # the sleeve order decides the optional step: independence must be rejected
    data = [["LS", "RS", "H", "C"]] * 60 + [["RS", "LS", "H"]] * 60
    aog = induce(data)
    assert prefix_probability(aog, ["RS", "LS", "H", "C"]) == 0.0
    assert predict_next(aog, ["LS", "RS", "H"]).next == {"C": pytest.approx(1.0)}


@pytest.mark.parametrize("name", sorted(TRUTHS))
def test_prediction_after_every_prefix_matches_the_truth(name):
    dist = TRUTHS[name]()
    aog = induce(sample(dist, 400, 11))
    grammar = to_pcfg(aog)
    prefixes = {s[:k] for s in dist for k in range(len(s) + 1)}
    for prefix in sorted(prefixes):
        truth = true_conditional(dist, prefix)
        pred = predict_next(aog, list(prefix), grammar)
        got = dict(pred.next, **{END: pred.end})
        assert sum(got.values()) == pytest.approx(1.0, abs=1e-9)
        for key in set(truth) | set(got):
            assert got.get(key, 0.0) == pytest.approx(truth.get(key, 0.0), abs=0.06), (prefix, truth, got)


@pytest.mark.parametrize("name", sorted(TRUTHS))
def test_pcfg_is_a_distribution_and_viterbi_matches_the_aog(name):
    dist = TRUTHS[name]()
    aog = induce(sample(dist, 400, 12))
    grammar = to_pcfg(aog)
    # every sequence with a positive prefix probability, grown symbol by symbol: the complete
    # ones' probabilities sum to 1 and each equals its Viterbi parse's probability
    alphabet = sorted(set(aog.terminals()) - {END})
    total, frontier = 0.0, [[]]
    while frontier:
        prefix = frontier.pop()
        p = prefix_probability(aog, prefix + [END])
        if p > 0:
            total += p
            assert sequence_probability(aog, prefix) == pytest.approx(p, rel=1e-9)
            assert viterbi_probability(aog, prefix, grammar) == pytest.approx(p, rel=1e-9)
        frontier.extend(prefix + [a] for a in alphabet if prefix_probability(aog, prefix + [a]) > 0)
    assert total == pytest.approx(1.0, abs=1e-9)


def test_known_sequence_probability_by_hand():
    data = [["LS", "RS", "H"]] * 6 + [["RS", "LS", "H"]] * 4
    aog = induce(data)
    assert sequence_probability(aog, ["LS", "RS", "H"]) == pytest.approx(0.6)
    assert sequence_probability(aog, ["LS", "H"]) == 0.0


def test_unknown_action_and_impossible_prefix_are_bad_input():
    aog = induce(sample(tshirt_truth(), 100, 6))
    with pytest.raises(LearnerError, match="unknown action 'folded_twice'"):
        predict_next(aog, ["LS", "folded_twice"])
    with pytest.raises(LearnerError, match="impossible"):
        predict_next(aog, ["H"])


def test_induce_rejects_empty_input_and_the_end_symbol():
    with pytest.raises(ValueError):
        induce([])
    with pytest.raises(ValueError):
        induce([["a", END]])


def test_most_probable_and_sampled_parse_graphs():
    from teleop_aog.learner.aog import most_probable_parse, sample_parse

    aog = induce(sample(tshirt_truth(), 300, 7))
    best, p = most_probable_parse(aog)
    assert best == ["LS", "RS", "H"]
    assert p == pytest.approx(sequence_probability(aog, best))
    rng = random.Random(0)
    draws = [tuple(sample_parse(aog, rng)) for _ in range(2000)]
    assert all(prefix_probability(aog, list(d) + [END]) > 0 for d in set(draws))
    freq = sum(d[0] == "LS" for d in draws) / len(draws)
    assert freq == pytest.approx(branch_of(aog, next(n for n in or_nodes(aog) if "EMPTY" not in n.children), "LS"), abs=0.04)


def test_long_task_keeps_its_backbone():
    # 14 fixed steps with two independent optional ones: And over the backbone, two skip Or-nodes
    rng = random.Random(8)
    data = []
    for _ in range(300):
        seq = [f"s{i}" for i in range(14)]
        if rng.random() < 0.2:
            seq.insert(10, "opt_b")  # between s9 and s10
        if rng.random() < 0.5:
            seq.insert(3, "opt_a")  # between s2 and s3
        data.append(seq)
    aog = induce(data)
    root = aog.nodes[aog.root]
    assert [c for c in root.children if c.startswith("s")] == [f"s{i}" for i in range(14)]
    probs = {next(c for c in n.children if c != "EMPTY"): dict(zip(n.children, n.probabilities)) for n in or_nodes(aog)}
    assert probs["opt_a"]["opt_a"] == pytest.approx(0.5, abs=0.06)
    assert probs["opt_b"]["opt_b"] == pytest.approx(0.2, abs=0.05)
