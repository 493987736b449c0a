"""Product, replay (strict, compositional, w/o replay), refinement and pictures on small hand-made skeletons.

DFAs are hand-built with the ``DFA`` class so these tests do not depend on the formula compiler.
"""

from __future__ import annotations

import math
import shutil
from collections import deque

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from policy_helpers import skeleton_json as _dump
from skeleton_builders import trajectory as _traj

from lerobot_restruct.logic import DFA
from lerobot_restruct.skeleton import (
    PMM,
    Alphabet,
    Edge,
    Skeleton,
    SkeletonError,
    SteeringError,
    Trajectory,
    assignment_from_representatives,
    cluster_table,
    dfa_picture,
    fill_action_lists,
    member_rows,
    pmm_to_dot,
    product,
    product_without_replay,
    refine_cluster,
    render,
    replay,
    skeleton_picture,
    split_product_state,
)
from lerobot_restruct.skeleton.replay import with_fallback

# -- builders -------------------------------------------------------------------------


def _skeleton(edges: list[tuple[str, str, str]], trajs: list[Trajectory], symbols: str, states: list[str]) -> Skeleton:
    """A skeleton whose action lists and probabilities come from the trajectories (as extraction makes them)."""
    counts: dict[tuple[str, str, str], int] = {e: 0 for e in edges}
    for tr in trajs:
        for t, sym in enumerate(tr.symbols):
            counts[(tr.states[t], sym, tr.states[t + 1])] += 1
    pmm = PMM(states, list(symbols), states[0], [Edge(*e, probability=max(counts[e], 1)) for e in edges]).normalize()
    fill_action_lists(pmm, trajs)
    rows = [(tr.episode, t) for tr in trajs for t in range(len(tr))]
    alpha = Alphabet(
        symbols=list(symbols),
        centroids={s: [0.0, 0.0] for s in symbols},
        features=[[float(e), float(t)] for e, t in rows],
        feature_symbols=[trajs[[tr.episode for tr in trajs].index(e)].symbols[t] for e, t in rows],
        mean=[0.0, 0.0],
        std=[1.0, 1.0],
        feature_frames=rows,
    )
    return Skeleton(pmm, alpha, trajs, {}, ["observation.state"], {"seed": 0}).validate()


def _dfa(symbols: str, table: dict[int, dict[str, int]], accepting: set[int], n: int, formula: str) -> DFA:
    """A complete DFA: unspecified letters self-loop."""
    rows = tuple(tuple(table.get(s, {}).get(a, s) for a in symbols) for s in range(n))
    return DFA(tuple(symbols), rows, frozenset(accepting), 0, formula)


def _never_c2() -> DFA:
    """G !c2 over {c0, c1, c2}: state 1 is a dead sink."""
    return _dfa("012", {0: {"2": 1}}, {0}, 2, "G !c2")


def _eventually(letter: str, symbols: str) -> DFA:
    return _dfa(symbols, {0: {letter: 1}}, {1}, 2, f"F {letter}")


def _branching() -> Skeleton:
    """q0 loops on 0, then either 1 -> q1 or 2 -> q2; plus an edge q1 --0--> q2 no trajectory uses."""
    edges = [("q0", "0", "q0"), ("q0", "1", "q1"), ("q1", "1", "q1"), ("q0", "2", "q2"), ("q2", "2", "q2"),
             ("q1", "0", "q2")]
    t0 = _traj(0, "0011", ["q0", "q0", "q0", "q1", "q1"])
    t1 = _traj(1, "022", ["q0", "q0", "q2", "q2"])
    t2 = _traj(2, "01", ["q0", "q0", "q1"])
    return _skeleton(edges, [t0, t1, t2], "012", ["q0", "q1", "q2"])


def _skills() -> Skeleton:
    """A home state h and three skills a, b, c; demo 0 does a then b, demo 1 does c then a. No demo does b then c.

    The edge qa --b--> qb exists in the PMM but no demonstration takes it.
    """
    edges = [("h", "x", "h")]
    for k in "abc":
        edges += [("h", k, f"q{k}"), (f"q{k}", k, f"q{k}"), (f"q{k}", "x", "h")]
    edges.append(("qa", "b", "qb"))
    t0 = _traj(0, "xaaxbbx", ["h", "h", "qa", "qa", "h", "qb", "qb", "h"])
    t1 = _traj(1, "xccxaax", ["h", "h", "qc", "qc", "h", "qa", "qa", "h"])
    return _skeleton(edges, [t0, t1], "xabc", ["h", "qa", "qb", "qc"])


def _b_then_c() -> DFA:
    """F(b & F c) over {x, a, b, c}."""
    return _dfa("xabc", {0: {"b": 1}, 1: {"c": 2}}, {2}, 3, "F(b & F c)")


def _edge_keys(pmm: PMM) -> set[tuple[str, str, str]]:
    return {e.key for e in pmm.edges}


# -- product --------------------------------------------------------------------------


