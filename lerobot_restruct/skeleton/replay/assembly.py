"""What every replay mode returns, and the code that builds it.

``Rejection`` and ``ReplayResult``; trajectories relabelled with product states; the one splitter that cuts
trajectories into the segments a steered skeleton stores; the steered PMM (kept product edges, probabilities
from traversal counts), the steered skeleton with its ``meta["steering"]`` record, and the message of a
``SteeringError`` when no plan exists.

All outputs share no mutable data with the input skeleton. Inside one output, action items and trajectory
rows share their lists (one step traversed from several product states is one item): treat them as read-only.
"""

from __future__ import annotations

import copy
import dataclasses
import math
from collections import Counter
from dataclasses import dataclass
from typing import Any

from ...logic.dfa import DFA
from ..copies import derived_skeleton
from ..pmm import PMM, ActionItem, Edge, Trajectory
from ..product import product_accepting, product_state_name
from ..skeleton import Skeleton

MAX_LISTED_REJECTIONS = 12  # longer lists make SteeringError messages unreadable

ProductNode = tuple[str, int]
ProductKey = tuple[ProductNode, str, ProductNode]
ProductEdge = tuple[ProductNode, str, ProductNode, float]  # as ``product_graph`` lists them, with the probability
# One trajectory's kept steps: per step, the DFA states from which it is kept, each with its product edge there.
StepRows = list[dict[int, ProductKey]]


@dataclass
class Rejection:
    """Why one representative trajectory was rejected by the product.

    Attributes:
        episode: the trajectory's episode.
        step: the step at which it was rejected (``len(trajectory)`` when it ended outside
            the accepting set).
        state: the product state it was in at that step.
        symbol: the symbol it read at that step; ``None`` when it ended.
        kind: ``"dead"`` (the preference became unsatisfiable on this step: the DFA would
            enter a dead state), ``"no_edge"`` (the skeleton has no such PMM edge),
            ``"bad_start"`` (the trajectory does not start in the PMM's initial state) or
            ``"not_accepting"`` (it ended outside the accepting set).
        reason: the same, as a sentence.
    """

    episode: int
    step: int
    state: str
    symbol: str | None
    kind: str
    reason: str

    def __str__(self) -> str:
        on = "" if self.symbol is None else f" on {self.symbol}"
        return f"episode {self.episode}: step {self.step}, state {self.state}{on}: {self.reason}"

    def to_json(self) -> dict[str, Any]:
        """The JSON form, for steering records and reports."""
        return dataclasses.asdict(self)


@dataclass
class ReplayResult:
    """The outcome of steering a skeleton by a DFA.

    Attributes:
        skeleton: the new, steered skeleton (pruned product PMM, accepted trajectories or
            segments with product-state paths, alphabet / label table / feature keys copied,
            ``meta["steering"]`` extended by a record of this steering).
        accepted: episodes whose steps went into the steered action lists (strict: the
            accepted trajectories; compositional: the trajectories contributing a segment).
        rejected: the whole-trajectory rejections (in every mode, for diagnosis).
        pruned_edges: product edges ``(source, symbol, target)`` removed by replay.
        dfa_states: number of DFA states.
        product_states: number of reachable, live product states before pruning.
        product_edges: number of product edges before pruning.
        mode: ``"strict"``, ``"compositional"`` or ``"without_replay"``.
        segments: number of trajectories stored in the steered skeleton.
        join: for compositional mode, where segments were joined: ``"state"`` (shared PMM
            states) or ``"phase"`` (shared observation phases, see ``phase_quotient``); else ``""``.
        unconstrained: every replayable representative trajectory satisfies the preference, so
            ``skeleton`` is a copy of the input (see ``unconstrained``).
    """

    skeleton: Skeleton
    accepted: list[int]
    rejected: list[Rejection]
    pruned_edges: list[tuple[str, str, str]]
    dfa_states: int
    product_states: int
    product_edges: int = 0
    mode: str = "strict"
    segments: int = 0
    join: str = ""
    unconstrained: bool = False

    def summary(self) -> str:
        """One line for logs and CLIs."""
        pmm = self.skeleton.pmm
        if self.unconstrained:
            return (
                f"{self.mode} replay: every replayable representative trajectory satisfies the preference "
                f"({len(self.accepted)} accepted), so the skeleton is unchanged ({len(pmm.states)} states / "
                f"{len(pmm.edges)} edges)"
            )
        if self.mode == "compositional":
            how = " (joined at observation phases)" if self.join == "phase" else ""
            head = (
                f"compositional replay: {self.segments} segments from {len(self.accepted)} trajectories{how} "
                f"({len(self.rejected)} rejected as whole trajectories)"
            )
        elif self.mode == "without_replay":
            n = len(self.accepted) + len(self.rejected)
            head = f"product without replay (base action lists): {len(self.accepted)} of {n} trajectories accepted"
        else:
            head = f"strict replay: {len(self.accepted)} accepted, {len(self.rejected)} rejected"
        return (
            f"{head}; product {self.product_states} states / {self.product_edges} edges -> "
            f"{len(pmm.states)} states / {len(pmm.edges)} edges ({len(self.pruned_edges)} edges pruned); "
            f"DFA {self.dfa_states} states"
        )


