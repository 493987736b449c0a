"""A small hand-made two-branch skeleton for the policy tests (no dataset needed)."""

from __future__ import annotations

import numpy as np

from lerobot_restruct.skeleton import PMM, Alphabet, Edge, Skeleton, Trajectory, fill_action_lists

STATE_DIM = 3
ACTION_DIM = 2


def make_skeleton(seed: int = 0) -> Skeleton:
    """q0 --a--> q0 (loop), q0 --b--> q1 --b--> q1, q0 --c--> q2 --c--> q2 (a two-branch task).

    Cluster ``a`` sits at the origin, ``b`` at +x, ``c`` at -x (in normalised feature space).
    Branch b demonstrates actions near (+0.5, 0.2), branch c near (-0.5, -0.2).
    """
    rng = np.random.default_rng(seed)
    centres = {"a": np.zeros(STATE_DIM), "b": np.array([3.0, 0, 0]), "c": np.array([-3.0, 0, 0])}
    feats, syms = [], []
    for s, c in centres.items():
        for _ in range(20):
            feats.append((c + 0.2 * rng.standard_normal(STATE_DIM)).tolist())
            syms.append(s)
    alphabet = Alphabet(
        symbols=["a", "b", "c"],
        centroids={s: c.tolist() for s, c in centres.items()},
        features=feats,
        feature_symbols=syms,
        mean=[0.5, -0.2, 1.0],
        std=[2.0, 1.0, 0.5],
    ).validate()
    pmm = PMM(
        states=["q0", "q1", "q2"],
        alphabet=["a", "b", "c"],
        initial="q0",
        edges=[
            Edge("q0", "a", "q0"),
            Edge("q0", "b", "q1"),
            Edge("q1", "b", "q1"),
            Edge("q0", "c", "q2"),
            Edge("q2", "c", "q2"),
        ],
    )
    trajs = []
    for ep, branch, sign in ((0, "b", 1.0), (1, "c", -1.0), (2, "b", 1.0)):
        q = {"b": "q1", "c": "q2"}[branch]
        symbols = ["a"] * 3 + [branch] * 5
        states = ["q0"] * 4 + [q] * 5
        actions, features = [], []
        for s in symbols:
            base = np.array([0.0, 0.0]) if s == "a" else np.array([0.5 * sign, 0.2 * sign])
            actions.append((base + 0.05 * rng.standard_normal(ACTION_DIM)).tolist())
            features.append((centres[s] + 0.2 * rng.standard_normal(STATE_DIM)).tolist())
        trajs.append(Trajectory(ep, symbols, states, actions, list(range(len(symbols))), features))
    fill_action_lists(pmm, trajs)
    return Skeleton(pmm, alphabet, trajs, feature_keys=["observation.state"]).validate()


def raw_obs(skeleton: Skeleton, symbol: str, rng: np.random.Generator | None = None) -> np.ndarray:
    """A raw observation whose normalised feature is near ``symbol``'s centroid."""
    a = skeleton.alphabet
    z = np.asarray(a.centroids[symbol]) + (0 if rng is None else 0.05 * rng.standard_normal(a.dim))
    return (z * np.asarray(a.std) + np.asarray(a.mean)).astype(np.float32)
