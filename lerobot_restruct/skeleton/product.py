"""The synchronous product of a PMM with a DFA (Definition 2.2 of the paper).

``P = M x A`` has states ``Q x S`` (only the part reachable from ``(q0, s0)`` is
built), the transition ``((q, s), sigma) -> (q', delta_A(s, sigma))`` for every PMM
edge ``(q, sigma) -> q'`` with that edge's probability and action list, and the
accepting set ``Q x F``.

Product states whose DFA component is dead (no accepting DFA state is reachable
from it) are left out, together with every edge into them: a trajectory that
would enter one meets a missing transition at the exact step where the
preference became unsatisfiable, so a rejection is early and diagnosable.

A product state is named ``f"{q}|s{s}"``; ``split_product_state`` inverts it. The
split is on the last ``"|s"``, so steering a steered skeleton again (states
``"q1|s0|s2"``) still splits into the previous product state and the new DFA state.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Iterable

from ..logic.dfa import DFA
from .pmm import PMM, Edge, SkeletonError

PRODUCT_SEPARATOR = "|s"


def product_state_name(q: str, s: int) -> str:
    """The name of product state ``(q, s)``: ``"q|s<s>"``."""
    return f"{q}{PRODUCT_SEPARATOR}{s}"


def split_product_state(name: str) -> tuple[str, int]:
    """``"q1|s2"`` -> ``("q1", 2)``; the inverse of ``product_state_name``."""
    q, sep, s = name.rpartition(PRODUCT_SEPARATOR)
    if not sep or not s.isdigit():
        raise SkeletonError(f"{name!r} is not a product state name; expected '<pmm state>|s<dfa state>', e.g. 'q1|s0'")
    return q, int(s)


def check_alphabets(pmm_symbols: Iterable[str], dfa: DFA) -> None:
    """Raise ``SkeletonError`` if the DFA cannot read some symbol of the PMM."""
    letters = set(dfa.alphabet)
    missing = [s for s in pmm_symbols if s not in letters]
    if missing:
        raise SkeletonError(
            f"the DFA's alphabet lacks the PMM symbols {missing}; compile the preference over the skeleton's "
            f"alphabet (all of {list(pmm_symbols)}), e.g. by passing it as the DFA's alphabet"
        )


def product_graph(
    pmm: PMM,
    dfa: DFA,
    live: frozenset[int] | None = None,
    allowed: set[tuple[str, str, str]] | None = None,
) -> tuple[list[tuple[str, int]], list[tuple[tuple[str, int], str, tuple[str, int], float]]]:
    """The reachable, live part of ``pmm x dfa`` as plain tuples, without action lists.

    Returns (states ``(q, s)`` in breadth-first order from ``(q0, s0)``, edges
    ``((q, s), symbol, (q', s'), probability)``). The internal workhorse of ``product``
    and replay: replay rebuilds the action lists, so copying the base lists here would
    be wasted work. ``live`` is ``dfa.live_states()`` if the caller already has it;
    ``allowed`` restricts the PMM edges used (by key), e.g. to the demonstrated ones.
    """
    check_alphabets(pmm.alphabet, dfa)
    live = dfa.live_states() if live is None else live
    if pmm.initial not in pmm.states:
        raise SkeletonError(f"initial state {pmm.initial!r} is not one of the PMM states {pmm.states}")
    by_source: dict[str, list[Edge]] = {}
    for e in pmm.edges:
        if allowed is None or e.key in allowed:
            by_source.setdefault(e.source, []).append(e)
    letter = {a: i for i, a in enumerate(dfa.alphabet)}
    trans = dfa.transitions
    start = (pmm.initial, dfa.initial)
    seen = {start}
    order = [start]
    edges: list[tuple[tuple[str, int], str, tuple[str, int], float]] = []
    queue = deque([start])
    while queue:
        node = queue.popleft()
        q, s = node
        if s not in live:
            continue  # only the initial state can be dead here; it keeps no edges
        for e in by_source.get(q, ()):
            s2 = trans[s][letter[e.symbol]]
            if s2 not in live:
                continue
            key = (e.target, s2)
            if key not in seen:
                seen.add(key)
                order.append(key)
                queue.append(key)
            edges.append((node, e.symbol, key, e.probability))
    return order, edges


def product_accepting(pmm: PMM, dfa: DFA, states: Iterable[tuple[str, int]]) -> list[str]:
    """Names of the accepting product states among ``states``: ``Q x F``.

    If ``pmm`` is itself an acceptor (a steered skeleton, ``accepting`` not ``None``),
    the product of the two acceptors is used, ``F_pmm x F``, so steering twice keeps both
    preferences; for a plain skeleton this is exactly the paper's ``Q x F``.
    """
    base = None if pmm.accepting is None else set(pmm.accepting)
    return [
        product_state_name(q, s)
        for q, s in states
        if s in dfa.accepting and (base is None or q in base)
    ]


def product(pmm: PMM, dfa: DFA) -> PMM:
    """The synchronous product ``pmm x dfa`` (Definition 2.2), reachable and live part only.

    Each product edge keeps the probability and (a new list of the items of) the action list of
    the PMM edge it comes from; items are shared, read-only.
    ``accepting`` is ``Q x F`` restricted to the built states (see ``product_accepting``). The
    inputs are not changed.

    Raises:
        SkeletonError: the DFA's alphabet does not contain every PMM symbol.
    """
    states, edges = product_graph(pmm, dfa)
    base = {e.key: e.actions for e in pmm.edges}
    # Product edges get new lists of the base edge's items: no layer mutates an ActionItem in place
    # (replay and extraction build new ones), and copying every item of every product copy of an
    # edge was most of the "w/o Replay" steering time on large skeletons.
    out = []
    for src, sym, dst, p in edges:
        items = base[(src[0], sym, dst[0])]
        out.append(Edge(product_state_name(*src), sym, product_state_name(*dst), p, list(items)))
    names = [product_state_name(*n) for n in states]
    return PMM(names, list(pmm.alphabet), names[0], out, product_accepting(pmm, dfa, states))
