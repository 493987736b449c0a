"""Hand-written LTLf cases: the paper's examples, operator edge cases, both backends, error messages."""

from __future__ import annotations

import pytest

from lerobot_restruct.logic import (
    FALSE,
    TRUE,
    Always,
    And,
    Atom,
    DFATooLargeError,
    Eventually,
    Iff,
    Implies,
    LTLfParseError,
    Next,
    Not,
    Or,
    Release,
    UnknownPropositionError,
    Until,
    WeakNext,
    WeakUntil,
    atoms,
    compile_dfa,
    depth,
    empty_trace_value,
    evaluate,
    looks_like_vlm,
    parse,
    size,
    spot_available,
    to_string,
)

a, b, c = Atom("a"), Atom("b"), Atom("c")
c1, c3, c5 = Atom("c1"), Atom("c3"), Atom("c5")
BACKENDS = ["builtin", pytest.param("spot", marks=pytest.mark.skipif(not spot_available(), reason="no Spot"))]


# -- the paper's VLM examples --------------------------------------------------
@pytest.mark.parametrize(
    ("text", "expected"),
    [
        ("G_not_c3", Always(Not(c3))),
        ("F_c5", Eventually(c5)),
        ("(not_c1_U_c3)_and_G(c1_to_G(not_c3))", And(Until(Not(c1), c3), Always(Implies(c1, Always(Not(c3)))))),
        ("G(not(c3))", Always(Not(c3))),
        ("not(F_c5)", Not(Eventually(c5))),
        ("c1_or_c3_and_c5", Or(c1, And(c3, c5))),
        ("c1_to_c3_to_c5", Implies(c1, Implies(c3, c5))),
        ("G_c3_1", Always(Atom("c3_1"))),
        ("F_red_on_green", Eventually(Atom("red_on_green"))),
        ("X_c1_and_WX_c3", And(Next(c1), WeakNext(c3))),
        ("c1_R_c3_iff_c1_W_c5", Iff(Release(c1, c3), WeakUntil(c1, c5))),
        ("G_true_or_false", Or(Always(TRUE), FALSE)),
        ("( not_c1 )_U_( c3 )", Until(Not(c1), c3)),
    ],
)
def test_vlm_syntax(text: str, expected: object) -> None:
    assert parse(text, syntax="vlm") == expected
    assert parse(text) == expected  # auto detects the VLM syntax


def test_the_paper_examples_compile_and_mean_what_they_say() -> None:
    alphabet = [f"c{k}" for k in range(6)]
    never_c3 = compile_dfa("G_not_c3", alphabet)
    assert never_c3.num_states == 2
    assert never_c3.accepts(["c0", "c1", "c2"]) and not never_c3.accepts(["c0", "c3", "c1"])
    reach_c5 = compile_dfa("F_c5", alphabet)
    assert reach_c5.accepts(["c0", "c5", "c0"]) and not reach_c5.accepts(["c0", "c1"])
    third = compile_dfa("(not_c1_U_c3)_and_G(c1_to_G(not_c3))", alphabet)
    assert third.accepts(["c0", "c3", "c1", "c0"])
    assert not third.accepts(["c1", "c3"])  # c1 before c3
    assert not third.accepts(["c3", "c1", "c3"])  # c3 after c1
    assert not third.accepts(["c0", "c2"])  # c3 never reached


def test_vlm_alphabet_disambiguates_underscored_names() -> None:
    # Without an alphabet 'to' is an operator; with it, the longest alphabet name wins.
    assert parse("G_hand_to_mouth", syntax="vlm") == Implies(Always(Atom("hand")), Atom("mouth"))
    assert parse("G_hand_to_mouth", alphabet=["hand_to_mouth", "c0"]) == Always(Atom("hand_to_mouth"))
    assert parse("c3_1_U_c3", alphabet=["c3", "c3_1"]) == Until(Atom("c3_1"), c3)
    assert parse("(a)_and_(b)", alphabet=["a", "b", "a_and_b"]) == And(a, b)
    assert parse("a_and_b", alphabet=["a", "b", "a_and_b"]) == Atom("a_and_b")


def test_auto_syntax_detection() -> None:
    assert looks_like_vlm("G_not_c3") and looks_like_vlm("not(c1)") and looks_like_vlm("F(c1)_and_F(c2)")
    assert not looks_like_vlm("G !c3") and not looks_like_vlm("F(red_on_green) & G(!c1)")
    assert not looks_like_vlm("c1 U c3") and not looks_like_vlm("F red_on_green")
    assert not looks_like_vlm("F hand_to_mouth", alphabet=["hand_to_mouth"])
    assert parse("F(red_on_green) & c3_1") == And(Eventually(Atom("red_on_green")), Atom("c3_1"))


