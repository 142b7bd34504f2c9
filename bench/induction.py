"""T-AOG induction benchmark: held-out likelihood, coverage and prediction error on sequence sets
drawn from known grammars, against the memorising baseline; learning time.

    .venv/bin/python bench/induction.py                          # 13 grammars x 10..1000 demos
    .venv/bin/python bench/induction.py --sizes 300 --sets tshirt,repeat-unit
    .venv/bin/python bench/induction.py --iid --seed 3           # plain i.i.d. draws

Each generating grammar is a small tree (``seq``, ``or``, ``opt``, ``rep``: a counted repeat,
``perm``: an unordered set, ``deviate``: a random edit of the demonstration with probability
eps) with an exact distribution over complete sequences. For every set and size:

- ``LL``: the held-out log-likelihood, nats per demonstration, as an exact expectation over
  the generating distribution (an infinite held-out set): ``E log p~(s)`` with
  ``p~ = (1 - 1e-3) p_model + 1e-3 p_0``, ``p_0`` a uniform back-off over the labels, one
  unseen label and the end symbol at each position, so a sequence a model rejects costs the
  same finite amount under either model;
- ``cover``: the generating distribution's probability of the sequences the model accepts;
- ``err``: the largest error of ``learner.pcfg.predict_next`` (the next-action distribution
  and P(end)) against the generating grammar's true conditionals, over every prefix the true
  grammar reaches with probability >= ``--min-prefix`` (default 0.05); a prefix the model
  calls impossible counts as error 1;
- ``learn ms``: :func:`learner.aog.induce_grammar` plus the PCFG export (median of 3).

The memorising baseline is an Or-node over the distinct training sequences
(:func:`learner.aog.memorising_baseline`), its probabilities their frequencies.

By default the training sets are drawn by stratified sampling: each choice point of the
grammar takes its branches in shuffled blocks of 50 with exactly the branch probabilities'
shares (largest remainders, carried over between blocks), so a choice point's empirical
frequencies equal its probabilities at every block's end and the figures measure what
induction loses, not sampling noise. Choices at different points stay independent (each has
its own shuffles). Deviation edits are drawn i.i.d. ``--iid`` draws everything i.i.d.: then
the baseline's ``err`` is the sampling noise, about ``sqrt(p (1 - p) / n)``.

Goals (issue 13), checked at the end: the model's LL never below the baseline's; ``err``
<= 0.03 at 300 demos on every set; 1000 demos learned in under 2 s.
"""

from __future__ import annotations

import argparse
import itertools
import math
import random
import statistics
import time
from collections import Counter
from dataclasses import dataclass

LAMBDA = 1e-3
BLOCK = 50


# ---- generating grammars ------------------------------------------------------------------


def seq(*items):
    return ("seq", items)


def or_(*branches):
    """``or_((p, item), ...)``."""
    return ("or", branches)


def opt(p, item):
    return ("or", ((p, item), (1 - p, seq())))


def rep(counts: dict[int, float], item):
    return ("rep", tuple(sorted(counts.items())), item)


def perm(items, weights=None):
    """An unordered set: a permutation of ``items``, uniform unless ``weights`` (by order)."""
    orders = list(itertools.permutations(items))
    w = weights or [1.0] * len(orders)
    total = sum(w)
    return ("or", tuple((wi / total, seq(*o)) for wi, o in zip(w, orders)))


def deviate(eps, item):
    return ("deviate", eps, item)


TSHIRT = seq(or_((0.7, seq("LS", "RS")), (0.3, seq("RS", "LS"))), "H", opt(0.4, "C"))
LONG_TASK = seq("spread", or_((0.7, seq("LS", "RS")), (0.3, seq("RS", "LS"))), "H", opt(0.4, "C"), "turn", opt(0.3, "smooth"), "stack")

