"""Compositional replay joined at observation phases (the *phase join*).

The product of the phase quotient (``skeleton.phase``) with the DFA is cut to its reachable part that can reach
a target (an accepting DFA state in a phase where some demonstration ended). Each demonstrated step then gives
its action to the product edge it runs on only where it is *useful* there: *progressing* (the demonstration, run
on from there along kept edges, advances the DFA or ends in a target) or, on an edge without progressing steps,
*connecting* (the run at least leaves the product state). Of the progressing steps an edge keeps the most direct
ones: at most ``PROGRESS_SLACK`` phase changes further from the DFA progress than its most direct one. Edges left
without a useful step are pruned and the cut is repeated until nothing changes, so every kept state is reachable
and co-reachable and every kept edge has demonstrated actions. Junctions are checked as in the state join
(``junction_plan``). ``docs/steering.md`` describes the algorithm and its limits.
"""

from __future__ import annotations

import math
from collections import deque

from ...logic.dfa import DFA
from ..copies import own_copy
from ..errors import SteeringError
from ..phase import START_PHASE, _quotient_parts, _with_states
from ..pmm import Trajectory
from ..product import product_graph
from ..skeleton import Skeleton
from .assembly import (
    ProductKey,
    ProductNode,
    Rejection,
    ReplayResult,
    StepRows,
    _assemble,
    _kept_steps,
    _no_success_message,
)
from .state_join import junction_plan, with_fallback

# An edge's action list keeps the progressing steps at most this many phase changes less direct than its most
# direct one. How 3 was picked (skill_chain end to end): BENCHMARKS.md, "Compositional steering (skill_chain)".
PROGRESS_SLACK = 3


def _closure(starts: set[ProductNode], keys: set[ProductKey], backward: bool = False) -> set[ProductNode]:
    """The product states reachable from ``starts`` over the edges ``keys`` (against them if ``backward``)."""
    nxt: dict[ProductNode, list[ProductNode]] = {}
    for a, _, b in keys:
        src, dst = (b, a) if backward else (a, b)
        nxt.setdefault(src, []).append(dst)
    seen = set(starts)
    queue = deque(starts)
    while queue:
        for n in nxt.get(queue.popleft(), ()):
            if n not in seen:
                seen.add(n)
                queue.append(n)
    return seen


def _reachable(start: ProductNode, keys: set[ProductKey]) -> set[ProductNode]:
    return _closure({start}, keys)


def _coreachable(targets: set[ProductNode], keys: set[ProductKey]) -> set[ProductNode]:
    return _closure(targets, keys, backward=True)


def _useful_steps(
    trajs: list[Trajectory],
    paths: list[list[str]],
    usable: list[list[bool]],
    kept: set[ProductKey],
    targets: set[ProductNode],
    dfa: DFA,
    letter: dict[str, int],
    live: frozenset[int],
    valid: list[list[set[int]]] | None = None,
) -> tuple[list[list[dict[int, int]]], list[StepRows]]:
    """For each trajectory and step, the DFA states ``s`` from which the step is useful.

    Two tiers (module docstring), from one backward pass per trajectory over all live DFA states:

    * *progressing*: the step's product edge from ``(phase, s)`` is kept, and the demonstration, run on
      from there along kept edges, advances the DFA or ends in a target; its *distance* is the number of
      phase changes the demonstration makes before that (0: this very step advances the DFA);
    * *connecting* (a superset): the product edge is kept, and the run leaves the product state along
      kept edges or ends in a target.

    ``valid`` (``junction_plan``): per trajectory and step, the DFA states from which the step is on a
    plan with valid junctions; the other steps are not useful from those states.

    Returns ``(distance of the progressing steps, product edge of the connecting steps)``, per trajectory
    and step a dict over DFA states.
    """
    trans = dfa.transitions
    strong_out: list[list[dict[int, int]]] = []
    weak_out: list[StepRows] = []
    for k, (tr, path, ok) in enumerate(zip(trajs, paths, usable, strict=True)):
        n = len(tr.symbols)
        end = {s: (path[n], s) in targets for s in live}
        nxt_dist: dict[int, int] = {s: 0 for s in live if end[s]}
        nxt_weak = dict(end)
        strong_rows: list[dict[int, int]] = [{} for _ in range(n)]
        weak_rows: list[dict[int, ProductKey]] = [{} for _ in range(n)]
        for t in range(n - 1, -1, -1):
            sym = tr.symbols[t]
            cur_dist: dict[int, int] = {}
            cur_weak = dict.fromkeys(live, False)
            if ok[t]:
                a, b = path[t], path[t + 1]
                for s in live if valid is None else valid[k][t]:
                    s2 = trans[s][letter[sym]]
                    key = ((a, s), sym, (b, s2))
                    if key not in kept:
                        continue
                    if s2 != s:
                        cur_dist[s] = 0
                    elif s2 in nxt_dist:
                        cur_dist[s] = nxt_dist[s2] + (a != b)
                    if s in cur_dist:
                        strong_rows[t][s] = cur_dist[s]
                    if a != b or s2 != s or nxt_weak.get(s2, False):
                        cur_weak[s] = True
                        weak_rows[t][s] = key
            nxt_dist, nxt_weak = cur_dist, cur_weak
        strong_out.append(strong_rows)
        weak_out.append(weak_rows)
    return strong_out, weak_out


