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

On the S-AOG (:mod:`learner.saog`) the same causality is stated on fluents
(:func:`induce_fluent_causes`): which parts' states held before an action and which it changed,
learned from the virtual garment's state before and after each demonstrated action; closed-loop
execution (``replay.closed_loop``) checks them on the perceived cloth.
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass


@dataclass(frozen=True)
class CausalEntry:
    """The C-AOG entry of one action (module docstring): what it folds, what precedes it, where
    it starts; and ``fluents``, its preconditions and effects on the S-AOG's fluents
    (:class:`FluentCause`, None for a model without an S-AOG)."""

    label: str
    effect: tuple[str, ...]
    preconditions: tuple[str, ...]
    pre_states: tuple[tuple[tuple[str, ...], float], ...]  # (folded parts, probability)
    fluents: FluentCause | None = None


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


@dataclass(frozen=True)
class FluentCause:
    """An action's causality on the S-AOG's fluents (:mod:`learner.saog`), from the virtual
    garment's state before and after it in every demonstration that contains it.

    ``parts``: the parts it grasps (whose change is its principal effect). ``pre``: ``(part,
    value)`` that held before it in every such demonstration (flat every time, or folded every
    time: then its most frequent value), on the parts it grasps and the parts earlier actions
    grasped in all of them (a part that lay flat untouched, or one an earlier fold moved only by
    the way, is no evidence of a precondition). ``effect``:
    ``(part, value, p)``, every fluent it changed and the value it took, ``p`` the share of its
    demonstrations in which it did (at least ``min_share``); side effects included.
    """

    parts: tuple[str, ...]
    pre: tuple[tuple[str, str], ...]
    effect: tuple[tuple[str, str, float], ...]

    @property
    def principal(self) -> tuple[tuple[str, str, float], ...]:
        """The effects on the parts the action grasps."""
        return tuple(e for e in self.effect if e[0] in self.parts)

    def broken(self, state: dict[str, str]) -> list[str]:
        """The preconditions ``state`` ({part: value}) breaks, as ``part: wants V, is W``; a
        folded precondition is met by the part folded onto any part (where it landed is the
        low-level knowledge's business, and onto what a perceived cloth lies is noisy)."""
        out = []
        for part, value in self.pre:
            have = state.get(part)
            if have is not None and (value == "flat") != (have == "flat"):
                out.append(f"{part}: wants {value}, is {have}")
        return out


def induce_fluent_causes(demos: list[list[tuple[str, tuple[str, ...], dict[str, str], dict[str, str]]]],
                         min_share: float = 0.5) -> dict[str, FluentCause]:
    """The fluent C-AOG (:class:`FluentCause` per action label) of demonstrations given as
    lists of ``(label, grasped parts, fluents before, fluents after)``, fluents ``{part: value}``."""
    pre: dict[str, dict[str, list[str]]] = {}
    earlier: dict[str, set[str]] = {}
    grasped: dict[str, set[str]] = {}
    changed: dict[str, Counter] = {}
    seen: Counter = Counter()
    for demo in demos:
        done: set[str] = set()
        for label, parts, before, after in demo:
            seen[label] += 1
            grasped.setdefault(label, set()).update(parts)
            if label not in pre:
                pre[label] = {k: [v] for k, v in before.items()}
            else:  # still held: flat again, or folded again (onto whatever)
                pre[label] = {k: vs + [before[k]] for k, vs in pre[label].items()
                              if k in before and (before[k] == "flat") == (vs[0] == "flat")}
            earlier[label] = set(done) if label not in earlier else earlier[label] & done
            counter = changed.setdefault(label, Counter())
            for part, value in after.items():
                if before.get(part) != value:
                    counter[(part, value)] += 1
            done.update(parts)
    out = {}
    for label, n in seen.items():
        relevant = grasped[label] | earlier[label]
        conditions = tuple(sorted((p, Counter(vs).most_common(1)[0][0]) for p, vs in pre[label].items() if p in relevant))
        best: dict[str, tuple[str, str, float]] = {}
        for (part, value), c in changed[label].items():  # one value per part: the most frequent
            if c / n >= min_share and (part not in best or c / n > best[part][2]):
                best[part] = (part, value, c / n)
        out[label] = FluentCause(tuple(sorted(grasped[label])), conditions, tuple(sorted(best.values())))
    return out