SETS = {
    "tshirt": TSHIRT,
    "backbone": seq(*[f"s{i}" for i in range(4)], opt(0.5, "a"), *[f"s{i}" for i in range(4, 8)], opt(0.2, "b"),
                    or_((0.5, "x"), (0.3, "y"), (0.2, "z")), "s8", "s9"),
    "deviate-2%": deviate(0.02, LONG_TASK),
    "deviate-5%": deviate(0.05, TSHIRT),
    "deviate-10%": deviate(0.10, LONG_TASK),
    "nested-optional": seq("A", opt(0.6, seq("B", opt(0.5, "C"), "D")), "E"),
    "repeat": seq("A", rep({1: 0.3, 2: 0.4, 3: 0.2, 4: 0.1}, "x"), "B"),
    "repeat-unit": seq(rep({1: 0.25, 2: 0.5, 3: 0.25}, or_((0.6, seq("a", "b")), (0.4, "c"))), "d"),
    "or-4": seq("A", or_((0.4, "B"), (0.3, "C"), (0.2, seq("D", "E")), (0.1, "F")), "G"),
    "unordered-3": seq("start", perm(("a", "b", "c")), "end"),
    "unordered-4": seq(perm(("a", "b", "c", "d"), [3, 1, 1, 1, 2, 1] + [1] * 18), "done"),
    "no-anchor": seq(or_((0.6, "a"), (0.4, seq("b", "x"))), or_((0.7, "c"), (0.3, seq("d", "y")))),
    "shared-subtask": seq(or_((0.7, seq("a", "b")), (0.3, seq("b", "a"))), "L", or_((0.7, seq("a", "b")), (0.3, seq("b", "a"))), "R"),
    "dependent": or_((0.5, seq("a", "b", "c")), (0.5, seq("b", "a"))),
}


def _labels(g) -> set[str]:
    if isinstance(g, str):
        return {g}
    kind = g[0]
    if kind == "seq":
        return set().union(*(_labels(x) for x in g[1])) if g[1] else set()
    if kind == "or":
        return set().union(*(_labels(x) for _, x in g[1]))
    return _labels(g[2])


def _edits(s: tuple[str, ...], alphabet: list[str]) -> list[tuple[tuple[str, ...], float]]:
    """One random edit of ``s``: delete, swap two neighbours or insert a label, each kind equally
    likely (those possible), its position (and label) uniform."""
    kinds = []
    if len(s) >= 2:
        kinds.append([(s[:i] + s[i + 1 :]) for i in range(len(s))])
        kinds.append([(s[:i] + (s[i + 1], s[i]) + s[i + 2 :]) for i in range(len(s) - 1)])
    kinds.append([(s[:i] + (x,) + s[i:]) for i in range(len(s) + 1) for x in alphabet])
    return [(e, 1.0 / len(kinds) / len(options)) for options in kinds for e in options]


def distribution(g, alphabet: list[str] | None = None) -> dict[tuple[str, ...], float]:
    """The exact distribution over complete sequences of grammar ``g``."""
    if isinstance(g, str):
        return {(g,): 1.0}
    kind = g[0]
    out: dict[tuple[str, ...], float] = {}
    if kind == "seq":
        out = {(): 1.0}
        for item in g[1]:
            nxt: dict = {}
            for s, p in out.items():
                for t, q in distribution(item, alphabet).items():
                    nxt[s + t] = nxt.get(s + t, 0.0) + p * q
            out = nxt
    elif kind == "or":
        for p, item in g[1]:
            for s, q in distribution(item, alphabet).items():
                out[s] = out.get(s, 0.0) + p * q
    elif kind == "rep":
        unit = distribution(g[2], alphabet)
        for k, p in g[1]:
            for parts in itertools.product(unit.items(), repeat=k):
                s = tuple(x for u, _ in parts for x in u)
                out[s] = out.get(s, 0.0) + p * math.prod(q for _, q in parts)
    else:  # deviate
        eps, clean = g[1], distribution(g[2], alphabet)
        alpha = sorted(_labels(g[2]))
        for s, p in clean.items():
            out[s] = out.get(s, 0.0) + (1 - eps) * p
            for e, q in _edits(s, alpha):
                out[e] = out.get(e, 0.0) + eps * p * q
    return out


