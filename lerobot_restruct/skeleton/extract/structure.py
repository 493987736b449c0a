"""Structural comparison of PMMs: bisimulation minimisation of the transition support, and isomorphism.

Used to check that an extracted skeleton has a generating machine's structure: the same
number of states after minimisation and the same branching. Written here (a few lines of
partition refinement) because no kept library minimises a partial, possibly
nondeterministic Mealy structure over our data model.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping

from ..pmm import PMM, Edge


def _support(pmm: PMM, ignore: set[str], min_probability: float) -> dict[str, dict[str, set[str]]]:
    succ: dict[str, dict[str, set[str]]] = {q: {} for q in pmm.reachable_states()}
    for e in pmm.edges:
        if e.symbol in ignore or e.probability < min_probability or e.source not in succ:
            continue
        succ[e.source].setdefault(e.symbol, set()).add(e.target)
    # Only what stays reachable once the ignored/improbable edges are gone.
    seen, stack = {pmm.initial}, [pmm.initial]
    while stack:
        q = stack.pop()
        for targets in succ.get(q, {}).values():
            for t in targets:
                if t not in seen:
                    seen.add(t)
                    stack.append(t)
    return {q: {s: {t for t in ts if t in seen} for s, ts in succ[q].items()} for q in succ if q in seen}


def minimize_structure(
    pmm: PMM, ignore_symbols: Iterable[str] = (), min_probability: float = 0.0
) -> PMM:
    """The quotient of ``pmm``'s transition support by its coarsest bisimulation.

    Two states are merged when they enable the same symbols and, for each symbol, reach the
    same set of blocks. Probabilities and action lists are not compared (structure only);
    edges on ``ignore_symbols`` or below ``min_probability`` are left out first. The result's
    states are named after the block's first state in ``pmm.states`` order; probabilities are
    uniform over each ``(state, symbol)``'s targets.
    """
    succ = _support(pmm, set(ignore_symbols), min_probability)
    order = [q for q in pmm.states if q in succ]
    block = {q: 0 for q in order}
    while True:
        sigs: dict[str, tuple] = {}
        for q in order:
            sigs[q] = (
                block[q],
                tuple(sorted((s, tuple(sorted({block[t] for t in ts}))) for s, ts in succ[q].items())),
            )
        ids: dict[tuple, int] = {}
        new = {q: ids.setdefault(sigs[q], len(ids)) for q in order}
        if len(ids) == len(set(block.values())):
            break
        block = new
    first: dict[int, str] = {}
    for q in order:
        first.setdefault(block[q], q)
    edges: dict[tuple[str, str, str], None] = {}
    for q in order:
        for s, ts in succ[q].items():
            for t in ts:
                edges[(first[block[q]], s, first[block[t]])] = None
    fanout: dict[tuple[str, str], int] = {}
    for src, s, _ in edges:
        fanout[(src, s)] = fanout.get((src, s), 0) + 1
    used_symbols = {s for _, s, _ in edges}
    return PMM(
        states=[first[b] for b in sorted(first)],
        alphabet=[s for s in pmm.alphabet if s in used_symbols],
        initial=first[block[pmm.initial]],
        edges=[Edge(src, s, t, 1.0 / fanout[(src, s)]) for src, s, t in edges],
    ).validate()


def branching(pmm: PMM, state: str | None = None) -> dict[str, list[str]]:
    """For ``state`` (default the initial one): each symbol leaving it to another state -> the targets."""
    q = pmm.initial if state is None else state
    out: dict[str, list[str]] = {}
    for e in pmm.edges_from(q):
        if e.target != q:
            out.setdefault(e.symbol, []).append(e.target)
    return {s: sorted(v) for s, v in sorted(out.items())}


def isomorphic(a: PMM, b: PMM, symbol_map: Mapping[str, str]) -> bool:
    """Whether deterministic structures ``a`` and ``b`` are equal up to state names, reading ``a``'s
    symbols through ``symbol_map`` (symbols of ``a`` missing from the map never match)."""
    def table(p: PMM) -> dict[str, dict[str, str]] | None:
        t: dict[str, dict[str, str]] = {q: {} for q in p.states}
        for e in p.edges:
            if e.symbol in t[e.source]:
                return None  # nondeterministic: not comparable this way
            t[e.source][e.symbol] = e.target
        return t

    ta, tb = table(a), table(b)
    if ta is None or tb is None or len(a.states) != len(b.states):
        return False
    match = {a.initial: b.initial}
    stack = [a.initial]
    while stack:
        qa = stack.pop()
        qb = match[qa]
        mapped = {symbol_map.get(s): t for s, t in ta[qa].items()}
        if None in mapped or set(mapped) != set(tb[qb]):
            return False
        for s, ta_next in mapped.items():
            tb_next = tb[qb][s]
            if ta_next in match:
                if match[ta_next] != tb_next:
                    return False
            else:
                if tb_next in match.values():
                    return False
                match[ta_next] = tb_next
                stack.append(ta_next)
    return len(match) == len(a.states)
