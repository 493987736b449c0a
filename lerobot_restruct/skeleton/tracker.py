"""``PMMTracker``: follow a skeleton's PMM along a stream of observations, one 1-NN step at a time (numpy).

In state ``q`` the observation's symbol is its nearest neighbour among the alphabet's stored features
whose symbol has an edge out of ``q`` (``Alphabet.reference``, the set ``Alphabet.assign`` searches);
the edge ``(q, symbol) -> q'`` is active and ``q'`` is the next state. The policy tracks every env this
way at inference, and replays every training episode the same way, so a training frame's active edge is
the one inference would see.

Where the controller reads its own features (``skeleton.meta["controller"]``) and steering split a cluster
by a label (``c2 -> c2_1, c2_2``), the alphabet's features may not see the split: a factored alphabet shares
one carry between the cans so that a plan can stitch them, and "holding the red can" and "holding the blue
can" are then the same point of it. The tracker reads such a split in the controller's features: when the
nearest stored row's symbol has allowed siblings (symbols of the same base cluster), the sub-cluster is the one
of the nearest of those rows in the controller's space (each stored row's controller feature comes from the
representative trajectory frame it was taken from).
"""

from __future__ import annotations

from collections.abc import Collection

import numpy as np

from .alphabet import Alphabet
from .pmm import SkeletonError
from .skeleton import Skeleton

NO_EDGE = -1  # the edge id of a step at a dead end (a state without outgoing edges)


class PMMTracker:
    """Per-state 1-NN reference sets for fast symbol assignment and edge lookup.

    For every state ``q`` it keeps the alphabet's reference set of the symbols with an edge out of
    ``q``, and for each reference row the edge id and target state it leads to. One step is then a
    single distance computation and an argmin.
    """

    def __init__(self, skeleton: Skeleton) -> None:
        pmm, alphabet = skeleton.pmm, skeleton.alphabet
        self.states = list(pmm.states)
        self.state_index = {s: i for i, s in enumerate(self.states)}
        self.initial = self.state_index[pmm.initial]
        edge_id = {e.key: i for i, e in enumerate(pmm.edges)}
        self.ref_feats: list[np.ndarray | None] = []
        self.ref_edge: list[np.ndarray | None] = []
        self.ref_next: list[np.ndarray | None] = []
        # Per state, where splits are read in the controller's features (None where no allowed cluster is split):
        # each reference row's split group (-1: its cluster is not split), and per group the rows that have a
        # controller row, with those rows.
        self.ref_splits: list[tuple[np.ndarray, list[tuple[np.ndarray, np.ndarray]]] | None] = []
        controls = _stored_controls(skeleton)
        for s in self.states:
            allowed = pmm.symbols_from(s)
            if not allowed:
                self.ref_feats.append(None)
                self.ref_edge.append(None)
                self.ref_next.append(None)
                self.ref_splits.append(None)
                continue
            try:
                ref, sym_idx = alphabet.reference(frozenset(allowed))
            except SkeletonError as e:
                raise SkeletonError(f"state {s!r}: {e}") from None
            target_of = {a: pmm.successor(s, a) for a in allowed}
            syms = [alphabet.symbols[i] for i in sym_idx.tolist()]
            self.ref_feats.append(ref)
            self.ref_edge.append(np.asarray([edge_id[(s, a, target_of[a])] for a in syms], dtype=np.int64))
            self.ref_next.append(np.asarray([self.state_index[target_of[a]] for a in syms], dtype=np.int64))
            self.ref_splits.append(None if controls is None else _split_groups(alphabet, syms, ref, allowed, controls))
        if self.ref_feats[self.initial] is None:
            raise SkeletonError(f"the initial state {pmm.initial!r} has no outgoing edge, so the policy cannot act")

    def is_dead_end(self, state: int) -> bool:
        """Whether ``state`` has no outgoing edges (demonstrations ended there)."""
        return self.ref_feats[state] is None

    def step(self, state: int, z: np.ndarray, zc: np.ndarray | None = None) -> tuple[int, int]:
        """``(edge id, next state)`` for normalised feature ``z`` in ``state``; ``(NO_EDGE, state)`` at a dead end.

        ``zc``: the observation's controller feature, which reads a split cluster's sub-clusters (module docstring);
        ``None`` reads every symbol in the alphabet's features.
        """
        ref = self.ref_feats[state]
        if ref is None:
            return NO_EDGE, state
        # The exact squared distance (not Alphabet.assign's expanded form): the argmin, ties included, is
        # the one the policy was trained with.
        d = ref - z
        i = int(np.einsum("ij,ij->i", d, d).argmin())
        splits = self.ref_splits[state]
        if zc is not None and splits is not None and splits[0][i] >= 0:
            rows, ctl = splits[1][int(splits[0][i])]
            if len(rows) > 1:
                dc = ctl - zc
                i = int(rows[int(np.einsum("ij,ij->i", dc, dc).argmin())])
        return int(self.ref_edge[state][i]), int(self.ref_next[state][i])  # type: ignore[index]

    def track(self, z_seq: np.ndarray) -> np.ndarray:
        """The active edge of every step of one episode (rows of normalised features), from ``q0``.

        A state without outgoing edges holds the last edge (as the policy's ``select_action`` does).
        """
        out = np.empty(len(z_seq), dtype=np.int64)
        state, last = self.initial, NO_EDGE
        for t in range(len(z_seq)):
            e, state = self.step(state, z_seq[t])
            if e == NO_EDGE:
                e = last
            out[t] = e
            last = e
        return out


