"""One immutable AST for LTLf formulas, shared by both surface syntaxes.

Nodes are frozen dataclasses, so formulas are hashable values: two formulas are
equal iff they have the same tree. ``to_string`` prints a fully parenthesised
form that ``parse`` reads back to the same tree, in the standard syntax
(``G(c1 -> (F c2))``) or in the paper's VLM syntax (``G(c1_to_F_c2)``).
"""

from __future__ import annotations

import re
from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import Literal

Syntax = Literal["standard", "vlm"]

IDENTIFIER = re.compile(r"[A-Za-z_][A-Za-z0-9_]*")

# Words that are operators, so they cannot be proposition names in that syntax.
STANDARD_KEYWORDS = frozenset({"X", "WX", "F", "G", "U", "R", "W", "true", "false"})
VLM_PREFIX = frozenset({"not", "G", "F", "X", "WX"})
VLM_INFIX = frozenset({"U", "R", "W", "to", "and", "or", "iff"})
VLM_KEYWORDS = VLM_PREFIX | VLM_INFIX | {"true", "false"}


@dataclass(frozen=True)
class Formula:
    """Base class of all LTLf AST nodes (never instantiated itself)."""

    def __str__(self) -> str:
        return to_string(self)

    def children(self) -> tuple[Formula, ...]:
        """The direct sub-formulas, left to right (none for atoms and constants)."""
        return ()

    def with_children(self, children: tuple[Formula, ...]) -> Formula:
        """This node with its direct sub-formulas replaced (same operator)."""
        if children:
            raise ValueError(f"{type(self).__name__} has no sub-formulas to replace")
        return self

    def map(self, fn: Callable[[Formula], Formula]) -> Formula:
        """Bottom-up rewrite: each node is rebuilt from its rewritten children, then passed to ``fn``.

        ``f.map(lambda g: Atom("b") if g == Atom("a") else g)`` renames ``a`` to ``b``. Iterative, so
        deep formulas (a 1,000-term chain) do not hit Python's recursion limit; unchanged subtrees
        are returned as they are (``is``-identical).
        """
        done: dict[int, Formula] = {}
        for node in subformulas(self):
            kids = node.children()
            new_kids = tuple(done[id(k)] for k in kids)
            rebuilt = node if all(a is b for a, b in zip(kids, new_kids, strict=True)) else node.with_children(new_kids)
            done[id(node)] = fn(rebuilt)
        return done[id(self)]


@dataclass(frozen=True)
class Atom(Formula):
    """An atomic proposition: a cluster (``c3``, ``c3_1``) or a task label (``red_on_green``)."""

    name: str

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not IDENTIFIER.fullmatch(self.name):
            raise ValueError(
                f"proposition name {self.name!r} is not an identifier; use letters, digits and '_' "
                "(not starting with a digit)"
            )


@dataclass(frozen=True)
class Top(Formula):
    """``true``: holds at every position."""


@dataclass(frozen=True)
class Bottom(Formula):
    """``false``: holds nowhere."""


@dataclass(frozen=True)
class Unary(Formula):
    """A node with one operand (base class)."""

    operand: Formula

    def children(self) -> tuple[Formula, ...]:
        return (self.operand,)

    def with_children(self, children: tuple[Formula, ...]) -> Formula:
        (operand,) = children
        return replace(self, operand=operand)


@dataclass(frozen=True)
class Binary(Formula):
    """A node with two operands (base class)."""

    left: Formula
    right: Formula

    def children(self) -> tuple[Formula, ...]:
        return (self.left, self.right)

    def with_children(self, children: tuple[Formula, ...]) -> Formula:
        left, right = children
        return replace(self, left=left, right=right)


@dataclass(frozen=True)
class Not(Unary):
    """``!f``."""


@dataclass(frozen=True)
class Next(Unary):
    """``X f`` (strong next): a next position exists and ``f`` holds there."""


@dataclass(frozen=True)
class WeakNext(Unary):
    """``WX f`` (weak next): if a next position exists, ``f`` holds there."""


@dataclass(frozen=True)
class Eventually(Unary):
    """``F f``: ``f`` holds now or at some later position."""


@dataclass(frozen=True)
class Always(Unary):
    """``G f``: ``f`` holds now and at every later position."""


@dataclass(frozen=True)
class And(Binary):
    """``l & r``."""


@dataclass(frozen=True)
class Or(Binary):
    """``l | r``."""


@dataclass(frozen=True)
class Implies(Binary):
    """``l -> r``."""


@dataclass(frozen=True)
class Iff(Binary):
    """``l <-> r``."""


@dataclass(frozen=True)
class Until(Binary):
    """``l U r`` (strong until): ``r`` holds eventually and ``l`` holds until then."""


@dataclass(frozen=True)
class Release(Binary):
    """``l R r``: ``r`` holds up to and including the first position where ``l`` holds, or forever."""


@dataclass(frozen=True)
class WeakUntil(Binary):
    """``l W r``: ``l U r``, or ``l`` holds forever (``(l U r) | G l``)."""


