"""The LTLf definitions written out literally: the test oracle of ``logic.semantics.evaluate``.

Quadratic in the trace length on ``F``/``G``/``U``/``R``/``W`` and obviously the definitions of
``lerobot_restruct/logic/semantics.py``'s docstring; the package's one evaluator is the linear
backward pass, checked against this on random formulas and traces.
"""

from __future__ import annotations

from collections.abc import Sequence

from lerobot_restruct.logic import ast as A
from lerobot_restruct.logic.semantics import Letter, _letters, empty_trace_value


def evaluate_by_definition(f: A.Formula, trace: Sequence[Letter]) -> bool:
    """Whether the finite ``trace`` satisfies ``f``, each operator written as its textbook definition."""
    letters = _letters(trace)
    n = len(letters)
    if n == 0:
        return empty_trace_value(f)
    # val[id(node)][i] = pi, i |= node; children are computed first (post-order).
    val: dict[int, list[bool]] = {}
    positions = range(n)
    for node in A.subformulas(f):
        key = id(node)
        if key in val:
            continue
        if isinstance(node, A.Atom):
            v = [node.name in letters[i] for i in positions]
        elif isinstance(node, A.Top):
            v = [True] * n
        elif isinstance(node, A.Bottom):
            v = [False] * n
        elif isinstance(node, A.Not):
            a = val[id(node.operand)]
            v = [not a[i] for i in positions]
        elif isinstance(node, A.Next):
            a = val[id(node.operand)]
            v = [i + 1 < n and a[i + 1] for i in positions]
        elif isinstance(node, A.WeakNext):
            a = val[id(node.operand)]
            v = [i + 1 >= n or a[i + 1] for i in positions]
        elif isinstance(node, A.Eventually):
            a = val[id(node.operand)]
            v = [any(a[k] for k in range(i, n)) for i in positions]
        elif isinstance(node, A.Always):
            a = val[id(node.operand)]
            v = [all(a[k] for k in range(i, n)) for i in positions]
        else:
            a, b = val[id(node.left)], val[id(node.right)]  # type: ignore[attr-defined]
            if isinstance(node, A.And):
                v = [a[i] and b[i] for i in positions]
            elif isinstance(node, A.Or):
                v = [a[i] or b[i] for i in positions]
            elif isinstance(node, A.Implies):
                v = [(not a[i]) or b[i] for i in positions]
            elif isinstance(node, A.Iff):
                v = [a[i] == b[i] for i in positions]
            elif isinstance(node, A.Until):
                v = [_until(a, b, i, n) for i in positions]
            elif isinstance(node, A.Release):
                v = [all(b[k] or any(a[j] for j in range(i, k)) for k in range(i, n)) for i in positions]
            elif isinstance(node, A.WeakUntil):
                v = [_until(a, b, i, n) or all(a[k] for k in range(i, n)) for i in positions]
            else:
                raise TypeError(f"not an LTLf formula node: {node!r}")
        val[key] = v
    return val[id(f)][0]


def _until(a: list[bool], b: list[bool], i: int, n: int) -> bool:
    return any(b[k] and all(a[j] for j in range(i, k)) for k in range(i, n))
