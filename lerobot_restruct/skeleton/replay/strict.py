"""Strict replay (section 3.2 of the paper), the whole-trajectory verdicts every mode reports, and the ablation.

Each representative trajectory is run from ``(q0, s0)`` through ``M x A`` along its own recorded PMM state path.
It is rejected at the first missing transition (the preference became unsatisfiable there, or the skeleton lacks
the step) or if it ends outside the accepting set; the accepted trajectories write their actions into the edges
they traverse. Untraversed edges and the states left unreachable are pruned; edge probabilities are the replay's
traversal counts, normalised.
"""

from __future__ import annotations

import copy

from ...logic.dfa import DFA
from ..copies import own_copy
from ..errors import SteeringError
from ..pmm import PMM, ActionItem, SkeletonError, Trajectory
from ..product import product, product_state_name, split_product_state
from ..skeleton import Skeleton
from .assembly import (
    ProductEdge,
    ProductNode,
    Rejection,
    ReplayResult,
    _assemble,
    _no_success_message,
    _record,
    _relabel,
    _steered_skeleton,
)


def _run(
    traj: Trajectory,
    pmm_initial: str,
    base_keys: set[tuple[str, str, str]],
    dfa: DFA,
    letter: dict[str, int],
    live: frozenset[int],
    accepting: set[ProductNode] | None,
) -> tuple[list[int], Rejection | None]:
    """Run ``traj`` from ``(q0, s0)``: its DFA-state path (as far as it got) and the rejection, if any.

    ``accepting`` is the set of accepting product nodes; ``None`` skips the final check
    (used by the w/o-replay ablation, which keeps prefixes).
    """
    s = dfa.initial
    path = [s]
    states, symbols = traj.states, traj.symbols
    if states[0] != pmm_initial:
        return path, Rejection(
            traj.episode, 0, product_state_name(states[0], s), symbols[0] if symbols else None, "bad_start",
            f"the trajectory starts in PMM state {states[0]!r}, not the initial state {pmm_initial!r}",
        )
    if s not in live:
        return path, Rejection(
            traj.episode, 0, product_state_name(states[0], s), symbols[0] if symbols else None, "dead",
            "the preference is unsatisfiable: the DFA's initial state is dead",
        )
    trans = dfa.transitions
    for t, sym in enumerate(symbols):
        q, q2 = states[t], states[t + 1]
        try:
            s2 = trans[s][letter[sym]]
        except KeyError:
            raise SkeletonError(
                f"trajectory of episode {traj.episode}, step {t}: symbol {sym!r} is not in the DFA's alphabet "
                f"{list(dfa.alphabet)}; compile the preference over the skeleton's alphabet"
            ) from None
        if (q, sym, q2) not in base_keys:
            return path, Rejection(
                traj.episode, t, product_state_name(q, s), sym, "no_edge",
                f"the skeleton has no edge {q!r} --{sym}--> {q2!r} for this recorded step",
            )
        if s2 not in live:
            return path, Rejection(
                traj.episode, t, product_state_name(q, s), sym, "dead",
                f"reading {sym} makes the preference unsatisfiable (DFA state s{s2} is dead)",
            )
        s = s2
        path.append(s)
    if accepting is not None and (states[-1], s) not in accepting:
        return path, Rejection(
            traj.episode, len(symbols), product_state_name(states[-1], s), None, "not_accepting",
            f"the trajectory ends in a non-accepting product state (DFA state s{s} is not accepting)",
        )
    return path, None


def _replayable(traj: Trajectory, pmm: PMM, keys: set[tuple[str, str, str]], ends: set[str] | None) -> bool:
    """Whether ``traj`` runs through ``pmm`` from its initial state whatever the preference (the DFA of ``true``)."""
    st = traj.states
    if not st or st[0] != pmm.initial:
        return False
    if any((st[t], sym, st[t + 1]) not in keys for t, sym in enumerate(traj.symbols)):
        return False
    return ends is None or st[-1] in ends


def formula_rejections(skeleton: Skeleton, rejected: list[Rejection]) -> list[Rejection]:
    """The rejections due to the preference: of trajectories that the formula ``true`` would accept.

    A trajectory rejected for a missing edge or a start outside the initial state is rejected by every
    preference, ``true`` included, so it says nothing about what the preference constrains.
    """
    pmm = skeleton.pmm
    keys = {e.key for e in pmm.edges}
    ends = None if pmm.accepting is None else set(pmm.accepting)
    by_episode: dict[int, list[Trajectory]] = {}
    for tr in skeleton.trajectories:
        by_episode.setdefault(tr.episode, []).append(tr)
    out = []
    for r in rejected:
        if r.kind not in ("dead", "not_accepting"):
            continue
        if any(_replayable(tr, pmm, keys, ends) for tr in by_episode.get(r.episode, [])):
            out.append(r)
    return out


