"""Judging preferences on the ground-truth label trace of a rollout (this gives SRP).

A label trace is one set of task labels per control step, as the env reports them in
``info["labels"]`` (include the reset's labels first if the formula should see the initial state).
"""

from __future__ import annotations

from collections.abc import Sequence
from collections.abc import Set as AbstractSet


def satisfies(formula: str, label_trace: Sequence[AbstractSet[str]]) -> bool:
    """Whether a finite label trace satisfies an LTLf formula over task labels (finite-trace semantics).

    Args:
        formula: LTLf in the project's syntax (``F``, ``G``, ``U``, ``X``, ``WX``, ``!``, ``&``, ...).
        label_trace: the set of labels that hold at each step.
    """
    # Imported lazily: the logic layer is pure Python but not needed to build or step an env.
    from lerobot_restruct.logic import evaluate, parse

    trace = [frozenset(step) for step in label_trace]
    return bool(evaluate(parse(formula), trace))


def skill_chain_progress(order: Sequence[str], label_trace: Sequence[AbstractSet[str]]) -> int:
    """How many skills of ``order`` were completed in that order: the k of the paper's k/5 metric.

    Each skill's label is a persistent state label (it holds from the step the skill is done on).
    Skill ``i`` counts if its label first appears no earlier than skill ``i-1``'s first appearance
    and at a step where no later skill of the order has appeared before it (the chain is broken at the
    first skill done out of order or not at all).

    Args:
        order: the skill labels in the order asked, e.g. ``["turn_on_led", "move_slider", ...]``.
        label_trace: the set of labels that hold at each step.
    """
    order = list(order)
    if len(set(order)) != len(order):
        raise ValueError(f"skill order repeats a skill: {order}")
    first: dict[str, int] = {}
    for t, labels in enumerate(label_trace):
        for skill in order:
            if skill in labels and skill not in first:
                first[skill] = t
    k = 0
    last_t = -1
    for i, skill in enumerate(order):
        t = first.get(skill)
        if t is None or t < last_t:
            break
        # A later skill of the order done strictly before this one breaks the chain here.
        if any(first.get(s, len(label_trace)) < t for s in order[i + 1 :]):
            break
        k += 1
        last_t = t
    return k
