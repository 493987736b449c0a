"""The one-hot alphabet as letter classes: what both DFA compilers (:mod:`.compile`, :mod:`.spot_backend`) share.

Exactly one letter holds per step, so the letters that name no atom of the formula all behave alike. A compiler
builds its DFA over the letter classes "atom ``used[k]`` holds" (the formula's atoms in alphabet order) plus
"none of them" (when some letter is no atom), breadth-first with :func:`explore`, which spreads the result over the
full alphabet and minimises it.
"""

from __future__ import annotations

from collections.abc import Callable, Hashable, Sequence

from . import ast as A
from .dfa import DFA
from .errors import UnknownPropositionError
from .parser import parse
from .semantics import empty_trace_value


class DFATooLargeError(ValueError):
    """The formula's DFA has more states than the caller allowed (``max_states``)."""

    def __init__(self, formula: A.Formula, max_states: int) -> None:
        self.max_states = max_states
        super().__init__(
            f"the DFA of {display(formula)} has more than {max_states} states; simplify the preference "
            "(fewer independent F/U obligations or nested X), or raise max_states"
        )


def check_alphabet(alphabet: Sequence[str]) -> tuple[str, ...]:
    """``alphabet`` as a tuple of distinct ``str`` letters (a ``TypeError`` / ``ValueError`` names the problem)."""
    if isinstance(alphabet, str) or not isinstance(alphabet, Sequence):
        raise TypeError(
            f"alphabet must be a sequence of proposition names (e.g. ['c0', 'c1']), got {type(alphabet).__name__}"
        )
    letters = tuple(alphabet)
    if not letters:
        raise ValueError("alphabet is empty; a one-hot DFA needs at least one letter (one per cluster)")
    bad = [a for a in letters if not isinstance(a, str)]
    if bad:
        raise TypeError(f"alphabet letters must be str, got {bad[:5]!r}")
    if len(set(letters)) != len(letters):
        dup = sorted({a for a in letters if letters.count(a) > 1})
        raise ValueError(f"alphabet has duplicate letters {dup}; each cluster must appear once")
    return letters


def prepare(formula: A.Formula | str, alphabet: Sequence[str]) -> tuple[A.Formula, tuple[str, ...], list[str]]:
    """``(formula, letters, used atoms in alphabet order)``, the formula parsed when it is text."""
    letters = check_alphabet(alphabet)
    f = parse(formula, alphabet=letters) if isinstance(formula, str) else formula
    if not isinstance(f, A.Formula):
        raise TypeError(f"formula must be a Formula or a str, got {type(formula).__name__}")
    names = A.atoms(f)
    unknown = names - set(letters)
    if unknown:
        raise UnknownPropositionError(unknown, letters)
    # The formula's atoms in alphabet order, so class numbering is deterministic.
    used = [a for a in letters if a in names]
    return f, letters, used


def display(f: A.Formula) -> str:
    """``f`` as text for messages and ``DFA.formula``."""
    try:
        return A.to_string(f)
    except ValueError:  # a programmatic atom named like a keyword; repr still identifies it
        return repr(f)


def expand(
    letters: tuple[str, ...],
    used: list[str],
    class_rows: list[list[int]],
    accepting: set[int],
    formula: A.Formula,
) -> DFA:
    """Expand a DFA over letter classes (used atoms, then 'none') to the full alphabet; minimise."""
    index = {a: i for i, a in enumerate(used)}
    none = len(used)
    column = [index.get(a, none) for a in letters]
    transitions = tuple(tuple(row[c] for c in column) for row in class_rows)
    return DFA(letters, transitions, frozenset(accepting), 0, display(formula)).minimize()


def class_count(letters: tuple[str, ...], used: list[str]) -> int:
    """Letter classes: one per used atom, plus 'none of them' when some letter is not an atom."""
    return len(used) + (1 if len(used) < len(letters) else 0)


def explore[StateKey: Hashable](
    formula: A.Formula,
    letters: tuple[str, ...],
    used: list[str],
    start: StateKey,
    successor: Callable[[StateKey, int], StateKey],
    accepts: Callable[[StateKey], bool],
    max_states: int,
) -> DFA:
    """The minimal DFA found breadth-first over the letter classes from ``start``.

    State 0 is ``start`` itself, accepting iff the formula holds on the empty trace (the convention of
    :mod:`.semantics`); ``successor(key, letter_class)`` gives the next state's key, a new key a new state,
    accepting iff ``accepts(key)``. Raises ``DFATooLargeError`` once ``max_states`` states are reached.
    """
    n_classes = class_count(letters, used)
    ids: dict[StateKey, int] = {}
    keys: list[StateKey] = [start]
    accepting: set[int] = {0} if empty_trace_value(formula) else set()

    def state_id(key: StateKey) -> int:
        i = ids.get(key)
        if i is None:
            i = ids[key] = len(keys)
            if i >= max_states:
                raise DFATooLargeError(formula, max_states)
            keys.append(key)
            if accepts(key):
                accepting.add(i)
        return i

    rows: list[list[int]] = []
    k = 0
    while k < len(keys):  # ``keys`` grows as new successors are found
        rows.append([state_id(successor(keys[k], cls)) for cls in range(n_classes)])
        k += 1
    return expand(letters, used, rows, accepting, formula)