def test_product_keeps_reachable_live_part_and_accepting_set() -> None:
    sk = _branching()
    p = product(sk.pmm, _never_c2())
    # Reading c2 kills G !c2: the edges on c2 are left out; q2 is still entered from q1 on c0.
    assert p.states == ["q0|s0", "q1|s0", "q2|s0"]
    assert p.initial == "q0|s0"
    assert p.accepting == ["q0|s0", "q1|s0", "q2|s0"]
    assert _edge_keys(p) == {
        ("q0|s0", "0", "q0|s0"),
        ("q0|s0", "1", "q1|s0"),
        ("q1|s0", "1", "q1|s0"),
        ("q1|s0", "0", "q2|s0"),
    }
    # Probabilities and action lists come from the PMM edge.
    base = {e.key: e for e in sk.pmm.edges}
    for e in p.edges:
        q, _ = split_product_state(e.source)
        q2, _ = split_product_state(e.target)
        src = base[(q, e.symbol, q2)]
        assert e.probability == src.probability
        assert [a.to_json() for a in e.actions] == [a.to_json() for a in src.actions]
    p.validate()


def test_product_tracks_dfa_state_and_accepting_is_q_times_f() -> None:
    sk = _branching()
    p = product(sk.pmm, _eventually("1", "012"))
    assert p.states == ["q0|s0", "q1|s1", "q2|s0", "q2|s1"]  # breadth-first from (q0, s0)
    assert p.accepting == ["q1|s1", "q2|s1"]
    assert ("q1|s1", "0", "q2|s1") in _edge_keys(p)  # s1 is an accepting sink
    assert ("q0|s0", "2", "q2|s0") in _edge_keys(p)
    assert len(p.edges) == 7


def test_product_requires_the_pmm_symbols_in_the_dfa_alphabet() -> None:
    sk = _branching()
    dfa = DFA(("0", "1"), ((0, 0),), frozenset({0}))
    with pytest.raises(SkeletonError, match=r"lacks the PMM symbols \['2'\]"):
        product(sk.pmm, dfa)


def test_split_product_state_round_trip_and_nested_names() -> None:
    assert split_product_state("q1|s12") == ("q1", 12)
    assert split_product_state("q1|s0|s3") == ("q1|s0", 3)
    with pytest.raises(SkeletonError, match="not a product state name"):
        split_product_state("q1")


# -- strict replay ----------------------------------------------------------------------


def test_strict_replay_rejects_at_the_violating_step_and_prunes() -> None:
    sk = _branching()
    before = _dump(sk)
    r = replay(sk, _never_c2())
    assert _dump(sk) == before  # the input is never changed
    assert r.accepted == [0, 2]
    [rej] = r.rejected
    assert (rej.episode, rej.step, rej.state, rej.symbol, rej.kind) == (1, 1, "q0|s0", "2", "dead")
    pmm = r.skeleton.pmm
    # The untraversed edge q1 --0--> q2 is pruned, and with it the now unreachable q2|s0.
    assert r.pruned_edges == [("q1|s0", "0", "q2|s0")]
    assert pmm.states == ["q0|s0", "q1|s0"]
    assert r.product_states == 3 and r.product_edges == 4 and r.dfa_states == 2
    # Action lists are rebuilt from the accepted trajectories only (episodes 0 and 2).
    by_key = {e.key: e for e in pmm.edges}
    assert {a.episode for a in by_key[("q0|s0", "0", "q0|s0")].actions} == {0, 2}
    assert len(by_key[("q0|s0", "0", "q0|s0")].actions) == 3
    item = by_key[("q0|s0", "1", "q1|s0")].actions[0]
    assert item.feature is not None  # ActionItem.feature is kept
    # Probabilities come from replay counts: q0|s0 on 0 always stays in q0|s0.
    assert by_key[("q0|s0", "0", "q0|s0")].probability == 1.0
    steered = r.skeleton.validate()
    assert [t.episode for t in steered.trajectories] == [0, 2]
    assert steered.trajectories[0].states == ["q0|s0", "q0|s0", "q0|s0", "q1|s0", "q1|s0"]
    rec = steered.meta["steering"][-1]
    assert rec["formula"] == "G !c2" and rec["mode"] == "strict" and rec["accepted"] == [0, 2]
    assert steered.meta["seed"] == 0
    # The result shares no mutable data with the input.
    steered.trajectories[0].actions[0][0] = 99.0
    steered.pmm.edges[0].actions[0].action[0] = 99.0
    assert _dump(sk) == before
    # Round trip through JSON (what config.json stores).
    assert Skeleton.from_json(steered.to_json()).to_json() == steered.to_json()


def test_strict_replay_prunes_untraversed_edges_and_unreachable_states() -> None:
    sk = _branching()
    r = replay(sk, _eventually("1", "012"))
    assert r.accepted == [0, 2]
    assert r.rejected[0].kind == "not_accepting" and r.rejected[0].step == 3 and r.rejected[0].symbol is None
    assert r.rejected[0].state == "q2|s0"
    assert ("q0|s0", "2", "q2|s0") in r.pruned_edges and ("q2|s0", "2", "q2|s0") in r.pruned_edges
    assert "q2|s0" not in r.skeleton.pmm.states
    assert r.skeleton.pmm.accepting == ["q1|s1"]
    # The unused base edge q1 --0--> q2 is in the product but pruned by replay.
    assert all(k[1] != "0" or k[0] != "q1|s1" for k in _edge_keys(r.skeleton.pmm))


def _two_ones() -> DFA:
    """At least two steps read 1 (over {0, 1, 2}); state 2 is the accepting sink."""
    return _dfa("012", {0: {"1": 1}, 1: {"1": 2}}, {2}, 3, "two 1s")