def _stored_controls(skeleton: Skeleton) -> dict[tuple[int, int], list[float]] | None:
    """``(episode, frame) -> controller row`` of the representative trajectories, where the skeleton's controller
    reads its own features and the alphabet has split clusters; ``None`` otherwise."""
    if skeleton.meta.get("controller") is None or not skeleton.alphabet.parents:
        return None
    if skeleton.alphabet.feature_frames is None:
        return None
    out: dict[tuple[int, int], list[float]] = {}
    for traj in skeleton.trajectories:
        if traj.controls is None:
            continue
        for f, row in zip(traj.frames, traj.controls, strict=True):
            out[(traj.episode, int(f))] = row
    return out or None


def _split_groups(
    alphabet: Alphabet,
    syms: list[str],
    ref: np.ndarray,
    allowed: Collection[str],
    controls: dict[tuple[int, int], list[float]],
) -> tuple[np.ndarray, list[tuple[np.ndarray, np.ndarray]]] | None:
    """For one state's reference set (rows ``ref`` of symbols ``syms``): each row's split group (-1: its base
    cluster is not split among ``allowed``) and per group ``(rows, controller rows)`` of the rows whose frame is in
    a representative trajectory; ``None`` where no allowed cluster is split or the set is the symbols' centroids."""
    frames = alphabet.feature_frames
    stored = [i for i, sym in enumerate(alphabet.feature_symbols) if sym in allowed]  # Alphabet.reference's rows
    if frames is None or len(stored) != len(ref):
        return None
    by_root: dict[str, set[str]] = {}
    for a in syms:
        by_root.setdefault(alphabet.base_symbol(a), set()).add(a)
    split = [r for r, subs in by_root.items() if len(subs) > 1]
    if not split:
        return None
    group_of = np.full(len(syms), -1, dtype=np.int64)
    groups: list[tuple[np.ndarray, np.ndarray]] = []
    for g, root in enumerate(split):
        rows = [k for k, a in enumerate(syms) if alphabet.base_symbol(a) == root]
        group_of[rows] = g
        found = [(k, controls.get((int(frames[stored[k]][0]), int(frames[stored[k]][1])))) for k in rows]
        found = [(k, row) for k, row in found if row is not None]
        width = len(found[0][1]) if found else 0
        rows_kept = np.asarray([k for k, _ in found], dtype=np.int64)
        groups.append((rows_kept, np.asarray([row for _, row in found], dtype=np.float32).reshape(len(found), width)))
    return group_of, groups
