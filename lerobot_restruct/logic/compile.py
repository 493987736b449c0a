"""Compile an LTLf formula into a complete, minimal DFA over a one-hot alphabet.

Two backends give the same DFA (same language, same minimal state count, and,
after ``DFA.minimize``'s canonical numbering, equal objects):

* ``builtin``: the project's own compiler by formula progression (Bacchus &
  Kabanza style, for LTLf with strong and weak next obligations). The formula
  is put in negation normal form; a DFA state is a set of next-step
  obligations in a canonical DNF (clauses of strong/weak obligations, with
  absorption); reading a letter progresses each obligation; a state accepts
  iff one of its clauses holds only weak obligations (the trace may end
  there). Written here rather than taken from a library because no
  maintained pure-Python LTLf compiler knows that exactly one proposition
  holds per step, which is what makes ours cheap: letters that name no atom
  of the formula all behave alike, so each state is progressed once per atom
  of the formula plus once for "none of them", and the result is expanded to
  the full alphabet.
* ``spot``: Spot 2.13 (``spot.from_ltlf`` + ``translate`` to a Büchi automaton), then
  a subset construction over the one-hot letters read off its BDD edge guards,
  with the end-of-trace acceptance computed from the automaton's '!alive' lassos
  (:mod:`.spot_backend`).

Both build over letter classes and expand to the full alphabet with :mod:`.letter_classes`.

Both follow the empty-trace convention of :mod:`.semantics`: the initial state
accepts iff ``empty_trace_value(f)`` (Spot never accepts the empty trace, so
its initial state is split off when needed).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Literal

from . import ast as A
from .dfa import DFA
from .letter_classes import explore, prepare
from .spot_backend import compile_spot, spot_available

Backend = Literal["auto", "spot", "builtin"]


# ---------------------------------------------------------------------------
# builtin: progression
_TRUE, _FALSE = 0, 1
_TRUE_DNF: frozenset[frozenset[int]] = frozenset({frozenset()})
_FALSE_DNF: frozenset[frozenset[int]] = frozenset()


class _NNF:
    """Negation normal form as an interned DAG: node ids index ``self.nodes`` (kind, args)."""

    def __init__(self, atom_index: dict[str, int]) -> None:
        self.atom_index = atom_index
        self.nodes: list[tuple] = [("true",), ("false",)]
        self.ids: dict[tuple, int] = {("true",): _TRUE, ("false",): _FALSE}

    def mk(self, key: tuple) -> int:
        i = self.ids.get(key)
        if i is None:
            i = self.ids[key] = len(self.nodes)
            self.nodes.append(key)
        return i

    # Simplifications are only those valid at an existing position: every NNF node is
    # evaluated there (obligations are checked only once the next letter is read), so
    # e.g. F true = true even though F true fails on the empty trace.
    def and_(self, a: int, b: int) -> int:
        return self._junction("&", _FALSE, _TRUE, a, b)

    def or_(self, a: int, b: int) -> int:
        return self._junction("|", _TRUE, _FALSE, a, b)

    def _junction(self, kind: str, absorbing: int, unit: int, a: int, b: int) -> int:
        """``a & b`` (absorbing false, unit true) or ``a | b`` (absorbing true, unit false), simplified."""
        if a == absorbing or b == absorbing:
            return absorbing
        if a == unit or a == b:
            return b
        if b == unit:
            return a
        return self.mk((kind, min(a, b), max(a, b)))

    def unary(self, kind: str, c: int) -> int:
        if c in (_TRUE, _FALSE):
            if kind in ("F", "G") or (kind == "X" and c == _FALSE) or (kind == "WX" and c == _TRUE):
                return c
        if kind in ("F", "G") and self.nodes[c][0] == kind:
            return c  # F F f = F f, G G f = G f
        return self.mk((kind, c))

    def binary(self, kind: str, a: int, b: int) -> int:
        if b in (_TRUE, _FALSE) and kind in ("U", "R"):
            return b  # f U true = true, f U false = false, and the same for R
        if kind == "W" and b == _TRUE:
            return _TRUE
        if (kind in ("U", "W") and a == _FALSE) or (kind == "R" and a == _TRUE):
            return b
        return self.mk((kind, a, b))

    def build(self, f: A.Formula, neg: bool) -> int:
        """The NNF of ``f`` (of ``!f`` when ``neg``)."""
        # Memo by object identity: hashing a frozen-dataclass tree is recursive and slow,
        # and the nodes stay alive for the whole call because ``f`` holds them.
        self._memo: dict[tuple[int, bool], int] = {}
        return self._build(f, neg)

    def _build(self, f: A.Formula, neg: bool) -> int:
        key = (id(f), neg)
        r = self._memo.get(key)
        if r is None:
            r = self._memo[key] = self._build_node(f, neg)
        return r

    def _build_node(self, f: A.Formula, neg: bool) -> int:
        b = self._build
        if isinstance(f, A.Atom):
            return self.mk(("n" if neg else "a", self.atom_index[f.name]))
        if isinstance(f, A.Top):
            return _FALSE if neg else _TRUE
        if isinstance(f, A.Bottom):
            return _TRUE if neg else _FALSE
        if isinstance(f, A.Not):
            return b(f.operand, not neg)
        if isinstance(f, A.And | A.Or):
            conj = isinstance(f, A.And) != neg
            op = self.and_ if conj else self.or_
            return op(b(f.left, neg), b(f.right, neg))
        if isinstance(f, A.Implies):  # l -> r == !l | r
            if neg:
                return self.and_(b(f.left, False), b(f.right, True))
            return self.or_(b(f.left, True), b(f.right, False))
        if isinstance(f, A.Iff):
            pl, nl, pr, nr = b(f.left, False), b(f.left, True), b(f.right, False), b(f.right, True)
            if neg:
                return self.or_(self.and_(pl, nr), self.and_(nl, pr))
            return self.and_(self.or_(nl, pr), self.or_(pl, nr))
        if isinstance(f, A.Next | A.WeakNext):
            strong = isinstance(f, A.Next) != neg
            return self.unary("X" if strong else "WX", b(f.operand, neg))
        if isinstance(f, A.Eventually | A.Always):
            ev = isinstance(f, A.Eventually) != neg
            return self.unary("F" if ev else "G", b(f.operand, neg))
        if isinstance(f, A.Until | A.Release):
            until = isinstance(f, A.Until) != neg
            return self.binary("U" if until else "R", b(f.left, neg), b(f.right, neg))
        if isinstance(f, A.WeakUntil):
            if not neg:
                return self.binary("W", b(f.left, False), b(f.right, False))
            # !(l W r) == !r U (!l & !r)
            nl, nr = b(f.left, True), b(f.right, True)
            return self.binary("U", nr, self.and_(nl, nr))
        raise TypeError(f"not an LTLf formula node: {f!r}")


def _dnf_or(a: frozenset, b: frozenset) -> frozenset:
    if not a:
        return b
    if not b or a == b:
        return a
    return _absorb(a | b)


def _dnf_and(a: frozenset, b: frozenset) -> frozenset:
    if not a or not b:
        return _FALSE_DNF
    if a == _TRUE_DNF:
        return b
    if b == _TRUE_DNF:
        return a
    return _absorb({_clause(x | y) for x in a for y in b})


def _clause(c: frozenset[int]) -> frozenset[int]:
    """A strong obligation (odd id) implies the weak one on the same node (even id): drop the weak one."""
    weak_dominated = [o for o in c if not o & 1 and (o | 1) in c]
    return c.difference(weak_dominated) if weak_dominated else c


def _absorb(clauses: set | frozenset) -> frozenset:
    """Drop clauses that contain another clause (x | (x & y) == x)."""
    if len(clauses) < 2:
        return frozenset(clauses)
    keep: list[frozenset[int]] = []
    for c in sorted(clauses, key=len):
        if not any(k <= c for k in keep):
            keep.append(c)
    return frozenset(keep)


class _Progression:
    def __init__(self, nnf: _NNF) -> None:
        self.nnf = nnf
        self.memo: dict[tuple[int, int], frozenset] = {}

    def prog(self, node: int, cls: int) -> frozenset:
        """The obligations for the next step after reading letter class ``cls`` where ``node`` must hold.

        ``cls`` is the index of the one atom that is true, or ``n_atoms`` for none. An
        obligation is ``2 * node + 1`` (strong: a next step must exist) or ``2 * node`` (weak).
        """
        key = (node, cls)
        r = self.memo.get(key)
        if r is not None:
            return r
        kind, *args = self.nnf.nodes[node]
        p = self.prog
        if kind == "true":
            r = _TRUE_DNF
        elif kind == "false":
            r = _FALSE_DNF
        elif kind == "a":
            r = _TRUE_DNF if args[0] == cls else _FALSE_DNF
        elif kind == "n":
            r = _FALSE_DNF if args[0] == cls else _TRUE_DNF
        elif kind == "&":
            r = _dnf_and(p(args[0], cls), p(args[1], cls))
        elif kind == "|":
            r = _dnf_or(p(args[0], cls), p(args[1], cls))
        elif kind == "X":
            r = frozenset({frozenset({2 * args[0] + 1})})
        elif kind == "WX":
            r = frozenset({frozenset({2 * args[0]})})
        elif kind == "F":  # F f = f | X F f
            r = _dnf_or(p(args[0], cls), frozenset({frozenset({2 * node + 1})}))
        elif kind == "G":  # G f = f & WX G f
            r = _dnf_and(p(args[0], cls), frozenset({frozenset({2 * node})}))
        elif kind == "U":  # l U r = r | (l & X(l U r))
            r = _dnf_or(p(args[1], cls), _dnf_and(p(args[0], cls), frozenset({frozenset({2 * node + 1})})))
        elif kind == "R":  # l R r = r & (l | WX(l R r))
            r = _dnf_and(p(args[1], cls), _dnf_or(p(args[0], cls), frozenset({frozenset({2 * node})})))
        elif kind == "W":  # l W r = r | (l & WX(l W r))
            r = _dnf_or(p(args[1], cls), _dnf_and(p(args[0], cls), frozenset({frozenset({2 * node})})))
        else:  # pragma: no cover - _NNF only makes the kinds above
            raise AssertionError(kind)
        self.memo[key] = r
        return r


def _compile_builtin(f: A.Formula, letters: tuple[str, ...], used: list[str], max_states: int) -> DFA:
    nnf = _NNF({a: i for i, a in enumerate(used)})
    root = nnf.build(f, False)
    progression = _Progression(nnf)
    clause_memo: dict[tuple[frozenset[int], int], frozenset] = {}

    def clause_succ(clause: frozenset[int], cls: int) -> frozenset:
        key = (clause, cls)
        r = clause_memo.get(key)
        if r is None:
            r = _TRUE_DNF
            for o in clause:
                r = _dnf_and(r, progression.prog(o >> 1, cls))
                if not r:
                    break
            clause_memo[key] = r
        return r

    def successor(dnf: frozenset | None, cls: int) -> frozenset:
        if dnf is None:
            return progression.prog(root, cls)
        succ = _FALSE_DNF
        for clause in dnf:
            succ = _dnf_or(succ, clause_succ(clause, cls))
        return succ

    def accepts(dnf: frozenset) -> bool:  # the trace may end here: some clause holds only weak obligations
        return any(all(not o & 1 for o in c) for c in dnf)

    # State 0 is the formula itself (it must hold at position 0); the others are DNFs of obligations.
    return explore(f, letters, used, None, successor, accepts, max_states)


def compile_dfa(
    formula: A.Formula | str, alphabet: Sequence[str], backend: Backend = "auto", max_states: int = 100_000
) -> DFA:
    """The complete minimal DFA of ``formula`` over the one-hot ``alphabet``.

    Each letter is exactly one element of ``alphabet``: letter ``c`` makes the
    proposition ``c`` true and every other one false. The DFA accepts exactly the
    traces that satisfy the formula (:func:`.semantics.evaluate`, including the
    empty-trace convention). Its ``formula`` field holds the formula for display.

    Args:
        formula: an AST, or text in either syntax (parsed with ``alphabet``).
        alphabet: the letters (clusters), in the order of the DFA's columns.
        backend: ``"builtin"`` (progression), ``"spot"``, or ``"auto"``: Spot when it
            can be imported, else builtin.
        max_states: give up (``DFATooLargeError``) once the construction reaches this many
            states, rather than run for hours: e.g. ``F c0 & ... & F c19`` needs 2^20 states.

    Raises:
        UnknownPropositionError: the formula names a proposition not in ``alphabet``.
        LTLfParseError: ``formula`` is text that does not parse.
        ImportError: ``backend="spot"`` and Spot is not installed.
        DFATooLargeError: the DFA would exceed ``max_states`` states.
    """
    if backend not in ("auto", "spot", "builtin"):
        raise ValueError(f"backend must be 'auto', 'spot' or 'builtin', got {backend!r}")
    if not isinstance(max_states, int) or max_states < 1:
        raise ValueError(f"max_states must be a positive int, got {max_states!r}")
    f, letters, used = prepare(formula, alphabet)
    if backend == "auto":
        backend = "spot" if spot_available() else "builtin"
    if backend == "spot":
        if not spot_available():
            raise ImportError(
                "backend='spot' needs Spot: pip install spottl (Linux x86_64), or use backend='builtin'"
            )
        return compile_spot(f, letters, used, max_states)
    return _compile_builtin(f, letters, used, max_states)