def test_steering_a_steered_skeleton_keeps_both_preferences() -> None:
    once = replay(_branching(), _never_c2()).skeleton
    twice = replay(once, _two_ones())  # episode 0 reads 1 twice, episode 2 once
    assert twice.accepted == [0] and not twice.unconstrained
    assert twice.skeleton.pmm.accepting == ["q1|s0|s2"]
    assert split_product_state("q1|s0|s2") == ("q1|s0", 2)
    assert [r["formula"] for r in twice.skeleton.meta["steering"]] == ["G !c2", "two 1s"]


@pytest.mark.parametrize("mode", ["strict", "compositional", "without_replay"])
def test_a_preference_every_trajectory_satisfies_leaves_the_skeleton_unchanged(mode: str) -> None:
    # Issue 17, item 1: the product would split each edge's list by DFA state and prune the edge
    # q1 --0--> q2 that no trajectory takes; a formula that constrains nothing must change nothing.
    sk = _branching()
    before = sk.to_json()
    dfa = _dfa("012", {}, {0}, 1, "true")  # also: F 0, which every trajectory satisfies
    for d in (dfa, _eventually("0", "012")):
        r = product_without_replay(sk, d) if mode == "without_replay" else replay(sk, d, mode=mode)  # type: ignore[arg-type]
        assert r.unconstrained and r.pruned_edges == [] and r.accepted == [0, 1, 2] and r.rejected == []
        out = r.skeleton.to_json()
        assert out["pmm"] == before["pmm"] and out["trajectories"] == before["trajectories"]
        assert out["meta"]["steering"][-1]["unconstrained"] is True
        assert sk.to_json() == before  # the input is not modified, and shares nothing with the output
        r.skeleton.pmm.edges[0].actions[0].action[0] = 99.0
        assert sk.to_json() == before


def test_rejections_every_formula_makes_do_not_count_as_constraints() -> None:
    # A trajectory over a missing edge is rejected by ``true`` too: F 0 still constrains nothing.
    sk = _branching()
    bad = _traj(3, "02", ["q0", "q0", "q1"])  # q0 --2--> q1 is no edge
    sk = Skeleton(sk.pmm, sk.alphabet, [*sk.trajectories, bad], {}, ["observation.state"], {})
    r = replay(sk, _eventually("0", "012"))
    assert r.unconstrained and [x.kind for x in r.rejected] == ["no_edge"]
    r2 = replay(sk, _eventually("1", "012"))  # episode 1 never reads 1: a real constraint
    assert not r2.unconstrained and r2.accepted == [0, 2]


def test_strict_probabilities_are_replay_counts() -> None:
    # From q0 on 0: one demo stays (q0), another moves to q1 on the same symbol.
    edges = [("q0", "0", "q0"), ("q0", "0", "q1"), ("q1", "1", "q1")]
    t0 = _traj(0, "001", ["q0", "q0", "q1", "q1"])
    t1 = _traj(1, "01", ["q0", "q1", "q1"])
    t2 = _traj(2, "00", ["q0", "q0", "q0"])  # never reads 1: rejected by F 1 (a preference that constrains)
    sk = _skeleton(edges, [t0, t1, t2], "01", ["q0", "q1"])
    r = replay(sk, _eventually("1", "01"))
    assert r.accepted == [0, 1]
    p = {e.key: e.probability for e in r.skeleton.pmm.edges}
    # traversals from (q0|s0, 0) by the accepted t0, t1: stay once (t0), move twice (t0, t1)
    assert p[("q0|s0", "0", "q0|s0")] == pytest.approx(1 / 3)
    assert p[("q0|s0", "0", "q1|s0")] == pytest.approx(2 / 3)


def test_steering_error_lists_where_each_trajectory_was_rejected() -> None:
    sk = _branching()
    dfa = _dfa("012", {0: {"0": 1}}, {0}, 2, "G !c0")  # every demo starts with c0
    before = _dump(sk)
    with pytest.raises(SteeringError, match="no representative trajectory satisfies the preference G !c0") as info:
        replay(sk, dfa)
    msg = str(info.value)
    for ep in (0, 1, 2):
        assert f"episode {ep}: step 0, state q0|s0 on 0" in msg
    assert "compositional" in msg
    assert len(info.value.rejections) == 3
    assert isinstance(info.value, ValueError)
    assert _dump(sk) == before


def test_unsatisfiable_preference_and_unknown_steps_are_diagnosed() -> None:
    sk = _branching()
    false = DFA(("0", "1", "2"), ((0, 0, 0),), frozenset(), 0, "false")
    assert product(sk.pmm, false).edges == []
    with pytest.raises(SteeringError, match="DFA's initial state is dead") as info:
        replay(sk, false)
    assert {r.kind for r in info.value.rejections} == {"dead"}
    with pytest.raises(SteeringError, match="no stitching"):
        replay(sk, false, mode="compositional")
    # A recorded step over an edge the PMM lacks, and a trajectory not starting in q0.
    odd = sk.copy()
    odd.trajectories[0].states[3] = "q2"
    odd.trajectories.append(_traj(7, "1", ["q1", "q1"]))
    r = replay(odd, _never_c2())
    kinds = {x.episode: (x.kind, x.step, x.state) for x in r.rejected}
    assert kinds[0] == ("no_edge", 2, "q0|s0") and kinds[7] == ("bad_start", 0, "q1|s0")
    assert r.accepted == [2]