def _relabel(traj: Trajectory, dfa_path: list[int], t0: int = 0, t1: int | None = None) -> Trajectory:
    """Steps ``t0..t1`` of ``traj`` with the product states ``(states[t], dfa_path[t - t0])``.

    The rows (actions, features, labels) are shared with ``traj``: callers pass their own copy.
    """
    t1 = len(traj.symbols) if t1 is None else t1
    return Trajectory(
        episode=traj.episode,
        symbols=traj.symbols[t0:t1],
        states=[product_state_name(q, s) for q, s in zip(traj.states[t0 : t1 + 1], dfa_path, strict=True)],
        actions=traj.actions[t0:t1],
        frames=traj.frames[t0:t1],
        features=None if traj.features is None else traj.features[t0:t1],
        labels=None if traj.labels is None else traj.labels[t0:t1],
        controls=None if traj.controls is None else traj.controls[t0:t1],
    )


def _kept_steps(
    trajs: list[Trajectory], rows: list[StepRows], bridges: list[list[tuple[str, ...]]] | None = None
) -> tuple[dict[tuple[str, str, str], list[ActionItem]], list[Trajectory]]:
    """The action lists and the stored segments of a compositional replay (state join and phase join).

    ``rows[i][t]`` maps each DFA state from which step ``t`` of ``trajs[i]`` is kept to the step's product
    edge there. A kept step's action item goes into the list of each of its product edges (named by product
    states); the segments are the maximal runs of kept steps, relabelled with product states and cut where
    two runs meet in one product state. ``bridges[i][t]`` (``carried.bridges``): symbols whose edge out of the
    same product state also gets the step's item, where that edge is kept. ``trajs`` are the caller's own
    copies: items and segments share their rows.
    """
    actions: dict[tuple[str, str, str], list[ActionItem]] = {}
    names: dict[ProductKey, tuple[str, str, str]] = {}  # a step is often kept from several DFA states
    segments: list[Trajectory] = []
    bridged: list[tuple[str, str, ActionItem]] = []
    for i, (traj, traj_rows) in enumerate(zip(trajs, rows, strict=True)):
        feats = traj.item_features
        for t, row in enumerate(traj_rows):
            if not row:
                continue
            item = ActionItem(traj.actions[t], traj.episode, traj.frames[t], None if feats is None else feats[t])
            for key in row.values():
                name = names.get(key)
                if name is None:
                    name = names[key] = (product_state_name(*key[0]), key[1], product_state_name(*key[2]))
                actions.setdefault(name, []).append(item)
                if bridges is not None:
                    bridged += [(name[0], a, item) for a in bridges[i][t]]
        segments += _segments(traj, traj_rows)
    if bridged:
        edge_of = {(src, sym): (src, sym, dst) for src, sym, dst in actions}
        for src, sym, item in bridged:
            name = edge_of.get((src, sym))
            if name is not None:
                actions[name].append(item)
    return actions, segments


def _segments(traj: Trajectory, rows: StepRows) -> list[Trajectory]:
    """The maximal runs of kept steps of ``traj`` (``rows``: see ``_kept_steps``), cut where two runs meet."""
    active: dict[int, tuple[int, list[int]]] = {}
    out: list[Trajectory] = []

    def emit(t0: int, path: list[int]) -> None:
        if len(path) > 1:
            out.append(_relabel(traj, path, t0, t0 + len(path) - 1))

    for t, row in enumerate(rows):
        for s in row:
            if s not in active:
                active[s] = (t, [s])
        nxt: dict[int, tuple[int, list[int]]] = {}
        for s, (t0, path) in active.items():
            key = row.get(s)
            if key is None:
                emit(t0, path)
                continue
            s2 = key[2][1]
            path.append(s2)
            if s2 in nxt:
                emit(t0, path)
            else:
                nxt[s2] = (t0, path)
        active = nxt
    for t0, path in active.values():
        emit(t0, path)
    return out


# -- the steered skeleton ---------------------------------------------------------


def _steered_pmm(
    base: PMM,
    dfa: DFA,
    order: list[ProductNode],
    kept: list[tuple[str, str, str]],
    counts: Counter[tuple[str, str, str]],
) -> PMM:
    """The PMM of the kept product edges (in product order), probabilities from ``counts``, states from ``order``."""
    totals: Counter[tuple[str, str]] = Counter()
    for key in kept:
        totals[(key[0], key[1])] += counts[key]
    edges = [Edge(s, a, t, counts[(s, a, t)] / totals[(s, a)], []) for s, a, t in kept]
    initial = product_state_name(*order[0])
    used = {initial} | {e.target for e in edges} | {e.source for e in edges}
    nodes = [n for n in order if product_state_name(*n) in used]
    names = [product_state_name(*n) for n in nodes]
    return PMM(names, list(base.alphabet), initial, edges, product_accepting(base, dfa, nodes))


