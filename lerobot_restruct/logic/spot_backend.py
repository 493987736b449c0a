"""The ``spot`` backend of :func:`.compile.compile_dfa`: Spot 2.13 builds a Büchi automaton, read back as a DFA.

``spot.from_ltlf`` encodes a finite trace as an infinite word (``alive`` holds on the trace, then never again);
``translate`` gives a Büchi automaton; a subset construction over the one-hot letter classes reads its BDD edge
guards, and a state accepts where the trace may end: an accepting ``!alive`` lasso starts there. Spot never
accepts the empty trace, so the initial state is a copy whose acceptance follows :mod:`.semantics`.
"""

from __future__ import annotations

from . import ast as A
from .dfa import DFA, reachable
from .letter_classes import class_count, explore


def spot_available() -> bool:
    """Whether Spot (the ``spottl`` wheel) can be imported here."""
    try:
        import spot  # noqa: F401
    except ImportError:
        return False
    return True


def to_spot_syntax(f: A.Formula, names: dict[str, str] | None = None) -> str:
    """``f`` in Spot's LTL syntax: strong next is ``X[!]``, weak next ``X`` (Spot's ``X`` is weak).

    ``names`` renames atoms (the Spot backend uses ``p0, p1, ...`` so that no user name can
    clash with Spot's keywords or with its ``alive`` proposition).
    """

    def s(g: A.Formula) -> str:
        if isinstance(g, A.Atom):
            return names[g.name] if names is not None else f'"{g.name}"'
        if isinstance(g, A.Top):
            return "1"
        if isinstance(g, A.Bottom):
            return "0"
        ops1 = {A.Not: "!", A.Next: "X[!]", A.WeakNext: "X", A.Eventually: "F", A.Always: "G"}
        for cls, op in ops1.items():
            if isinstance(g, cls):
                return f"{op}({s(g.operand)})"
        ops2 = {A.And: "&", A.Or: "|", A.Implies: "->", A.Iff: "<->", A.Until: "U", A.Release: "R", A.WeakUntil: "W"}
        for cls, op in ops2.items():
            if isinstance(g, cls):
                return f"({s(g.left)}) {op} ({s(g.right)})"
        raise TypeError(f"not an LTLf formula node: {g!r}")

    return s(f)


def compile_spot(f: A.Formula, letters: tuple[str, ...], used: list[str], max_states: int) -> DFA:
    """The minimal DFA of ``f`` over ``letters`` (``used``: its atoms, as :func:`.letter_classes.prepare` gives)."""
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
    n_classes = class_count(letters, used)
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

    def successor(subset: frozenset[int], cls: int) -> frozenset[int]:
        letter = letter_bdds[cls]  # the empty subset is the rejecting sink that completes the DFA
        return frozenset(dst for s in subset for dst, cond in edges[s] if (cond & letter) != buddy.bddfalse)

    return explore(f, letters, used, start, successor, lambda subset: bool(subset & end_accepting), max_states)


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
    on_cycle = {q for q in buchi if q in reachable(succ[q], succ)}
    return reachable(on_cycle, pred)
