"""T-AOG induction from action-label sequences (the paper's Section IV-A).

The And-Or graph is induced, never written by hand: the same code gives a different graph
for differently ordered demonstrations. Every demonstration is a "sentence" of action labels
followed by the explicit end-of-task symbol :data:`END`. Induction is a top-down search:
a set of sentences (with their counts) is explained by the best-scoring of several candidate
*plans*, and each plan's parts are induced recursively in the same way.

Score. Every plan is a stochastic model of the sentences; it is scored by BIC,
``log L - penalty * 0.5 * k * log N``, ``L`` the likelihood of the sentences with every part
at its MLE frequencies, ``k`` the number of free parameters, ``N`` the number of sentences.
A factorised plan (parts chosen independently: an And-node over Or-nodes, Tu, Pavlovskaia and
Zhu, "Unsupervised structure learning of stochastic And-Or grammars", NIPS 2013) is only
*eligible* when it beats the same parts chosen jointly; the joint model is charged one
parameter per cell of the product of the parts' supports (the contingency-table count:
unseen combinations are not free zeros).

Plans, for a set of sentences:

1. **One sentence**: the sequence itself (an And-node over terminals).
2. **The empty sentence among others**: an Or-node over the empty And-node (``EMPTY``, the
   skip branch) and the induced rest, so optional parts nest (``A [B [C] D] E``).
3. **Anchors** (van Zaanen's Alignment-Based Learning, the alignment step of ADIOS, Solan et
   al. 2005): labels that occur exactly once in every sentence, in one relative order, cut
   every sentence into the same slots; the best grouping of the slots into independent
   contiguous groups is found by dynamic programming over the BIC (:func:`best_partition`).
4. **Splits**: one cut per sentence into a prefix and a suffix, chosen independently (Tu et
   al.'s bicluster of prefixes x suffixes), also where no anchor separates them. Cuts are at
   a fixed position from the start or the end, or between a label set ``L1`` and the rest
   where ``L1`` precedes the rest in every sentence: with labels ``x -> y`` whenever ``x``
   occurs before ``y`` in some sentence, ``L1`` is a down-set of this precedence graph's
   strongly connected components (at most :data:`MAX_CUTS` of them tried).
5. **Counted repeats**: every sentence is a concatenation of units from one unit language
   (fixed-length chunks, or the sentences that are no concatenation of other sentences); the
   repeat count and the units are chosen independently, the units from one shared, induced
   node. Represented as an Or-node over the counts, each an And-node of the shared unit
   repeated (``k`` free parameters for ``k + 1`` counts, plus the unit's).
6. **Robust anchors and splits**: the same plans on a *core* of the sentences (at least
   ``1 - max_deviation`` of them) that conform to anchors or a precedence cut that hold for
   the majority, the rest kept verbatim as a low-probability branch. A rare deviating
   demonstration so becomes one Or-branch of small probability and the dominant structure
   stays. Deviating demonstrations below ``min_support`` can instead be set aside
   (:func:`induce_grammar` reports them) and the grammar induced without them.
7. **Alternatives**: if no plan is eligible, an Or-node over the whole sentences (exact,
   nothing generalised).

Then two lossless passes: Or-nodes with the same branches whose branch frequencies pass the
same BIC homogeneity test are merged (a sub-task reused in several places, e.g. the same
"sleeve" Or-node for both sides); and recurring sub-sequences (a digram seen at least twice
in the And-nodes' children, Sequitur-style, Nevill-Manning and Witten 1997) become shared
And-nodes.

Or-branch probabilities are the MLE counts of Section IV-A-4:
``p(v -> v_i) = #(v -> v_i) / sum_j #(v -> v_j)``. Each node keeps its integer counts.

Node ids: a terminal's id is its label; every other id (``S``, ``EMPTY``, ``OR1``, ``AND1``,
``SUB1``) is chosen so that it is no label, so any label string is safe. The graph is acyclic
(every node's language is finite), which :mod:`learner.pcfg` relies on for exact prefix
probabilities.
"""

from __future__ import annotations

import itertools
import math
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import connected_components

from teleop_aog.learner.defaults import MIN_SUPPORT

#: The explicit end-of-task terminal appended to every demonstration.
END = "<end>"

Sentence = tuple[str, ...]


@dataclass(frozen=True)
class Node:
    """One AOG node.

    ``kind`` is ``"terminal"`` (``label`` is the action), ``"and"`` (``children`` in temporal
    order; no children = the empty sequence) or ``"or"`` (``children`` are the branches and
    ``counts`` their MLE counts).
    """

    id: str
    kind: str
    children: tuple[str, ...] = ()
    counts: tuple[int, ...] = ()
    label: str | None = None

    @property
    def probabilities(self) -> tuple[float, ...]:
        """Or-branch probabilities by MLE (IV-A-4); And and terminal nodes have none."""
        total = sum(self.counts)
        return tuple(c / total for c in self.counts) if total else ()


@dataclass(frozen=True)
class AOG:
    """A T-AOG: ``root`` id and ``nodes`` by id (an acyclic graph)."""

    root: str
    nodes: dict[str, Node]

    def terminals(self) -> list[str]:
        """The action labels (and :data:`END`) of the graph, sorted."""
        return sorted(n.label for n in self.nodes.values() if n.kind == "terminal")


