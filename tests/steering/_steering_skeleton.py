"""A small hand-made skeleton for the steering tests: a stacking task with two modes.

Every episode reads c0 (approach) x3, c1 (grasp) x3, c2 (carry) x3, c3 (place) x3 through
the chain q0 -c0-> q0 -c1-> q1 -c1-> q1 -c2-> q2 -c2-> q2 -c3-> q3 -c3-> q3. Episodes in
``RED`` stack the red cube (features y = +1, labels ``red_on_green`` on c3), the others
the blue one (y = -1, ``blue_on_green``). ``gripper_closed`` holds on all of c1 and c2;
``yellow_on_green`` is a known label (in the label table) that never holds. With 2 red
and 3 blue episodes, ``red_on_green`` holds on 40% of c3's frames: no cluster carries it
on a majority, so grounding must split c3.
"""

from __future__ import annotations

from lerobot_restruct.skeleton import PMM, Alphabet, Edge, Skeleton, Trajectory, fill_action_lists

RED = (0, 1)
EPISODES = (0, 1, 2, 3, 4)
CHAIN = {("q0", "c0"): "q0", ("q0", "c1"): "q1", ("q1", "c1"): "q1", ("q1", "c2"): "q2", ("q2", "c2"): "q2",
         ("q2", "c3"): "q3", ("q3", "c3"): "q3"}


def _labels(sym: str, red: bool) -> list[str]:
    out = []
    if sym in ("c1", "c2"):
        out.append("gripper_closed")
    if sym == "c3":
        out.append("red_on_green" if red else "blue_on_green")
    return out


def make_skeleton(episodes: tuple[int, ...] = EPISODES, red: tuple[int, ...] = RED) -> Skeleton:
    """The test skeleton (fresh objects on every call)."""
    symbols = ["c0", "c1", "c2", "c3"]
    trajectories = []
    feats, fsyms, flabels, fframes = [], [], [], []
    for ep in episodes:
        is_red = ep in red
        seq = [s for s in symbols for _ in range(3)]
        states = ["q0"]
        for s in seq:
            states.append(CHAIN[(states[-1], s)])
        y = 1.0 if is_red else -1.0
        f = [[float(symbols.index(s)), 0.0 if s == "c0" else y + 0.05 * (t % 3)] for t, s in enumerate(seq)]
        labels = [_labels(s, is_red) for s in seq]
        actions = [[0.1 * symbols.index(s), y * 0.1] for s in seq]
        trajectories.append(Trajectory(ep, seq, states, actions, list(range(len(seq))), f, labels))
        feats += f
        fsyms += seq
        flabels += labels
        fframes += [(ep, t) for t in range(len(seq))]
    centroids = {}
    for s in symbols:
        rows = [f for f, fs in zip(feats, fsyms, strict=True) if fs == s]
        centroids[s] = [sum(r[i] for r in rows) / len(rows) for i in range(2)]
    alphabet = Alphabet(symbols, centroids, feats, fsyms, [0.0, 0.0], [1.0, 1.0],
                        feature_labels=flabels, feature_frames=fframes)
    edges = [Edge(q, s, t, 1.0, []) for (q, s), t in CHAIN.items()]
    pmm = fill_action_lists(PMM(["q0", "q1", "q2", "q3"], symbols, "q0", edges), trajectories)
    table: dict[str, dict[str, float]] = {}
    for s in symbols:
        rows = [lab for lab, fs in zip(flabels, fsyms, strict=True) if fs == s]
        names = {"gripper_closed", "red_on_green", "blue_on_green", "yellow_on_green"}
        table[s] = {n: sum(n in r for r in rows) / len(rows) for n in sorted(names)}
    meta = {"task": "stack one cube on the green pad"}
    return Skeleton(pmm, alphabet, trajectories, table, ["observation.state"], meta).validate()
