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
  with the end-of-trace acceptance computed from the automaton's '!alive' lassos.

Both follow the empty-trace convention of :mod:`.semantics`: the initial state
accepts iff ``empty_trace_value(f)`` (Spot never accepts the empty trace, so
its initial state is split off when needed).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Literal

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
    atoms,
    to_string,
)
from .dfa import DFA
from .errors import UnknownPropositionError
from .parser import parse
from .semantics import empty_trace_value

Backend = Literal["auto", "spot", "builtin"]


class DFATooLargeError(ValueError):
    """The formula's DFA has more states than the caller allowed (``max_states``)."""

    def __init__(self, formula: Formula, max_states: int) -> None:
        self.max_states = max_states
        super().__init__(
            f"the DFA of {_display(formula)} has more than {max_states} states; simplify the preference "
            "(fewer independent F/U obligations or nested X), or raise max_states"
        )


def _check_alphabet(alphabet: Sequence[str]) -> tuple[str, ...]:
    if isinstance(alphabet, str) or not isinstance(alphabet, Sequence):
        raise TypeError(
            f"alphabet must be a sequence of proposition names (e.g. ['c0', 'c1']), got {type(alphabet).__name__}"
        )
    letters = tuple(alphabet)
    if not letters:
        raise ValueError("alphabet is empty; a one-hot DFA needs at least one letter (one per cluster)")
    bad = [a for a in letters if not isinstance(a, str)]
    if bad:
        raise TypeError(f"alphabet letters must be str, got {bad[:5]!r}")
    if len(set(letters)) != len(letters):
        dup = sorted({a for a in letters if letters.count(a) > 1})
        raise ValueError(f"alphabet has duplicate letters {dup}; each cluster must appear once")
    return letters


def _prepare(formula: Formula | str, alphabet: Sequence[str]) -> tuple[Formula, tuple[str, ...], list[str]]:
    letters = _check_alphabet(alphabet)
    f = parse(formula, alphabet=letters) if isinstance(formula, str) else formula
    if not isinstance(f, Formula):
        raise TypeError(f"formula must be a Formula or a str, got {type(formula).__name__}")
    names = atoms(f)
    unknown = names - set(letters)
    if unknown:
        raise UnknownPropositionError(unknown, letters)
    # The formula's atoms in alphabet order, so class numbering is deterministic.
    used = [a for a in letters if a in names]
    return f, letters, used


def _display(f: Formula) -> str:
    try:
        return to_string(f)
    except ValueError:  # a programmatic atom named like a keyword; repr still identifies it
        return repr(f)


def _expand(
    letters: tuple[str, ...],
    used: list[str],
    class_rows: list[list[int]],
    accepting: set[int],
    formula: Formula,
) -> DFA:
    """Expand a DFA over letter classes (used atoms, then 'none') to the full alphabet; minimise."""
    index = {a: i for i, a in enumerate(used)}
    none = len(used)
    column = [index.get(a, none) for a in letters]
    transitions = tuple(tuple(row[c] for c in column) for row in class_rows)
    return DFA(letters, transitions, frozenset(accepting), 0, _display(formula)).minimize()


def _class_count(letters: tuple[str, ...], used: list[str]) -> int:
    """Letter classes: one per used atom, plus 'none of them' when some letter is not an atom."""
    return len(used) + (1 if len(used) < len(letters) else 0)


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
        if a == _FALSE or b == _FALSE:
            return _FALSE
        if a == _TRUE or a == b:
            return b
        if b == _TRUE:
            return a
        return self.mk(("&", min(a, b), max(a, b)))

    def or_(self, a: int, b: int) -> int:
        if a == _TRUE or b == _TRUE:
            return _TRUE
        if a == _FALSE or a == b:
            return b
        if b == _FALSE:
            return a
        return self.mk(("|", min(a, b), max(a, b)))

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

    def build(self, f: Formula, neg: bool) -> int:
        """The NNF of ``f`` (of ``!f`` when ``neg``)."""
        # Memo by object identity: hashing a frozen-dataclass tree is recursive and slow,
        # and the nodes stay alive for the whole call because ``f`` holds them.
        self._memo: dict[tuple[int, bool], int] = {}
        return self._build(f, neg)

    def _build(self, f: Formula, neg: bool) -> int:
        key = (id(f), neg)
        r = self._memo.get(key)
        if r is None:
            r = self._memo[key] = self._build_node(f, neg)
        return r

    def _build_node(self, f: Formula, neg: bool) -> int:
        b = self._build
        if isinstance(f, Atom):
            return self.mk(("n" if neg else "a", self.atom_index[f.name]))
        if isinstance(f, Top):
            return _FALSE if neg else _TRUE
        if isinstance(f, Bottom):
            return _TRUE if neg else _FALSE
        if isinstance(f, Not):
            return b(f.operand, not neg)
        if isinstance(f, And | Or):
            conj = isinstance(f, And) != neg
            op = self.and_ if conj else self.or_
            return op(b(f.left, neg), b(f.right, neg))
        if isinstance(f, Implies):  # l -> r == !l | r
            if neg:
                return self.and_(b(f.left, False), b(f.right, True))
            return self.or_(b(f.left, True), b(f.right, False))
        if isinstance(f, Iff):
            pl, nl, pr, nr = b(f.left, False), b(f.left, True), b(f.right, False), b(f.right, True)
            if neg:
                return self.or_(self.and_(pl, nr), self.and_(nl, pr))
            return self.and_(self.or_(nl, pr), self.or_(pl, nr))
        if isinstance(f, Next | WeakNext):
            strong = isinstance(f, Next) != neg
            return self.unary("X" if strong else "WX", b(f.operand, neg))
        if isinstance(f, Eventually | Always):
            ev = isinstance(f, Eventually) != neg
            return self.unary("F" if ev else "G", b(f.operand, neg))
        if isinstance(f, Until | Release):
            until = isinstance(f, Until) != neg
            return self.binary("U" if until else "R", b(f.left, neg), b(f.right, neg))
        if isinstance(f, WeakUntil):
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
    def __init__(self, nnf: _NNF, n_classes: int) -> None:
        self.nnf = nnf
        self.n_classes = n_classes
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


