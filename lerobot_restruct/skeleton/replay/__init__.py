"""Trajectory replay through the product skeleton (section 3.2 of the paper), and its variants.

``replay(skeleton, dfa, mode, join)`` steers a skeleton by a preference DFA:

* ``mode="strict"`` (``strict.py``): the paper's replay of whole representative trajectories from ``(q0, s0)``;
* ``mode="compositional"``: stitches demonstrated segments across product states, for preferences no single
  demonstration satisfies; ``join="state"`` joins them at shared PMM states (``state_join.py``), ``"phase"`` at
  shared observation phases (``phase_join.py``, over ``skeleton.phase.phase_quotient``), ``"auto"`` takes the
  phase join on a phase skeleton and elsewhere the state join, falling back to the phase join when the state
  join finds no plan. Two segments join only where the junction is physically valid (``junction_plan``).

``product_without_replay`` is the paper's "w/o Replay" ablation. ``docs/steering.md`` describes the algorithms.

All functions are pure: the input skeleton is never mutated; outputs share no mutable data with it. Inside one
output, action items and trajectory rows share their lists: treat them as read-only.
"""

from __future__ import annotations

from typing import Literal

from ...literals import check_literal, literal_values
from ...logic.dfa import DFA
from ..errors import SteeringError
from ..phase import is_phase_skeleton
from ..pmm import Trajectory
from ..product import product_graph
from ..skeleton import Skeleton
from .assembly import Rejection, ReplayResult
from .phase_join import _phase_join
from .state_join import (
    DEFAULT_JUNCTION_THRESHOLD,
    JunctionPlan,
    _state_join,
    check_junction_threshold,
    gripper_dims,
    junction_plan,
    with_fallback,
)
from .strict import _run, _strict, formula_rejections, product_without_replay, unconstrained

ReplayMode = Literal["strict", "compositional"]
JoinMode = Literal["auto", "state", "phase"]
REPLAY_MODES: tuple[str, ...] = literal_values(ReplayMode)
JOIN_MODES: tuple[str, ...] = literal_values(JoinMode)

__all__ = [
    "DEFAULT_JUNCTION_THRESHOLD",
    "JOIN_MODES",
    "REPLAY_MODES",
    "JoinMode",
    "JunctionPlan",
    "Rejection",
    "ReplayMode",
    "ReplayResult",
    "check_junction_threshold",
    "formula_rejections",
    "gripper_dims",
    "junction_plan",
    "with_fallback",
    "product_without_replay",
    "replay",
    "unconstrained",
]


def replay(
    skeleton: Skeleton,
    dfa: DFA,
    mode: ReplayMode = "strict",
    join: JoinMode = "auto",
    junction_threshold: float = DEFAULT_JUNCTION_THRESHOLD,
) -> ReplayResult:
    """Steer ``skeleton`` by ``dfa``: product, trajectory replay, pruning (section 3.2).

    Args:
        skeleton: the base (or an already steered) skeleton; not modified.
        dfa: the preference automaton; its alphabet must contain every PMM symbol.
        mode: ``"strict"`` (the paper's replay, default) or ``"compositional"`` (stitches
            demonstrated segments across product states).
        join: compositional mode only: ``"state"`` (join segments at shared PMM states),
            ``"phase"`` (at shared observation phases, see ``phase_quotient``) or ``"auto"``
            (the phase join on a phase skeleton; elsewhere the state join if it stitches a plan,
            else the phase join). Strict mode ignores it.
        junction_threshold: compositional mode only: two demonstrated segments join only where the
            observations at the junction are within this Euclidean distance in the alphabet's
            normalised feature space, with the same gripper state (``junction_plan``); ``math.inf``
            joins wherever the skeleton state (or phase) is shared.

    Returns:
        A ``ReplayResult`` whose ``skeleton`` is the steered skeleton. When every replayable
        representative trajectory satisfies the preference, it is a copy of ``skeleton``
        (``unconstrained``).

    Raises:
        SteeringError: no trajectory is accepted (strict), or no stitching reaches acceptance
            (compositional); the message lists where the trajectories were rejected.
        SkeletonError: the DFA cannot read the skeleton's symbols, or the skeleton is malformed.
        ValueError: ``mode`` or ``join`` is not one of the modes, or the junction threshold is not a
            positive number.
    """
    check_junction_threshold(junction_threshold)
    check_literal(mode, ReplayMode, "replay mode")
    check_literal(join, JoinMode, "replay join")
    pmm = skeleton.pmm
    live = dfa.live_states()
    graph = product_graph(pmm, dfa, live)
    order, pedges = graph
    letter = {a: i for i, a in enumerate(dfa.alphabet)}
    base_keys = {e.key for e in pmm.edges}
    accepting = {n for n in order if n[1] in dfa.accepting and (pmm.accepting is None or n[0] in pmm.accepting)}

    runs: list[tuple[Trajectory, list[int]]] = []
    rejected: list[Rejection] = []
    for traj in skeleton.trajectories:
        path, why = _run(traj, pmm.initial, base_keys, dfa, letter, live, accepting)
        if why is None:
            runs.append((traj, path))
        else:
            rejected.append(why)

    if runs and not formula_rejections(skeleton, rejected):
        return unconstrained(skeleton, dfa, mode, [t.episode for t, _ in runs], rejected, len(order), len(pedges))
    if mode == "strict":
        return _strict(skeleton, dfa, graph, runs, rejected)
    if join == "phase" or (join == "auto" and is_phase_skeleton(skeleton)):
        return _phase_join(skeleton, dfa, live, letter, rejected, junction_threshold)
    try:
        return _state_join(skeleton, dfa, live, letter, rejected, graph, junction_threshold)
    except SteeringError:
        if join == "state":
            raise
    # The state join found no plan: the history-dependent states of different demos never meet.
    return _phase_join(skeleton, dfa, live, letter, rejected, junction_threshold)