def test_replay_rejects_unknown_mode() -> None:
    with pytest.raises(ValueError, match="replay mode must be one of .*; got 'loose'"):
        replay(_branching(), _never_c2(), mode="loose")  # type: ignore[arg-type]


# -- compositional replay ---------------------------------------------------------------


def _paths_to_acceptance(pmm: PMM, limit: int = 12) -> list[list[str]]:
    """Symbol sequences of the simple paths (no repeated edge) from the initial to accepting states."""
    out: list[list[str]] = []
    queue = deque([(pmm.initial, [], frozenset())])
    acc = set(pmm.accepting or [])
    while queue and len(out) < 200:
        q, word, used = queue.popleft()
        if q in acc:
            out.append(word)
        if len(word) >= limit:
            continue
        for e in pmm.edges_from(q):
            if e.key not in used:
                queue.append((e.target, [*word, e.symbol], used | {e.key}))
    return out


def _observed_by_symbol(sk: Skeleton) -> Skeleton:
    """``sk`` with observations that depend on the symbol read only (one physical state per phase), so that
    compositional replay's junction check lets demos join wherever they read the same symbol."""
    for tr in sk.trajectories:
        tr.features = [[float(sk.alphabet.symbols.index(s)), 0.0] for s in tr.symbols]
    return sk


def test_compositional_junctions_need_close_observations_and_the_same_gripper_state() -> None:
    # b (demo 0) then c (demo 1) joins at h: demo 0 ends there after b, demo 1 leaves it for c. The join is
    # valid only if the observations there match (issue 17, item 2).
    def skills(far: float, grip: tuple[float, float], names: bool) -> Skeleton:
        sk = _observed_by_symbol(_skills())
        for tr, g in zip(sk.trajectories, grip, strict=True):
            tr.features = [[f[0] + (far if tr.episode == 1 else 0.0), g] for f in tr.features]
        if names:
            sk.meta["dataset"] = {"feature_names": ["x", "opening"]}
        return sk

    dfa = _b_then_c()
    ok = replay(skills(0.0, (1.0, 1.0), True), dfa, mode="compositional")
    assert ("h|s1", "c", "qc|s2") in _edge_keys(ok.skeleton.pmm)
    assert ok.skeleton.meta["steering"][-1]["junction"]["gripper_dims"] == [1]
    with pytest.raises(SteeringError, match="junction_threshold=1.5"):  # demo 1 is 5 away everywhere
        replay(skills(5.0, (1.0, 1.0), True), dfa, mode="compositional")
    # 0.5 apart (within the threshold) but the gripper open in one demo and closed in the other: refused;
    # without feature names no dimension is known to be the gripper, and the distance alone admits it.
    with pytest.raises(SteeringError, match="same gripper"):
        replay(skills(0.0, (1.0, 0.5), True), dfa, mode="compositional")
    assert replay(skills(0.0, (1.0, 0.5), False), dfa, mode="compositional").segments > 0
    assert replay(skills(5.0, (1.0, 1.0), True), dfa, mode="compositional", junction_threshold=math.inf).segments


def test_junction_check_chooses_steps_and_keeps_the_plain_join_edges() -> None:
    # Demos 0 and 1 as in _skills, and a third (a, then c straight from a) far from both in feature space. The
    # plain join (inf) may stitch demo 2 after demo 0's b; the check at 1.5 may not. The steered structure is
    # the plain join's (an edge the tracker reads must keep a list): demo 2's own edge qa --c--> qc stays, with
    # demo 2's steps (a fallback), while edges a close demo provides replay only close steps.
    edges = [("h", "x", "h"), ("qa", "b", "qb"), ("qa", "c", "qc")]
    for k in "abc":
        edges += [("h", k, f"q{k}"), (f"q{k}", k, f"q{k}"), (f"q{k}", "x", "h")]
    trajs = [
        _traj(0, "xaaxbbx", ["h", "h", "qa", "qa", "h", "qb", "qb", "h"]),
        _traj(1, "xccxaax", ["h", "h", "qc", "qc", "h", "qa", "qa", "h"]),
        _traj(2, "xaaccx", ["h", "h", "qa", "qa", "qc", "qc", "h"]),
    ]
    sk = _observed_by_symbol(_skeleton(edges, trajs, "xabc", ["h", "qa", "qb", "qc"]))
    sk.trajectories[2].features = [[f[0] + 9.0, f[1]] for f in sk.trajectories[2].features]
    dfa = _b_then_c()
    for join in ("state", "phase"):
        checked = replay(sk, dfa, mode="compositional", join=join)
        plain = replay(sk, dfa, mode="compositional", join=join, junction_threshold=math.inf)
        assert _edge_keys(checked.skeleton.pmm) == _edge_keys(plain.skeleton.pmm), join
        record = checked.skeleton.meta["steering"][-1]["junction"]
        assert record["threshold"] == 1.5, join
        episodes = {e.key: {a.episode for a in e.actions} for e in checked.skeleton.pmm.edges}
        plain_episodes = {e.key: {a.episode for a in e.actions} for e in plain.skeleton.pmm.edges}
        # Reading c in qc after b: demo 1 (close) and demo 2 (far) both do; once checked only demo 1 feeds it.
        inside = ("in_c|s2", "c", "in_c|s2") if join == "phase" else ("qc|s2", "c", "qc|s2")
        assert plain_episodes[inside] == {1, 2} and episodes[inside] == {1}, join
        # Only demo 2 reads c in qa: the edge falls back on the plain join's steps instead of disappearing.
        own = ("in_a|s1", "c", "in_c|s2") if join == "phase" else ("qa|s1", "c", "qc|s2")
        assert episodes[own] == plain_episodes[own] == {2} and record["fallback_edges"] >= 1, join
    with pytest.raises(SteeringError, match="junction_threshold=1.5"):  # without demo 1 no valid plan is left
        replay(_without(sk, 1), dfa, mode="compositional")


