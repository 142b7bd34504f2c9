"""The C-AOG: the perceived causality of each action, as garment-state changes (IV-A-2).

The garment state is the set of its parts already folded, a part being a grasped keypoint
(the names joined in an action label). An action ``a`` changes the state ``s`` to
``s | parts(a)``. From the demonstrations, for every action:

- ``pre_states``: the states it was observed to start from, with their frequencies (an
  Or-node over the states that enable it);
- ``preconditions``: the actions done before it in *every* demonstration that contains it
  (the state that must hold before it);
- ``effect``: the parts it folds.

So "what must hold before this action" is read off as ``preconditions``.
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass


@dataclass(frozen=True)
class CausalEntry:
    """The C-AOG entry of one action (module docstring): what it folds, what precedes it, where it starts."""

    label: str
    effect: tuple[str, ...]
    preconditions: tuple[str, ...]
    pre_states: tuple[tuple[tuple[str, ...], float], ...]  # (folded parts, probability)


def parts_of(label: str) -> tuple[str, ...]:
    """The keypoints of an action label: ``"left_hem+right_hem"`` -> both names."""
    return tuple(label.split("+"))


def induce_caog(sequences: list[list[str]], keypoints: dict[str, tuple[str, ...]] | None = None) -> dict[str, CausalEntry]:
    """The C-AOG of the demonstrated sequences (module docstring).

    ``keypoints``: each label's grasped keypoints, where known (a keypoint name may itself
    hold a ``+``); else :func:`parts_of` the label.
    """
    keypoints = keypoints or {}

    def parts(label: str) -> tuple[str, ...]:
        return keypoints.get(label) or parts_of(label)

    states: dict[str, Counter] = {}
    before: dict[str, set[str] | None] = {}
    for seq in sequences:
        folded: set[str] = set()
        done: list[str] = []
        for label in seq:
            states.setdefault(label, Counter())[tuple(sorted(folded))] += 1
            prior = set(done)
            before[label] = prior if before.get(label) is None else before[label] & prior
            folded.update(parts(label))
            done.append(label)
    out = {}
    for label, counter in states.items():
        total = sum(counter.values())
        pre_states = tuple(sorted(((s, c / total) for s, c in counter.items()), key=lambda kv: (-kv[1], kv[0])))
        out[label] = CausalEntry(label, parts(label), tuple(sorted(before[label] or ())), pre_states)
    return out