# -- standard syntax ------------------------------------------------------------------
@pytest.mark.parametrize(
    ("text", "expected"),
    [
        ("F(pick_red & X F pick_green)", Eventually(And(Atom("pick_red"), Next(Eventually(Atom("pick_green")))))),
        ("!a U b & c -> a", Implies(And(Until(Not(a), b), c), a)),
        ("a U b U c", Until(a, Until(b, c))),
        ("a R b W c", Release(a, WeakUntil(b, c))),
        ("a -> b -> c", Implies(a, Implies(b, c))),
        ("a & b & c", And(And(a, b), c)),
        ("a | b & c", Or(a, And(b, c))),
        ("a <-> b -> c", Iff(a, Implies(b, c))),
        ("a <-> b <-> c", Iff(Iff(a, b), c)),
        ("X[!] a", Next(a)),
        ("X a", Next(a)),
        ("WX a", WeakNext(a)),
        ("~a && b || c => a <=> b", Iff(Implies(Or(And(Not(a), b), c), a), b)),
        ("G F a", Always(Eventually(a))),
        ("!!a", Not(Not(a))),
        ("true U false", Until(TRUE, FALSE)),
        ("Fa", Atom("Fa")),
        ("X(a)U b", Until(Next(a), b)),
        ("F a U b", Until(Eventually(a), b)),
    ],
)
def test_standard_syntax(text: str, expected: object) -> None:
    assert parse(text, syntax="standard") == expected
    assert parse(text) == expected


def test_to_string_is_fully_parenthesised() -> None:
    f = And(Until(Not(c1), c3), Always(Implies(c1, Always(Not(c3)))))
    assert to_string(f) == "((!c1) U c3) & (G(c1 -> (G(!c3))))"
    assert to_string(f, "vlm") == "((not_c1)_U_c3)_and_(G(c1_to_(G(not_c3))))"
    assert str(Next(a)) == "X a"
    with pytest.raises(ValueError, match="VLM syntax"):
        to_string(Atom("hand_to_mouth"), "vlm")
    with pytest.raises(ValueError, match="keyword"):
        to_string(Atom("G"))


def test_atoms_size_depth() -> None:
    f = parse("(not_c1_U_c3)_and_G(c1_to_G(not_c3))")
    assert atoms(f) == {"c1", "c3"}
    assert size(f) == 7
    assert depth(f) == 5
    assert size(a) == 0 and atoms(TRUE) == frozenset()


# -- semantics edge cases -----------------------------------------------------------------
@pytest.mark.parametrize(
    ("text", "trace", "holds"),
    [
        ("X a", ["b"], False),  # strong next needs a next step
        ("WX a", ["b"], True),  # weak next holds at the last step
        ("X true", ["b"], False),
        ("WX false", ["b"], True),
        ("X a", ["b", "a"], True),
        ("WX a", ["b", "b"], False),
        ("G a", ["a", "a"], True),
        ("G a", ["a", "b"], False),
        ("F a", ["b", "b", "a"], True),
        ("a U b", ["a", "a"], False),  # strong until needs b
        ("a W b", ["a", "a"], True),  # weak until does not
        ("a W b", ["a", "c"], False),
        ("a U b", ["b"], True),
        ("a R b", ["b", "b"], True),  # G b satisfies a R b
        ("a R b", ["b", "a"], False),  # a must come together with b
        ("a R b", [{"a", "b"}, "c"], True),
        ("G(a -> X b)", ["a", "b", "a"], False),  # the last a has no next step
        ("G(a -> WX b)", ["a", "b", "a"], True),
        ("F(pick_red & X F pick_green)", ["pick_red", "x", "pick_green"], True),
        ("F(pick_red & X F pick_green)", ["pick_green", "pick_red"], False),
        ("F(pick_red & X F pick_green)", [{"pick_red", "pick_green"}], False),
        ("G F a", ["b", "a"], True),  # on finite traces: the last step is a
        ("F G a", ["a", "b"], False),
        ("a & b", [{"a", "b"}], True),  # task-label letters: several labels may hold
    ],
)
def test_semantics(text: str, trace: list, holds: bool) -> None:
    assert evaluate(parse(text), trace) is holds