def _without(sk: Skeleton, episode: int) -> Skeleton:
    out = Skeleton.from_json(sk.to_json())
    out.trajectories = [tr for tr in out.trajectories if tr.episode != episode]
    fill_action_lists(out.pmm, out.trajectories)
    return out


def test_with_fallback_adds_only_the_edges_the_checked_plan_lacks() -> None:
    e1, e2, e3 = (("h", 0), "x", ("h", 0)), (("h", 0), "a", ("qa", 0)), (("qa", 0), "x", ("h", 1))
    checked = [[{0: e1}, {}], [{}, {}]]
    plain = [[{0: e1}, {0: e2}], [{0: e1}, {1: e3}]]
    rows, extra = with_fallback(checked, plain)
    # e1 has a checked step (demo 0, step 0), so demo 1's plain step 0 on e1 stays out; e2 and e3 fall back.
    assert rows == [[{0: e1}, {0: e2}], [{}, {1: e3}]] and extra == 2
    assert with_fallback(plain, plain) == (plain, 0)


def test_compositional_stitches_an_order_no_single_demo_performs() -> None:
    sk = _observed_by_symbol(_skills())
    dfa = _b_then_c()
    before = _dump(sk)
    with pytest.raises(SteeringError):
        replay(sk, dfa)  # strict: demo 0 never does c after b; demo 1 never does b
    r = replay(sk, dfa, mode="compositional")
    assert _dump(sk) == before
    steered = r.skeleton.validate()
    pmm = steered.pmm
    assert r.mode == "compositional" and sorted(r.accepted) == [0, 1] and len(r.rejected) == 2
    # b (from demo 0) then c (from demo 1) is now a plan of the steered skeleton.
    assert ("h|s1", "c", "qc|s2") in _edge_keys(pmm)
    # Its actions are demo 1's c-step actions (the step h --c--> qc at frame 1).
    [edge] = [e for e in pmm.edges if e.key == ("h|s1", "c", "qc|s2")]
    assert [(a.episode, a.frame) for a in edge.actions] == [(1, 1)]
    # The PMM edge qa --b--> qb was never demonstrated: every product copy is pruned.
    assert all(not (k[0].startswith("qa|") and k[1] == "b") for k in _edge_keys(pmm))
    assert any(k[0].startswith("qa|") and k[1] == "b" for k in r.pruned_edges)
    # Every state reachable from the initial state can reach acceptance, every edge has actions,
    # and every path to acceptance satisfies the preference.
    acc = set(pmm.accepting or [])
    succ: dict[str, set[str]] = {}
    for e in pmm.edges:
        succ.setdefault(e.source, set()).add(e.target)
        assert e.actions, f"edge {e.key} has no demonstrated action"
    for q in pmm.states:
        seen, stack = {q}, [q]
        while stack:
            for nxt in succ.get(stack.pop(), ()):
                if nxt not in seen:
                    seen.add(nxt)
                    stack.append(nxt)
        assert seen & acc, f"{q} cannot reach acceptance"
    paths = _paths_to_acceptance(pmm)
    assert paths and all(dfa.accepts(w) for w in paths)
    assert any("".join(w).find("b") < "".join(w).find("c") for w in paths)
    # Segments carry product-state paths consistent with the steered PMM.
    for seg in steered.trajectories:
        for t, sym in enumerate(seg.symbols):
            assert (seg.states[t], sym, seg.states[t + 1]) in _edge_keys(pmm)
    assert steered.meta["steering"][-1]["trajectories"] == "segments"
    assert r.summary().startswith(f"compositional replay: {r.segments} segments from 2 trajectories")
    # The action lists and counts are exactly what fill_action_lists makes of the segments.
    refilled = fill_action_lists(pmm.copy(), steered.trajectories)
    for e, f in zip(pmm.edges, refilled.edges, strict=True):
        assert sorted((a.episode, a.frame) for a in e.actions) == sorted((a.episode, a.frame) for a in f.actions)


def test_compositional_contains_strict_and_fails_when_nothing_stitches() -> None:
    sk = _branching()
    strict = replay(sk, _never_c2())
    comp = replay(sk, _never_c2(), mode="compositional")
    assert _edge_keys(strict.skeleton.pmm) <= _edge_keys(comp.skeleton.pmm)
    # "eventually c0 after c2": c2 leads into q2, where demos never read c0 again.
    dfa = _dfa("012", {0: {"2": 1}, 1: {"0": 2}}, {2}, 3, "F(c2 & F c0)")
    with pytest.raises(SteeringError, match="no stitching of demonstrated segments"):
        replay(sk, dfa, mode="compositional")


# -- w/o replay ablation ------------------------------------------------------------------


