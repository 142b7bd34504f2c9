"""Induction that holds on human data: deviations, factorisation without anchors, nested
options, repeats, any label, the memorising baseline and the held-out figures.

Every grammar here is learned from label sequences written out by hand, so each expected
probability is a count ratio one can check on paper.
"""

from __future__ import annotations

import itertools
import math

import pytest

from teleop_aog.learner import evaluate
from teleop_aog.learner.aog import AOG, END, InductionConfig, Node, induce, induce_grammar, memorising_baseline
from teleop_aog.learner.pcfg import (
    language,
    predict_next,
    sequence_probability,
    to_pcfg,
    to_pcfg_text,
    viterbi_probability,
)
from teleop_aog.learner.report import aog_text_lines, repeat_counts


def or_nodes(aog):
    return [n for n in aog.nodes.values() if n.kind == "or"]


def flat(aog, nid):
    node = aog.nodes[nid]
    if node.kind == "terminal":
        return [node.label]
    if node.kind == "and":
        return [x for c in node.children for x in flat(aog, c)]
    return [f"<{nid}>"]


def branch_probs(aog, node):
    """``{tuple of the branch's flattened yield: p}``."""
    return {tuple(flat(aog, c)): p for c, p in zip(node.children, node.probabilities)}


def acyclic(aog) -> bool:
    state = {}

    def visit(nid):
        if state.get(nid) == 1:
            return False
        if state.get(nid) == 2:
            return True
        state[nid] = 1
        ok = all(visit(c) for c in aog.nodes[nid].children)
        state[nid] = 2
        return ok

    return visit(aog.root)


TSHIRT = [["LS", "RS", "H"]] * 10 + [["LS", "RS", "H", "C"]] * 9 + [["RS", "LS", "H"]] * 5 + [["RS", "LS", "H", "C"]] * 5


def test_one_demo_in_30_skipping_a_step_keeps_the_structure():
    """The issue's case: one demo skips the hem. The graph keeps the order Or-node and the
    optional step; the skip is a branch of probability 1/30, not a list of whole sequences."""
    found = induce_grammar(TSHIRT + [["LS", "RS", "C"]])
    aog = found.aog
    orders = [n for n in or_nodes(aog) if set(branch_probs(aog, n)) == {("LS", "RS"), ("RS", "LS")}]
    assert len(orders) == 1 and branch_probs(aog, orders[0])[("LS", "RS")] == pytest.approx(19 / 29)
    options = [n for n in or_nodes(aog) if set(branch_probs(aog, n)) == {(), ("C",)}]
    assert len(options) == 1 and branch_probs(aog, options[0])[("C",)] == pytest.approx(14 / 29)
    assert sequence_probability(aog, ["LS", "RS", "C"]) == pytest.approx(1 / 30)
    assert predict_next(aog, ["LS", "RS"]).next == {"H": pytest.approx(19 / 20), "C": pytest.approx(1 / 20)}
    assert found.deviating == (29,)


def test_a_swapped_demo_is_a_deviation_branch_and_min_support_sets_it_aside():
    data = TSHIRT + [["LS", "H", "RS"]]
    found = induce_grammar(data)
    assert found.deviating == (29,) and found.set_aside == ()
    assert sequence_probability(found.aog, ["LS", "H", "RS"]) == pytest.approx(1 / 30)
    # the clean sequences keep their structure: the order and the option chosen independently
    assert sequence_probability(found.aog, ["RS", "LS", "H", "C"]) == pytest.approx(29 / 30 * 10 / 29 * 14 / 29)
    aside = induce_grammar(data, InductionConfig(min_support=0.05))
    assert aside.set_aside == (29,) and aside.deviating == ()
    assert sequence_probability(aside.aog, ["LS", "H", "RS"]) == 0.0
    assert sequence_probability(aside.aog, ["RS", "LS", "H", "C"]) == pytest.approx(10 / 29 * 14 / 29)
    # a deviation seen often enough is kept: support 2/31 > 0.05
    kept = induce_grammar(data + [["LS", "H", "RS"]], InductionConfig(min_support=0.05))
    assert kept.set_aside == () and kept.deviating == (29, 30)


def test_independent_choices_factorise_without_an_anchor():
    """``(a | b x) (c | d y)``: no label is in every sequence, yet the two choices are
    independent Or-nodes, and a combination never seen together is predicted."""
    data = [["a", "c"]] * 3 + [["a", "d", "y"]] * 2 + [["b", "x", "c"]] * 2  # b x d y never seen
    aog = induce(data)
    root = aog.nodes[aog.root]
    assert [aog.nodes[c].kind for c in root.children] == ["or", "or", "terminal"]
    assert branch_probs(aog, aog.nodes[root.children[0]]) == {("a",): pytest.approx(5 / 7), ("b", "x"): pytest.approx(2 / 7)}
    assert sequence_probability(aog, ["b", "x", "d", "y"]) == pytest.approx(2 / 7 * 2 / 7)
    # dependent data stay joint: b x only ever comes with d y
    joint = induce([["a", "c"]] * 20 + [["b", "x", "d", "y"]] * 20)
    assert sequence_probability(joint, ["a", "d", "y"]) == 0.0