TRUE = Top()
FALSE = Bottom()

# Each operator's surface form per syntax: (standard, vlm).
_OPERATOR_FORMS: dict[type, tuple[str, str]] = {
    Not: ("!", "not"),
    Next: ("X", "X"),
    WeakNext: ("WX", "WX"),
    Eventually: ("F", "F"),
    Always: ("G", "G"),
    And: ("&", "and"),
    Or: ("|", "or"),
    Implies: ("->", "to"),
    Iff: ("<->", "iff"),
    Until: ("U", "U"),
    Release: ("R", "R"),
    WeakUntil: ("W", "W"),
}


def subformulas(f: Formula) -> list[Formula]:
    """All nodes of ``f``, children before parents (post-order), without recursion (parsed formulas
    may be deep). A shared subtree appears once per occurrence."""
    out: list[Formula] = []
    stack: list[tuple[Formula, bool]] = [(f, False)]
    while stack:
        node, done = stack.pop()
        if done:
            out.append(node)
            continue
        stack.append((node, True))
        stack.extend((child, False) for child in reversed(node.children()))
    return out


def substitute_atoms(f: Formula, mapping: dict[str, Formula]) -> Formula:
    """``f`` with each ``Atom(name)`` whose name is in ``mapping`` replaced by ``mapping[name]``."""
    return f.map(lambda g: mapping.get(g.name, g) if isinstance(g, Atom) else g)


def atoms(f: Formula) -> frozenset[str]:
    """The names of the atomic propositions occurring in ``f``."""
    return frozenset(n.name for n in subformulas(f) if isinstance(n, Atom))


def next_free(f: Formula) -> bool:
    """Whether ``f`` uses no ``X``/``WX``: then it is stutter-insensitive (LTLf without next), i.e.
    repeating or collapsing consecutive equal letters of a trace never changes its verdict."""
    return not any(isinstance(n, Next | WeakNext) for n in subformulas(f))


def size(f: Formula) -> int:
    """The number of operators in ``f`` (atoms and constants count 0)."""
    return sum(1 for n in subformulas(f) if n.children())


def depth(f: Formula) -> int:
    """The nesting depth of operators (an atom has depth 0)."""
    d: dict[int, int] = {}
    for n in subformulas(f):
        d[id(n)] = 1 + max(d[id(k)] for k in n.children()) if n.children() else 0
    return d[id(f)]


def _check_atom(name: str, syntax: Syntax) -> None:
    if syntax == "standard":
        if name in STANDARD_KEYWORDS:
            raise ValueError(f"proposition {name!r} is a keyword of the standard syntax and cannot be printed in it")
        return
    parts = name.split("_")
    if any(p == "" for p in parts) or any(p in VLM_KEYWORDS for p in parts):
        raise ValueError(
            f"proposition {name!r} cannot be printed in the VLM syntax: its '_'-separated parts must be non-empty "
            f"and none may be an operator word ({', '.join(sorted(VLM_KEYWORDS))}); use the standard syntax"
        )


def to_string(f: Formula, syntax: Syntax = "standard") -> str:
    """Print ``f`` fully parenthesised, so that ``parse(to_string(f, syntax), syntax) == f``.

    Every operand that is not an atom or a constant is put in parentheses, so the
    output never depends on operator precedence. Raises ``ValueError`` when a
    proposition name cannot be written in ``syntax`` (a keyword, or in the VLM
    syntax a name with an operator word between its underscores).
    """
    if syntax not in ("standard", "vlm"):
        raise ValueError(f"syntax must be 'standard' or 'vlm', got {syntax!r}")
    vlm = syntax == "vlm"
    text: dict[int, str] = {}
    simple: dict[int, bool] = {}
    for n in subformulas(f):
        key = id(n)
        simple[key] = True
        if isinstance(n, Atom):
            _check_atom(n.name, syntax)
            text[key] = n.name
        elif isinstance(n, Top):
            text[key] = "true"
        elif isinstance(n, Bottom):
            text[key] = "false"
        elif isinstance(n, Unary):
            op = _OPERATOR_FORMS[type(n)][vlm]
            sub, sub_simple = text[id(n.operand)], simple[id(n.operand)]
            if vlm:
                text[key] = f"{op}_{sub}" if sub_simple else f"{op}({sub})"
            elif sub_simple:
                text[key] = f"{op}{sub}" if op == "!" else f"{op} {sub}"
            else:
                text[key] = f"{op}({sub})"
            simple[key] = False
        elif isinstance(n, Binary):
            op = _OPERATOR_FORMS[type(n)][vlm]
            parts = []
            for child in (n.left, n.right):
                s = text[id(child)]
                parts.append(s if simple[id(child)] else f"({s})")
            text[key] = f"{parts[0]}_{op}_{parts[1]}" if vlm else f"{parts[0]} {op} {parts[1]}"
            simple[key] = False
        else:
            raise TypeError(f"not an LTLf formula node: {n!r}")
    return text[id(f)]
