"""The phase quotient of a skeleton: its states identified by the observation phase they are in.

Every step of a representative trajectory is in the phase of the last symbol it read (``"in_c3"``; ``"start"``
before its first symbol, when it starts in the initial PMM state). That identifies the history-dependent copies
of one ENAP phase (a state entered on ``c3`` and self-looping on ``c3``) that the history RNN tells apart. The
quotient PMM has one state per phase and an edge ``in_a --b--> in_b`` for every demonstrated step from phase
``a`` reading ``b`` over an existing PMM edge, with probabilities from the step counts. It is deterministic: a
phase's successor on ``b`` is ``in_b``, which is what the policy's tracker follows at inference (1-NN symbol
among those with an edge, then the successor). The phase join of compositional replay (``replay.phase_join``)
stitches demonstrations at these phases.
"""

from __future__ import annotations

import copy
from collections import Counter

from .copies import derived_skeleton, own_copy
from .pmm import PMM, Edge, Trajectory
from .skeleton import Skeleton

START_PHASE = "start"
PHASE_PREFIX = "in_"


def phase_name(symbol: str) -> str:
    """The phase quotient's state "the last symbol read was ``symbol``": ``"in_c3"``."""
    return f"{PHASE_PREFIX}{symbol}"


def _phase_path(traj: Trajectory, initial: str) -> list[str]:
    """The phase of every step of ``traj`` (``len(traj) + 1`` entries, like ``traj.states``)."""
    if traj.states[0] == initial or not traj.symbols:
        first = START_PHASE
    else:  # a segment starting mid-task: it is already in the phase of the symbol it reads
        first = phase_name(traj.symbols[0])
    return [first] + [phase_name(sym) for sym in traj.symbols]


def _quotient_parts(skeleton: Skeleton) -> tuple[PMM, list[list[str]], list[list[bool]]]:
    """The phase-quotient PMM (without action lists), each trajectory's phase path, and which steps are usable.

    A step is usable if it runs over an edge of the base PMM (a step over a missing edge is no usable
    segment, as in the state join).
    """
    base = skeleton.pmm
    keys = {e.key for e in base.edges}
    counts: Counter[tuple[str, str, str]] = Counter()
    paths: list[list[str]] = []
    usable: list[list[bool]] = []
    ends: set[str] = set()
    for tr in skeleton.trajectories:
        path = _phase_path(tr, base.initial)
        ok = [(tr.states[t], sym, tr.states[t + 1]) in keys for t, sym in enumerate(tr.symbols)]
        for t, sym in enumerate(tr.symbols):
            if ok[t]:
                counts[(path[t], sym, path[t + 1])] += 1
        if base.accepting is None or tr.states[-1] in base.accepting:
            ends.add(path[-1])
        paths.append(path)
        usable.append(ok)
    names = [START_PHASE] + [phase_name(a) for a in base.alphabet]
    totals: Counter[tuple[str, str]] = Counter()
    for (src, sym, _), n in counts.items():
        totals[(src, sym)] += n
    edges = [Edge(src, sym, dst, n / totals[(src, sym)], []) for (src, sym, dst), n in sorted(
        counts.items(), key=lambda kv: (names.index(kv[0][0]), kv[0][1]))]
    accepting = None if base.accepting is None else [n for n in names if n in ends]
    return PMM(names, list(base.alphabet), START_PHASE, edges, accepting), paths, usable


def is_phase_skeleton(skeleton: Skeleton) -> bool:
    """Whether ``skeleton``'s states are observation phases (it is a ``phase_quotient``, or steered from one)."""
    return "phase_quotient" in skeleton.meta


def phase_quotient(skeleton: Skeleton) -> Skeleton:
    """The phase quotient of ``skeleton``: its states identified by the observation phase they are in.

    The result is a new, valid skeleton: the PMM has the states
    ``"start"`` and ``"in_<symbol>"`` (for every symbol of the alphabet), one edge per demonstrated
    phase step (over an existing PMM edge) with probabilities from the step counts and the
    demonstrated actions as action lists; the trajectories are copies of the representative
    ones with phase paths as states (a step over a missing base edge stays in its trajectory but
    gives no edge). Alphabet, label table, feature keys and meta are copied. The input is not modified.
    """
    pmm, paths, usable = _quotient_parts(skeleton)
    trajs = [_with_states(own_copy(tr), path) for tr, path in zip(skeleton.trajectories, paths, strict=True)]
    by_key = {e.key: e for e in pmm.edges}
    for tr, ok in zip(trajs, usable, strict=True):
        for t, sym in enumerate(tr.symbols):
            if ok[t]:
                by_key[(tr.states[t], sym, tr.states[t + 1])].actions.append(tr.action_item(t))
    meta = copy.deepcopy(skeleton.meta)
    meta["phase_quotient"] = {"base_states": len(skeleton.pmm.states), "phases": len(pmm.states)}
    return derived_skeleton(skeleton, pmm, trajs, meta)


def _with_states(traj: Trajectory, states: list[str]) -> Trajectory:
    """``traj`` (rows shared) with another state path."""
    return Trajectory(
        traj.episode, traj.symbols, states, traj.actions, traj.frames, traj.features, traj.labels, traj.controls
    )

