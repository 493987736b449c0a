"""Formula rewriting for label grounding (``grounding.ground_labels``), over formulas only (no skeleton).

A label that holds on no demonstrated frame but has a definition (``TaskSpec.label_definitions``,
stored in ``skeleton.meta["label_definitions"]`` at extraction: LTLf over other labels, e.g.
can_sorting's ``red_in_blue_bowl`` over grasping the red can and opening the gripper over the blue
bowl) is rewritten through it, recursively, so a pair no demonstration shows grounds through parts
they do show. Also here: the disjunction that replaces a label by its clusters, and each atom's
polarities (a label under negations only may ground to ``false``).
"""

from __future__ import annotations

import functools
from collections.abc import Iterable

from lerobot_restruct.logic import (
    Atom,
    Formula,
    Iff,
    Implies,
    LTLfParseError,
    Not,
    Or,
    UnknownPropositionError,
    atoms,
    parse,
    to_string,
)
from lerobot_restruct.logic.ast import substitute_atoms

from .errors import GroundingError, SteeringError


def disjunction(symbols: Iterable[str]) -> Formula:
    """The formula ``s1 | (s2 | ...)`` over the given symbols (at least one)."""
    names = list(symbols)
    if not names:
        raise SteeringError("a disjunction needs at least one symbol")
    return functools.reduce(lambda acc, name: Or(acc, Atom(name)), names[1:], Atom(names[0]))


def atom_polarities(f: Formula, sign: int = 1) -> dict[str, set[int]]:
    """For each atom, the polarities (+1, -1) of its occurrences: -1 under an odd number of negations.

    ``a -> b`` negates ``a``; both sides of ``<->`` occur with both signs; the temporal operators
    (``X WX F G U R W``) are monotone in their operands, so they keep the sign.
    """
    out: dict[str, set[int]] = {}

    def walk(g: Formula, s: int) -> None:
        if isinstance(g, Atom):
            out.setdefault(g.name, set()).add(s)
        elif isinstance(g, Not):
            walk(g.operand, -s)
        elif isinstance(g, Implies):
            walk(g.left, -s)
            walk(g.right, s)
        elif isinstance(g, Iff):
            for side in (g.left, g.right):
                walk(side, s)
                walk(side, -s)
        else:  # the other operators (& | X WX F G U R W) are monotone in every operand
            for child in g.children():
                walk(child, s)

    walk(f, sign)
    return out


def rewrite_through_definitions(
    formula: Formula, definitions: dict[str, str], observed: set[str], labels_known: list[str]
) -> tuple[Formula, dict[str, str]]:
    """Replace each label that holds on no frame (not in ``observed``) and has a definition by it, recursively.

    Returns the rewritten formula and, per rewritten label of ``formula``, its definition with every such
    label inside rewritten too (standard syntax). A definition is read over ``labels_known``.
    """
    expanded: dict[str, Formula] = {}

    def expand(label: str, path: tuple[str, ...]) -> Formula:
        if label in path:
            raise GroundingError(f"the label definitions are circular: {' -> '.join((*path, label))}", label=label)
        if label not in expanded:
            try:
                body = parse(definitions[label], syntax="standard", alphabet=labels_known)
            except (LTLfParseError, UnknownPropositionError) as e:
                raise GroundingError(f"the definition of task label {label!r} ({definitions[label]!r}) cannot be "
                                     f"read over this skeleton's labels: {e}", label=label) from e
            expanded[label] = substitute_atoms(body, {a: expand(a, (*path, label)) for a in atoms(body)
                                                      if a not in observed and a in definitions})
        return expanded[label]

    targets = {a: expand(a, ()) for a in sorted(atoms(formula)) if a not in observed and a in definitions}
    return substitute_atoms(formula, targets), {a: to_string(f) for a, f in targets.items()}