def _compile_builtin(f: Formula, letters: tuple[str, ...], used: list[str], max_states: int) -> DFA:
    nnf = _NNF({a: i for i, a in enumerate(used)})
    root = nnf.build(f, False)
    n_classes = _class_count(letters, used)
    progression = _Progression(nnf, n_classes)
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

    # State 0 is the formula itself (it must hold at position 0); the others are DNFs of obligations.
    ids: dict[frozenset, int] = {}
    states: list[frozenset | None] = [None]
    rows: list[list[int]] = []
    accepting: set[int] = {0} if empty_trace_value(f) else set()

    def state_id(dnf: frozenset) -> int:
        i = ids.get(dnf)
        if i is None:
            i = ids[dnf] = len(states)
            if i >= max_states:
                raise DFATooLargeError(f, max_states)
            states.append(dnf)
            if any(all(not o & 1 for o in c) for c in dnf):  # the trace may end here
                accepting.add(i)
        return i

    k = 0
    while k < len(states):
        dnf = states[k]
        row = []
        for cls in range(n_classes):
            if dnf is None:
                succ = progression.prog(root, cls)
            else:
                succ = _FALSE_DNF
                for clause in dnf:
                    succ = _dnf_or(succ, clause_succ(clause, cls))
            row.append(state_id(succ))
        rows.append(row)
        k += 1
    return _expand(letters, used, rows, accepting, f)


# ---------------------------------------------------------------------------
# spot
def spot_available() -> bool:
    """Whether Spot (the ``spottl`` wheel) can be imported here."""
    try:
        import spot  # noqa: F401
    except ImportError:
        return False
    return True


def to_spot_syntax(f: Formula, names: dict[str, str] | None = None) -> str:
    """``f`` in Spot's LTL syntax: strong next is ``X[!]``, weak next ``X`` (Spot's ``X`` is weak).

    ``names`` renames atoms (the Spot backend uses ``p0, p1, ...`` so that no user name can
    clash with Spot's keywords or with its ``alive`` proposition).
    """

    def s(g: Formula) -> str:
        if isinstance(g, Atom):
            return names[g.name] if names is not None else f'"{g.name}"'
        if isinstance(g, Top):
            return "1"
        if isinstance(g, Bottom):
            return "0"
        ops1 = {Not: "!", Next: "X[!]", WeakNext: "X", Eventually: "F", Always: "G"}
        for cls, op in ops1.items():
            if isinstance(g, cls):
                return f"{op}({s(g.operand)})"
        ops2 = {And: "&", Or: "|", Implies: "->", Iff: "<->", Until: "U", Release: "R", WeakUntil: "W"}
        for cls, op in ops2.items():
            if isinstance(g, cls):
                return f"({s(g.left)}) {op} ({s(g.right)})"
        raise TypeError(f"not an LTLf formula node: {g!r}")

    return s(f)


