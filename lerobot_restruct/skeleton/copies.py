"""Copies for the transformations that return a new skeleton (replay, the phase quotient).

A transformed skeleton shares no mutable data with its input: its trajectories are copies, its alphabet has new
containers. The alphabet's stored feature and label rows are shared, as no layer mutates one in place and
copying thousands of rows (and collecting them) was a large part of steering latency.
"""

from __future__ import annotations

from typing import Any

from .alphabet import Alphabet
from .pmm import PMM, Trajectory
from .skeleton import Skeleton


def own_copy(traj: Trajectory) -> Trajectory:
    """A copy of ``traj`` sharing nothing with it (the rows that its segments and action items then share)."""
    return Trajectory(
        episode=traj.episode,
        symbols=traj.symbols[:],
        states=traj.states[:],
        actions=[a[:] for a in traj.actions],
        frames=traj.frames[:],
        features=None if traj.features is None else [f[:] for f in traj.features],
        labels=None if traj.labels is None else [x[:] for x in traj.labels],
        controls=None if traj.controls is None else [f[:] for f in traj.controls],
    )


def copy_alphabet(a: Alphabet) -> Alphabet:
    """``a`` in new containers over the same feature and label rows (and the same cached feature array)."""
    return Alphabet(
        symbols=list(a.symbols),
        centroids={k: list(v) for k, v in a.centroids.items()},
        features=list(a.features),
        feature_symbols=list(a.feature_symbols),
        mean=list(a.mean),
        std=list(a.std),
        parents=dict(a.parents),
        feature_labels=None if a.feature_labels is None else list(a.feature_labels),
        feature_frames=None if a.feature_frames is None else [tuple(x) for x in a.feature_frames],  # type: ignore[misc]
    ).share_feature_array(a)


def derived_skeleton(skeleton: Skeleton, pmm: PMM, trajectories: list[Trajectory], meta: dict[str, Any]) -> Skeleton:
    """A new skeleton with ``pmm``, ``trajectories`` and ``meta``, and copies of ``skeleton``'s alphabet, label
    table and feature keys."""
    return Skeleton(
        pmm=pmm,
        alphabet=copy_alphabet(skeleton.alphabet),
        trajectories=trajectories,
        label_table={k: dict(v) for k, v in skeleton.label_table.items()},
        feature_keys=list(skeleton.feature_keys),
        meta=meta,
    )