@dataclass(frozen=True)
class InductionConfig:
    """Knobs of :func:`induce`.

    ``penalty`` scales the BIC parameter cost (1 = plain BIC). ``max_deviation``: the largest
    share of a node's sentences a robust plan may keep apart as deviations (plan 6).
    ``min_support``: deviating demonstrations whose sentence is rarer than this share of all
    demonstrations are set aside instead of modelled (0: all are kept, as low-probability
    branches).
    """

    penalty: float = 1.0
    max_deviation: float = 0.2
    min_support: float = MIN_SUPPORT


@dataclass(frozen=True)
class Induction:
    """What :func:`induce_grammar` found: the graph, and which input sequences (by index)
    need a deviation branch (``deviating``) or were set aside by ``min_support``
    (``set_aside``, not in the graph)."""

    aog: AOG
    deviating: tuple[int, ...] = ()
    set_aside: tuple[int, ...] = ()


class _Builder:
    """Creates nodes with hash-consing, so equal sub-graphs are one node; ids avoid labels."""

    def __init__(self, labels: set[str]) -> None:
        self.nodes: dict[str, Node] = {}
        self._by_key: dict[tuple, str] = {}
        self.reserved = set(labels) | {END}
        self._n: Counter = Counter()

    def fresh(self, prefix: str, numbered: bool = True) -> str:
        """An id that is neither a label nor a node: ``prefix`` itself if allowed, else ``prefix<n>``."""
        if not numbered and prefix not in self.reserved and prefix not in self.nodes:
            return prefix
        while True:
            self._n[prefix] += 1
            name = f"{prefix}{self._n[prefix]}"
            if name not in self.reserved and name not in self.nodes:
                return name

    def _add(self, key: tuple, kind: str, **fields) -> str:
        if key in self._by_key:
            return self._by_key[key]
        if kind == "terminal":
            node_id = fields["label"]
        elif kind == "and" and not fields["children"]:
            node_id = self.fresh("EMPTY", numbered=False)  # the empty sequence: an optional step's skip
        else:
            node_id = self.fresh(kind.upper())
        self.nodes[node_id] = Node(id=node_id, kind=kind, **fields)
        self._by_key[key] = node_id
        return node_id

    def terminal(self, label: str) -> str:
        return self._add(("t", label), "terminal", label=label)

    def empty(self) -> str:
        return self._add(("and", ()), "and", children=())

    def and_(self, children: list[str]) -> str:
        flat: list[str] = []
        for c in children:  # an And child of an And is inlined: sequences are flat
            node = self.nodes[c]
            flat.extend(node.children if node.kind == "and" else [c])
        if len(flat) == 1:
            return flat[0]
        return self._add(("and", tuple(flat)), "and", children=tuple(flat))

    def or_(self, children: list[str], counts: list[int]) -> str:
        merged: dict[str, int] = {}
        for c, n in zip(children, counts):
            merged[c] = merged.get(c, 0) + n
        if len(merged) == 1:
            return next(iter(merged))
        items = sorted(merged.items(), key=lambda kv: (-kv[1], kv[0]))
        kids, cnts = tuple(k for k, _ in items), tuple(n for _, n in items)
        return self._add(("or", kids, cnts), "or", children=kids, counts=cnts)

    def sequence(self, sentence: Sentence) -> str:
        return self.and_([self.terminal(s) for s in sentence]) if sentence else self.empty()


# --------------------------------------------------------------------------------------
# Scoring


def _loglik(counter: Counter) -> float:
    n = sum(counter.values())
    return sum(c * math.log(c / n) for c in counter.values() if c)


def joint_cost(cells: int, observed: int, n: float, penalty: float) -> float:
    """The parameter cost (nats) of a joint multinomial over ``cells`` combinations of which
    ``observed`` occur: the cheaper of two codes, one BIC parameter per cell (unseen
    combinations are not free zeros: the contingency-table count) or one per observed
    combination plus ``ln C(cells, observed)`` to say which those are (a two-part MDL code,
    which keeps a large, sparse table, e.g. the orders of an unordered set, from looking
    dearer than the orders seen)."""
    per = 0.5 * math.log(max(n, 2))
    table = per * (cells - 1)
    sparse = per * (observed - 1) + math.lgamma(cells + 1) - math.lgamma(observed + 1) - math.lgamma(cells - observed + 1)
    return penalty * min(table, sparse)


def _bic_of_groups(rows: list[tuple[Sentence, ...]], weights: list[int], groups: list[tuple[int, int]], penalty: float,
                   n_log: float | None = None) -> float:
    """BIC of choosing each group of slots independently (slots ``a..b`` inclusive); a group
    of several slots is a joint multinomial over their combinations (:func:`joint_cost`).

    ``n_log``: the sample size in the penalty (default: the rows' total weight).
    """
    n = sum(weights) if n_log is None else n_log
    score = 0.0
    for a, b in groups:
        marginal: Counter = Counter()
        for row, w in zip(rows, weights):
            marginal[row[a : b + 1]] += w
        cells = math.prod(len({row[s] for row in rows}) for s in range(a, b + 1))
        score += _loglik(marginal) - joint_cost(cells, len(marginal), n, penalty)
    return score


def _best_partition(rows, weights, penalty: float, n_log: float | None = None) -> tuple[list[tuple[int, int]], float]:
    n_slots = len(rows[0])
    best: list[tuple[float, int, list[tuple[int, int]]]] = [(0.0, 0, [])]
    for end in range(1, n_slots + 1):
        candidates = []
        for start in range(end):
            score0, count0, groups0 = best[start]
            score = score0 + _bic_of_groups(rows, weights, [(start, end - 1)], penalty, n_log)
            candidates.append((round(score, 9), count0 + 1, groups0 + [(start, end - 1)]))
        best.append(max(candidates, key=lambda c: (c[0], c[1])))
    return best[n_slots][2], best[n_slots][0]


