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
        # Per state: each reference row's base-cluster index and controller row (NaN: none), where splits are read
        # in the controller's features; None where no allowed cluster is split.
        self.ref_base: list[np.ndarray | None] = []
        self.ref_controls: list[np.ndarray | None] = []
        controls = _stored_controls(skeleton)
        for s in self.states:
            allowed = pmm.symbols_from(s)
            if not allowed:
                self.ref_feats.append(None)
                self.ref_edge.append(None)
                self.ref_next.append(None)
                self.ref_base.append(None)
                self.ref_controls.append(None)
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
            base, ctl = None, None
            roots = [alphabet.base_symbol(a) for a in syms]
            if controls is not None and len(set(roots)) < len(set(syms)):  # some allowed cluster is split
                root_id = {r: i for i, r in enumerate(dict.fromkeys(roots))}
                base = np.asarray([root_id[r] for r in roots], dtype=np.int64)
                ctl = _reference_controls(alphabet, ref, allowed, controls)
            self.ref_base.append(base)
            self.ref_controls.append(ctl)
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
        base, ctl = self.ref_base[state], self.ref_controls[state]
        if zc is not None and base is not None and ctl is not None:
            rows = np.flatnonzero((base == base[i]) & ~np.isnan(ctl[:, 0]))
            if len(rows) > 1:
                dc = ctl[rows] - zc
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


def _reference_controls(
    alphabet: Alphabet, ref: np.ndarray, allowed: Collection[str], controls: dict[tuple[int, int], list[float]]
) -> np.ndarray | None:
    """The controller row of each row of the reference set ``ref`` of ``allowed`` (NaN where its frame is in no
    representative trajectory); ``None`` when the set is the symbols' centroids (no stored row)."""
    frames = alphabet.feature_frames
    assert frames is not None
    rows = [i for i, sym in enumerate(alphabet.feature_symbols) if sym in allowed]
    if len(rows) != len(ref):
        return None
    width = len(next(iter(controls.values())))
    out = np.full((len(rows), width), np.nan, dtype=np.float32)
    for k, i in enumerate(rows):
        row = controls.get((int(frames[i][0]), int(frames[i][1])))
        if row is not None:
            out[k] = row
    return out
