"""Cross-check of the LTLf -> DFA compilers: builtin, Spot, MONA and the reference evaluator agree.

1,000 random formulas (every operator, depth <= 6, at most 16 operators so that Spot's
occasional multi-second translations stay out of the test time) over small one-hot
alphabets, some with letters that the formula does not mention. Each builtin DFA is
checked against the evaluator on every trace of length <= 2 and on random traces up to
length 10; Spot must give the equal (canonically numbered, minimal) DFA on all 1,000;
MONA on all 1,000 too (~10 ms a formula).
"""

from __future__ import annotations

import itertools
import random
from collections import Counter

import pytest

from lerobot_restruct.logic import DFA, Formula, compile_dfa, evaluate, spot_available, to_string
from lerobot_restruct.logic.ast import subformulas
from restruct_dev.mona import compile_dfa_mona, mona_available
from restruct_dev.sampling import BINARY_OPERATORS, UNARY_OPERATORS, random_formula, random_trace

N_FORMULAS = 1000
N_MONA = 1000
SEED = 20261212


def _cases() -> list[tuple[Formula, list[str]]]:
    rng = random.Random(SEED)
    cases = []
    for _ in range(N_FORMULAS):
        n = rng.randint(2, 7)
        alphabet = [f"c{k}" for k in range(n)] if rng.random() < 0.8 else [f"c{k}_1" for k in range(n)]
        props = rng.sample(alphabet, rng.randint(1, min(n, 4)))
        cases.append((random_formula(rng, props, max_depth=6, max_size=16), alphabet))
    return cases


@pytest.fixture(scope="module")
def cases() -> list[tuple[Formula, list[str]]]:
    return _cases()


@pytest.fixture(scope="module")
def builtin_dfas(cases: list[tuple[Formula, list[str]]]) -> list[DFA]:
    return [compile_dfa(f, alphabet, backend="builtin") for f, alphabet in cases]


def test_random_formulas_use_every_operator(cases: list[tuple[Formula, list[str]]]) -> None:
    counts = Counter(type(n) for f, _ in cases for n in subformulas(f))
    for op in (*UNARY_OPERATORS, *BINARY_OPERATORS):
        assert counts[op] >= 100, f"{op.__name__} occurs only {counts[op]} times"


def test_builtin_matches_reference_semantics(cases: list[tuple[Formula, list[str]]], builtin_dfas: list[DFA]) -> None:
    rng = random.Random(SEED + 1)
    checked = 0
    for (f, alphabet), dfa in zip(cases, builtin_dfas, strict=True):
        assert dfa == dfa.minimize(), f"not minimal: {to_string(f)}"
        traces = [list(t) for length in range(3) for t in itertools.product(alphabet, repeat=length)]
        traces += [random_trace(rng, alphabet, rng.randint(3, 10)) for _ in range(20)]
        for trace in traces:
            assert dfa.accepts(trace) == evaluate(f, trace), f"{to_string(f)} on {trace}"
            checked += 1
    assert checked > 30 * N_FORMULAS


@pytest.mark.skipif(not spot_available(), reason="Spot (pip install spottl) is not installed")
def test_spot_gives_the_same_minimal_dfa(cases: list[tuple[Formula, list[str]]], builtin_dfas: list[DFA]) -> None:
    for (f, alphabet), dfa in zip(cases, builtin_dfas, strict=True):
        spot_dfa = compile_dfa(f, alphabet, backend="spot")
        assert spot_dfa.num_states == dfa.num_states, f"{to_string(f)}: spot {spot_dfa.num_states} states"
        # minimize() numbers states canonically, so equal languages give equal objects.
        assert spot_dfa == dfa, f"different language: {to_string(f)}"


def test_mona_gives_the_same_minimal_dfa(cases: list[tuple[Formula, list[str]]], builtin_dfas: list[DFA]) -> None:
    if not mona_available():
        pytest.skip("the MONA oracle needs `mona` on PATH (apt-get install mona) and ltlf2dfa==2.0.0")
    for (f, alphabet), dfa in list(zip(cases, builtin_dfas, strict=True))[:N_MONA]:
        mona_dfa = compile_dfa_mona(f, alphabet)
        assert mona_dfa.num_states == dfa.num_states, f"{to_string(f)}: mona {mona_dfa.num_states} states"
        assert mona_dfa == dfa, f"different language: {to_string(f)}"


def test_thirty_cluster_alphabet() -> None:
    """Letters outside the formula's atoms all behave like 'none of them' (the builtin shortcut)."""
    rng = random.Random(SEED + 2)
    alphabet = [f"c{k}" for k in range(30)]
    for _ in range(40):
        f = random_formula(rng, rng.sample(alphabet, 4), max_depth=5, max_size=12)
        dfa = compile_dfa(f, alphabet, backend="builtin")
        if spot_available():
            assert compile_dfa(f, alphabet, backend="spot") == dfa, to_string(f)
        for _ in range(20):
            trace = random_trace(rng, alphabet, rng.randint(0, 8))
            assert dfa.accepts(trace) == evaluate(f, trace), f"{to_string(f)} on {trace}"