class _Stratified:
    """Shuffled blocks of ``BLOCK`` draws with the exact shares (module docstring)."""

    def __init__(self, probs: list[float], rng: random.Random) -> None:
        self.probs, self.rng, self.drawn, self.queue = probs, rng, [0] * len(probs), []

    def draw(self) -> int:
        if not self.queue:
            total = sum(self.drawn) + BLOCK
            target = [p * total for p in self.probs]
            floor = [int(t) for t in target]
            for i in sorted(range(len(target)), key=lambda i: -(target[i] - floor[i]))[: total - sum(floor)]:
                floor[i] += 1
            block = [i for i in range(len(floor)) for _ in range(floor[i] - self.drawn[i])]
            self.drawn = floor
            self.rng.shuffle(block)
            self.queue = block
        return self.queue.pop()


class Sampler:
    """Draws demonstrations of a grammar, stratified per choice point or i.i.d."""

    def __init__(self, g, rng: random.Random, iid: bool) -> None:
        self.g, self.rng, self.iid = g, rng, iid
        self.streams: dict[int, _Stratified] = {}

    def _choose(self, node, probs: list[float]) -> int:
        if self.iid:
            return self.rng.choices(range(len(probs)), weights=probs)[0]
        key = id(node)
        if key not in self.streams:
            self.streams[key] = _Stratified(probs, random.Random(self.rng.random()))
        return self.streams[key].draw()

    def sample(self, g=None) -> tuple[str, ...]:
        g = self.g if g is None else g
        if isinstance(g, str):
            return (g,)
        kind = g[0]
        if kind == "seq":
            return tuple(x for item in g[1] for x in self.sample(item))
        if kind == "or":
            i = self._choose(g, [p for p, _ in g[1]])
            return self.sample(g[1][i][1])
        if kind == "rep":
            k = g[1][self._choose(g, [p for _, p in g[1]])][0]
            return tuple(x for _ in range(k) for x in self.sample(g[2]))
        s = self.sample(g[2])
        if self._choose(g, [1 - g[1], g[1]]) == 0:
            return s
        edits = _edits(s, sorted(_labels(g[2])))
        return self.rng.choices([e for e, _ in edits], weights=[p for _, p in edits])[0]


# ---- measures -----------------------------------------------------------------------------


def backoff(s: tuple[str, ...], n_labels: int) -> float:
    """``p_0``: uniform over the labels, one unseen label and end, at every position."""
    return (n_labels + 2.0) ** -(len(s) + 1)


def heldout(truth: dict, model_dist: dict, n_labels: int) -> tuple[float, float]:
    """Expected held-out log-likelihood (back-off mixed) and coverage under ``truth``."""
    ll = sum(p * math.log((1 - LAMBDA) * model_dist.get(s, 0.0) + LAMBDA * backoff(s, n_labels)) for s, p in truth.items())
    cover = sum(p for s, p in truth.items() if model_dist.get(s, 0.0) > 0.0)
    return ll, cover


def true_conditionals(truth: dict, min_prefix: float) -> dict[tuple[str, ...], dict[str, float]]:
    from teleop_aog.learner.aog import END

    mass: Counter = Counter()
    nxt: dict[tuple, Counter] = {}
    for s, p in truth.items():
        for k in range(len(s) + 1):
            mass[s[:k]] += p
            nxt.setdefault(s[:k], Counter())[s[k] if k < len(s) else END] += p
    return {w: {x: q / mass[w] for x, q in c.items()} for w, c in nxt.items() if mass[w] >= min_prefix}


def max_error(aog, conditionals: dict) -> float:
    from teleop_aog.learner.aog import END
    from teleop_aog.learner.errors import LearnerError
    from teleop_aog.learner.pcfg import predict_next, to_pcfg

    grammar = to_pcfg(aog)
    known = set(aog.terminals())
    worst = 0.0
    for prefix, truth in conditionals.items():
        if not set(prefix) <= known:
            return 1.0
        try:
            pred = predict_next(aog, list(prefix), grammar)
        except LearnerError:
            return 1.0
        got = dict(pred.next, **{END: pred.end})
        worst = max(worst, max(abs(got.get(x, 0.0) - truth.get(x, 0.0)) for x in set(got) | set(truth)))
    return worst