@pytest.mark.parametrize(
    ("text", "holds"),
    [
        ("a", False), ("!a", True), ("true", True), ("false", False), ("X a", False), ("WX a", True),
        ("F a", False), ("G a", True), ("a U b", False), ("a R b", True), ("a W b", True),
        ("!(G a)", False), ("G false", True), ("F true", False), ("a -> b", True),
    ],
)  # fmt: skip
def test_empty_trace_convention(text: str, holds: bool) -> None:
    f = parse(text)
    assert evaluate(f, []) is holds
    assert empty_trace_value(f) is holds
    alphabet = ["a", "b", "c"]
    for backend in ("builtin", "spot") if spot_available() else ("builtin",):
        assert compile_dfa(f, alphabet, backend=backend).accepts([]) is holds, backend


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize(
    ("text", "states"),
    [
        ("true", 1), ("false", 1), ("c0 & c1", 1),  # one-hot: two clusters never hold together
        ("G !c3", 2), ("F c5", 2), ("c0", 3), ("X c0", 4), ("G(c1 -> X c2)", 3), ("c1 U c2", 3),
        ("F(c1 & X F c2)", 3), ("G false", 2),
    ],
)  # fmt: skip
def test_minimal_state_counts(backend: str, text: str, states: int) -> None:
    dfa = compile_dfa(text, [f"c{k}" for k in range(6)], backend=backend)
    assert dfa.num_states == states, str(dfa)
    assert dfa.formula == to_string(parse(text))


def test_backends_agree_on_the_paper_formulas() -> None:
    if not spot_available():
        pytest.skip("no Spot")
    alphabet = [f"c{k}" for k in range(30)]
    for text in ["G_not_c3", "F_c5", "(not_c1_U_c3)_and_G(c1_to_G(not_c3))", "F(c1 & X F c2)", "c1 W (c2 R c3)"]:
        assert compile_dfa(text, alphabet, "builtin") == compile_dfa(text, alphabet, "spot"), text


def test_auto_backend_and_letter_order() -> None:
    dfa = compile_dfa("F c1", ["c2", "c1", "c0"])
    assert dfa.alphabet == ("c2", "c1", "c0")
    assert dfa.accepts(["c2", "c1"]) and not dfa.accepts(["c0", "c2"])


def test_compile_uses_the_project_dfa_type() -> None:
    dfa = compile_dfa(Always(Not(c3)), ["c1", "c3"])
    assert dfa.live_states() and dfa.is_dead(dfa.step(dfa.initial, "c3"))
    assert dfa.to_json()["formula"] == "G(!c3)"


# -- errors --------------------------------------------------------------------
@pytest.mark.parametrize(
    ("text", "syntax", "position", "expected"),
    [
        ("F(c1 & c3 c2)", "standard", 10, "')' or an operator"),
        ("F(c1 & c3", "standard", 9, "')' or an operator"),
        ("c1 c2", "standard", 3, "an operator or end of input"),
        ("c1 &", "standard", 4, "a proposition, 'true', 'false', a unary operator or '('"),
        ("& c1", "standard", 0, "a proposition, 'true', 'false', a unary operator or '('"),
        ("()", "standard", 1, "a proposition, 'true', 'false', a unary operator or '('"),
        ("c1)", "standard", 2, "an operator or end of input"),
        ("c1 # c2", "standard", 3, "a proposition, an operator or a parenthesis"),
        ("", "auto", 0, "a formula"),
        ("   ", "standard", 3, "a formula"),
        ("G_not_", "vlm", 6, "a proposition, 'true', 'false', a unary operator or '('"),
        ("c1_and_and_c2", "vlm", 7, "a proposition, 'true', 'false', a unary operator or '('"),
        ("G(c1_c2", "vlm", 7, "')' or an operator"),
        ("G_3", "vlm", 2, "a proposition"),
        ("c1_U_c3 & c2", "vlm", 8, "a proposition, an operator word joined by '_', or a parenthesis"),
    ],
)
def test_parse_errors(text: str, syntax: str, position: int, expected: str) -> None:
    with pytest.raises(LTLfParseError) as info:
        parse(text, syntax=syntax)  # type: ignore[arg-type]
    assert info.value.position == position
    assert info.value.expected == expected
    assert str(info.value).startswith(f"at position {position}: expected {expected}, found ")


def test_parse_error_message_shows_the_token_and_a_caret() -> None:
    with pytest.raises(LTLfParseError) as info:
        parse("(c1 & c3 c2)")
    message = str(info.value)
    assert message.splitlines()[0] == "at position 9: expected ')' or an operator, found 'c2'"
    assert message.splitlines()[2].index("^") == 2 + 9
    assert isinstance(info.value, ValueError)


