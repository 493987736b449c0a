"""Compositional replay joined at skeleton states, and the junction check both joins use.

A product edge ``((q, s), sigma, (q', s'))`` is usable iff some representative trajectory demonstrates the step
``q --sigma--> q'``: stitching segments at every shared PMM state gives the product of the DFA with the
demonstrated sub-PMM. ``junction_plan`` keeps the steps that lie on a plan from the initial state to an accepting
product state in which a demonstration ended, and whose every junction (the place where the plan leaves one
trajectory for another) is physically valid: the same key (PMM state or phase), the same gripper state and
observations within the junction threshold. ``docs/steering.md`` describes the algorithm and its limits.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from ...logic.dfa import DFA
from ..copies import own_copy
from ..errors import SteeringError
from ..pmm import Trajectory
from ..skeleton import Skeleton
from .assembly import (
    ProductEdge,
    ProductNode,
    Rejection,
    ReplayResult,
    StepRows,
    _assemble,
    _kept_steps,
    _no_success_message,
)
from .carried import bridges, carried_copies, contexts, interchangeable, progressing

# Two demonstrated segments join only where the observations at the junction are within this distance
# (Euclidean, alphabet-normalised features) and the gripper state matches. How 1.5 was picked: BENCHMARKS.md,
# "Compositional junctions checked on the observations".
DEFAULT_JUNCTION_THRESHOLD = 1.5
GRIPPER_NAMES = ("opening", "gripper", "grip")  # a feature whose name contains one of these is a gripper dim


def check_junction_threshold(value: Any) -> float:
    """``value`` as a junction threshold, or a ``ValueError`` saying what a valid one is."""
    if isinstance(value, bool) or not isinstance(value, int | float) or math.isnan(value) or value <= 0:
        raise ValueError(
            f"junction_threshold must be a positive number (a distance in the alphabet's normalised feature "
            f"space; inf joins segments wherever the skeleton state is shared), got {value!r}"
        )
    return float(value)


def _state_join(
    skeleton: Skeleton,
    dfa: DFA,
    live: frozenset[int],
    letter: dict[str, int],
    rejected: list[Rejection],
    graph: tuple[list[ProductNode], list[ProductEdge]],
    junction_threshold: float,
) -> ReplayResult:
    """Compositional replay joined at shared PMM states; ``graph`` is ``product_graph(skeleton.pmm, dfa, live)``.

    Keeps every step that lies on a plan with valid junctions (``junction_plan``), from each DFA state it lies
    on one from; every other edge of the product is pruned.
    """
    base = skeleton.pmm
    real = skeleton.trajectories
    # Carried copies (carried.py): a demonstrated run replayed under the label the robot carries in. Part of the
    # junction check, so an infinite threshold (the plain join) has none.
    partners = {} if math.isinf(junction_threshold) else interchangeable(skeleton.alphabet, real)
    carried = carried_copies(real, partners)
    trajs = list(real) + carried
    keys = {e.key for e in base.edges}
    usable = [[(tr.states[t], sym, tr.states[t + 1]) in keys for t, sym in enumerate(tr.symbols)] for tr in trajs]
    ends = None if base.accepting is None else set(base.accepting)
    starts = [tr.states[0] == base.initial for tr in real] + [False] * len(carried)  # a copy starts mid-way
    args = (skeleton, [tr.states for tr in trajs], usable, starts,
            [ends is None or tr.states[-1] in ends for tr in trajs], dfa, letter, live)
    ctx = contexts(trajs, partners) if partners else None
    plan = junction_plan(*args, junction_threshold, trajectories=trajs, contexts=ctx)
    if not any(any(row) for row in plan.valid):
        raise SteeringError(
            _no_success_message(dfa, rejected, len(real), "compositional", junction_threshold), rejected
        )
    copies = [own_copy(tr) for tr in real] + carried
    trans = dfa.transitions

    def step_rows(valid: list[list[set[int]]]) -> list[StepRows]:
        rows: list[StepRows] = []
        for tr, v in zip(copies, valid, strict=True):
            st = tr.states
            rows.append([{s: ((st[t], s), sym, (st[t + 1], trans[s][letter[sym]])) for s in sorted(v[t])}
                         for t, sym in enumerate(tr.symbols)])
        return rows

    rows = step_rows(plan.valid)
    if not math.isinf(junction_threshold):  # at inf the checked plan is the plain one
        plain = junction_plan(*args, math.inf, trajectories=trajs, contexts=ctx)
        rows, plan.fallback_edges = with_fallback(rows, step_rows(plain.valid))
    # Only where a label is carried: there the demonstrated pairing competes with the carried copies in one list
    # (measured on can_sorting); elsewhere the lists stay as they were measured.
    rows, narrowed = progressing(copies, rows, dfa, letter) if partners else (rows, 0)
    bridged = bridges(skeleton.alphabet, copies, partners, junction_threshold) if partners else None
    actions, segments = _kept_steps(copies, rows, bridged)
    order, edges = graph
    accepted = sorted({seg.episode for seg in segments})
    used = sum(1 for tr_rows in rows[len(real):] if any(tr_rows))
    record = plan.record()
    partners_json = {b: list(a) for b, a in sorted(partners.items())}
    record["carried_labels"] = {"partners": partners_json, "copies": len(carried), "copies_used": used}
    record["progress"] = {"narrowed_edges": narrowed}
    return _assemble(skeleton, base, dfa, order, edges, actions, segments, accepted, rejected,
                     "compositional", "segments", (len(order), len(edges)), join="state", extra=record)


# -- junctions: where two demonstrated segments may be joined --------------------------------


@dataclass
class JunctionPlan:
    """The steps of the representative trajectories that lie on a physically valid stitched plan.

    Attributes:
        valid: per trajectory and step, the DFA states from which that step is on a plan from the
            initial state to acceptance whose every junction is valid.
        threshold: the junction threshold used (distance in the alphabet's normalised feature space).
        gripper_dims: the feature dimensions whose gripper state (open / closed) must match at a junction.
        joins: the positions (in a DFA state) that forward search entered by a junction.
    """

    valid: list[list[set[int]]]
    threshold: float
    gripper_dims: list[int]
    joins: int = 0
    fallback_edges: int = 0

    def record(self) -> dict[str, Any]:
        """The steering record's entry (an infinite threshold is written as ``None``: JSON has no inf)."""
        return {"junction": {"threshold": None if math.isinf(self.threshold) else self.threshold,
                             "gripper_dims": list(self.gripper_dims), "joins": self.joins,
                             "fallback_edges": self.fallback_edges}}


def with_fallback(checked: list[StepRows], plain: list[StepRows]) -> tuple[list[StepRows], int]:
    """The kept steps of a checked plan, with the plain join's steps for the product edges it has none of.

    ``checked``: the steps on a plan whose junctions are valid (``junction_plan`` at the threshold);
    ``plain``: those on any plan (threshold ``inf``), a superset. The check chooses *which demonstrated steps*
    an edge replays, never which edges exist: an edge that the tracker will read whenever the robot is in
    that phase (a transit between skills, say) must keep a list, or the tracker, finding no edge for what it
    sees, jumps to the nearest edge it has and runs the plan ahead of the robot (BENCHMARKS.md, "Compositional
    junctions checked on the observations"). A preference with no valid plan at all is still refused.
    Returns ``(rows, the number of product edges that kept the plain join's steps)``.
    """
    have = {key for rows in checked for row in rows for key in row.values()}
    extra: set[Any] = set()
    out: list[StepRows] = []
    for crows, prows in zip(checked, plain, strict=True):
        merged = []
        for c, p in zip(crows, prows, strict=True):
            row = dict(c)
            for s, key in p.items():
                if key not in have:
                    row[s] = key
                    extra.add(key)
            merged.append(dict(sorted(row.items())))
        out.append(merged)
    return out, len(extra)


def gripper_dims(skeleton: Skeleton) -> list[int]:
    """The feature dimensions that carry the gripper state, from the feature names extraction recorded.

    ``skeleton.meta["dataset"]["feature_names"]`` (one name per alphabet dimension); a skeleton without
    names has none, and its junctions are checked on the distance alone.
    """
    dataset = skeleton.meta.get("dataset")
    names = dataset.get("feature_names") if isinstance(dataset, dict) else None
    if not isinstance(names, list) or len(names) != skeleton.alphabet.dim:
        return []
    return [i for i, n in enumerate(names) if any(w in str(n).lower() for w in GRIPPER_NAMES)]


def junction_plan(
    skeleton: Skeleton,
    keys: list[list[str]],
    usable: list[list[bool]],
    starts: list[bool],
    ends: list[bool],
    dfa: DFA,
    letter: dict[str, int],
    live: frozenset[int],
    threshold: float,
    trajectories: list[Trajectory] | None = None,
    contexts: list[list[str | None]] | None = None,
) -> JunctionPlan:
    """Which steps lie on a stitched plan whose junctions are physically valid (DESIGN.md).

    A *position* is a step ``t`` of a representative trajectory (``0..len``), in a DFA state; its key
    (``keys``: the PMM state, or the phase) is where it may be joined, and its observation is the
    trajectory's normalised feature at ``t`` (the last one at the end). A plan starts at step 0 of a
    trajectory that starts in the initial state (``starts``), in the DFA's initial state; it continues
    along its trajectory over usable steps (``usable``) while the DFA stays live, or *joins* another
    trajectory at a position with the same key, the same gripper state (``gripper_dims``) and an
    observation within ``threshold`` (Euclidean, in the alphabet's normalised feature space), where it
    must then take at least one step before joining again (so that small gaps do not add up on the spot).
    It ends at the end of a trajectory that may end there (``ends``) in an accepting DFA state. A step is
    valid from DFA state ``s`` if some plan takes it from ``s``: reachable forwards, and its successor
    position can still reach acceptance. ``threshold = inf`` joins at every shared key (the plain join).

    ``trajectories`` (default: the skeleton's) are the trajectories ``keys`` and the other per-trajectory
    arguments describe, carried copies included (``carried.py``); ``contexts`` gives each position's carried
    label, and only positions of one context join (``None``: every position is of one).
    """
    trajs = skeleton.trajectories if trajectories is None else trajectories
    n_traj = len(keys)
    lengths = [len(u) for u in usable]
    offset = [0] * (n_traj + 1)
    for i, n in enumerate(lengths):
        offset[i + 1] = offset[i] + n + 1
    n_pos = offset[-1]
    owner = [i for i, n in enumerate(lengths) for _ in range(n + 1)]
    trans = dfa.transitions
    syms: list[int] = []
    ok: list[bool] = []
    for i, tr in enumerate(trajs):
        syms += [letter[a] for a in tr.symbols] + [-1]
        ok += list(usable[i]) + [False]
    exact = math.isinf(threshold)
    grip = gripper_dims(skeleton)
    obs: np.ndarray | None = None
    if not exact or grip:
        rows = []
        for tr, n in zip(trajs, lengths, strict=True):
            f = tr.features
            if f is None or len(f) != n or n == 0:
                rows.append(np.full((n + 1, skeleton.alphabet.dim), np.nan))  # no observation: joins nowhere
                continue
            a = np.asarray(f, dtype=np.float64)
            rows.append(np.vstack([a, a[-1:]]))
        obs = np.vstack(rows) if rows else np.zeros((0, skeleton.alphabet.dim))
    # Join groups: same key, the same gripper state (each gripper dim above or below the midpoint of its range) and
    # the same carried label.
    bits: list[tuple[bool, ...]] = [()] * n_pos
    if grip and obs is not None and n_pos:
        g = obs[:, grip]
        mid = (np.nanmin(g, axis=0) + np.nanmax(g, axis=0)) / 2
        bits = [tuple(bool(x) for x in row) for row in (g > mid)]
    group_of: dict[tuple[str, tuple[bool, ...], str | None], int] = {}
    group = [0] * n_pos
    for i in range(n_traj):
        for t in range(lengths[i] + 1):
            p = offset[i] + t
            ctx = None if contexts is None else contexts[i][t]
            group[p] = group_of.setdefault((keys[i][t], bits[p], ctx), len(group_of))
    # A position without an observation (a trajectory stored without features) joins nowhere.
    seen = [True] * n_pos if obs is None else (~np.isnan(obs).any(axis=1)).tolist()
    members: list[list[int]] = [[] for _ in group_of]
    for p in range(n_pos):
        if seen[p]:
            members[group[p]].append(p)
    member_arr = [np.asarray(m, dtype=np.int64) for m in members]
    stats = {"joins": 0}

    def close(sources: list[int], candidates: np.ndarray) -> np.ndarray:
        """The candidates within ``threshold`` of some source (all of them for an infinite threshold)."""
        if exact or obs is None:
            return candidates
        from scipy.spatial import cKDTree  # lazy: only compositional replay needs it

        d, _ = cKDTree(obs[sources]).query(obs[candidates], k=1, distance_upper_bound=threshold)
        return candidates[d <= threshold]

    def jumps(new: list[tuple[int, int]], reached: list[set[int]]) -> list[tuple[int, int]]:
        """Positions newly joined from the positions ``new`` (in their DFA states) not yet in ``reached``."""
        by: dict[tuple[int, int], list[int]] = {}
        for p, s in new:
            if seen[p]:
                by.setdefault((group[p], s), []).append(p)
        out = []
        for (gid, s), sources in by.items():
            cand = member_arr[gid]
            cand = cand[[s not in reached[c] for c in cand.tolist()]] if len(cand) else cand
            if not len(cand):
                continue
            for c in close(sources, cand).tolist():
                reached[c].add(s)
                out.append((c, s))
        return out

    # Forward: positions reachable from a start (``fwd``), and those reached by continuing (``cont``, may join).
    fwd: list[set[int]] = [set() for _ in range(n_pos)]
    cont: list[set[int]] = [set() for _ in range(n_pos)]

    def forward(stack: list[tuple[int, int]]) -> list[tuple[int, int]]:
        new = []
        while stack:
            p, s = stack.pop()
            if not ok[p]:
                continue
            s2 = trans[s][syms[p]]
            if s2 not in live or s2 in cont[p + 1]:
                continue
            cont[p + 1].add(s2)
            fwd[p + 1].add(s2)
            new.append((p + 1, s2))
            stack.append((p + 1, s2))
        return new

    seeds = []
    if dfa.initial in live:
        for i in range(n_traj):
            if starts[i]:
                p = offset[i]
                fwd[p].add(dfa.initial)
                cont[p].add(dfa.initial)
                seeds.append((p, dfa.initial))
    frontier = seeds + forward(list(seeds))
    while frontier:
        joined = jumps(frontier, fwd)
        stats["joins"] += len(joined)
        frontier = forward(list(joined))
    # Backward: ``bany``: acceptance is reachable (possibly joining first); ``bcont``: by continuing.
    inverse: dict[tuple[int, int], list[int]] = {}
    for s0 in live:
        for a, s2 in enumerate(trans[s0]):
            inverse.setdefault((s2, a), []).append(s0)
    bany: list[set[int]] = [set() for _ in range(n_pos)]
    bcont: list[set[int]] = [set() for _ in range(n_pos)]

    def backward(stack: list[tuple[int, int]]) -> list[tuple[int, int]]:
        new = []
        while stack:
            p, s2 = stack.pop()
            if p == 0 or owner[p - 1] != owner[p] or not ok[p - 1]:
                continue
            for s in inverse.get((s2, syms[p - 1]), ()):
                if s in bcont[p - 1]:
                    continue
                bcont[p - 1].add(s)
                new.append((p - 1, s))
                if s not in bany[p - 1]:
                    bany[p - 1].add(s)
                    stack.append((p - 1, s))
        return new

    seeds = []
    for i in range(n_traj):
        if ends[i]:
            p = offset[i] + lengths[i]
            for s in live & dfa.accepting:
                bcont[p].add(s)
                bany[p].add(s)
                seeds.append((p, s))
    frontier = seeds + backward(list(seeds))
    while frontier:
        frontier = backward(jumps(frontier, bany))
    valid: list[list[set[int]]] = []
    for i in range(n_traj):
        rows_i = []
        for t in range(lengths[i]):
            p = offset[i] + t
            here = set()
            if ok[p]:
                for s in fwd[p]:
                    if trans[s][syms[p]] in bany[p + 1]:
                        here.add(s)
            rows_i.append(here)
        valid.append(rows_i)
    return JunctionPlan(valid, threshold, grip, stats["joins"])