@dataclass
class Row:
    name: str
    n: int
    ll: float
    ll_memo: float
    cover: float
    cover_memo: float
    err: float
    err_memo: float
    learn_s: float
    deviating: int


def run_set(name: str, g, n: int, seed: int, iid: bool, min_prefix: float) -> Row:
    from teleop_aog.learner.aog import induce_grammar, memorising_baseline
    from teleop_aog.learner.pcfg import language, to_pcfg_text

    truth = distribution(g)
    sampler = Sampler(g, random.Random(f"{seed}:{name}:{n}"), iid)
    train = [list(sampler.sample()) for _ in range(n)]
    times = []
    for _ in range(3):
        t = time.perf_counter()
        found = induce_grammar(train)
        to_pcfg_text(found.aog)
        times.append(time.perf_counter() - t)
    memo = memorising_baseline(train)
    n_labels = len({x for s in train for x in s})
    ll, cover = heldout(truth, language(found.aog), n_labels)
    ll_m, cover_m = heldout(truth, language(memo), n_labels)
    cond = true_conditionals(truth, min_prefix)
    return Row(name, n, ll, ll_m, cover, cover_m, max_error(found.aog, cond), max_error(memo, cond),
               statistics.median(times), len(found.deviating))


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--sizes", default="10,30,100,300,1000", help="demonstrations per set (default 10,30,100,300,1000)")
    parser.add_argument("--sets", default=",".join(SETS), help=f"comma-separated, of: {', '.join(SETS)} (default all)")
    parser.add_argument("--seed", type=int, default=0, help="sampling seed (default 0)")
    parser.add_argument("--iid", action="store_true", help="i.i.d. draws instead of stratified ones")
    parser.add_argument("--min-prefix", type=float, default=0.05, help="smallest true prefix probability judged by err (default 0.05)")
    args = parser.parse_args()
    sizes = [int(s) for s in args.sizes.split(",")]
    names = args.sets.split(",")
    unknown = [s for s in names if s not in SETS]
    if unknown:
        parser.error(f"unknown set {unknown[0]!r}; choose from {', '.join(SETS)}")

    print(f"{'set':<16} {'demos':>5} {'LL':>7} {'LL memo':>7} {'cover':>6} {'memo':>6} {'err':>6} {'memo':>6} {'learn ms':>8} {'dev':>4}")
    rows = []
    for name in names:
        for n in sizes:
            r = run_set(name, SETS[name], n, args.seed, args.iid, args.min_prefix)
            rows.append(r)
            print(f"{r.name:<16} {r.n:>5} {r.ll:>7.3f} {r.ll_memo:>7.3f} {r.cover:>6.3f} {r.cover_memo:>6.3f} "
                  f"{r.err:>6.3f} {r.err_memo:>6.3f} {1e3 * r.learn_s:>8.1f} {r.deviating:>4}", flush=True)
    print()
    below = [r for r in rows if r.ll < r.ll_memo - 1e-9]
    print(f"goal: LL never below the baseline's: {'met' if not below else 'NOT met'}"
          + ("" if not below else " (" + ", ".join(f"{r.name}@{r.n}: {r.ll:.3f} < {r.ll_memo:.3f}" for r in below) + ")"))
    at300 = [r for r in rows if r.n == 300]
    if at300:
        worst = max(at300, key=lambda r: r.err)
        print(f"goal: err <= 0.03 at 300 demos on every set: {'met' if worst.err <= 0.03 else 'NOT met'} (worst {worst.name}: {worst.err:.3f})")
    at1000 = [r for r in rows if r.n == 1000]
    if at1000:
        slowest = max(at1000, key=lambda r: r.learn_s)
        print(f"goal: 1000 demos learned in under 2 s: {'met' if slowest.learn_s < 2 else 'NOT met'} "
              f"(slowest {slowest.name}: {slowest.learn_s:.3f} s)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
