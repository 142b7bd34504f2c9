"""T-AOG induction from action-label sequences (the paper's Section IV-A).

The And-Or graph is induced, never written by hand: the same code gives a different graph
for differently ordered demonstrations. Every demonstration is a "sentence" of action labels
followed by the explicit end-of-task symbol :data:`END`. The procedure combines two classic
ideas of unsupervised grammar induction:

1. **Alignment into slots** (van Zaanen's Alignment-Based Learning, the alignment step of
   ADIOS, Solan et al. 2005): *anchors* are the labels that occur exactly once in every
   sentence and in the same relative order in all of them (e.g. "fold the bottom up", and
   always :data:`END`). Anchors cut every sentence into the same number of slots; the parts
   of different sentences that fill one slot are substitutable in the same context.
2. **And-Or fragments accepted by likelihood gain** (Tu, Pavlovskaia and Zhu, "Unsupervised
   structure learning of stochastic And-Or grammars", NIPS 2013): a set of sentences is
   written as an And-node over independent Or-nodes only if the data support the
   factorisation. We score every partition of the slots into contiguous groups by BIC:
   ``log L - 0.5 * k * log N``, where ``L`` is the likelihood of the sentences when the groups
   are chosen independently (each group's content by its MLE frequencies) and ``k`` the
   number of free parameters. Independent groups become siblings under an And-node, a group
   that varies becomes an Or-node over its fillers (recursively induced), an empty filler is
   the empty And-node (an optional step). The same test splits a set of equally long
   sentences at a cut position (Tu et al.'s bicluster: prefixes x suffixes), which finds
   ``T T`` in ``ab ab | ab ba | ba ab | ba ba``. Where no factorisation is supported the
   sentences stay alternatives of one Or-node (exact, nothing generalised).

Then two lossless passes: Or-nodes with the same branches whose branch frequencies pass the
same BIC homogeneity test are merged (a sub-task reused in several places, e.g. the same
"sleeve" Or-node for both sides); and recurring sub-sequences (a digram seen at least twice
in the And-nodes' children, Sequitur-style, Nevill-Manning and Witten 1997) become shared
And-nodes.

Or-branch probabilities are the MLE counts of Section IV-A-4:
``p(v -> v_i) = #(v -> v_i) / sum_j #(v -> v_j)``. Each node keeps its integer counts.

The graph is acyclic (every node's language is finite), which :mod:`learner.pcfg` relies on
for exact prefix probabilities.
"""

from __future__ import annotations

import itertools
import math
from collections import Counter
from dataclasses import dataclass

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
    """Knobs of :func:`induce`. ``penalty`` scales the BIC parameter cost (1 = plain BIC)."""

    penalty: float = 1.0


class _Builder:
    """Creates nodes with hash-consing, so equal sub-graphs are one node."""

    def __init__(self) -> None:
        self.nodes: dict[str, Node] = {}
        self._by_key: dict[tuple, str] = {}
        self._n = {"and": 0, "or": 0}

    def _add(self, key: tuple, kind: str, **fields) -> str:
        if key in self._by_key:
            return self._by_key[key]
        if kind == "terminal":
            node_id = fields["label"]
        elif kind == "and" and not fields["children"]:
            node_id = "EMPTY"  # the empty sequence: the "skip" branch of an optional step
        else:
            self._n[kind] += 1
            node_id = f"{kind.upper()}{self._n[kind]}"
        self.nodes[node_id] = Node(id=node_id, kind=kind, **fields)
        self._by_key[key] = node_id
        return node_id

    def terminal(self, label: str) -> str:
        return self._add(("t", label), "terminal", label=label)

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
        return self.and_([self.terminal(s) for s in sentence])


# --------------------------------------------------------------------------------------
# Scoring


def _loglik(counter: Counter) -> float:
    n = sum(counter.values())
    return sum(c * math.log(c / n) for c in counter.values())


def _bic_of_groups(rows: list[tuple[Sentence, ...]], weights: list[int], groups: list[tuple[int, int]], penalty: float) -> float:
    """BIC of choosing each group of slots independently (slots ``a..b`` inclusive)."""
    n = sum(weights)
    ll, k = 0.0, 0
    for a, b in groups:
        marginal: Counter = Counter()
        for row, w in zip(rows, weights):
            marginal[row[a : b + 1]] += w
        ll += _loglik(marginal)
        # a group's free parameters: one per cell of the product of its slots' supports
        # (the contingency-table count; unseen combinations are not free zeros)
        cells = math.prod(len({row[s] for row in rows}) for s in range(a, b + 1))
        k += cells - 1
    return ll - penalty * 0.5 * k * math.log(max(n, 2))


def best_partition(rows: list[tuple[Sentence, ...]], weights: list[int], penalty: float) -> list[tuple[int, int]]:
    """The contiguous grouping of slots with the best BIC (ties: more groups).

    The score is a sum over groups, so dynamic programming over the last group's start finds
    the best of all ``2^(slots-1)`` groupings in O(slots^2) group evaluations.
    """
    n_slots = len(rows[0])
    best: list[tuple[float, int, list[tuple[int, int]]]] = [(0.0, 0, [])]
    for end in range(1, n_slots + 1):
        candidates = []
        for start in range(end):
            score0, count0, groups0 = best[start]
            score = score0 + _bic_of_groups(rows, weights, [(start, end - 1)], penalty)
            candidates.append((round(score, 9), count0 + 1, groups0 + [(start, end - 1)]))
        best.append(max(candidates, key=lambda c: (c[0], c[1])))
    return best[n_slots][2]


# --------------------------------------------------------------------------------------
# Induction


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