def test_product_without_replay_keeps_base_action_lists() -> None:
    sk = _branching()
    before = _dump(sk)
    r = product_without_replay(sk, _eventually("1", "012"))
    assert _dump(sk) == before
    assert r.pruned_edges == [] and r.mode == "without_replay"
    pmm = r.skeleton.validate().pmm
    base = {e.key: e for e in sk.pmm.edges}
    # The q0 self-loop keeps the actions of the rejected demo 1 too.
    [loop] = [e for e in pmm.edges if e.key == ("q0|s0", "0", "q0|s0")]
    assert len(loop.actions) == len(base[("q0", "0", "q0")].actions) == 4
    assert {a.episode for a in loop.actions} == {0, 1, 2}
    assert "q2|s0" in pmm.states  # only unreachable / dead states are dropped
    assert r.accepted == [0, 2] and r.rejected[0].episode == 1


# -- refinement -----------------------------------------------------------------------------


def _labelled() -> Skeleton:
    """One pick cluster p used for picking red (frames 1) and blue (frames of demo 1)."""
    edges = [("q0", "r", "q0"), ("q0", "p", "q1"), ("q1", "p", "q1"), ("q1", "d", "q2"), ("q2", "d", "q2")]
    t0 = _traj(0, "rppd", ["q0", "q0", "q1", "q1", "q2"], [[], ["red"], ["red"], []])
    t1 = _traj(1, "rppd", ["q0", "q0", "q1", "q1", "q2"], [[], ["blue"], ["blue"], []])
    sk = _skeleton(edges, [t0, t1], "rpd", ["q0", "q1", "q2"])
    sk.alphabet.feature_labels = [
        list(t0.labels[t]) if e == 0 else list(t1.labels[t])  # type: ignore[index]
        for e, t in sk.alphabet.feature_frames  # type: ignore[union-attr]
    ]
    sk.label_table = {"p": {"red": 0.5, "blue": 0.5}}
    return sk.validate()


def test_refine_by_label_splits_edges_trajectories_and_label_table() -> None:
    sk = _labelled()
    before = _dump(sk)
    ref = refine_cluster(sk, "p", "red")
    assert _dump(sk) == before
    alpha = ref.alphabet
    assert alpha.symbols == ["r", "p_1", "p_2", "d"] and ref.pmm.alphabet == ["r", "p_1", "p_2", "d"]
    assert alpha.parents == {"p_1": "p", "p_2": "p"} and alpha.base_symbol("p_2") == "p"
    assert alpha.centroids["p"] == sk.alphabet.centroids["p"] and alpha.base_centroid("p_1") == alpha.centroids["p"]
    assert alpha.centroids["p_1"] == pytest.approx([0.0, 1.5])  # demo 0 frames 1, 2
    assert alpha.centroids["p_2"] == pytest.approx([1.0, 1.5])
    # Each p edge becomes one edge per sub-cluster with the same probability and action list.
    base = {e.key: e for e in sk.pmm.edges}
    for sub in ("p_1", "p_2"):
        e = next(x for x in ref.pmm.edges if x.key == ("q0", sub, "q1"))
        assert e.probability == base[("q0", "p", "q1")].probability
        assert [a.to_json() for a in e.actions] == [a.to_json() for a in base[("q0", "p", "q1")].actions]
    assert [t.symbols for t in ref.trajectories] == [["r", "p_1", "p_1", "d"], ["r", "p_2", "p_2", "d"]]
    assert ref.label_table == {"p_1": {"red": 1.0}, "p_2": {"blue": 1.0}}
    # 1-NN assignment now returns the sub-clusters.
    assert alpha.assign(np.array([0.0, 1.4])) == "p_1"
    assert alpha.assign(np.array([1.0, 1.6])) == "p_2"
    assert ref.meta["refinements"][-1]["sizes"] == [2, 2]
    # A preference over the sub-cluster now steers: eventually p_1 (pick red) keeps demo 0 only.
    letters = ("r", "p_1", "p_2", "d")
    ev = DFA(letters, ((0, 1, 0, 0), (1, 1, 1, 1)), frozenset({1}), 0, "F p_1")
    assert replay(ref, ev).accepted == [0]


def test_refined_edges_keep_the_controller_input_of_their_base_cluster() -> None:
    # The frozen controller's residual reads phi(z) - phi(centroid of the active edge's cluster). A label
    # split must hand it the centroid it was trained with, not the sub-cluster's: with the sub-cluster's,
    # steered seq_push phi2 fell from 90% to 17.5% (BENCHMARKS.md, "A split cluster moved the controller's input").
    from lerobot_restruct.controller import build_list_tensors

    sk = _labelled()
    sk.alphabet.centroids["p"] = [0.5, 1.5]
    ref = refine_cluster(sk, "p", "red")
    assert ref.alphabet.centroids["p_1"] != ref.alphabet.centroids["p"]
    cents = build_list_tensors(ref, 16)["edge_centroid"].numpy()
    for i, e in enumerate(ref.pmm.edges):
        want = [0.5, 1.5] if e.symbol in ("p_1", "p_2") else sk.alphabet.centroids[e.symbol]
        assert cents[i].tolist() == pytest.approx(want), e.key
    # A twice-refined symbol goes back to the root cluster.
    twice = refine_cluster(ref, "p_1", [1, 2])
    assert twice.alphabet.base_centroid("p_1_1") == pytest.approx([0.5, 1.5])


