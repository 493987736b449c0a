"""``EpisodeArrays``: one demonstration as plain arrays, the input of skeleton extraction.

``skeleton.dataset.load_dataset_episodes`` reads them from any LeRobotDataset v3 (ours included);
tests and synthetic data build them directly. numpy only, so the skeleton layer does not depend on
LeRobot's dataset classes.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from .pmm import SkeletonError, Trajectory


@dataclass
class EpisodeArrays:
    """One episode's per-step arrays.

    Attributes:
        episode_index: the dataset's episode index (kept in action items and trajectories).
        observations: ``(T, D)`` raw state feature per step, the concatenation of the
            observation keys in order (e.g. ``[observation.state, observation.environment_state]``).
        actions: ``(T, A)`` action taken at each step.
        frame_index: ``(T,)`` frame index of each step inside the episode.
        labels: per-step sets of ground-truth task labels, or ``None`` if the dataset has none.
        images: ``(T, H, W, 3)`` uint8 camera frames, or ``None`` (only image features need them).
        index: ``(T,)`` the dataset's global frame index of each step, or ``None`` when not read from one.
        expert_mode: ``(T,)`` the scripted expert's mode index (our generated datasets), or ``None``.
        feature_keys: the observation keys concatenated in ``observations``, in order (empty: unknown).
        feature_dims: the width of each of ``feature_keys`` in ``observations``.
    """

    episode_index: int
    observations: np.ndarray
    actions: np.ndarray
    frame_index: np.ndarray
    labels: list[frozenset[str]] | None = None
    images: np.ndarray | None = None
    index: np.ndarray | None = None
    expert_mode: np.ndarray | None = None
    feature_keys: tuple[str, ...] = ()
    feature_dims: tuple[int, ...] = ()

    def __post_init__(self) -> None:
        self.observations = np.asarray(self.observations, dtype=np.float32)
        self.actions = np.asarray(self.actions, dtype=np.float32)
        self.frame_index = np.asarray(self.frame_index, dtype=np.int64)
        if self.observations.ndim == 1:
            self.observations = self.observations[:, None]
        if self.actions.ndim == 1:
            self.actions = self.actions[:, None]

    def __len__(self) -> int:
        return len(self.observations)

    def feature(self, key: str) -> np.ndarray:
        """The ``(T, d)`` columns of ``observations`` that hold the observation ``key``."""
        if key not in self.feature_keys:
            raise KeyError(
                f"episode {self.episode_index} holds the observations {list(self.feature_keys)}, not {key!r}"
            )
        i = self.feature_keys.index(key)
        start = sum(self.feature_dims[:i])
        return self.observations[:, start : start + self.feature_dims[i]]

    @property
    def mode(self) -> int | None:
        """The episode's expert mode index (constant over the episode), or ``None``."""
        return None if self.expert_mode is None or len(self.expert_mode) == 0 else int(self.expert_mode[0])

    def validate(self) -> EpisodeArrays:
        """Check shapes and finiteness; raise ``SkeletonError`` saying what is wrong."""
        where = f"episode {self.episode_index}"
        n = len(self.observations)
        if n == 0:
            raise SkeletonError(f"{where} has no steps; drop empty episodes before extraction")
        if self.observations.ndim != 2:
            raise SkeletonError(f"{where}: observations must be (T, D), got shape {self.observations.shape}")
        if self.actions.ndim != 2 or len(self.actions) != n:
            raise SkeletonError(
                f"{where}: {n} observations but actions of shape {self.actions.shape}; expected ({n}, A)"
            )
        if self.frame_index.shape != (n,):
            raise SkeletonError(f"{where}: frame_index has shape {self.frame_index.shape}, expected ({n},)")
        if self.labels is not None and len(self.labels) != n:
            raise SkeletonError(f"{where}: {n} steps but {len(self.labels)} label sets")
        if self.images is not None and (self.images.ndim != 4 or len(self.images) != n):
            raise SkeletonError(f"{where}: images must be (T, H, W, C) with T={n}, got shape {self.images.shape}")
        if not np.isfinite(self.observations).all():
            raise SkeletonError(f"{where}: observations contain NaN or inf")
        if not np.isfinite(self.actions).all():
            raise SkeletonError(f"{where}: actions contain NaN or inf")
        return self


def behaviour_signature(steps: list[frozenset[str]] | list[set[str]]) -> tuple[str, ...]:
    """The order in which propositions first hold along an episode (ties at one step by name).

    Two demonstrations with the same signature did the same things in the same order, so a
    preference over these propositions accepts both or neither of them whenever it is decided by
    first occurrences (``F a``, ``!b U a``, orders of skills). Training uses it to give a frame the
    list of its own behaviour, as steering's replay does (``RestructConfig.list_same_behaviour``).
    """
    seen: set[str] = set()
    order: list[str] = []
    for props in steps:
        new = sorted(set(props) - seen)
        order.extend(new)
        seen.update(new)
    return tuple(order)


def trajectory_behaviour_groups(trajectories: Sequence[Trajectory]) -> dict[int, int]:
    """Episode -> behaviour group id over a skeleton's representative ``trajectories``.

    Two trajectories are in one group when their :func:`behaviour_signature` is the same: over their
    per-frame task labels where they were stored (the signature training's ``list_same_behaviour``
    groups by), else over their cluster symbols. Ids are numbered in trajectory order from 0.
    """
    ids: dict[tuple[str, ...], int] = {}
    out: dict[int, int] = {}
    for tr in trajectories:
        steps = [frozenset(x) for x in tr.labels] if tr.labels else [frozenset([s]) for s in tr.symbols]
        out[int(tr.episode)] = ids.setdefault(behaviour_signature(steps), len(ids))
    return out
