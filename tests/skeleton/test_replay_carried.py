"""Compositional replay carries a label across a junction, and keeps the steps that make progress (carried.py).

The hand-made task: a robot approaches (``a``), holds the red can (``c_1``) or the blue one (``c_2``, both
sub-clusters of ``c``, split by a label), and releases over the red bowl (``r``) or the blue one (``b``). Demo 0
carries red to the red bowl, demo 1 blue to the blue bowl; the preference asks for red over the blue bowl.
"""

from __future__ import annotations

import math

from lerobot_restruct.logic import DFA
from lerobot_restruct.skeleton import PMM, Alphabet, Edge, Skeleton, Trajectory, fill_action_lists, replay
from lerobot_restruct.skeleton.replay.carried import (
    bridges,
    carried_copies,
    contexts,
    dfa_rank,
    interchangeable,
)

LETTERS = ("a", "c_1", "c_2", "k", "r", "b")  # k: closing (a sub-cluster of c too, demonstrated before holding)


def _traj(ep: int, symbols: list[str]) -> Trajectory:
    state_after = {"a": "q1", "k": "q2", "c_1": "q2", "c_2": "q2", "r": "q3", "b": "q3"}
    states = ["q0"] + [state_after[s] for s in symbols]
    n = len(symbols)
    # The same feature at the same step in every demo: every junction is physically close.
    return Trajectory(
        ep,
        symbols,
        states,
        [[float(ep), float(t)] for t in range(n)],
        list(range(n)),
        [[float(t), 0.0] for t in range(n)],
    )


def _skeleton(trajs: list[Trajectory]) -> Skeleton:
    keys = sorted({(tr.states[t], s, tr.states[t + 1]) for tr in trajs for t, s in enumerate(tr.symbols)})
    pmm = PMM(["q0", "q1", "q2", "q3"], list(LETTERS), "q0", [Edge(*k, probability=1.0) for k in keys]).normalize()
    fill_action_lists(pmm, trajs)
    rows = [(tr.episode, t) for tr in trajs for t in range(len(tr))]
    by_ep = {tr.episode: tr for tr in trajs}
    alpha = Alphabet(
        symbols=list(LETTERS),
        centroids={s: [0.0, 0.0] for s in (*LETTERS, "c")},
        features=[by_ep[e].features[t] for e, t in rows],
        feature_symbols=[by_ep[e].symbols[t] for e, t in rows],
        mean=[0.0, 0.0],
        std=[1.0, 1.0],
        parents={"c_1": "c", "c_2": "c", "k": "c"},
        feature_frames=rows,
    )
    return Skeleton(pmm, alpha, trajs, {}, ["observation.state"], {"seed": 0}).validate()


def _red_over_blue() -> DFA:
    """Hold the red can, then release it over the blue bowl (any other release starts over)."""
    table = {0: {"c_1": 1}, 1: {"b": 2, "r": 0, "a": 0}}
    rows = tuple(tuple(table.get(s, {}).get(x, s) for x in LETTERS) for s in range(3))
    return DFA(LETTERS, rows, frozenset({2}), 0, "red over the blue bowl")


RED = ["a", "a", "k", "k", "c_1", "c_1", "c_1", "r"]
BLUE = ["a", "a", "k", "k", "c_2", "c_2", "c_2", "b"]


def test_interchangeable_sub_clusters_are_those_no_demo_passes_between() -> None:
    sk = _skeleton([_traj(0, RED), _traj(1, BLUE)])
    # Holding red and holding blue never follow one another: either label holds for a whole run. Closing (k)
    # turns into either by the robot's own motion, so neither carries over to it.
    assert interchangeable(sk.alphabet, sk.trajectories) == {"c_1": ["c_2"], "c_2": ["c_1"]}
    # A demo that passes from red to blue within one hold: the two no longer carry over (k and c_2, which no
    # demo now joins, do).
    mixed = _skeleton([_traj(0, RED), _traj(1, ["a", "c_1", "c_2", "b"])])
    assert interchangeable(mixed.alphabet, mixed.trajectories) == {"c_2": ["k"], "k": ["c_2"]}


def test_carried_copies_read_a_run_under_its_partner_and_share_no_rows() -> None:
    trajs = [_traj(0, RED), _traj(1, BLUE)]
    copies = carried_copies(trajs, {"c_1": ["c_2"], "c_2": ["c_1"]})
    assert [(c.episode, c.symbols) for c in copies] == [
        (0, ["c_2", "c_2", "c_2", "r"]),
        (1, ["c_1", "c_1", "c_1", "b"]),
    ]
    assert copies[1].states == trajs[1].states[4:] and copies[1].frames == [4, 5, 6, 7]
    copies[1].actions[0][0] = 99.0
    assert trajs[1].actions[4][0] == 1.0
    ctx = contexts([trajs[0], copies[1]], {"c_1": ["c_2"], "c_2": ["c_1"]})
    # Before the run (a, a, k, k) no label is carried; from the position before its first step on, c_1 is.
    assert ctx[0] == [None, None, None, None, "c_1", "c_1", "c_1", "c_1", None]
    assert ctx[1] == ["c_1", "c_1", "c_1", "c_1", None]


