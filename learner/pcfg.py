"""The T-AOG as a stochastic grammar: ``nltk.PCFG`` export, sequence probability, prediction.

Export (:func:`to_pcfg`). An And-node ``A -> c1 .. ck`` is one production with probability 1,
an Or-node one production per branch with its MLE probability, terminals are the quoted
action labels plus ``'<end>'``. NLTK's parsers do not handle empty productions, so optional
steps (Or-branches to the empty And-node) are eliminated the standard way: with ``z(X)`` the
probability that ``X`` yields nothing, each nonterminal ``X`` is replaced by its non-empty
version, conditioned on being non-empty, and every And production is expanded over which of
its nullable children are empty, weighted by ``z`` and ``1 - z``. The exported grammar gives
every action sequence the same probability as the AOG (the root always yields ``'<end>'``, so
it is never empty).

The grammar is built production by production (:func:`to_pcfg`), so any label string is a
terminal; the text form (:func:`to_pcfg_text`, kept in model.json) quotes each label as
``PCFG.fromstring`` reads it.

Sequence probability (:func:`sequence_probability`): the inside probability of the sequence
plus ``'<end>'`` on the AOG, summed over all its parses (exact also where a deviation branch
or a generalisation makes the graph ambiguous); for an unambiguous graph it equals the
probability of ``nltk.ViterbiParser``'s parse (:func:`viterbi_probability`).

Prediction (:func:`predict_next`), as in the paper (IV-A-3): the candidate next actions are
found by an Earley chart (NLTK's incremental chart parser with the plain top-down predictor:
stock ``EarleyChartParser`` drops predictions that start with a terminal at the end of the
input, docs/dependencies.md "nltk"), and each candidate's probability is the exact conditional

    P(next = x | w) = P_prefix(w x) / P_prefix(w)

where ``P_prefix(w)`` is the total probability of all complete sequences that start with
``w`` (Jelinek and Lafferty 1991; Stolcke 1995). It is computed on the acyclic AOG by
memoised inside/prefix recursions over the prefix's spans (``_PrefixProbability``), for all
next symbols ``x`` in one pass; every symbol with a positive probability must be among the
Earley chart's candidates (checked on every call). Because
every sentence ends with ``'<end>'`` exactly once, ``sum_x P(x | w) + P(<end> | w) = 1``
exactly: P(end) is the probability that the task is complete.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass
from functools import lru_cache

from teleop_aog.learner.aog import AOG, END
from teleop_aog.learner.errors import LearnerError


def _nullable(aog: AOG) -> dict[str, float]:
    """``z(X)``: probability that node X yields the empty sequence (acyclic, memoised)."""
    z: dict[str, float] = {}

    def visit(nid: str) -> float:
        if nid in z:
            return z[nid]
        node = aog.nodes[nid]
        if node.kind == "terminal":
            value = 0.0
        elif node.kind == "and":
            value = math.prod(visit(c) for c in node.children)
        else:
            value = sum(p * visit(c) for c, p in zip(node.children, node.probabilities))
        z[nid] = value
        return value

    for nid in aog.nodes:
        visit(nid)
    return z


def _rules(aog: AOG) -> list[tuple[str, tuple[tuple[bool, str], ...], float]]:
    """The empty-free productions (module docstring): ``(lhs, rhs, p)``, ``rhs`` a tuple of
    ``(is_terminal, symbol)``, the root's first, each left-hand side's probabilities summing to 1."""
    z = _nullable(aog)
    out: list[tuple[str, tuple[tuple[bool, str], ...], float]] = []

    def sym(nid: str) -> tuple[bool, str]:
        node = aog.nodes[nid]
        return (True, node.label) if node.kind == "terminal" else (False, nid)

    order = [aog.root] + sorted(n for n in aog.nodes if n != aog.root)
    for nid in order:
        node = aog.nodes[nid]
        if node.kind == "terminal" or z[nid] >= 1.0 - 1e-12:
            continue
        rules: dict[tuple[tuple[bool, str], ...], float] = {}
        if node.kind == "or":
            for c, p in zip(node.children, node.probabilities):
                if z[c] < 1.0 - 1e-12:
                    rhs = (sym(c),)
                    rules[rhs] = rules.get(rhs, 0.0) + p * (1 - z[c]) / (1 - z[nid])
        else:
            kids = [c for c in node.children if z[c] < 1.0 - 1e-12]  # always-empty ones vanish
            nullable = [i for i, c in enumerate(kids) if z[c] > 0.0]
            for empties in itertools.product((False, True), repeat=len(nullable)):
                empty = {i for i, e in zip(nullable, empties) if e}
                rhs = tuple(sym(c) for i, c in enumerate(kids) if i not in empty)
                if not rhs:
                    continue
                p = math.prod(z[kids[i]] if i in empty else 1 - z[kids[i]] for i in nullable) / (1 - z[nid])
                rules[rhs] = rules.get(rhs, 0.0) + p
        total = sum(rules.values())  # 1 up to rounding; renormalised so NLTK's checks pass
        for rhs, p in rules.items():
            if p > 0.0:
                out.append((nid, rhs, min(1.0, p / total)))
    return out


def _quote(label: str) -> str:
    """A terminal as ``PCFG.fromstring`` reads it: in single quotes, or double if it holds one."""
    if "'" not in label:
        return f"'{label}'"
    if '"' not in label:
        return f'"{label}"'
    return repr(label)  # both quote kinds: no fromstring form (to_pcfg needs no text)


def to_pcfg_text(aog: AOG) -> str:
    """The AOG as PCFG text for ``nltk.PCFG.fromstring`` (module docstring: empty-free).

    A label holding both ``'`` and ``"`` has no form ``fromstring`` reads; :func:`to_pcfg`
    builds the grammar from the AOG itself, for any label.
    """
    return "\n".join(
        f"{lhs} -> {' '.join(_quote(v) if t else v for t, v in rhs)} [{p!r}]" for lhs, rhs, p in _rules(aog)
    )


def to_pcfg(aog: AOG):
    """The AOG as an ``nltk.PCFG`` (start symbol = the root), built production by production,
    so every label string is a terminal as it is."""
    from nltk.grammar import PCFG, Nonterminal, ProbabilisticProduction

    productions = [
        ProbabilisticProduction(Nonterminal(lhs), [v if t else Nonterminal(v) for t, v in rhs], prob=p)
        for lhs, rhs, p in _rules(aog)
    ]
    return PCFG(Nonterminal(aog.root), productions)


def _check_known(aog: AOG, actions: list[str]) -> None:
    known = set(aog.terminals()) - {END}
    unknown = [a for a in actions if a not in known]
    if unknown:
        raise LearnerError(
            f"unknown action {unknown[0]!r}: the model has only seen {', '.join(sorted(known))}"
        )


def sequence_probability(aog: AOG, actions: list[str]) -> float:
    """P(actions, then end) under the T-AOG, exact: the inside probability summed over every
    parse (:class:`_PrefixProbability`). 0 if no parse exists.

    Raises LearnerError for an action the model never saw.
    """
    _check_known(aog, actions)
    tokens = tuple(actions) + (END,)
    return _PrefixProbability(aog, tokens).full(aog.root, 0, len(tokens))


def sequence_probabilities(aog: AOG, sequences) -> list[float]:
    """:func:`sequence_probability` of each sequence, 0 for one with an action the model never saw."""
    known = set(aog.terminals()) - {END}
    out = []
    for seq in sequences:
        tokens = tuple(seq) + (END,)
        out.append(_PrefixProbability(aog, tokens).full(aog.root, 0, len(tokens)) if set(seq) <= known else 0.0)
    return out


def viterbi_probability(aog: AOG, actions: list[str], grammar=None) -> float:
    """The probability of the best parse of ``actions`` then end by ``nltk.ViterbiParser`` on
    the exported grammar (``grammar``, built if not given); 0 if none. For an unambiguous
    graph it equals :func:`sequence_probability`."""
    from nltk import ViterbiParser

    _check_known(aog, actions)
    parser = ViterbiParser(grammar if grammar is not None else to_pcfg(aog))
    trees = list(parser.parse(list(actions) + [END]))
    return float(trees[0].prob()) if trees else 0.0


def language(aog: AOG, limit: int = 200_000) -> dict[tuple[str, ...], float]:
    """Every complete action sequence (without END) of the graph and its probability, summed
    over parses. The graph is acyclic, so its language is finite.

    Raises
    ------
    ValueError
        A node's language holds more than ``limit`` sequences.
    """
    memo: dict[str, dict[tuple[str, ...], float]] = {}

    def dist(nid: str) -> dict[tuple[str, ...], float]:
        if nid in memo:
            return memo[nid]
        node = aog.nodes[nid]
        if node.kind == "terminal":
            out = {(node.label,): 1.0}
        elif node.kind == "or":
            out = {}
            for c, p in zip(node.children, node.probabilities):
                for s, q in dist(c).items():
                    out[s] = out.get(s, 0.0) + p * q
        else:
            out = {(): 1.0}
            for c in node.children:
                nxt: dict[tuple[str, ...], float] = {}
                for s, p in out.items():
                    for t, q in dist(c).items():
                        nxt[s + t] = nxt.get(s + t, 0.0) + p * q
                out = nxt
                if len(out) > limit:
                    raise ValueError(f"the language of {nid} exceeds {limit} sequences")
        if len(out) > limit:
            raise ValueError(f"the language of {nid} exceeds {limit} sequences")
        memo[nid] = out
        return out

    return {s[:-1]: p for s, p in dist(aog.root).items() if s and s[-1] == END}


def _yield_lengths(aog: AOG) -> dict[str, tuple[int, int]]:
    """``(shortest, longest)`` yield length of every node (the graph is acyclic)."""
    span: dict[str, tuple[int, int]] = {}

    def visit(nid: str) -> tuple[int, int]:
        if nid not in span:
            node = aog.nodes[nid]
            if node.kind == "terminal":
                span[nid] = (1, 1)
            elif node.kind == "and":
                kids = [visit(c) for c in node.children]
                span[nid] = (sum(k[0] for k in kids), sum(k[1] for k in kids))
            else:
                kids = [visit(c) for c in node.children]
                span[nid] = (min(k[0] for k in kids), max(k[1] for k in kids))
        return span[nid]

    for nid in aog.nodes:
        visit(nid)
    return span


class _PrefixProbability:
    """Exact inside and prefix probabilities of one token list on an acyclic AOG.

    ``full(X, i, j)`` = P(X yields tokens[i:j]); ``pre(X, i)`` = P(tokens[i:] is a prefix of
    X's yield). For an And-node the recursion runs over its children ``k..``: the first child
    either covers the rest of the tokens (its yield starts with them) or yields a proper part
    of them and the remaining children continue; the two cases are disjoint.
    """

    def __init__(self, aog: AOG, tokens: tuple[str, ...]) -> None:
        self.nodes = aog.nodes
        self.t = tokens
        self.n = len(tokens)
        self.full = lru_cache(maxsize=None)(self._full)
        self.full_seq = lru_cache(maxsize=None)(self._full_seq)
        self.span = _yield_lengths(aog)  # skip splits no child can fill
        self.pre = lru_cache(maxsize=None)(self._pre)
        self.pre_seq = lru_cache(maxsize=None)(self._pre_seq)
        self._next = lru_cache(maxsize=None)(self._next_impl)
        self._next_seq = lru_cache(maxsize=None)(self._next_seq_impl)

    def _full(self, nid: str, i: int, j: int) -> float:
        lo, hi = self.span[nid]
        if not lo <= j - i <= hi:
            return 0.0
        node = self.nodes[nid]
        if node.kind == "terminal":
            return 1.0 if j == i + 1 and self.t[i] == node.label else 0.0
        if node.kind == "or":
            return sum(p * self.full(c, i, j) for c, p in zip(node.children, node.probabilities))
        return self.full_seq(nid, 0, i, j)

    def _full_seq(self, nid: str, k: int, i: int, j: int) -> float:
        kids = self.nodes[nid].children
        if k == len(kids):
            return 1.0 if i == j else 0.0
        lo, hi = self.span[kids[k]]
        return sum(self.full(kids[k], i, m) * self.full_seq(nid, k + 1, m, j) for m in range(i + lo, min(j, i + hi) + 1))

    def _pre(self, nid: str, i: int) -> float:
        if i == self.n:
            return 1.0
        node = self.nodes[nid]
        if node.kind == "terminal":
            return 1.0 if i + 1 == self.n and self.t[i] == node.label else 0.0
        if node.kind == "or":
            return sum(p * self.pre(c, i) for c, p in zip(node.children, node.probabilities))
        return self.pre_seq(nid, 0, i)

    def _pre_seq(self, nid: str, k: int, i: int) -> float:
        if i == self.n:
            return 1.0
        kids = self.nodes[nid].children
        if k == len(kids):
            return 0.0
        covered = self.pre(kids[k], i)
        lo, hi = self.span[kids[k]]
        partial = sum(self.full(kids[k], i, m) * self.pre_seq(nid, k + 1, m) for m in range(i + lo, min(self.n - 1, i + hi) + 1))
        return covered + partial

    def next_symbols(self, nid: str, i: int) -> dict[str, float]:
        """``{x: P(tokens[i:] + [x] is a prefix of X's yield)}`` for every terminal x at once."""
        return self._next(nid, i)

    def _next_impl(self, nid: str, i: int) -> dict[str, float]:
        node = self.nodes[nid]
        if node.kind == "terminal":
            return {node.label: 1.0} if i == self.n else {}
        if node.kind == "or":
            out: dict[str, float] = {}
            for c, p in zip(node.children, node.probabilities):
                for x, q in self._next(c, i).items():
                    out[x] = out.get(x, 0.0) + p * q
            return out
        return self._next_seq(nid, 0, i)

    def _next_seq_impl(self, nid: str, k: int, i: int) -> dict[str, float]:
        kids = self.nodes[nid].children
        if k == len(kids):
            return {}  # the extended string is never empty
        out = dict(self._next(kids[k], i))
        # the first child yields tokens[i:m] (m up to n: all of them) and the rest continues
        lo, hi = self.span[kids[k]]
        for m in range(i + lo, min(self.n, i + hi) + 1):
            f = self.full(kids[k], i, m)
            if f > 0.0:
                for x, q in self._next_seq(nid, k + 1, m).items():
                    out[x] = out.get(x, 0.0) + f * q
        return out


def prefix_probability(aog: AOG, prefix: list[str]) -> float:
    """P(a complete sequence starts with ``prefix``), exact (class ``_PrefixProbability``)."""
    return _PrefixProbability(aog, tuple(prefix)).pre(aog.root, 0)


@dataclass(frozen=True)
class Prediction:
    """Next-action distribution after a prefix: ``next`` {label: p} and ``end`` = P(complete)."""

    next: dict[str, float]
    end: float
    prefix_probability: float


def earley_candidates(grammar, prefix: list[str]) -> set[str]:
    """Terminals an Earley chart predicts after ``prefix`` (may include ``'<end>'``).

    NLTK's incremental chart parser with ``TopDownPredictRule`` (not the stock Earley
    strategy, whose predictor drops rules starting with a terminal at the input's end).
    """
    from nltk.parse.chart import LeafInitRule, TopDownInitRule, TopDownPredictRule
    from nltk.parse.earleychart import CompleteFundamentalRule, IncrementalChartParser

    strategy = [LeafInitRule(), TopDownInitRule(), TopDownPredictRule(), CompleteFundamentalRule()]
    parser = IncrementalChartParser(grammar, strategy=strategy, max_time=None)
    chart = parser.chart_parse(list(prefix))
    n = len(prefix)
    out = set()
    for edge in chart.select(end=n):
        if edge.is_incomplete() and isinstance(edge.nextsym(), str):
            out.add(edge.nextsym())
    return out


def predict_next(aog: AOG, prefix: list[str], grammar=None) -> Prediction:
    """The next-action distribution and P(task complete) after ``prefix`` (module docstring).

    Raises
    ------
    LearnerError
        An action the model never saw, or a prefix the model gives probability 0.
    """
    prefix = list(prefix)
    _check_known(aog, prefix)
    chart = _PrefixProbability(aog, tuple(prefix))
    p_prefix = chart.pre(aog.root, 0)
    if p_prefix <= 0.0:
        raise LearnerError(f"the sequence {' '.join(prefix)!r} is impossible under the model (probability 0)")
    candidates = earley_candidates(grammar if grammar is not None else to_pcfg(aog), prefix)
    joint = chart.next_symbols(aog.root, 0)  # P(prefix x) for every x, in one pass
    if not set(x for x, q in joint.items() if q > 0.0) <= candidates:  # pragma: no cover - a bug guard
        raise RuntimeError(f"prefix probabilities and the Earley chart disagree after {prefix}")
    probs = {x: joint.get(x, 0.0) / p_prefix for x in sorted(candidates)}
    end = probs.pop(END, 0.0)
    return Prediction(next={k: v for k, v in probs.items() if v > 0.0}, end=end, prefix_probability=p_prefix)
