"""Property tests (hypothesis): printing and parsing round-trip, and the parser never crashes."""

from __future__ import annotations

from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from lerobot_restruct.logic import (
    FALSE,
    TRUE,
    Atom,
    Formula,
    LTLfParseError,
    UnknownPropositionError,
    compile_dfa,
    evaluate,
    parse,
    to_string,
)
from restruct_dev.sampling import BINARY_OPERATORS, UNARY_OPERATORS

# Names every syntax can print, and names only the standard syntax can (operator words between underscores).
PORTABLE_NAMES = ["a", "b", "c0", "c12", "c3_1", "red_on_green", "Fa", "Xb", "x2", "pick_red"]
STANDARD_ONLY_NAMES = ["not", "and", "to", "hand_to_mouth", "_x", "a__b", "is_not_G"]

SETTINGS = settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])


def formulas(names: list[str], max_leaves: int = 12) -> st.SearchStrategy[Formula]:
    leaves = st.one_of(st.sampled_from(names).map(Atom), st.sampled_from([TRUE, FALSE]))

    def extend(children: st.SearchStrategy[Formula]) -> st.SearchStrategy[Formula]:
        unary = st.tuples(st.sampled_from(UNARY_OPERATORS), children).map(lambda t: t[0](t[1]))
        binary = st.tuples(st.sampled_from(BINARY_OPERATORS), children, children).map(lambda t: t[0](t[1], t[2]))
        return st.one_of(unary, binary)

    return st.recursive(leaves, extend, max_leaves=max_leaves)


@SETTINGS
@given(formulas(PORTABLE_NAMES))
def test_round_trip_both_syntaxes(f: Formula) -> None:
    for syntax in ("standard", "vlm"):
        text = to_string(f, syntax)
        assert parse(text, syntax=syntax) == f, text
        assert parse(text) == f, f"auto syntax misread {text!r}"


@SETTINGS
@given(formulas(PORTABLE_NAMES + STANDARD_ONLY_NAMES))
def test_round_trip_standard_any_identifier(f: Formula) -> None:
    text = to_string(f, "standard")
    assert parse(text, syntax="standard") == f, text


_FORMULA_CHARS = st.sampled_from(list("()!~&|-<>=[]_ \tacbXWFGUR01") + ["not", "and", "to", "or", "true", "X[!]"])
TEXTS = st.one_of(st.text(max_size=60), st.lists(_FORMULA_CHARS, max_size=30).map("".join))


@settings(max_examples=1000, deadline=None)
@given(TEXTS)
def test_arbitrary_text_raises_only_parse_errors(text: str) -> None:
    for syntax in ("auto", "standard", "vlm"):
        try:
            f = parse(text, syntax=syntax)  # type: ignore[arg-type]
        except LTLfParseError as e:
            assert 0 <= e.position <= len(text) and e.expected
            continue
        assert isinstance(f, Formula)
        assert parse(to_string(f), syntax="standard") == f


@settings(max_examples=300, deadline=None)
@given(TEXTS)
def test_arbitrary_text_with_alphabet(text: str) -> None:
    try:
        parse(text, alphabet=["a", "b", "c"])
    except (LTLfParseError, UnknownPropositionError):
        pass


LETTERS = ["a", "b", "c", "d"]


@settings(max_examples=200, deadline=None)
@given(formulas(["a", "b", "c"], max_leaves=8), st.lists(st.lists(st.sampled_from(LETTERS), max_size=7), max_size=8))
def test_builtin_dfa_agrees_with_semantics(f: Formula, traces: list[list[str]]) -> None:
    dfa = compile_dfa(f, LETTERS, backend="builtin")
    for trace in traces:
        assert dfa.accepts(trace) == evaluate(f, trace), (to_string(f), trace)