def _compile_spot(f: Formula, letters: tuple[str, ...], used: list[str], max_states: int) -> DFA:
    import spot
    from spot import buddy

    names = {a: f"p{i}" for i, a in enumerate(used)}
    # from_ltlf encodes a finite trace as an infinite word: 'alive' holds on the trace, then never again.
    ltl = spot.from_ltlf(spot.formula(to_spot_syntax(f, names)), "alive")
    aut = spot.translate(ltl, "buchi", "sbacc", "deterministic")
    bdict = aut.get_dict()
    aut_vars = {str(ap): bdict.varnum(ap) for ap in aut.ap()}
    alive = buddy.bdd_ithvar(aut_vars["alive"]) if "alive" in aut_vars else buddy.bddtrue
    dead = buddy.bdd_nithvar(aut_vars["alive"]) if "alive" in aut_vars else buddy.bddtrue
    n_classes = _class_count(letters, used)
    # Letter class k: alive, p_k true and every other proposition false; the last class: all false.
    letter_bdds = []
    for k in range(n_classes):
        b = alive
        for name, var in aut_vars.items():
            if name != "alive":
                b = b & (buddy.bdd_ithvar(var) if name == f"p{k}" else buddy.bdd_nithvar(var))
        letter_bdds.append(b)
    n = aut.num_states()
    edges: list[list[tuple[int, object]]] = [[] for _ in range(n)]
    for s in range(n):
        for e in aut.out(s):
            edges[s].append((e.dst, e.cond))
    end_accepting = _spot_end_accepting(aut, edges, dead, buddy.bddfalse)

    # Subset construction over the one-hot letters: Spot's automaton is usually, not always, deterministic.
    # State 0 is a copy of Spot's initial state whose acceptance follows our empty-trace convention.
    start = frozenset({aut.get_init_state_number()})
    ids: dict[frozenset[int], int] = {}
    subsets: list[frozenset[int]] = [start]
    accepting: set[int] = {0} if empty_trace_value(f) else set()
    rows: list[list[int]] = []

    def state_id(subset: frozenset[int]) -> int:
        i = ids.get(subset)
        if i is None:
            i = ids[subset] = len(subsets)
            if i >= max_states:
                raise DFATooLargeError(f, max_states)
            subsets.append(subset)
            if subset & end_accepting:
                accepting.add(i)
        return i

    k = 0
    while k < len(subsets):
        row = []
        for cls in range(n_classes):
            letter = letter_bdds[cls]
            succ = frozenset(dst for s in subsets[k] for dst, cond in edges[s] if (cond & letter) != buddy.bddfalse)
            row.append(state_id(succ))  # the empty subset is the rejecting sink that completes the DFA
        rows.append(row)
        k += 1
    return _expand(letters, used, rows, accepting, f)


def _spot_end_accepting(aut: object, edges: list[list[tuple[int, object]]], dead: object, false: object) -> set[int]:
    """States where the finite trace may end: an accepting run on the '!alive' suffix starts there.

    We compute this ourselves rather than call ``spot.to_finite``, which is only right when
    the Büchi automaton has a particular shape: with nondeterministic automata (e.g. from
    ``translate(..., "low")``) it rejected words that the formula accepts. Here: the
    '!alive' edges form a graph; the trace may end in ``q`` iff from ``q`` that graph reaches
    an accepting state lying on one of its cycles (a Büchi lasso).
    """
    n = len(edges)
    acc = aut.acc()  # type: ignore[attr-defined]
    if acc.is_t():
        buchi = set(range(n))
    elif acc.is_f():
        return set()
    else:
        buchi = {s for s in range(n) if aut.state_is_accepting(s)}  # type: ignore[attr-defined]
    succ: list[list[int]] = [[d for d, cond in edges[s] if (cond & dead) != false] for s in range(n)]
    pred: list[list[int]] = [[] for _ in range(n)]
    for s in range(n):
        for d in succ[s]:
            pred[d].append(s)
    on_cycle = set()
    for q in buchi:
        seen: set[int] = set()
        stack = list(succ[q])
        while stack:
            s = stack.pop()
            if s == q:
                on_cycle.add(q)
                break
            if s not in seen:
                seen.add(s)
                stack.extend(succ[s])
    good = set(on_cycle)
    stack = list(on_cycle)
    while stack:
        s = stack.pop()
        for p in pred[s]:
            if p not in good:
                good.add(p)
                stack.append(p)
    return good


def compile_dfa(
    formula: Formula | str, alphabet: Sequence[str], backend: Backend = "auto", max_states: int = 100_000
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
    f, letters, used = _prepare(formula, alphabet)
    if backend == "auto":
        backend = "spot" if spot_available() else "builtin"
    if backend == "spot":
        if not spot_available():
            raise ImportError(
                "backend='spot' needs Spot: pip install spottl (Linux x86_64), or use backend='builtin'"
            )
        return _compile_spot(f, letters, used, max_states)
    return _compile_builtin(f, letters, used, max_states)
