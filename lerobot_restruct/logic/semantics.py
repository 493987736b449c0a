"""Finite-trace semantics of LTLf (De Giacomo & Vardi, IJCAI 2013): the project's one evaluator.

It is the oracle the DFA compilers are tested against, and what grounding runs on every
representative trajectory (hundreds of steps, several times per steer), so it is linear: one
backward pass per sub-formula, O(len(trace) * |f|). A trace is a sequence of letters; a letter is
the set of propositions true at that step (a ``str`` letter is read as the one-hot letter
``{letter}``). For a trace ``pi`` of length ``n >= 1`` and a position ``0 <= i < n``:

    pi, i |= a          iff a in pi[i]
    pi, i |= X f        iff i + 1 < n and pi, i+1 |= f          (strong next)
    pi, i |= WX f       iff i + 1 >= n or pi, i+1 |= f          (weak next)
    pi, i |= F f        iff exists k in [i, n): pi, k |= f
    pi, i |= G f        iff for all k in [i, n): pi, k |= f
    pi, i |= f U g      iff exists k in [i, n): pi, k |= g and for all j in [i, k): pi, j |= f
    pi, i |= f R g      iff for all k in [i, n): pi, k |= g or exists j in [i, k): pi, j |= f
    pi, i |= f W g      iff pi, i |= f U g or pi, i |= G f
and the boolean connectives as usual; ``pi |= f`` iff ``pi, 0 |= f``. Unrolled from the end of the
trace these are the recurrences ``F[i] = f[i] | F[i+1]``, ``G[i] = f[i] & G[i+1]``,
``U[i] = g[i] | (f[i] & U[i+1])``, ``R[i] = g[i] & (f[i] | R[i+1])``, ``W[i] = g[i] | (f[i] & W[i+1])``,
with ``F`` and ``U`` false and ``G``, ``R``, ``W`` true past the end, which is what ``evaluate`` runs
(tests/logic/ltlf_reference.py keeps the definitions above, written out literally, as its test oracle).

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

from . import ast as A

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


def evaluate(f: A.Formula, trace: Sequence[Letter]) -> bool:
    """Whether the finite ``trace`` satisfies ``f`` (definitions in the module docstring)."""
    letters = _letters(trace)
    n = len(letters)
    if n == 0:
        return empty_trace_value(f)
    # val[id(node)][i] = pi, i |= node; children are computed first (post-order).
    val: dict[int, list[bool]] = {}
    for node in A.subformulas(f):
        if id(node) in val:
            continue
        if isinstance(node, A.Atom):
            v = [node.name in letter for letter in letters]
        elif isinstance(node, A.Top | A.Bottom):
            v = [isinstance(node, A.Top)] * n
        elif isinstance(node, A.Not):
            v = [not x for x in val[id(node.operand)]]
        elif isinstance(node, A.Next | A.WeakNext):
            v = val[id(node.operand)][1:] + [isinstance(node, A.WeakNext)]
        elif isinstance(node, A.Eventually | A.Always):
            a, v = val[id(node.operand)], [False] * n
            always = isinstance(node, A.Always)
            acc = always  # past the end: F false, G true
            for i in range(n - 1, -1, -1):
                acc = (a[i] and acc) if always else (a[i] or acc)
                v[i] = acc
        elif isinstance(node, A.And | A.Or | A.Implies | A.Iff):
            a, b = val[id(node.left)], val[id(node.right)]
            op = {A.And: lambda x, y: x and y, A.Or: lambda x, y: x or y,
                  A.Implies: lambda x, y: (not x) or y, A.Iff: lambda x, y: x == y}[type(node)]
            v = [op(x, y) for x, y in zip(a, b, strict=True)]
        elif isinstance(node, A.Until | A.Release | A.WeakUntil):
            a, b, v = val[id(node.left)], val[id(node.right)], [False] * n
            release = isinstance(node, A.Release)
            acc = not isinstance(node, A.Until)  # past the end: U false, R and W true
            for i in range(n - 1, -1, -1):
                acc = (b[i] and (a[i] or acc)) if release else (b[i] or (a[i] and acc))
                v[i] = acc
        else:
            raise TypeError(f"not an LTLf formula node: {node!r}")
        val[id(node)] = v
    return val[id(f)][0]


def empty_trace_value(f: A.Formula) -> bool:
    """Whether the empty trace satisfies ``f``, by the convention in the module docstring."""
    val: dict[int, bool] = {}
    for node in A.subformulas(f):
        if isinstance(node, A.Atom | A.Bottom | A.Next | A.Eventually | A.Until):
            v = False
        elif isinstance(node, A.Top | A.WeakNext | A.Always | A.Release | A.WeakUntil):
            v = True
        elif isinstance(node, A.Not):
            v = not val[id(node.operand)]
        else:
            a, b = val[id(node.left)], val[id(node.right)]  # type: ignore[attr-defined]
            if isinstance(node, A.And):
                v = a and b
            elif isinstance(node, A.Or):
                v = a or b
            elif isinstance(node, A.Implies):
                v = (not a) or b
            elif isinstance(node, A.Iff):
                v = a == b
            else:
                raise TypeError(f"not an LTLf formula node: {node!r}")
        val[id(node)] = v
    return val[id(f)]