def test_list_tensors_name_each_items_source_frame() -> None:
    # Traces (benchmarks/step_trace.py --top) read which demonstration frame the attention picks.
    from lerobot_restruct.controller import build_list_tensors

    sk = _labelled()
    t = build_list_tensors(sk, 16)
    checked = 0
    for i, e in enumerate(sk.pmm.edges):
        n = int(t["list_mask"][i].sum())
        assert (t["list_frame"][i, n:] == -1).all()  # padding
        if e.actions:  # (an edge without items borrows another list)
            assert t["list_episode"][i, :n].tolist() == [it.episode for it in e.actions], e.key
            assert t["list_frame"][i, :n].tolist() == [it.frame for it in e.actions], e.key
            checked += 1
    assert checked > 0


def test_refine_by_assignment_and_predicate() -> None:
    sk = _labelled()
    rows = member_rows(sk.alphabet, "p")
    assert len(rows) == 4
    # Sub-cluster by the feature's frame index: frame 1 vs frame 2.
    by_frame = [1 if sk.alphabet.features[r][1] == 1.0 else 2 for r in rows]
    ref = refine_cluster(sk, "p", by_frame)
    assert [t.symbols for t in ref.trajectories] == [["r", "p_1", "p_2", "d"], ["r", "p_1", "p_2", "d"]]
    pred = refine_cluster(sk, "p", lambda row: sk.alphabet.features[row][1] == 1.0)
    assert pred.to_json()["trajectories"] == ref.to_json()["trajectories"]
    assert ref.label_table == {"p_1": {"blue": 0.5, "red": 0.5}, "p_2": {"blue": 0.5, "red": 0.5}}
    # Without stored frames, trajectory steps go to the sub-cluster of the nearest stored feature.
    anon = sk.copy()
    anon.alphabet.feature_frames = None
    anon.trajectories[0].features[1] = [0.1, 1.1]  # type: ignore[index]  # nearest: a frame-1 row
    anon.trajectories[0].features[2] = [0.2, 1.9]  # type: ignore[index]  # nearest: a frame-2 row
    nn = refine_cluster(anon, "p", by_frame)
    assert nn.trajectories[0].symbols == ["r", "p_1", "p_2", "d"]
    bare = anon.copy()
    bare.trajectories[0].features = None
    with pytest.raises(SkeletonError, match="no label, stored frame or feature"):
        refine_cluster(bare, "p", by_frame)


def test_refine_errors_are_clear() -> None:
    sk = _labelled()
    with pytest.raises(SkeletonError, match="leaves sub-clusters \\['p_2'\\] empty"):
        refine_cluster(sk, "p", [1, 1, 1, 1])
    with pytest.raises(SkeletonError, match="has 4 stored feature rows"):
        refine_cluster(sk, "p", [1, 2])
    with pytest.raises(SkeletonError, match="not in the alphabet"):
        refine_cluster(sk, "zz", "red")
    with pytest.raises(SkeletonError, match="start at 1"):
        refine_cluster(sk, "p", [0, 1, 0, 1])
    with pytest.raises(SkeletonError, match="empty"):
        refine_cluster(sk, "p", "green")  # no member frame carries it


def test_assignment_from_representatives_propagates_by_nearest_neighbour() -> None:
    sk = _labelled()
    rows = member_rows(sk.alphabet, "p")  # features (0,1), (0,2), (1,1), (1,2)
    feats = [sk.alphabet.features[r] for r in rows]
    rep_a = rows[feats.index([0.0, 1.0])]
    rep_b = rows[feats.index([1.0, 1.0])]
    groups = assignment_from_representatives(sk.alphabet, "p", [rep_a, rep_b], [1, 2])
    assert groups == [1 if f[0] == 0.0 else 2 for f in feats]
    ref = refine_cluster(sk, "p", groups)
    assert [t.symbols for t in ref.trajectories] == [["r", "p_1", "p_1", "d"], ["r", "p_2", "p_2", "d"]]
    with pytest.raises(SkeletonError, match="not stored features of 'p'"):
        assignment_from_representatives(sk.alphabet, "p", [0], [1])


# -- pictures ---------------------------------------------------------------------------------


def test_dot_has_merged_edge_labels_accepting_states_and_cluster_table() -> None:
    sk = _labelled()
    # The product itself: replay would keep the skeleton as it is, since both demonstrations satisfy F d.
    prod = product(sk.pmm, DFA(("r", "p", "d"), ((0, 0, 1), (1, 1, 1)), frozenset({1}), 0, "F d"))
    dot = pmm_to_dot(prod, sk.alphabet, sk.label_table, title="F d")
    assert '"q0|s0" -> "q0|s0" [label="r (n=2)"]' in dot
    assert '"q1|s0" -> "q2|s1" [label="d (n=2)"]' in dot
    assert '"q2|s1" [shape=doublecircle, label="q2|s1"]' in dot and '"q0|s0" [shape=circle, label="q0|s0"]' in dot
    assert "<TABLE" in dot and "red 0.50" in dot
    # Parallel edges between the same two states share one multi-line label.
    two = PMM(["a", "b"], ["x", "y"], "a", [Edge("a", "x", "b"), Edge("a", "y", "b")])
    assert '"a" -> "b" [label="x (n=0)\\ny (n=0)"]' in pmm_to_dot(two)
    table = cluster_table(sk)
    assert "p" in table and "4" in table and "blue 0.50" in table
    # Many parallel symbols are summarised so big skeletons stay readable.
    many = PMM(["a", "b"], [f"c{k}" for k in range(9)], "a", [Edge("a", f"c{k}", "b") for k in range(9)])
    assert "+4 more (n=0)" in pmm_to_dot(many) and "c4 (n=0)" in pmm_to_dot(many)