def test_bridges_join_the_steps_either_side_of_a_boundary_that_look_alike() -> None:
    sk = _skeleton([_traj(0, RED), _traj(1, BLUE)])
    partners = {"c_1": ["c_2"], "c_2": ["c_1"]}
    # The boundary k -> c_1 is at step 4 (feature [4, 0]); within 1.5 of it: the last closing step (3) and the
    # first two of the hold (4, 5). Further steps keep their own lists.
    got = bridges(sk.alphabet, sk.trajectories, partners, 1.5)
    assert got[0] == [(), (), (), ("c_1",), ("k",), ("k",), (), ()]
    assert got[1] == [(), (), (), ("c_2",), ("k",), ("k",), (), ()]
    wide = bridges(sk.alphabet, sk.trajectories, partners, math.inf)
    assert wide[0] == [(), (), ("c_1",), ("c_1",), ("k",), ("k",), ("k",), ()]


def test_dfa_rank_counts_letters_to_acceptance() -> None:
    assert dfa_rank(_red_over_blue()) == [2.0, 1.0, 0.0]


def _items(sk: Skeleton) -> dict[tuple[str, str, str], list[tuple[int, int]]]:
    return {e.key: sorted((a.episode, a.frame) for a in e.actions) for e in sk.pmm.edges}


def test_a_stitched_carry_sits_on_the_edges_of_the_label_the_robot_carries() -> None:
    sk = _skeleton([_traj(0, RED), _traj(1, BLUE)])
    before = sk.to_json()
    out = replay(sk, _red_over_blue(), mode="compositional", join="state")
    assert sk.to_json() == before
    items = _items(out.skeleton)
    # Holding red after the grasp (DFA state 1): the list is demo 1's carry to the blue bowl, read as c_1 (the
    # robot holds red); demo 0's red carry leads to the red bowl (no progress) and is left out.
    assert items[("q2|s1", "c_1", "q2|s1")] == [(1, 4), (1, 5), (1, 6)]
    assert items[("q2|s1", "b", "q3|s2")] == [(1, 7)]
    # The DFA never believes the robot holds the blue can: no edge reads c_2 after the grasp of red.
    assert not [k for k in items if k[1] == "c_2"]
    # Waiting closed on the can (k), the robot finds in its list the lift of the hold that follows (a bridge).
    assert items[("q2|s0", "k", "q2|s0")] == [(0, 3), (0, 4), (0, 5)]
    record = out.skeleton.meta["steering"][-1]
    assert record["carried_labels"] == {"partners": {"c_1": ["c_2"], "c_2": ["c_1"]}, "copies": 2, "copies_used": 1}
    assert record["progress"]["narrowed_edges"] >= 1


def test_the_plain_join_carries_no_label() -> None:
    # threshold inf joins wherever the state is shared, as before: the red hold is handed to demo 1's blue
    # carry (c_2), and the c_1 list after the grasp is demo 0's red carry.
    sk = _skeleton([_traj(0, RED), _traj(1, BLUE)])
    out = replay(sk, _red_over_blue(), mode="compositional", join="state", junction_threshold=math.inf)
    items = _items(out.skeleton)
    assert items[("q2|s1", "c_2", "q2|s1")] == [(1, 4), (1, 5), (1, 6)]
    assert items[("q2|s1", "c_1", "q2|s1")] == [(0, 4), (0, 5), (0, 6)]
    record = out.skeleton.meta["steering"][-1]
    # No label carried, so no list is narrowed to its progressing steps either: the lists are the plain join's.
    assert record["carried_labels"]["copies"] == 0 and record["progress"]["narrowed_edges"] == 0


def test_the_steer_output_says_which_labels_are_carried() -> None:
    from lerobot_restruct.steering import steer_skeleton

    sk = _skeleton([_traj(0, RED), _traj(1, BLUE)])
    r = steer_skeleton(sk, "F(c_1 & X(!(a | r) U b))", replay="compositional")
    assert (
        "carried labels: c_1 <-> c_2 (a junction keeps the robot's sub-cluster); 1 of 2 carried copies" in r.summary()
    )
    plain = steer_skeleton(sk, "F(c_1 & X(!(a | r) U b))", replay="compositional", junction_threshold=math.inf)
    assert "carried labels" not in plain.summary()