def test_deep_nesting_is_a_parse_error_not_a_crash() -> None:
    with pytest.raises(LTLfParseError, match="nested"):
        parse("(" * 5000 + "a" + ")" * 5000)
    with pytest.raises(LTLfParseError, match="deep"):
        parse("!" * 5000 + "a")
    with pytest.raises(LTLfParseError, match="deep"):
        parse(" & ".join(["a"] * 5000))
    assert depth(parse("!" * 150 + "a")) == 150


def test_a_long_flat_chain_is_reported_as_too_many_terms_and_not_echoed_whole() -> None:
    text = " & ".join(["red_on_green"] * 1000)
    with pytest.raises(LTLfParseError) as info:
        parse(text, alphabet=["red_on_green"])
    message = str(info.value)
    assert "too many terms: 1000 joined by '&'" in message and "too long (14997 characters)" in message
    assert "nested 1000" not in message and len(message) < 400  # no 15 KB echo
    assert info.value.position == text.index("&")
    # a chain below the limit parses; real nesting keeps its own message
    assert depth(parse(" & ".join(["a"] * 150))) == 149
    with pytest.raises(LTLfParseError, match="nested at most 200"):
        parse("F " * 300 + "a")


def test_a_huge_token_or_many_unknown_names_are_not_echoed_whole() -> None:
    with pytest.raises(LTLfParseError) as info:
        parse("a " + "b" * 20_000)
    assert len(str(info.value)) < 400 and "characters)" in str(info.value)
    with pytest.raises(UnknownPropositionError) as unknown:
        parse(" | ".join(f"x{k}" for k in range(100)), alphabet=["a"])
    assert "... (80 more)" in str(unknown.value) and len(str(unknown.value)) < 600


@pytest.mark.parametrize(
    ("text", "atom", "rewrite"),
    [
        ("F_red_on_green & G(!green_on_red)", "F_red_on_green", "F red_on_green"),
        ("G(!green_on_red) | not_red_on_green", "not_red_on_green", "!red_on_green"),
        ("F_red_on_green_and_!green_on_red", "F_red_on_green_and_", None),
    ],
)
def test_mixing_the_two_syntaxes_is_named(text: str, atom: str, rewrite: str | None) -> None:
    with pytest.raises(LTLfParseError) as info:
        parse(text, alphabet=["red_on_green", "green_on_red"])
    message = str(info.value)
    assert "two syntaxes are mixed" in message and repr(atom) in message
    assert info.value.position == text.index(atom)
    if rewrite is not None:
        assert f"as {rewrite!r}" in message
    # a proposition that merely contains an operator word is not a mix
    with pytest.raises(UnknownPropositionError):
        parse("F hand_to_mouth & G a", alphabet=["a"])


def test_unknown_proposition_lists_the_valid_ones() -> None:
    with pytest.raises(UnknownPropositionError) as info:
        parse("F c9 & G !c7", alphabet=["c0", "c1", "c2"])
    err = info.value
    assert err.unknown == ["c7", "c9"] and err.valid == ["c0", "c1", "c2"]
    assert "'c7', 'c9'" in str(err) and "c0, c1, c2" in str(err)
    for backend in ("builtin", "spot") if spot_available() else ("builtin",):
        with pytest.raises(UnknownPropositionError, match="c0, c1"):
            compile_dfa(Eventually(Atom("c9")), ["c0", "c1"], backend=backend)
        with pytest.raises(UnknownPropositionError):
            compile_dfa("F_c9", ["c0", "c1"], backend=backend)


@pytest.mark.parametrize("backend", BACKENDS)
def test_state_limit(backend: str) -> None:
    alphabet = [f"c{k}" for k in range(10)]
    every = " & ".join(f"F c{k}" for k in range(10))  # 2^10 states: which clusters were seen
    with pytest.raises(DFATooLargeError, match="more than 100 states"):
        compile_dfa(every, alphabet, backend=backend, max_states=100)
    assert compile_dfa("F c0 & F c1 & F c2", alphabet, backend=backend, max_states=100).num_states == 8


def test_bad_arguments() -> None:
    with pytest.raises(ValueError, match="empty"):
        compile_dfa("true", [])
    with pytest.raises(ValueError, match="duplicate"):
        compile_dfa("c0", ["c0", "c0"])
    with pytest.raises(TypeError, match="sequence"):
        compile_dfa("c0", "c0")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="max_states"):
        compile_dfa("c0", ["c0"], max_states=0)
    with pytest.raises(ValueError, match="backend"):
        compile_dfa("c0", ["c0"], backend="mona")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="syntax"):
        parse("a", syntax="ltl")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="identifier"):
        Atom("3x")
    with pytest.raises(TypeError, match="letter 1"):
        evaluate(a, ["a", 3])  # type: ignore[list-item]