def best_partition(rows: list[tuple[Sentence, ...]], weights: list[int], penalty: float) -> list[tuple[int, int]]:
    """The contiguous grouping of slots with the best BIC (ties: more groups).

    The score is a sum over groups, so dynamic programming over the last group's start finds
    the best of all ``2^(slots-1)`` groupings in O(slots^2) group evaluations.
    """
    return _best_partition(rows, weights, penalty)[0]


# --------------------------------------------------------------------------------------
# Anchors


def find_anchors(sentences: list[Sentence]) -> list[str]:
    """Labels that occur once in every sentence, in one consistent relative order.

    A label whose order relative to another candidate differs between sentences is dropped
    (both are), so what remains splits every sentence into the same slots.
    """
    first = sentences[0]
    candidates = [s for s in first if all(sent.count(s) == 1 for sent in sentences)]
    conflicted: set[str] = set()
    for a, b in itertools.combinations(candidates, 2):
        orders = {sent.index(a) < sent.index(b) for sent in sentences}
        if len(orders) > 1:
            conflicted.update((a, b))
    return [s for s in candidates if s not in conflicted]


def _robust_anchors(data: Counter, max_deviation: float) -> tuple[list[str], Counter, Counter] | None:
    """Anchors of a majority: labels once in at least ``1 - max_deviation`` of the weight, in
    the majority's order; returns ``(anchors, core, deviants)``, None without deviants."""
    n = sum(data.values())
    slack = max_deviation * n
    once: Counter = Counter()
    position: dict[str, list[float]] = {}
    for s, w in data.items():
        for x, c in Counter(s).items():
            if c == 1:
                once[x] += w
                position.setdefault(x, []).append(s.index(x) / max(1, len(s)))
    candidates = sorted((x for x in once if once[x] >= n - slack), key=lambda x: (float(np.mean(position[x])), x))
    conflicted: set[str] = set()
    for a, b in itertools.combinations(candidates, 2):
        minority = sum(w for s, w in data.items() if s.count(a) == 1 and s.count(b) == 1 and s.index(b) < s.index(a))
        if minority > slack:
            conflicted.update((a, b))
    anchors = [x for x in candidates if x not in conflicted]

    def conforms(s: Sentence, anchors: list[str]) -> bool:
        if any(s.count(a) != 1 for a in anchors):
            return False
        idx = [s.index(a) for a in anchors]
        return idx == sorted(idx)

    while anchors:
        core_weight = sum(w for s, w in data.items() if conforms(s, anchors))
        if core_weight >= n - slack:
            break
        # drop the anchor whose removal keeps the most sentences
        anchors = max(([a for a in anchors if a != x] for x in anchors),
                      key=lambda rest: sum(w for s, w in data.items() if conforms(s, rest)))
    if not anchors:
        return None
    core = Counter({s: w for s, w in data.items() if conforms(s, anchors)})
    deviants = Counter({s: w for s, w in data.items() if s not in core})
    if not deviants or len(core) < 2:
        return None
    return anchors, core, deviants


def _split_at_anchors(sentence: Sentence, anchors: list[str]) -> tuple[Sentence, ...]:
    slots, start = [], 0
    for a in anchors:
        i = sentence.index(a)
        slots.append(sentence[start:i])
        start = i + 1
    slots.append(sentence[start:])
    return tuple(slots)


# --------------------------------------------------------------------------------------
# Precedence cuts


def _precedence(data: Counter) -> tuple[list[str], dict[tuple[str, str], int], dict[str, float]]:
    """Labels, ``weight[x, y]`` = weight of sentences where some ``x`` precedes some ``y``, and
    each label's mean relative first position (the topological order's tie-break)."""
    weight: Counter = Counter()
    pos: dict[str, list[float]] = {}
    for s, w in data.items():
        first: dict[str, int] = {}
        last: dict[str, int] = {}
        for i, x in enumerate(s):
            first.setdefault(x, i)
            last[x] = i
        for x in first:
            pos.setdefault(x, []).append(first[x] / max(1, len(s)))
            for y in first:
                if x != y and first[x] < last[y]:
                    weight[(x, y)] += w
    labels = sorted(pos)
    return labels, weight, {x: float(np.mean(v)) for x, v in pos.items()}


#: At most this many first-label sets (down-sets of the precedence graph) are tried per node.
MAX_CUTS = 128