def _steered_skeleton(
    skeleton: Skeleton, pmm: PMM, trajectories: list[Trajectory], record: dict[str, Any]
) -> Skeleton:
    """The steered skeleton: ``pmm`` and ``trajectories``, with ``record`` appended to ``meta["steering"]``."""
    meta = copy.deepcopy(skeleton.meta)
    history = meta.get("steering")
    history = list(history) if isinstance(history, list) else ([] if history is None else [history])
    history.append(record)
    meta["steering"] = history
    return derived_skeleton(skeleton, pmm, trajectories, meta)


def _assemble(
    skeleton: Skeleton,
    base: PMM,
    dfa: DFA,
    order: list[ProductNode],
    edges: list[ProductEdge],
    actions: dict[tuple[str, str, str], list[ActionItem]],
    trajectories: list[Trajectory],
    accepted: list[int],
    rejected: list[Rejection],
    mode: str,
    kind: str,
    product_size: tuple[int, int],
    join: str | None = None,
    extra: dict[str, Any] | None = None,
) -> ReplayResult:
    """The steered skeleton and its ``ReplayResult``, shared by the replay modes.

    ``edges`` are the product edges over ``base`` (in ``order``'s state order); those named in
    ``actions`` (product state names -> their action list) are kept, with probabilities from the
    lists' lengths, and the others reported pruned. ``product_size`` is the (states, edges) count
    reported, ``kind`` what the stored trajectories are (see ``_record``).
    """
    all_keys = [(product_state_name(*a), sym, product_state_name(*b)) for a, sym, b, _ in edges]
    kept = [k for k in all_keys if k in actions]
    pruned = [k for k in all_keys if k not in actions]
    counts: Counter[tuple[str, str, str]] = Counter({k: len(v) for k, v in actions.items()})
    pmm = _steered_pmm(base, dfa, order, kept, counts)
    for e in pmm.edges:
        e.actions = list(actions[e.key])
    n_states, n_edges = product_size
    record = _record(dfa, mode, pmm, n_states, n_edges, accepted, rejected, len(pruned), kind)
    if join is not None:
        record["join"] = join
    record.update(extra or {})
    return ReplayResult(
        skeleton=_steered_skeleton(skeleton, pmm, trajectories, record),
        accepted=accepted,
        rejected=rejected,
        pruned_edges=pruned,
        dfa_states=dfa.num_states,
        product_states=n_states,
        product_edges=n_edges,
        mode=mode,
        segments=len(trajectories),
        join=join or "",
    )


def _record(dfa: DFA, mode: str, result_pmm: PMM, n_prod: int, n_edges: int, accepted: list[int],
            rejected: list[Rejection], pruned: int, trajectories: str) -> dict[str, Any]:
    return {
        "formula": dfa.formula,
        "mode": mode,
        "dfa_states": dfa.num_states,
        "product_states": n_prod,
        "product_edges": n_edges,
        "states": len(result_pmm.states),
        "edges": len(result_pmm.edges),
        "pruned_edges": pruned,
        "accepted": list(accepted),
        "rejected": [r.to_json() for r in rejected],
        "trajectories": trajectories,
    }


def _no_success_message(dfa: DFA, rejected: list[Rejection], n: int, mode: str,
                        junction_threshold: float | None = None) -> str:
    what = dfa.formula if dfa.formula else f"the DFA ({dfa.num_states} states)"
    head = (
        f"no representative trajectory satisfies the preference {what}: all {n} were rejected"
        if mode == "strict"
        else f"no stitching of demonstrated segments satisfies the preference {what}, "
        f"and no single trajectory does either ({n} rejected)"
    )
    listed = "; ".join(str(r) for r in rejected[:MAX_LISTED_REJECTIONS])
    more = f"; ... and {len(rejected) - MAX_LISTED_REJECTIONS} more" if len(rejected) > MAX_LISTED_REJECTIONS else ""
    hint = (
        "try mode='compositional' (reuses demonstrated segments), a weaker preference, or refining the alphabet"
        if mode == "strict"
        else "the demonstrations never perform the steps the preference needs (segments are stitched at "
        "shared skeleton states, and with join='phase' or 'auto' also at shared observation phases)"
        + ("" if junction_threshold is None or math.isinf(junction_threshold) else
           f", and two segments join only where the observations at the junction are within "
           f"junction_threshold={junction_threshold:g} of each other (normalised features) with the same gripper "
           "state, so that the stitched plan is one a robot can execute")
        + "; weaken the preference, refine the alphabet, or record demonstrations of the missing steps"
    )
    if n == 0:
        return f"the skeleton has no representative trajectory to replay, so no preference can be grounded; {hint}"
    return f"{head}. Rejected at: {listed}{more}. {hint}"