def unconstrained(
    skeleton: Skeleton,
    dfa: DFA,
    mode: str,
    accepted: list[int],
    rejected: list[Rejection],
    n_states: int = 0,
    n_edges: int = 0,
) -> ReplayResult:
    """The result of a preference that every replayable representative trajectory satisfies: ``skeleton`` itself.

    DESIGN.md: steering changes behaviour only where the preference constrains it, and a formula every
    representative trajectory satisfies gives the base policy's actions exactly. The product would split
    each edge's action list by DFA state and prune the edges no representative traverses, which changes
    the tracker's choices and the lists the controller attends over; so the steered skeleton is a copy of
    the given one (same PMM, action lists and trajectories), with a steering record marked ``unconstrained``.
    """
    pmm = copy.deepcopy(skeleton.pmm)
    trajectories = [own_copy(tr) for tr in skeleton.trajectories]
    record = _record(dfa, mode, pmm, n_states, n_edges, accepted, rejected, 0, "unchanged")
    record["unconstrained"] = True
    return ReplayResult(
        skeleton=_steered_skeleton(skeleton, pmm, trajectories, record),
        accepted=list(accepted),
        rejected=list(rejected),
        pruned_edges=[],
        dfa_states=dfa.num_states,
        product_states=n_states,
        product_edges=n_edges,
        mode=mode,
        segments=len(trajectories),
        unconstrained=True,
    )


def _strict(
    skeleton: Skeleton,
    dfa: DFA,
    graph: tuple[list[ProductNode], list[ProductEdge]],
    runs: list[tuple[Trajectory, list[int]]],
    rejected: list[Rejection],
) -> ReplayResult:
    """Strict replay of the accepted ``runs``; ``graph`` is ``product_graph(skeleton.pmm, dfa, live)``.

    ``runs`` are the accepted trajectories with their DFA-state paths (``_run``); the steered action lists are
    exactly their steps, the other product edges are pruned.
    """
    order, pedges = graph
    if not runs:
        raise SteeringError(_no_success_message(dfa, rejected, len(rejected), "strict"), rejected)
    trajectories = [_relabel(own_copy(traj), path) for traj, path in runs]
    # fill_action_lists semantics in one pass that also counts traversals; the items reuse
    # the rows just copied for the steered trajectories instead of copying them again.
    steps: dict[tuple[str, str, str], list[ActionItem]] = {}
    for traj in trajectories:
        st, feats, acts, frames, ep = traj.states, traj.item_features, traj.actions, traj.frames, traj.episode
        for t, sym in enumerate(traj.symbols):
            item = ActionItem(acts[t], ep, frames[t], None if feats is None else feats[t])
            key = (st[t], sym, st[t + 1])
            found = steps.get(key)
            if found is None:
                steps[key] = [item]
            else:
                found.append(item)
    accepted = [traj.episode for traj, _ in runs]
    return _assemble(skeleton, skeleton.pmm, dfa, order, pedges, steps, trajectories, accepted, rejected,
                     "strict", "accepted", (len(order), len(pedges)))


def product_without_replay(skeleton: Skeleton, dfa: DFA) -> ReplayResult:
    """The paper's "w/o Replay" ablation: the product skeleton with the base action lists.

    Only unreachable and dead product states are dropped (as ``product`` does); no edge is
    pruned, no action list rebuilt, probabilities are the base ones. The stored
    trajectories are each representative trajectory's longest prefix that runs through the
    product (relabelled with product states), so the skeleton stays valid; ``accepted`` and
    ``rejected`` report the strict replay verdicts for comparison.
    """
    pmm = product(skeleton.pmm, dfa)
    live = dfa.live_states()
    letter = {a: i for i, a in enumerate(dfa.alphabet)}
    base_keys = {e.key for e in skeleton.pmm.edges}
    accepting_nodes = {split_product_state(n) for n in pmm.accepting or []}
    trajectories: list[Trajectory] = []
    accepted: list[int] = []
    rejected: list[Rejection] = []
    for traj in skeleton.trajectories:
        path, why = _run(traj, skeleton.pmm.initial, base_keys, dfa, letter, live, accepting_nodes)
        if why is None:
            accepted.append(traj.episode)
        else:
            rejected.append(why)
        if len(path) > 1:
            trajectories.append(_relabel(own_copy(traj), path, 0, len(path) - 1))
    if accepted and not formula_rejections(skeleton, rejected):
        return unconstrained(skeleton, dfa, "without_replay", accepted, rejected, len(pmm.states), len(pmm.edges))
    record = _record(dfa, "without_replay", pmm, len(pmm.states), len(pmm.edges), accepted, rejected, 0, "prefixes")
    return ReplayResult(
        skeleton=_steered_skeleton(skeleton, pmm, trajectories, record),
        accepted=accepted,
        rejected=rejected,
        pruned_edges=[],
        dfa_states=dfa.num_states,
        product_states=len(pmm.states),
        product_edges=len(pmm.edges),
        mode="without_replay",
        segments=len(trajectories),
    )