def _down_sets(labels: list[str], edges: list[tuple[str, str]], position: dict[str, float], limit: int = MAX_CUTS) -> list[frozenset]:
    """The label sets that precede the rest in every sentence: the down-sets (order ideals) of
    the condensation of the precedence graph (its strongly connected components, scipy's
    csgraph), neither empty nor all. Enumerated breadth-first from both ends (adding a minimal
    component to a down-set, removing a maximal one from an up-set's complement) until
    ``limit``; ordered by size, then by mean position."""
    index = {x: i for i, x in enumerate(labels)}
    rows = [index[a] for a, _ in edges]
    cols = [index[b] for _, b in edges]
    graph = csr_matrix((np.ones(len(edges)), (rows, cols)), shape=(len(labels), len(labels)))
    n_comp, comp_of = connected_components(graph, directed=True, connection="strong")
    if n_comp < 2:
        return []
    comps: list[frozenset] = [frozenset(x for x, c in zip(labels, comp_of) if c == k) for k in range(n_comp)]
    pred: dict[int, set[int]] = {c: set() for c in range(n_comp)}
    succ: dict[int, set[int]] = {c: set() for c in range(n_comp)}
    for a, b in edges:
        ca, cb = int(comp_of[index[a]]), int(comp_of[index[b]])
        if ca != cb:
            pred[cb].add(ca)
            succ[ca].add(cb)
    everything = frozenset(range(n_comp))
    found: set[frozenset] = set()
    low, high = [frozenset()], [everything]
    while (low or high) and len(found) < limit:
        nxt_low = []
        for ideal in low:
            for c in sorted(everything - ideal):
                if pred[c] <= ideal:
                    grown = ideal | {c}
                    if grown != everything and grown not in found and len(found) < limit:
                        found.add(grown)
                        nxt_low.append(grown)
        nxt_high = []
        for ideal in high:
            for c in sorted(ideal):
                if not succ[c] & ideal:
                    shrunk = ideal - {c}
                    if shrunk and shrunk not in found and len(found) < limit:
                        found.add(shrunk)
                        nxt_high.append(shrunk)
        low, high = nxt_low, nxt_high
    sets = [frozenset(x for c in ideal for x in comps[c]) for ideal in found]
    return sorted(sets, key=lambda s: (len(s), sum(position[x] for x in s) / len(s), sorted(s)))


def _cut_by_labels(s: Sentence, first_set: frozenset) -> tuple[Sentence, Sentence] | None:
    """``s`` as (prefix of ``first_set`` labels, rest), or None if a first-set label follows the cut."""
    i = 0
    while i < len(s) and s[i] in first_set:
        i += 1
    if any(x in first_set for x in s[i:]):
        return None
    return s[:i], s[i:]


def _label_cuts(data: Counter, max_deviation: float) -> tuple[list[frozenset], list[frozenset]]:
    """First-label sets of the exact precedence cuts, and of the robust ones: those of the
    graph without minority orders (``x -> y`` in at most ``max_deviation`` of the weight and
    less often than ``y -> x``)."""
    labels, weight, position = _precedence(data)
    if len(labels) < 2:
        return [], []
    n = sum(data.values())
    exact_edges = list(weight)
    robust_edges = [(a, b) for a, b in weight if not (weight[(a, b)] <= max_deviation * n and weight[(a, b)] < weight.get((b, a), 0))]

    exact = _down_sets(labels, exact_edges, position)
    if len(robust_edges) == len(exact_edges):
        return exact, []
    known = set(exact)
    return exact, [c for c in _down_sets(labels, robust_edges, position) if c not in known]


# --------------------------------------------------------------------------------------
# Repeats


def _segmentations(s: Sentence, units: set[Sentence], lengths: list[int]) -> list[Sentence] | None:
    """The unique segmentation of ``s`` into ``units``, or None (none, or more than one)."""
    n = len(s)
    ways = [0] * (n + 1)
    back: list[int] = [-1] * (n + 1)
    ways[0] = 1
    for i in range(1, n + 1):
        for L in lengths:
            if L <= i and ways[i - L] and s[i - L : i] in units:
                ways[i] = min(2, ways[i] + ways[i - L])
                back[i] = i - L
    if ways[n] != 1:
        return None
    out, i = [], n
    while i > 0:
        out.append(s[back[i] : i])
        i = back[i]
    return out[::-1]


def _primitive(data: Counter) -> set[Sentence]:
    """The sentences that are no concatenation of two or more (shorter) sentences of ``data``."""
    present = set(data)
    lengths = sorted({len(s) for s in present})
    out = set()
    for s in present:
        n = len(s)
        reach = [False] * (n + 1)
        reach[0] = True
        for i in range(1, n + 1):
            reach[i] = any(L < n and L <= i and reach[i - L] and s[i - L : i] in present for L in lengths)
        if not reach[n]:
            out.add(s)
    return out


def _repeat_units(data: Counter) -> list[set[Sentence]]:
    """Candidate unit languages: fixed-length chunks, and the primitive sentences."""
    lens = {len(s) for s in data}
    out: list[set[Sentence]] = []
    for L in range(1, min(lens) + 1):
        if all(n % L == 0 for n in lens) and max(lens) // L >= 2:
            out.append({s[i : i + L] for s in data for i in range(0, len(s), L)})
    prim = _primitive(data)
    if prim and len(prim) < len(data) and prim not in out:
        out.append(prim)
    return out


# --------------------------------------------------------------------------------------
# Induction


@dataclass
class _Plan:
    """A candidate explanation of a set of sentences: its BIC ``score``, a tie-break
    ``priority`` (lower first) and ``build()``, which makes its nodes and returns the top id."""

    score: float
    priority: int
    build: Callable[[], str]


