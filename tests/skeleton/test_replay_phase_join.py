"""Compositional replay with the phase join: segments of demos with history-dependent states are stitched.

Hand-made skeletons and DFAs (no extraction, no formula compiler), so the tests are fast and exact.
"""

from __future__ import annotations

import pytest
from policy_helpers import skeleton_json as _dump
from skeleton_builders import trajectory

from lerobot_restruct.logic import DFA
from lerobot_restruct.skeleton import (
    PMM,
    Alphabet,
    Edge,
    Skeleton,
    SteeringError,
    Trajectory,
    fill_action_lists,
    is_phase_skeleton,
    phase_quotient,
    replay,
    split_product_state,
)


def _phase_traj(ep: int, symbols: str, states: list[str]) -> Trajectory:
    """Observations that depend on the phase only: demos in one phase are in the same physical state,
    so compositional replay may join them there (junctions are checked on the observations)."""
    return trajectory(ep, symbols, states, features=[[float("xabc".index(sym)), 0.0] for sym in symbols])


def _history_skeleton() -> Skeleton:
    """Travel x, skills a, b, c; like ENAP's RNN, every demo has its own copies of the phases.

    Demo 0 does a then b, demo 1 does b then c, demo 2 does c then a: no demo (and, as the states
    are never shared after the first step, no stitching at PMM states) does a, then b, then c.
    """
    trajs = [
        _phase_traj(0, "xaaxxbbx", ["q0", "t0", "a0", "a0", "u0", "u0", "b0", "b0", "v0"]),
        _phase_traj(1, "xbbxxccx", ["q0", "t1", "b1", "b1", "u1", "u1", "c1", "c1", "v1"]),
        _phase_traj(2, "xccxxaax", ["q0", "t2", "c2", "c2", "u2", "u2", "a2", "a2", "v2"]),
    ]
    keys = sorted({(tr.states[t], s, tr.states[t + 1]) for tr in trajs for t, s in enumerate(tr.symbols)})
    states = ["q0"] + sorted({q for tr in trajs for q in tr.states} - {"q0"})
    pmm = PMM(states, list("xabc"), "q0", [Edge(*k) for k in keys]).normalize()
    fill_action_lists(pmm, trajs)
    rows = [(tr.episode, t) for tr in trajs for t in range(len(tr))]
    alpha = Alphabet(list("xabc"), {s: [0.0, 0.0] for s in "xabc"}, [[float(e), float(t)] for e, t in rows],
                     [trajs[e].symbols[t] for e, t in rows], [0.0, 0.0], [1.0, 1.0], feature_frames=rows)
    return Skeleton(pmm, alpha, trajs, {}, ["observation.state"], {}).validate()


def _a_b_c() -> DFA:
    """(!b U a) & (!c U b) & F c over {x, a, b, c}: the first visits in the order a, b, c (3 is dead)."""
    #            x  a  b  c
    rows = ((0, 1, 3, 3),  # nothing yet
            (1, 1, 2, 3),  # a seen
            (2, 2, 2, 4),  # a, b seen
            (3, 3, 3, 3),  # dead
            (4, 4, 4, 4))  # a, b, c: accepting sink
    return DFA(tuple("xabc"), rows, frozenset({4}), 0, "(!b U a) & (!c U b) & F c")


def test_phase_quotient_identifies_the_history_copies_of_a_phase() -> None:
    sk = _history_skeleton()
    before = _dump(sk)
    q = phase_quotient(sk).validate()
    assert _dump(sk) == before
    assert q.pmm.states == ["start", "in_x", "in_a", "in_b", "in_c"] and q.pmm.initial == "start"
    keys = {e.key for e in q.pmm.edges}
    assert ("in_x", "b", "in_b") in keys and ("in_b", "x", "in_x") in keys and ("in_x", "c", "in_c") in keys
    # Deterministic: the successor of a phase on symbol s is in_s.
    assert all(e.target == f"in_{e.symbol}" and e.probability == 1.0 for e in q.pmm.edges)
    # Every step is on a quotient edge, and the action lists are the demonstrated steps.
    refilled = fill_action_lists(q.pmm.copy(), q.trajectories)
    assert sum(len(e.actions) for e in refilled.edges) == sum(len(tr) for tr in sk.trajectories)
    assert [len(e.actions) for e in q.pmm.edges] == [len(e.actions) for e in refilled.edges]