def _split_at_anchors(sentence: Sentence, anchors: list[str]) -> tuple[Sentence, ...]:
    slots, start = [], 0
    for a in anchors:
        i = sentence.index(a)
        slots.append(sentence[start:i])
        start = i + 1
    slots.append(sentence[start:])
    return tuple(slots)


class _Inducer:
    def __init__(self, config: InductionConfig) -> None:
        self.config = config
        self.b = _Builder()

    def induce(self, data: Counter) -> str:
        if len(data) == 1:
            return self.b.sequence(next(iter(data)))
        node = self._by_anchors(data)
        if node is None:
            node = self._by_cut(data)
        if node is None:  # no supported factorisation: the sentences are alternatives
            sentences = sorted(data)
            return self.b.or_([self.b.sequence(s) for s in sentences], [data[s] for s in sentences])
        return node

    def _by_anchors(self, data: Counter) -> str | None:
        sentences = sorted(data)
        anchors = find_anchors(sentences)
        if not anchors:
            return None
        rows = [_split_at_anchors(s, anchors) for s in sentences]
        weights = [data[s] for s in sentences]
        n_slots = len(anchors) + 1
        best = best_partition(rows, weights, self.config.penalty)
        if len(best) == 1:
            return None
        children: list[str] = []
        for gi, (a, b) in enumerate(best):
            sub: Counter = Counter()
            for row, w in zip(rows, weights):
                seq: list[str] = []
                for slot in range(a, b + 1):
                    seq.extend(row[slot])
                    if slot < b:
                        seq.append(anchors[slot])
                sub[tuple(seq)] += w
            children.append(self.induce(sub))
            if b < n_slots - 1:
                children.append(self.b.terminal(anchors[b]))
        return self.b.and_(children)

    def _by_cut(self, data: Counter) -> str | None:
        lengths = {len(s) for s in data}
        if len(lengths) != 1 or min(lengths) < 2:
            return None
        (n,) = lengths
        sentences = sorted(data)
        weights = [data[s] for s in sentences]
        best_cut, best_score = None, -math.inf
        for cut in range(1, n):
            rows = [(s[:cut], s[cut:]) for s in sentences]
            saturated = _bic_of_groups(rows, weights, [(0, 1)], self.config.penalty)
            score = _bic_of_groups(rows, weights, [(0, 0), (1, 1)], self.config.penalty)
            if score <= saturated + 1e-9:
                continue
            if score > best_score + 1e-9:
                best_cut, best_score = cut, score
        if best_cut is None:
            return None
        left, right = Counter(), Counter()
        for s, w in zip(sentences, weights):
            left[s[:best_cut]] += w
            right[s[best_cut:]] += w
        return self.b.and_([self.induce(left), self.induce(right)])


def _merge_or_nodes(nodes: dict[str, Node], root: str, penalty: float) -> tuple[dict[str, Node], str]:
    """Merge Or-nodes with the same branches when one distribution explains them (BIC)."""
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
            return nodes, root
        a, b, pooled = merge
        items = sorted(pooled.items(), key=lambda kv: (-kv[1], kv[0]))
        nodes = dict(nodes)
        nodes[a.id] = Node(id=a.id, kind="or", children=tuple(k for k, _ in items), counts=tuple(v for _, v in items))
        del nodes[b.id]
        nodes = {k: _replace_child(v, b.id, a.id) for k, v in nodes.items()}
        root = a.id if root == b.id else root


def _replace_child(node: Node, old: str, new: str) -> Node:
    if old not in node.children:
        return node
    return Node(node.id, node.kind, tuple(new if c == old else c for c in node.children), node.counts, node.label)


def _chunk_digrams(nodes: dict[str, Node]) -> dict[str, Node]:
    """Sequitur-style: a digram seen twice in And-node children becomes a shared And-node."""
    nodes = dict(nodes)
    n_new = 0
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
            n_new += 1
            new_id = f"SUB{n_new}"
            while new_id in nodes:
                n_new += 1
                new_id = f"SUB{n_new}"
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


def _canonicalize(nodes: dict[str, Node], root: str) -> tuple[dict[str, Node], str]:
    """Hash-cons after merges: equal And-nodes become one, an Or's equal branches add up."""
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
        if not alias and fixed == nodes:
            return fixed, root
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


def induce(sequences: list[list[str]] | list[Sentence], config: InductionConfig = InductionConfig()) -> AOG:
    """Induce a T-AOG from action-label sequences (module docstring for the algorithm).

    Parameters
    ----------
    sequences : list of sequences of str
        One label sequence per demonstration, without :data:`END` (it is appended here).

    Returns
    -------
    AOG
        Root id ``"S"`` (an And-node ending in :data:`END`), nodes with MLE counts.
    """
    if not sequences:
        raise ValueError("no sequences to induce a grammar from")
    for seq in sequences:
        if END in seq:
            raise ValueError(f"sequences must not contain the end symbol {END!r}")
    data = Counter(tuple(s) + (END,) for s in sequences)
    inducer = _Inducer(config)
    root = inducer.induce(data)
    nodes, root = _merge_or_nodes(inducer.b.nodes, root, config.penalty)
    nodes, root = _canonicalize(nodes, root)
    nodes = _chunk_digrams(_prune(nodes, root))
    nodes = _prune(nodes, root)
    # the root gets a stable, readable name
    root_node = nodes.pop(root)
    if root_node.kind != "and":  # e.g. an Or over whole sentences: wrap it
        nodes[root] = root_node
        root_node = Node("S", "and", (root,))
    nodes = {k: _replace_child(v, root, "S") for k, v in nodes.items()}
    nodes["S"] = Node("S", root_node.kind, root_node.children, root_node.counts, root_node.label)
    return AOG(root="S", nodes=nodes)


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