class _Inducer:
    def __init__(self, config: InductionConfig, labels: set[str]) -> None:
        self.config = config
        self.b = _Builder(labels)
        self.memo: dict[frozenset, str] = {}
        self.deviations: set[tuple[str, str]] = set()  # (Or id, branch id) of kept-apart deviants

    def _pen(self, k: float, n: float) -> float:
        return self.config.penalty * 0.5 * k * math.log(max(n, 2))

    def induce(self, data: Counter) -> str:
        key = frozenset(data.items())
        if key not in self.memo:
            self.memo[key] = self._induce(data)
        return self.memo[key]

    def _induce(self, data: Counter) -> str:
        if len(data) == 1:
            return self.b.sequence(next(iter(data)))
        if () in data:  # the skip branch first: what remains is induced on its own, so options nest
            rest = Counter({s: w for s, w in data.items() if s})
            return self.b.or_([self.b.empty(), self.induce(rest)], [data[()], sum(rest.values())])
        n = sum(data.values())
        memo_score = _loglik(data) - self._pen(len(data) - 1, n)
        plans = self._plans(data, n, memo_score)
        if not plans:
            return self._alternatives(data)
        best = max(plans, key=lambda p: (round(p.score, 9), -p.priority))
        return best.build()

    def _alternatives(self, data: Counter) -> str:
        sentences = sorted(data)
        return self.b.or_([self.b.sequence(s) for s in sentences], [data[s] for s in sentences])

    # ---- plans ----------------------------------------------------------------------------

    def _plans(self, data: Counter, n: int, memo_score: float) -> list[_Plan]:
        """Every eligible plan for ``data`` (module docstring, plans 3-6)."""
        plans: list[_Plan] = []
        anchor = self._anchor_plan(data)
        if anchor is not None:
            plans.append(anchor)
        exact_cuts, robust_cuts = _label_cuts(data, self.config.max_deviation)
        plans += [p for p in (self._split_plan(data, n, cut) for cut in self._positional_cuts(data)) if p is not None]
        plans += [p for p in (self._split_plan(data, n, lambda s, c=c: _cut_by_labels(s, c)) for c in exact_cuts) if p is not None]
        repeat = self._repeat_plan(data, n, memo_score)
        if repeat is not None:
            plans.append(repeat)
        plans += self._robust_plans(data, n, memo_score, robust_cuts)
        return plans

    def _anchor_plan(self, data: Counter, n_log: float | None = None) -> _Plan | None:
        """Plan 3: slots between anchors, grouped by :func:`best_partition`; None without
        anchors or without a factorisation. ``n_log``: the sample size in the penalty."""
        sentences = sorted(data)
        anchors = find_anchors(sentences)
        if not anchors:
            return None
        rows = [_split_at_anchors(s, anchors) for s in sentences]
        weights = [data[s] for s in sentences]
        groups, score = _best_partition(rows, weights, self.config.penalty, n_log)
        if len(groups) == 1:
            return None

        def build() -> str:
            children: list[str] = []
            for a, b in groups:
                sub: Counter = Counter()
                for row, w in zip(rows, weights):
                    seq: list[str] = []
                    for slot in range(a, b + 1):
                        seq.extend(row[slot])
                        if slot < b:
                            seq.append(anchors[slot])
                    sub[tuple(seq)] += w
                children.append(self.induce(sub))
                if b < len(anchors):
                    children.append(self.b.terminal(anchors[b]))
            return self.b.and_(children)

        return _Plan(score, 0, build)

    @staticmethod
    def _positional_cuts(data: Counter) -> list[Callable[[Sentence], tuple[Sentence, Sentence]]]:
        """Cuts at each fixed position from the start, and (lengths differing) from the end."""
        shortest = min(len(s) for s in data)
        same_length = len({len(s) for s in data}) == 1
        cuts: list[Callable] = [lambda s, c=c: (s[:c], s[c:]) for c in range(1, shortest)]
        if not same_length:
            cuts += [lambda s, c=c: (s[: len(s) - c], s[len(s) - c :]) for c in range(1, shortest)]
        return cuts

    def _split_rows(self, data: Counter, cut) -> tuple[Counter, Counter, Counter] | None:
        """``(prefixes, suffixes, pairs)`` of a cut, or None if a sentence does not conform."""
        pre, suf, pairs = Counter(), Counter(), Counter()
        for s, w in data.items():
            parts = cut(s)
            if parts is None:
                return None
            pre[parts[0]] += w
            suf[parts[1]] += w
            pairs[parts] += w
        return pre, suf, pairs

    def _split_score(self, pre: Counter, suf: Counter, pairs: Counter, n_log: float) -> tuple[float, float]:
        """BIC of prefix and suffix chosen independently, and jointly (contingency table)."""
        indep = _loglik(pre) + _loglik(suf) - self._pen(len(pre) - 1 + len(suf) - 1, n_log)
        joint = _loglik(pairs) - joint_cost(len(pre) * len(suf), len(pairs), n_log, self.config.penalty)
        return indep, joint

    def _split_plan(self, data: Counter, n_log: float, cut) -> _Plan | None:
        """Plan 4: prefix and suffix of ``cut`` chosen independently, if every sentence conforms,
        both parts are real and independence beats the joint table."""
        rows = self._split_rows(data, cut)
        if rows is None:
            return None
        pre, suf, pairs = rows
        if (len(pre) < 2 and len(suf) < 2) or set(pre) == {()} or set(suf) == {()}:
            return None
        indep, joint = self._split_score(pre, suf, pairs, n_log)
        if indep <= joint + 1e-9:
            return None
        return _Plan(indep, 1, lambda: self.b.and_([self.induce(pre), self.induce(suf)]))

    def _repeat_plan(self, data: Counter, n: float, memo_score: float) -> _Plan | None:
        """Plan 5: the best-scoring unit language that segments every sentence uniquely, with
        some sentence of two units or more, if it scores at least the alternatives'."""
        best: tuple[float, Counter, Counter] | None = None
        for units in _repeat_units(data):
            lengths = sorted({len(u) for u in units})
            counts, pooled = Counter(), Counter()
            for s, w in data.items():
                seg = _segmentations(s, units, lengths)
                if seg is None:
                    break
                counts[len(seg)] += w
                for u in seg:
                    pooled[u] += w
            else:
                if max(counts) < 2:
                    continue
                score = _loglik(counts) + _loglik(pooled) - self._pen(len(counts) - 1 + len(pooled) - 1, n)
                if score >= memo_score - 1e-9 and (best is None or score > best[0] + 1e-9):
                    best = (score, counts, pooled)
        if best is None:
            return None
        score, counts, pooled = best

        def build() -> str:
            unit = self.induce(pooled)
            ks = sorted(counts)
            return self.b.or_([self.b.and_([unit] * k) for k in ks], [counts[k] for k in ks])

        return _Plan(score, 2, build)

    def _robust_plans(self, data: Counter, n: float, memo_score: float, robust_cuts: list[frozenset]) -> list[_Plan]:
        """Plan 6: a structured core and its deviants verbatim (module docstring)."""
        cores: list[tuple[Counter, Counter, Callable[[Counter], _Plan | None]]] = []
        found = _robust_anchors(data, self.config.max_deviation)
        if found is not None:
            _, core, deviants = found
            cores.append((core, deviants, lambda c: self._anchor_plan(c, n_log=n)))
        for first in robust_cuts:
            core = Counter({s: w for s, w in data.items() if _cut_by_labels(s, first) is not None})
            deviants = Counter({s: w for s, w in data.items() if s not in core})
            if deviants and len(core) >= 2 and sum(deviants.values()) <= self.config.max_deviation * n:
                cores.append((core, deviants, lambda c, f=first: self._split_plan(c, n, lambda s: _cut_by_labels(s, f))))
        plans = []
        for core, deviants, plan_of in cores:
            plan = plan_of(core)
            if plan is None:
                continue
            n_core, n_dev = sum(core.values()), sum(deviants.values())
            mix = n_core * math.log(n_core / n) + n_dev * math.log(n_dev / n)
            score = mix + plan.score + _loglik(deviants) - self._pen(1 + len(deviants) - 1, n)
            if score > memo_score + 1e-9:
                plans.append(_Plan(score, 3, lambda p=plan, d=deviants, c=n_core: self._with_deviants(p, d, c)))
        return plans

    def _with_deviants(self, core_plan: _Plan, deviants: Counter, n_core: int) -> str:
        """Build Or(core, deviants verbatim) and remember the deviation branch."""
        core = core_plan.build()
        dev = self._alternatives(deviants)
        node = self.b.or_([core, dev], [n_core, sum(deviants.values())])
        if self.b.nodes[node].kind == "or" and dev in self.b.nodes[node].children:
            self.deviations.add((node, dev))
        return node