def test_nested_optional_parts_nest():
    """``A [B [C] D] E``: the inner option is an Or-node inside the outer option's branch."""
    aog = induce([["A", "E"]] * 8 + [["A", "B", "D", "E"]] * 6 + [["A", "B", "C", "D", "E"]] * 6)
    outer = next(n for n in or_nodes(aog) if () in branch_probs(aog, n) and ("A",) not in branch_probs(aog, n)
                 and any(len(k) > 1 for k in branch_probs(aog, n)))
    body = next(c for c in outer.children if aog.nodes[c].kind == "and" and aog.nodes[c].children)
    inner = [aog.nodes[c] for c in aog.nodes[body].children if aog.nodes[c].kind == "or"]
    assert len(inner) == 1 and branch_probs(aog, inner[0]) == {(): pytest.approx(0.5), ("C",): pytest.approx(0.5)}
    assert dict(zip(outer.children, outer.probabilities))[body] == pytest.approx(0.6)


def test_repetition_is_a_counted_repeat_of_one_shared_unit():
    """``(a b | c){1,3} d``: one unit Or-node shared by every repetition, the count an Or over
    1, 2, 3; unit combinations never demonstrated are predicted from the pooled unit."""
    units = [("a", "b"), ("c",)]
    data = []
    for k, weight in ((1, 2), (2, 3), (3, 1)):
        for combo in itertools.product(units, repeat=k):
            seq = [x for u in combo for x in u] + ["d"]
            if seq != ["c", "a", "b", "c", "d"]:  # one combination never demonstrated
                data += [seq] * weight
    aog = induce(data)
    repeats = [n for n in or_nodes(aog) if repeat_counts(aog, n.id)]
    assert len(repeats) == 1 and sorted(repeat_counts(aog, repeats[0].id)) == [1, 2, 3]
    unit_ors = [n for n in or_nodes(aog) if set(branch_probs(aog, n)) == {("a", "b"), ("c",)}]
    assert len(unit_ors) == 1
    assert sequence_probability(aog, ["c", "a", "b", "c", "d"]) > 0.0
    assert any("a counted repeat: 1x, 2x, 3x" in line for line in aog_text_lines(aog))
    # without the repeat the same data would need one branch per demonstrated sequence
    assert len(or_nodes(aog)) <= 3 and len(set(map(tuple, data))) == 13


LABELS = ["S", "OR1", "EMPTY", "SUB1", "AND1", "S1", "it's \"quoted\"", "with space", "a+b", "ü", "<END>", "x [0.5]"]


def test_any_label_string_is_safe():
    """Labels equal to the graph's own ids, quotes, spaces, brackets: no cycle, no clash."""
    a, b, c, d, e, f, g, h, i, j, k, l = LABELS
    data = [[a, b, c], [b, a, c], [a, b, c, d], [e, f, g, h, i, j, k, l], [a, b, c, l]] * 4 + [[a, b, c]] * 3
    aog = induce(data)
    assert acyclic(aog)
    terminals = {n.id: n.label for n in aog.nodes.values() if n.kind == "terminal"}
    assert all(nid == label for nid, label in terminals.items()) and set(terminals.values()) == set(LABELS) | {END}
    assert not {n.id for n in aog.nodes.values() if n.kind != "terminal"} & set(LABELS)
    assert aog.root not in LABELS and aog.nodes[aog.root].kind == "and"
    dist = language(aog)
    assert sum(dist.values()) == pytest.approx(1.0) and {tuple(s) for s in data} <= set(dist)
    grammar = to_pcfg(aog)
    for seq, p in dist.items():
        assert sequence_probability(aog, list(seq)) == pytest.approx(p)
        assert viterbi_probability(aog, list(seq), grammar) == pytest.approx(p)
    pred = predict_next(aog, [a, b], grammar)
    assert sum(pred.next.values()) + pred.end == pytest.approx(1.0)
    # the text form reads back with nltk wherever a label has no two kinds of quote
    from nltk import PCFG

    plain = induce([s for s in data if g not in s])
    assert str(PCFG.fromstring(to_pcfg_text(plain)).start()) == plain.root