def test_render_without_graphviz_says_how_to_install(monkeypatch, tmp_path) -> None:
    from lerobot_restruct.skeleton import GraphvizError, draw

    monkeypatch.setattr(draw, "graphviz_backend", lambda: None)
    with pytest.raises(GraphvizError, match=r"pygraphviz"):
        render(_skills().pmm, tmp_path / "x.png")
    assert list(tmp_path.iterdir()) == []


def test_pictures_need_no_system_graphviz() -> None:
    # The pip-installed wheel is what the README's two commands rely on (no system package).
    from lerobot_restruct.skeleton import draw

    assert draw.graphviz_backend() == "pygraphviz"


_BACKENDS = ["pygraphviz", pytest.param("dot", marks=pytest.mark.skipif(
    shutil.which("dot") is None, reason="no system Graphviz `dot` on PATH (the bundled pygraphviz is tested)"))]


@pytest.mark.parametrize("backend", _BACKENDS)
def test_render_png_and_svg(tmp_path, monkeypatch, backend: str) -> None:
    from lerobot_restruct.skeleton import draw

    monkeypatch.setattr(draw, "graphviz_backend", lambda: backend)
    sk = _skills()
    png = skeleton_picture(sk, tmp_path / "sk.png", title="skills")
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    svg = render(sk.pmm, tmp_path / "sub" / "sk.svg")
    assert "<svg" in svg.read_text() and f">{sk.pmm.initial}<" in svg.read_text()
    dfa_png = dfa_picture(_b_then_c(), tmp_path / "dfa.png")
    assert dfa_png.stat().st_size > 100
    with pytest.raises(ValueError, match="suffixes"):
        render(sk.pmm, tmp_path / "x.bmp")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["dfa.png", "sk.png", "sub"]  # no temporary left


def test_render_failure_leaves_nothing_and_prints_nothing(tmp_path, capfd) -> None:
    from lerobot_restruct.skeleton import GraphvizError

    with pytest.raises(GraphvizError, match="failed to draw"):
        render("digraph { this is not DOT", tmp_path / "bad.png")
    assert list(tmp_path.iterdir()) == []
    render(_skills().pmm, tmp_path / "ok.png")
    assert capfd.readouterr().err == ""  # fontconfig's notes about system files are not the user's business


# -- properties on random skeletons and DFAs ----------------------------------------------------


@st.composite
def _random_case(draw: st.DrawFn) -> tuple[Skeleton, DFA]:
    n_q = draw(st.integers(1, 4))
    letters = "abc"[: draw(st.integers(1, 3))]
    states = [f"q{i}" for i in range(n_q)]
    nxt = {(q, a): states[draw(st.integers(0, n_q - 1))] for q in states for a in letters}
    trajs = []
    for ep in range(draw(st.integers(1, 4))):
        word = draw(st.text(alphabet=letters, min_size=0, max_size=8))
        path = ["q0"]
        for a in word:
            path.append(nxt[(path[-1], a)])
        trajs.append(_traj(ep, word, path))
    used = sorted({(tr.states[t], a, tr.states[t + 1]) for tr in trajs for t, a in enumerate(tr.symbols)})
    if used:
        sk = _skeleton(used, trajs, letters, states)
    else:  # no steps at all: a skeleton without edges
        alpha = Alphabet(list(letters), {a: [0.0, 0.0] for a in letters}, [], [], [0.0, 0.0], [1.0, 1.0])
        sk = Skeleton(PMM(states, list(letters), "q0", []), alpha, trajs)
    n_s = draw(st.integers(1, 3))
    rows = tuple(tuple(draw(st.integers(0, n_s - 1)) for _ in letters) for _ in range(n_s))
    acc = frozenset(draw(st.sets(st.integers(0, n_s - 1))))
    return sk, DFA(tuple(letters), rows, acc)


@settings(max_examples=60, deadline=None)
@given(_random_case())
def test_strict_replay_agrees_with_the_dfa_and_compositional_contains_it(case: tuple[Skeleton, DFA]) -> None:
    sk, dfa = case
    before = _dump(sk)
    expected = [tr.episode for tr in sk.trajectories if dfa.accepts(tr.symbols)]
    try:
        strict = replay(sk, dfa)
    except SteeringError:
        assert expected == []
        strict = None
    else:
        assert strict.accepted == expected
        assert sorted(r.episode for r in strict.rejected) == sorted(
            tr.episode for tr in sk.trajectories if tr.episode not in expected
        )
        strict.skeleton.validate()
    try:
        comp = replay(sk, dfa, mode="compositional")
    except SteeringError:
        assert strict is None
    else:
        comp.skeleton.validate()
        if strict is not None:
            assert _edge_keys(strict.skeleton.pmm) <= _edge_keys(comp.skeleton.pmm)
        for word in _paths_to_acceptance(comp.skeleton.pmm, limit=6):
            assert dfa.accepts(word)
    assert _dump(sk) == before
