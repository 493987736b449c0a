"""The AST's traversal (children, map, substitute_atoms) and the one evaluator against the definitions."""

from __future__ import annotations

import random

import pytest
from ltlf_reference import evaluate_by_definition

from lerobot_restruct.logic import Always, And, Atom, Eventually, Not, Or, Until, evaluate, parse
from lerobot_restruct.logic.ast import depth, size, subformulas, substitute_atoms
from restruct_dev.sampling import random_formula


def test_children_and_with_children_rebuild_every_operator() -> None:
    f = parse("G(a -> X(b U !c)) & (d R WX e) | F(f W true) <-> false")
    for node in subformulas(f):
        assert node.with_children(node.children()) == node
        assert type(node.with_children(node.children())) is type(node)
    assert Atom("a").children() == ()
    with pytest.raises(ValueError, match="no sub-formulas"):
        Atom("a").with_children((Atom("b"),))


def test_map_rewrites_bottom_up_and_keeps_untouched_subtrees() -> None:
    f = parse("F(a & G b) | b")
    seen: list[str] = []
    renamed = f.map(lambda g: (seen.append(str(g)), Atom("z") if g == Atom("b") else g)[1])
    assert renamed == parse("F(a & G z) | z")
    assert seen.index("a") < seen.index("G z") < seen.index("a & (G z)")  # children first
    left = f.left  # type: ignore[attr-defined]
    assert f.map(lambda g: g) is f and parse("x | " + str(left)).map(lambda g: g).right is not None
    same = Or(left, Atom("q")).map(lambda g: Atom("r") if g == Atom("q") else g)
    assert same.left is left  # the untouched subtree is shared, not copied


def test_substitute_atoms_grounds_labels_into_formulas() -> None:
    f = parse("F(red_on_green) & G(!green_on_red)")
    out = substitute_atoms(f, {"red_on_green": parse("c1 | c2"), "green_on_red": Atom("c3")})
    assert out == And(Eventually(Or(Atom("c1"), Atom("c2"))), Always(Not(Atom("c3"))))
    assert substitute_atoms(f, {}) is f


def test_deep_formulas_need_no_recursion() -> None:
    chain = Atom("a0")
    for i in range(1, 3000):
        chain = And(chain, Atom(f"a{i}"))
    assert size(chain) == 2999 and depth(chain) == 2999
    assert substitute_atoms(chain, {"a0": Atom("b")}).map(lambda g: g) is not chain
    assert evaluate(Until(Atom("x"), chain), [{f"a{i}" for i in range(3000)}])


def test_the_evaluator_agrees_with_the_definitions() -> None:
    rng = random.Random(0)
    props = ["a", "b", "c"]
    for _ in range(500):
        f = random_formula(rng, props, max_depth=5)
        for n in (0, 1, 2, 5, 9):
            trace = [{p for p in props if rng.random() < 0.4} for _ in range(n)]
            assert evaluate(f, trace) == evaluate_by_definition(f, trace), (f, trace)