def _select_steps(
    strong: list[list[dict[int, int]]], weak: list[StepRows]
) -> list[StepRows]:
    """The steps whose actions go into the lists (module docstring).

    An edge with progressing steps keeps those within ``PROGRESS_SLACK`` phase changes of its most direct
    one; an edge without keeps its connecting steps.
    """
    best: dict[ProductKey, int] = {}
    for srows, wrows in zip(strong, weak, strict=True):
        for st, w in zip(srows, wrows, strict=True):
            for s, d in st.items():
                key = w[s]
                if d < best.get(key, d + 1):
                    best[key] = d
    out: list[StepRows] = []
    for srows, wrows in zip(strong, weak, strict=True):
        rows = []
        for st, w in zip(srows, wrows, strict=True):
            rows.append({s: key for s, key in w.items()
                         if key not in best or (s in st and st[s] <= best[key] + PROGRESS_SLACK)})
        out.append(rows)
    return out


def _phase_join(
    skeleton: Skeleton,
    dfa: DFA,
    live: frozenset[int],
    letter: dict[str, int],
    rejected: list[Rejection],
    junction_threshold: float,
) -> ReplayResult:
    """Compositional replay joined at the observation phases of ``skeleton``'s trajectories (module docstring)."""
    base = skeleton.pmm
    trajs = skeleton.trajectories
    qpmm, paths, usable = _quotient_parts(skeleton)
    ends_ok = [base.accepting is None or tr.states[-1] in set(base.accepting) for tr in trajs]
    args = (skeleton, paths, usable, [p[0] == START_PHASE for p in paths], ends_ok, dfa, letter, live)
    plan = junction_plan(*args, junction_threshold)
    order, qedges = product_graph(qpmm, dfa, live)
    ends = {p[-1] for p, tr in zip(paths, trajs, strict=True) if base.accepting is None or tr.states[-1] in
            set(base.accepting)}
    start = order[0]

    def selected(valid: list[list[set[int]]]) -> list[StepRows]:
        """The steps whose actions go into the lists, for the steps ``valid`` lets lie on a plan."""
        kept: set[ProductKey] = {(a, sym, b) for a, sym, b, _ in qedges}
        # Fixpoint: cut to the reachable, co-reachable part; keep the edges with a useful step; repeat.
        while True:
            reach = _reachable(start, kept)
            targets = {n for n in reach if n[1] in dfa.accepting and n[0] in ends}
            alive = reach & _coreachable(targets, {k for k in kept if k[0] in reach})
            if start not in alive:
                raise SteeringError(
                    _no_success_message(dfa, rejected, len(trajs), "compositional", junction_threshold), rejected
                )
            cut = {k for k in kept if k[0] in alive and k[2] in alive}
            strong, weak = _useful_steps(trajs, paths, usable, cut, targets & alive, dfa, letter, live, valid)
            used = {key for rows in weak for row in rows for key in row.values()}
            if used == kept:
                return _select_steps(strong, weak)
            kept = used

    rows = selected(plan.valid)
    if not math.isinf(junction_threshold):
        rows, plan.fallback_edges = with_fallback(rows, selected(junction_plan(*args, math.inf).valid))
    qtrajs = [_with_states(own_copy(tr), p) for tr, p in zip(trajs, paths, strict=True)]
    actions, segments = _kept_steps(qtrajs, rows)
    accepted = sorted({seg.episode for seg in segments})
    return _assemble(skeleton, qpmm, dfa, order, qedges, actions, segments, accepted, rejected, "compositional",
                     "segments", (len(order), len(qedges)), join="phase",
                     extra={"phases": len(qpmm.states), **plan.record()})
