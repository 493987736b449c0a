"""``PMMTracker``: follow a skeleton's PMM along a stream of observations, one 1-NN step at a time (numpy).

In state ``q`` the observation's symbol is its nearest neighbour among the alphabet's stored features
whose symbol has an edge out of ``q`` (``Alphabet.reference``, the set ``Alphabet.assign`` searches);
the edge ``(q, symbol) -> q'`` is active and ``q'`` is the next state. The policy tracks every env this
way at inference, and replays every training episode the same way, so a training frame's active edge is
the one inference would see.
"""

from __future__ import annotations

import numpy as np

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
        for s in self.states:
            allowed = pmm.symbols_from(s)
            if not allowed:
                self.ref_feats.append(None)
                self.ref_edge.append(None)
                self.ref_next.append(None)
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
        if self.ref_feats[self.initial] is None:
            raise SkeletonError(f"the initial state {pmm.initial!r} has no outgoing edge, so the policy cannot act")

    def is_dead_end(self, state: int) -> bool:
        """Whether ``state`` has no outgoing edges (demonstrations ended there)."""
        return self.ref_feats[state] is None

    def step(self, state: int, z: np.ndarray) -> tuple[int, int]:
        """``(edge id, next state)`` for normalised feature ``z`` in ``state``; ``(NO_EDGE, state)`` at a dead end."""
        ref = self.ref_feats[state]
        if ref is None:
            return NO_EDGE, state
        # The exact squared distance (not Alphabet.assign's expanded form): the argmin, ties included, is
        # the one the policy was trained with.
        d = ref - z
        i = int(np.einsum("ij,ij->i", d, d).argmin())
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