# --------------------------------------------------------------------------------------
# Lossless passes (each returns what it renamed: old id -> new id)


def _merge_or_nodes(nodes: dict[str, Node], root: str, penalty: float) -> tuple[dict[str, Node], str, dict[str, str]]:
    """Merge Or-nodes with the same branches when one distribution explains them (BIC)."""
    renamed: dict[str, str] = {}
    while True:
        by_branches: dict[frozenset, list[Node]] = {}
        for node in nodes.values():
            if node.kind == "or":
                by_branches.setdefault(frozenset(node.children), []).append(node)
        merge = None
        for group in by_branches.values():
            if len(group) < 2:
                continue
            a, b = group[0], group[1]
            ca, cb = dict(zip(a.children, a.counts)), dict(zip(b.children, b.counts))
            keys = sorted(ca)
            pooled = Counter({k: ca[k] + cb[k] for k in keys})
            n = sum(pooled.values())
            separate = _loglik(Counter(ca)) + _loglik(Counter(cb)) - penalty * 0.5 * 2 * (len(keys) - 1) * math.log(n)
            joint = sum(
                c[k] * math.log(pooled[k] / n) for c in (ca, cb) for k in keys
            ) - penalty * 0.5 * (len(keys) - 1) * math.log(n)
            if joint >= separate:
                merge = (a, b, pooled)
                break
        if merge is None:
            return nodes, root, renamed
        a, b, pooled = merge
        items = sorted(pooled.items(), key=lambda kv: (-kv[1], kv[0]))
        nodes = dict(nodes)
        nodes[a.id] = Node(id=a.id, kind="or", children=tuple(k for k, _ in items), counts=tuple(v for _, v in items))
        del nodes[b.id]
        nodes = {k: _replace_child(v, b.id, a.id) for k, v in nodes.items()}
        renamed = {k: (a.id if v == b.id else v) for k, v in renamed.items()}
        renamed[b.id] = a.id
        root = a.id if root == b.id else root


def _replace_child(node: Node, old: str, new: str) -> Node:
    if old not in node.children:
        return node
    return Node(node.id, node.kind, tuple(new if c == old else c for c in node.children), node.counts, node.label)


def _chunk_digrams(nodes: dict[str, Node], fresh: Callable[[str], str]) -> dict[str, Node]:
    """Sequitur-style: a digram seen twice in And-node children becomes a shared And-node."""
    nodes = dict(nodes)
    while True:
        seen: Counter = Counter()
        for node in nodes.values():
            if node.kind == "and" and len(node.children) > 2:
                i, ch = 0, node.children
                while i < len(ch) - 1:
                    seen[(ch[i], ch[i + 1])] += 1
                    i += 2 if ch[i] == ch[i + 1] else 1
        repeated = [d for d, c in seen.items() if c >= 2 and END not in d]
        if not repeated:
            return nodes
        digram = max(repeated, key=lambda d: (seen[d], d))
        existing = [n.id for n in nodes.values() if n.kind == "and" and n.children == digram]
        if existing:
            new_id = existing[0]
        else:
            new_id = fresh("SUB")
            nodes[new_id] = Node(id=new_id, kind="and", children=digram)
        for nid, node in list(nodes.items()):
            if node.kind != "and" or nid == new_id or len(node.children) < 3:
                continue
            out, i, ch = [], 0, node.children
            while i < len(ch):
                if i < len(ch) - 1 and (ch[i], ch[i + 1]) == digram:
                    out.append(new_id)
                    i += 2
                else:
                    out.append(ch[i])
                    i += 1
            nodes[nid] = Node(nid, "and", tuple(out))