def test_phase_join_stitches_what_the_state_join_cannot() -> None:
    sk = _history_skeleton()
    dfa = _a_b_c()
    before = _dump(sk)
    with pytest.raises(SteeringError):
        replay(sk, dfa)  # strict: no demo does a, b, c
    with pytest.raises(SteeringError, match="no stitching of demonstrated segments"):
        replay(sk, dfa, mode="compositional", join="state")
    r = replay(sk, dfa, mode="compositional")  # auto: falls back to the phase join
    assert _dump(sk) == before
    assert r.join == "phase" and r.skeleton.meta["steering"][-1]["join"] == "phase"
    assert "joined at observation phases" in r.summary()
    pmm = r.skeleton.validate().pmm
    # Consistent with the DFA: every edge moves the DFA component by the DFA, accepting = DFA-accepting.
    letter = {a: i for i, a in enumerate(dfa.alphabet)}
    for e in pmm.edges:
        (_, s), (p2, s2) = split_product_state(e.source), split_product_state(e.target)
        assert s2 == dfa.transitions[s][letter[e.symbol]] and p2 == f"in_{e.symbol}"
        assert e.actions, f"edge {e.key} has no demonstrated action"
    assert split_product_state(pmm.initial) == ("start", 0)
    assert all(split_product_state(q)[1] in dfa.accepting for q in pmm.accepting or [])
    # Every state is reachable from the initial one and reaches acceptance.
    succ: dict[str, set[str]] = {}
    pred: dict[str, set[str]] = {}
    for e in pmm.edges:
        succ.setdefault(e.source, set()).add(e.target)
        pred.setdefault(e.target, set()).add(e.source)

    def closure(start: set[str], nxt: dict[str, set[str]]) -> set[str]:
        seen, stack = set(start), list(start)
        while stack:
            for q in nxt.get(stack.pop(), ()):
                if q not in seen:
                    seen.add(q)
                    stack.append(q)
        return seen

    assert closure({pmm.initial}, succ) == set(pmm.states)
    assert closure(set(pmm.accepting or []), pred) == set(pmm.states)
    # The plan a -> b -> c exists: a from demo 0 (or 2), b from demo 0 (or 1), c from demo 1 (or 2).
    keys = {e.key for e in pmm.edges}
    assert ("in_x|s1", "b", "in_b|s2") in keys and ("in_x|s2", "c", "in_c|s4") in keys
    # Useful steps only: from "a seen" (s1) the travel step of demo 0 heads for b (DFA progress) and is
    # listed; those of demo 1 (heading for c: dead) and demo 2 (heading for a again, then the demo ends
    # without progress) are not.
    [travel] = [e for e in pmm.edges if e.key == ("in_x|s1", "x", "in_x|s1")]
    assert {(a.episode, a.frame) for a in travel.actions} == {(0, 4)}
    # The kept segments are exactly the action lists, and every step of theirs is an edge.
    for seg in r.skeleton.trajectories:
        for t, sym in enumerate(seg.symbols):
            assert (seg.states[t], sym, seg.states[t + 1]) in keys
    refilled = fill_action_lists(pmm.copy(), r.skeleton.trajectories)
    for e, f in zip(pmm.edges, refilled.edges, strict=True):
        assert sorted((a.episode, a.frame) for a in e.actions) == sorted((a.episode, a.frame) for a in f.actions)


def test_auto_join_on_a_phase_skeleton_is_the_phase_join() -> None:
    sk = _history_skeleton()
    dfa = _a_b_c()
    q = phase_quotient(sk)
    assert is_phase_skeleton(q) and not is_phase_skeleton(sk)
    state = replay(q, dfa, mode="compositional", join="state")  # the quotient's states meet: a plan exists
    auto = replay(q, dfa, mode="compositional")
    phase = replay(q, dfa, mode="compositional", join="phase")
    assert state.join == "state" and auto.join == "phase"
    assert _dump(auto.skeleton) == _dump(phase.skeleton)
    # The phase join keeps only direct steps, so its lists are never longer than the state join's.
    assert auto.skeleton.pmm.num_actions() <= state.skeleton.pmm.num_actions()


def test_phase_join_fails_cleanly_when_a_step_was_never_demonstrated() -> None:
    sk = _history_skeleton()
    # "a first": every demo starts with travel x, so no stitching starts with a (1 = accepting sink, 2 = dead).
    dfa = DFA(tuple("xabc"), ((2, 1, 2, 2), (1, 1, 1, 1), (2, 2, 2, 2)), frozenset({1}), 0, "a")
    before = _dump(sk)
    with pytest.raises(SteeringError, match="no stitching of demonstrated segments"):
        replay(sk, dfa, mode="compositional", join="phase")
    with pytest.raises(SteeringError, match="no stitching of demonstrated segments"):
        replay(sk, dfa, mode="compositional")  # auto: both joins fail
    assert _dump(sk) == before


def test_unknown_join_is_rejected() -> None:
    with pytest.raises(ValueError, match="replay join must be one of .*; got 'both'"):
        replay(_history_skeleton(), _a_b_c(), mode="compositional", join="both")  # type: ignore[arg-type]


def test_skill_chain_phase_formula_is_the_label_formula_over_phase_labels() -> None:
    from lerobot_restruct.envs.preferences import satisfies
    from lerobot_restruct.envs.skill_chain import SKILL_LABELS, SKILL_PHASES, ordered_formula, phase_ordered_formula

    order = ["turn_on_bulb", "move_slider", "turn_on_led"]
    f = phase_ordered_formula(order)
    assert f == "(!at_slider U at_bulb_button) & (!at_led_button U at_slider) & F(at_led_button)"
    assert phase_ordered_formula([SKILL_LABELS[s] for s in order]) == f
    text = ordered_formula(order)
    for skill in order:
        text = text.replace(SKILL_LABELS[skill], SKILL_PHASES[skill])
    assert text == f
    # Transient phases: first visits in the order satisfy it, a later skill visited first does not.
    visit = [frozenset()] * 2 + [frozenset({"at_bulb_button"})] + [frozenset()] + [frozenset({"at_slider"})]
    assert satisfies(f, [*visit, frozenset(), frozenset({"at_led_button"}), frozenset()])
    assert not satisfies(f, [frozenset({"at_slider"}), *visit, frozenset({"at_led_button"})])
    with pytest.raises(ValueError, match="repeats"):
        phase_ordered_formula(["turn_on_led", "led_on"])
