"""Held-out evaluation of a T-AOG against the memorising baseline (``teleop learn --holdout``).

For held-out demonstrations ``s_1 .. s_m`` a grammar is judged by

- its mean log-likelihood, nats per demonstration, ``1/m sum_i log p~(s_i)`` with the model
  mixed with a fixed back-off, ``p~ = (1 - BACKOFF) p_model + BACKOFF p_0``: ``p_0`` draws
  each position uniformly from the training labels, one "unseen" label and the end symbol,
  ``p_0(s) = (V + 2)^-(len(s) + 1)`` for ``V`` training labels. A demonstration the grammar
  rejects then costs the same finite amount under any model, so two grammars compare on one
  scale (the interpolation with a background model of language-model evaluation);
- its coverage: the share of held-out demonstrations it gives a positive probability.

The memorising baseline (:func:`learner.aog.memorising_baseline`) is an Or over the distinct
training sequences with their frequencies: what a grammar that generalises nothing scores.
"""

from __future__ import annotations

import math
import random
from dataclasses import dataclass

from teleop_aog.learner.aog import AOG
from teleop_aog.learner.pcfg import sequence_probabilities

#: Weight of the back-off in the held-out likelihood.
BACKOFF = 1e-3


@dataclass(frozen=True)
class Figures:
    """One grammar's held-out figures: mean log-likelihood (nats per demonstration), accepted
    demonstrations and their number."""

    mean_loglik: float
    accepted: int
    total: int

    @property
    def coverage(self) -> float:
        return self.accepted / self.total if self.total else 0.0


@dataclass(frozen=True)
class Holdout:
    """The held-out comparison: which demonstrations were held out (indices), the learned
    grammar's figures and the memorising baseline's."""

    seed: int
    held_out: tuple[int, ...]
    trained_on: int
    model: Figures
    baseline: Figures


def backoff_probability(sequence, n_labels: int) -> float:
    """``p_0(s) = (V + 2)^-(len(s) + 1)`` (module docstring)."""
    return (n_labels + 2.0) ** -(len(sequence) + 1)


def figures(aog: AOG, sequences: list[list[str]], n_labels: int) -> Figures:
    """Mean back-off-mixed log-likelihood and coverage of ``sequences`` under ``aog``."""
    probs = sequence_probabilities(aog, sequences)
    ll = [math.log((1 - BACKOFF) * p + BACKOFF * backoff_probability(s, n_labels)) for s, p in zip(sequences, probs)]
    return Figures(sum(ll) / len(ll) if ll else 0.0, sum(p > 0.0 for p in probs), len(sequences))


def split(n: int, fraction: float, seed: int) -> tuple[list[int], list[int]]:
    """Training and held-out indices of ``n`` demonstrations: ``round(fraction * n)`` held out
    (at least 1, at most ``n - 1``), drawn with ``random.Random(seed)``; both in order.

    Raises
    ------
    ValueError
        ``fraction`` not in (0, 1), or fewer than 2 demonstrations.
    """
    if not 0.0 < fraction < 1.0:
        raise ValueError(f"the held-out fraction must be between 0 and 1, got {fraction}")
    if n < 2:
        raise ValueError(f"holding demos out needs at least 2 of them, got {n}")
    k = min(n - 1, max(1, round(fraction * n)))
    held = sorted(random.Random(seed).sample(range(n), k))
    chosen = set(held)
    return [i for i in range(n) if i not in chosen], held


def compare(model: AOG, baseline: AOG, train: list[list[str]], held_out: list[list[str]]) -> tuple[Figures, Figures]:
    """The learned grammar's and the baseline's figures on ``held_out`` (V from ``train``)."""
    n_labels = len({x for s in train for x in s})
    return figures(model, held_out, n_labels), figures(baseline, held_out, n_labels)