def test_labels_survive_model_json(tmp_path):
    from teleop_aog.learner.model import (
        ActionKnowledge,
        Demo,
        Model,
        PartKnowledge,
        SceneConditions,
        SceneFeatures,
        VirtualGarment,
        load_model,
        save_model,
    )
    from teleop_aog.learner.segment import Action

    data = [["S", "OR1", "EMPTY"], ["OR1", "S", "EMPTY"], ["S", "OR1"]] * 3
    aog = induce(data)
    actions = {x: ActionKnowledge(x, 1, 1.0, {x: PartKnowledge(x, None, {})}, ["procedure"]) for x in ("S", "OR1", "EMPTY")}
    demos = [Demo(f"d{i}", "s", i, tuple(Action(x, 0, 1) for x in seq)) for i, seq in enumerate(data)]
    model = Model("A", SceneConditions("low", "low", 0.2, 0.2, SceneFeatures(True, False, "none")),
                  VirtualGarment("t", (1.0, 1.0), {}, {}, None),
                  aog, to_pcfg_text(aog), {}, actions, demos)
    loaded = load_model(save_model(model, tmp_path / "m.json"))
    assert loaded.aog == aog and sequence_probability(loaded.aog, ["S", "OR1"]) == pytest.approx(1 / 3)


def test_the_end_symbol_and_empty_labels_are_refused():
    with pytest.raises(ValueError, match="end symbol"):
        induce([["a", END]])
    with pytest.raises(ValueError, match="non-empty strings"):
        induce([["a", ""]])
    with pytest.raises(ValueError, match="non-empty strings"):
        memorising_baseline([["a", 3]])


def test_memorising_baseline_is_the_training_frequencies():
    data = [["a", "b"]] * 3 + [["b", "a"]] + [["a"]] * 2
    memo = memorising_baseline(data)
    assert language(memo) == {("a", "b"): pytest.approx(0.5), ("b", "a"): pytest.approx(1 / 6), ("a",): pytest.approx(1 / 3)}
    assert predict_next(memo, ["a"]).next == {"b": pytest.approx(0.6)} and predict_next(memo, ["a"]).end == pytest.approx(0.4)
    single = memorising_baseline([["S", "x"]])
    assert language(single) == {("S", "x"): 1.0} and single.root != "S"


def test_inside_probability_sums_over_parses_where_viterbi_takes_one():
    """An ambiguous graph: ``a`` is both branches' yield; P(a) is the sum of both parses."""
    nodes = {
        "S": Node("S", "and", ("O1", END)),
        "O1": Node("O1", "or", ("a", "O2"), (1, 1)),
        "O2": Node("O2", "or", ("a", "b"), (1, 1)),
        "a": Node("a", "terminal", label="a"),
        "b": Node("b", "terminal", label="b"),
        END: Node(END, "terminal", label=END),
    }
    aog = AOG("S", nodes)
    assert sequence_probability(aog, ["a"]) == pytest.approx(0.75)
    assert viterbi_probability(aog, ["a"]) == pytest.approx(0.5)
    assert language(aog) == {("a",): pytest.approx(0.75), ("b",): pytest.approx(0.25)}


def test_heldout_figures_by_hand():
    """Two held-out demos: one the grammar accepts (p = 0.6), one with an unseen label."""
    aog = induce([["a", "b"]] * 6 + [["b", "a"]] * 4)
    figs = evaluate.figures(aog, [["a", "b"], ["a", "z"]], n_labels=2)
    lam, p0 = evaluate.BACKOFF, 4.0 ** -3
    expected = (math.log((1 - lam) * 0.6 + lam * p0) + math.log(lam * p0)) / 2
    assert figs.mean_loglik == pytest.approx(expected) and (figs.accepted, figs.total) == (1, 2)
    train, held = evaluate.split(10, 0.3, seed=7)
    assert len(held) == 3 and sorted(train + held) == list(range(10)) and evaluate.split(10, 0.3, seed=7) == (train, held)
    assert evaluate.split(10, 0.3, seed=8) != (train, held)
    assert len(evaluate.split(3, 0.01, seed=0)[1]) == 1 and len(evaluate.split(3, 0.99, seed=0)[1]) == 2
    for bad in ((10, 0.0), (10, 1.0), (1, 0.5)):
        with pytest.raises(ValueError):
            evaluate.split(bad[0], bad[1], seed=0)


def test_generalising_grammar_beats_the_baseline_on_unseen_combinations():
    data = [["a", "c"]] * 3 + [["a", "d", "y"]] * 2 + [["b", "x", "c"]] * 2
    held = [["b", "x", "d", "y"], ["a", "c"]]
    mine, memo = evaluate.compare(induce(data), memorising_baseline(data), data, held)
    assert (mine.accepted, memo.accepted) == (2, 1) and mine.mean_loglik > memo.mean_loglik
