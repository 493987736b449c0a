"""Reference finite-trace semantics of LTLf (De Giacomo & Vardi, IJCAI 2013).

This evaluator is written to be obviously the textbook definition, not to be
fast: it is the oracle the DFA compilers are tested against. A trace is a
sequence of letters; a letter is the set of propositions true at that step
(a ``str`` letter is read as the one-hot letter ``{letter}``). For a trace
``pi`` of length ``n >= 1`` and a position ``0 <= i < n``:

    pi, i |= a          iff a in pi[i]
    pi, i |= X f        iff i + 1 < n and pi, i+1 |= f          (strong next)
    pi, i |= WX f       iff i + 1 >= n or pi, i+1 |= f          (weak next)
    pi, i |= F f        iff exists k in [i, n): pi, k |= f
    pi, i |= G f        iff for all k in [i, n): pi, k |= f
    pi, i |= f U g      iff exists k in [i, n): pi, k |= g and for all j in [i, k): pi, j |= f
    pi, i |= f R g      iff for all k in [i, n): pi, k |= g or exists j in [i, k): pi, j |= f
    pi, i |= f W g      iff pi, i |= f U g or pi, i |= G f
and the boolean connectives as usual; ``pi |= f`` iff ``pi, 0 |= f``.

The empty trace (De Giacomo & Vardi only define non-empty traces): we read the
same definitions over the empty set of positions, with an atom claiming that
position 0 exists, and negation as complement. So on the empty trace atoms,
``X``, ``F`` and ``U`` are false, their duals ``WX``, ``G``, ``R``, ``W`` are
true, and ``!f`` holds iff ``f`` does not (``G a`` and ``!a`` hold, ``F a`` and
``a`` do not). ``empty_trace_value`` computes this; every DFA backend makes its
initial state accepting exactly when it is true.
"""

from __future__ import annotations

from collections.abc import Sequence, Set

from .ast import (
    Always,
    And,
    Atom,
    Bottom,
    Eventually,
    Formula,
    Iff,
    Implies,
    Next,
    Not,
    Or,
    Release,
    Top,
    Until,
    WeakNext,
    WeakUntil,
    _subformulas_postorder,
)

Letter = Set[str] | str


def _letters(trace: Sequence[Letter]) -> list[Set[str]]:
    out: list[Set[str]] = []
    for i, letter in enumerate(trace):
        if isinstance(letter, str):
            out.append(frozenset((letter,)))
        elif isinstance(letter, Set):
            out.append(letter)
        else:
            raise TypeError(
                f"trace letter {i} is a {type(letter).__name__}; a letter is a set of true propositions "
                "(or a str for a one-hot letter)"
            )
    return out


def evaluate(f: Formula, trace: Sequence[Letter]) -> bool:
    """Whether the finite ``trace`` satisfies ``f`` (definitions in the module docstring)."""
    letters = _letters(trace)
    n = len(letters)
    if n == 0:
        return empty_trace_value(f)
    # val[id(node)][i] = pi, i |= node; children are computed first (post-order).
    val: dict[int, list[bool]] = {}
    positions = range(n)
    for node in _subformulas_postorder(f):
        key = id(node)
        if key in val:
            continue
        if isinstance(node, Atom):
            v = [node.name in letters[i] for i in positions]
        elif isinstance(node, Top):
            v = [True] * n
        elif isinstance(node, Bottom):
            v = [False] * n
        elif isinstance(node, Not):
            a = val[id(node.operand)]
            v = [not a[i] for i in positions]
        elif isinstance(node, Next):
            a = val[id(node.operand)]
            v = [i + 1 < n and a[i + 1] for i in positions]
        elif isinstance(node, WeakNext):
            a = val[id(node.operand)]
            v = [i + 1 >= n or a[i + 1] for i in positions]
        elif isinstance(node, Eventually):
            a = val[id(node.operand)]
            v = [any(a[k] for k in range(i, n)) for i in positions]
        elif isinstance(node, Always):
            a = val[id(node.operand)]
            v = [all(a[k] for k in range(i, n)) for i in positions]
        else:
            a, b = val[id(node.left)], val[id(node.right)]  # type: ignore[attr-defined]
            if isinstance(node, And):
                v = [a[i] and b[i] for i in positions]
            elif isinstance(node, Or):
                v = [a[i] or b[i] for i in positions]
            elif isinstance(node, Implies):
                v = [(not a[i]) or b[i] for i in positions]
            elif isinstance(node, Iff):
                v = [a[i] == b[i] for i in positions]
            elif isinstance(node, Until):
                v = [_until(a, b, i, n) for i in positions]
            elif isinstance(node, Release):
                v = [all(b[k] or any(a[j] for j in range(i, k)) for k in range(i, n)) for i in positions]
            elif isinstance(node, WeakUntil):
                v = [_until(a, b, i, n) or all(a[k] for k in range(i, n)) for i in positions]
            else:
                raise TypeError(f"not an LTLf formula node: {node!r}")
        val[key] = v
    return val[id(f)][0]


def _until(a: list[bool], b: list[bool], i: int, n: int) -> bool:
    return any(b[k] and all(a[j] for j in range(i, k)) for k in range(i, n))


def empty_trace_value(f: Formula) -> bool:
    """Whether the empty trace satisfies ``f``, by the convention in the module docstring."""
    val: dict[int, bool] = {}
    for node in _subformulas_postorder(f):
        if isinstance(node, Atom | Bottom | Next | Eventually | Until):
            v = False
        elif isinstance(node, Top | WeakNext | Always | Release | WeakUntil):
            v = True
        elif isinstance(node, Not):
            v = not val[id(node.operand)]
        else:
            a, b = val[id(node.left)], val[id(node.right)]  # type: ignore[attr-defined]
            if isinstance(node, And):
                v = a and b
            elif isinstance(node, Or):
                v = a or b
            elif isinstance(node, Implies):
                v = (not a) or b
            elif isinstance(node, Iff):
                v = a == b
            else:
                raise TypeError(f"not an LTLf formula node: {node!r}")
        val[id(node)] = v
    return val[id(f)]