def _canonicalize(nodes: dict[str, Node], root: str) -> tuple[dict[str, Node], str, dict[str, str]]:
    """Hash-cons after merges: equal And-nodes become one, an Or's equal branches add up."""
    renamed: dict[str, str] = {}
    while True:
        by_key: dict[tuple, str] = {}
        alias: dict[str, str] = {}
        for nid in sorted(nodes):
            node = nodes[nid]
            if node.kind == "terminal":
                continue
            key = (node.kind, node.children, node.counts)
            if key in by_key:
                alias[nid] = by_key[key]
            else:
                by_key[key] = nid
        fixed = {}
        for nid, node in nodes.items():
            if nid in alias:
                continue
            kids = tuple(alias.get(c, c) for c in node.children)
            if node.kind == "or" and len(set(kids)) < len(kids):
                summed: dict[str, int] = {}
                for c, n in zip(kids, node.counts):
                    summed[c] = summed.get(c, 0) + n
                node = Node(nid, "or", tuple(summed), tuple(summed.values()))
            else:
                node = Node(nid, node.kind, kids, node.counts, node.label)
            fixed[nid] = node
        root = alias.get(root, root)
        renamed = {k: alias.get(v, v) for k, v in renamed.items()} | alias
        if not alias and fixed == nodes:
            return fixed, root, renamed
        nodes = fixed


def _prune(nodes: dict[str, Node], root: str) -> dict[str, Node]:
    keep, stack = set(), [root]
    while stack:
        nid = stack.pop()
        if nid in keep:
            continue
        keep.add(nid)
        stack.extend(nodes[nid].children)
    return {k: v for k, v in nodes.items() if k in keep}


# --------------------------------------------------------------------------------------
# Entry points


def _check_sequences(sequences) -> None:
    if not sequences:
        raise ValueError("no sequences to induce a grammar from")
    for seq in sequences:
        if END in seq:
            raise ValueError(f"sequences must not contain the end symbol {END!r}")
        for label in seq:
            if not isinstance(label, str) or not label:
                raise ValueError(f"action labels must be non-empty strings, got {label!r}")


def _induce_once(sentences: list[Sentence], config: InductionConfig) -> tuple[AOG, set[tuple[str, str]]]:
    """One induction of the sentences (without END): the graph and its deviation branches."""
    labels = {x for s in sentences for x in s}
    data = Counter(s + (END,) for s in sentences)
    inducer = _Inducer(config, labels)
    root = inducer.induce(data)
    nodes, root, merged = _merge_or_nodes(inducer.b.nodes, root, config.penalty)
    nodes, root, aliased = _canonicalize(nodes, root)

    def rename(nid: str) -> str:
        return aliased.get(merged.get(nid, nid), merged.get(nid, nid))

    deviations = {(rename(o), rename(c)) for o, c in inducer.deviations}
    reserved = inducer.b.reserved | set(nodes)

    def fresh(prefix: str) -> str:
        i = 1
        while f"{prefix}{i}" in reserved:
            i += 1
        reserved.add(f"{prefix}{i}")
        return f"{prefix}{i}"

    nodes = _chunk_digrams(_prune(nodes, root), fresh)
    nodes = _prune(nodes, root)
    # the root gets a stable, readable name that is no label: S (or S1, S2, ...)
    root_id = "S" if "S" not in inducer.b.reserved else fresh("S")
    root_node = nodes.pop(root)
    if root_node.kind != "and":  # e.g. an Or over whole sentences: wrap it
        nodes[root] = root_node
        root_node = Node(root_id, "and", (root,))
    else:
        deviations = {(root_id if o == root else o, c) for o, c in deviations}
    nodes = {k: _replace_child(v, root, root_id) for k, v in nodes.items()}
    nodes[root_id] = Node(root_id, root_node.kind, root_node.children, root_node.counts, root_node.label)
    deviations = {(o, c) for o, c in deviations if o in nodes and c in nodes[o].children}
    return AOG(root=root_id, nodes=nodes), deviations


def _spans(aog: AOG) -> dict[str, tuple[int, int]]:
    """``(shortest, longest)`` yield length of every node (the graph is acyclic)."""
    span: dict[str, tuple[int, int]] = {}

    def visit(nid: str) -> tuple[int, int]:
        if nid not in span:
            node = aog.nodes[nid]
            kids = [visit(c) for c in node.children]
            if node.kind == "terminal":
                span[nid] = (1, 1)
            elif node.kind == "and":
                span[nid] = (sum(k[0] for k in kids), sum(k[1] for k in kids))
            else:
                span[nid] = (min(k[0] for k in kids), max(k[1] for k in kids))
        return span[nid]

    for nid in aog.nodes:
        visit(nid)
    return span


