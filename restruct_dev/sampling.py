"""Random formulas and traces, for the cross-checks in the tests and the benchmarks."""

from __future__ import annotations

import random
from collections.abc import Sequence

from lerobot_restruct.logic import ast as A

UNARY_OPERATORS = (A.Not, A.Next, A.WeakNext, A.Eventually, A.Always)
BINARY_OPERATORS = (A.And, A.Or, A.Implies, A.Iff, A.Until, A.Release, A.WeakUntil)


def random_formula(
    rng: random.Random,
    propositions: Sequence[str],
    max_depth: int = 6,
    max_size: int | None = None,
    leaf_probability: float = 0.25,
    constant_probability: float = 0.05,
) -> A.Formula:
    """A random formula over ``propositions`` using every operator, at most ``max_depth`` deep.

    With ``max_size``, formulas with more operators are rejected and redrawn, so the
    size distribution stays that of the generator below the bound.
    """
    if not propositions:
        raise ValueError("random_formula needs at least one proposition")
    if max_depth < 0:
        raise ValueError(f"max_depth must be >= 0, got {max_depth}")

    def gen(d: int) -> A.Formula:
        if d == 0 or rng.random() < leaf_probability:
            if rng.random() < constant_probability:
                return rng.choice((A.TRUE, A.FALSE))
            return A.Atom(rng.choice(propositions))
        k = rng.randrange(len(UNARY_OPERATORS) + len(BINARY_OPERATORS))
        if k < len(UNARY_OPERATORS):
            return UNARY_OPERATORS[k](gen(d - 1))
        return BINARY_OPERATORS[k - len(UNARY_OPERATORS)](gen(d - 1), gen(d - 1))

    while True:
        f = gen(max_depth)
        if max_size is None or A.size(f) <= max_size:
            return f


def random_trace(rng: random.Random, alphabet: Sequence[str], length: int) -> list[str]:
    """A random one-hot trace: ``length`` letters drawn uniformly from ``alphabet``."""
    return [rng.choice(alphabet) for _ in range(length)]