def _derives(aog: AOG, tokens: Sentence, banned: set[tuple[str, str]], span: dict[str, tuple[int, int]]) -> bool:
    """Whether the graph yields ``tokens`` without taking a ``banned`` (Or id, branch) edge."""
    from functools import lru_cache

    @lru_cache(maxsize=None)
    def full(nid: str, i: int, j: int) -> bool:
        lo, hi = span[nid]
        if not lo <= j - i <= hi:
            return False
        node = aog.nodes[nid]
        if node.kind == "terminal":
            return tokens[i] == node.label
        if node.kind == "or":
            return any(full(c, i, j) for c in node.children if (nid, c) not in banned)
        return seq(nid, 0, i, j)

    @lru_cache(maxsize=None)
    def seq(nid: str, k: int, i: int, j: int) -> bool:
        kids = aog.nodes[nid].children
        if k == len(kids):
            return i == j
        lo, hi = span[kids[k]]
        return any(full(kids[k], i, m) and seq(nid, k + 1, m, j) for m in range(i + lo, min(j, i + hi) + 1))

    return full(aog.root, 0, len(tokens))


def induce_grammar(sequences: list[list[str]] | list[Sentence], config: InductionConfig = InductionConfig()) -> Induction:
    """Induce a T-AOG (module docstring for the algorithm) and say which demonstrations deviate.

    A sequence *deviates* when the graph yields it only through a deviation branch (plan 6).
    With ``config.min_support > 0``, deviating sequences rarer than that share of all sequences
    are set aside and the graph is induced again without them (until none is set aside; never
    all of them).

    Parameters
    ----------
    sequences : list of sequences of str
        One label sequence per demonstration, without :data:`END` (it is appended here).
        Labels are any non-empty strings.

    Raises
    ------
    ValueError
        No sequences, :data:`END` among the labels, or an empty or non-string label.
    """
    _check_sequences(sequences)
    sentences = [tuple(s) for s in sequences]
    keep = list(range(len(sentences)))
    set_aside: list[int] = []
    while True:
        aog, deviations = _induce_once([sentences[i] for i in keep], config)
        core: dict[Sentence, bool] = {}  # whether the graph yields a sentence without a deviation branch
        if deviations:
            span = _spans(aog)
            for i in keep:
                if sentences[i] not in core:
                    core[sentences[i]] = _derives(aog, sentences[i] + (END,), deviations, span)
        deviating = [i for i in keep if not core.get(sentences[i], True)]
        if config.min_support <= 0 or not deviating:
            break
        share = Counter(sentences[i] for i in deviating)
        drop = {i for i in deviating if share[sentences[i]] < config.min_support * len(sentences)}
        if not drop or len(drop) == len(keep):
            break
        set_aside += sorted(drop)
        keep = [i for i in keep if i not in drop]
    return Induction(aog=aog, deviating=tuple(deviating), set_aside=tuple(sorted(set_aside)))


def induce(sequences: list[list[str]] | list[Sentence], config: InductionConfig = InductionConfig()) -> AOG:
    """Induce a T-AOG from action-label sequences (module docstring for the algorithm).

    Parameters
    ----------
    sequences : list of sequences of str
        One label sequence per demonstration, without :data:`END` (it is appended here).

    Returns
    -------
    AOG
        Root id ``"S"`` (an And-node ending in :data:`END`; another name if ``"S"`` is a
        label), nodes with MLE counts.
    """
    return induce_grammar(sequences, config).aog


def memorising_baseline(sequences: list[list[str]] | list[Sentence]) -> AOG:
    """The memorising baseline: an Or-node over the distinct sequences, MLE counts, then END.

    No generalisation at all: what :func:`induce` is compared against (``teleop learn
    --holdout``, ``bench/induction.py``).
    """
    _check_sequences(sequences)
    sentences = [tuple(s) for s in sequences]
    inducer = _Inducer(InductionConfig(), {x for s in sentences for x in s})
    data = Counter(sentences)
    body = inducer._alternatives(data)
    root_id = "S" if "S" not in inducer.b.reserved else inducer.b.fresh("S")
    nodes = dict(inducer.b.nodes)
    end = inducer.b.terminal(END)
    nodes[end] = inducer.b.nodes[end]
    children = (body, end) if inducer.b.nodes[body].children or inducer.b.nodes[body].kind != "and" else (end,)
    nodes[root_id] = Node(root_id, "and", children)
    return AOG(root=root_id, nodes=_prune(nodes, root_id))


def parse_graph(aog: AOG, choose) -> tuple[list[str], float]:
    """A parse graph: ``choose(node) -> branch index`` at every Or-node occurrence; returns its
    actions (without END) and its probability, the product of the chosen branch probabilities."""
    prob = 1.0
    out: list[str] = []

    def walk(nid: str) -> None:
        nonlocal prob
        node = aog.nodes[nid]
        if node.kind == "terminal":
            out.append(node.label)
        elif node.kind == "and":
            for c in node.children:
                walk(c)
        else:
            i = choose(node)
            prob *= node.probabilities[i]
            walk(node.children[i])

    walk(aog.root)
    return [a for a in out if a != END], prob


def most_probable_parse(aog: AOG) -> tuple[list[str], float]:
    """The most probable parse graph's actions (without END) and its probability.

    Every Or-node occurrence chooses independently and the parse graph's probability is the
    product of the choices, so the best branch at each occurrence gives the best parse graph.
    """
    return parse_graph(aog, lambda node: max(range(len(node.children)), key=lambda k: node.counts[k]))


def sample_parse(aog: AOG, rng) -> list[str]:
    """A parse graph sampled by the Or-branch probabilities (``rng``: ``random.Random`` or
    ``numpy.random.Generator``); its actions without END."""

    def draw(node: Node) -> int:
        u, acc = rng.random(), 0.0
        for i, p in enumerate(node.probabilities):
            acc += p
            if u < acc:
                return i
        return len(node.children) - 1

    return parse_graph(aog, draw)[0]
