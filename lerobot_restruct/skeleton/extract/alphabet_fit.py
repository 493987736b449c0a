"""Fit the observation alphabet: z-score, HDBSCAN with ENAP's defaults, centroids, stored 1-NN features."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from sklearn.cluster import HDBSCAN
from sklearn.neighbors import NearestNeighbors

from ..alphabet import NOISE_SYMBOL, Alphabet, centroids_of, cluster_symbol
from ..pmm import SkeletonError
from .config import ExtractionConfig


@dataclass
class AlphabetFit:
    """The fitted alphabet and the per-frame results of the fit.

    Attributes:
        alphabet: the ``Alphabet`` (symbols, centroids, stored features with frames and labels).
        z: ``(N, D)`` normalised feature of every frame, in input order.
        symbols: ``(N,)`` symbol index (into ``alphabet.symbols``) of every frame.
        min_cluster_size, min_samples: the HDBSCAN parameters actually used.
        clustered: number of frames HDBSCAN ran on (the rest were labelled by 1-NN).
    """

    alphabet: Alphabet
    z: np.ndarray
    symbols: np.ndarray
    min_cluster_size: int
    min_samples: int
    clustered: int


def hdbscan_parameters(n: int, config: ExtractionConfig) -> tuple[int, int]:
    """ENAP's ``min_cluster_size = max(10, round(0.035 N))``, ``min_samples = max(2, round(0.25 mcs))``."""
    mcs = max(config.alphabet.min_cluster_size_floor, int(round(config.alphabet.min_cluster_size_fraction * n)))
    ms = max(config.alphabet.min_samples_floor, int(round(config.alphabet.min_samples_fraction * mcs)))
    return mcs, ms


def even_subsample(n: int, cap: int) -> np.ndarray:
    """Evenly spaced, deterministic indices of at most ``cap`` of ``n`` items (all if ``cap`` is 0 or >= n)."""
    if cap <= 0 or n <= cap:
        return np.arange(n)
    return np.unique(np.linspace(0, n - 1, cap).round().astype(np.int64))


def stratified_subsample(labels: np.ndarray, cap: int) -> np.ndarray:
    """At most about ``cap`` indices, evenly spaced within each label so that every label keeps >= 1 row."""
    n = len(labels)
    if n <= cap:
        return np.arange(n)
    out: list[np.ndarray] = []
    for lab in np.unique(labels):
        members = np.flatnonzero(labels == lab)
        k = max(1, int(np.floor(cap * len(members) / n)))
        out.append(members[even_subsample(len(members), k)])
    return np.sort(np.concatenate(out))


def fit_alphabet(
    raw: np.ndarray,
    config: ExtractionConfig,
    episodes: np.ndarray,
    frames: np.ndarray,
    labels: Sequence[frozenset[str]] | None = None,
) -> AlphabetFit:
    """Cluster the frames' features into the alphabet.

    Args:
        raw: ``(N, D)`` raw features of all frames (episode after episode).
        config: the extraction settings (HDBSCAN parameters, caps, std floor).
        episodes, frames: ``(N,)`` episode index and frame index of each row.
        labels: per-row task-label sets, or ``None``.
    """
    raw = np.asarray(raw, dtype=np.float64)
    n = len(raw)
    mcs, ms = hdbscan_parameters(min(n, config.alphabet.max_cluster_points or n), config)
    if n < 2 * mcs:
        raise SkeletonError(
            f"only {n} frames to cluster, but HDBSCAN's min_cluster_size is {mcs}; "
            "give more demonstrations or lower extraction.alphabet.min_cluster_size_floor"
        )
    mean = raw.mean(0)
    std = np.maximum(raw.std(0), config.std_floor)
    z = ((raw - mean) / std).astype(np.float32)

    sub = even_subsample(n, config.alphabet.max_cluster_points)
    zs = z[sub].astype(np.float64)
    while True:
        sub_labels = HDBSCAN(
            min_cluster_size=mcs,
            min_samples=ms,
            cluster_selection_epsilon=config.alphabet.cluster_selection_epsilon,
            metric="euclidean",
            copy=True,
        ).fit(zs).labels_.astype(np.int64)
        if (sub_labels >= 0).any() or mcs <= config.alphabet.min_cluster_size_floor:
            break
        # ENAP's min_cluster_size grows with the number of frames; on randomised scenes (a
        # continuum of poses, e.g. 300 peg_insert demos) it outgrows every dense region and HDBSCAN
        # calls everything noise. Halve it (down to the floor) until some cluster appears.
        mcs = max(config.alphabet.min_cluster_size_floor, mcs // 2)
        ms = max(config.alphabet.min_samples_floor, int(round(config.alphabet.min_samples_fraction * mcs)))
    if len(sub) < n:
        # Frames left out of HDBSCAN take the label of their nearest clustered frame (the same
        # 1-NN rule as at inference), so every frame has a symbol.
        nn = NearestNeighbors(n_neighbors=1).fit(z[sub])
        all_labels = sub_labels[nn.kneighbors(z, return_distance=False)[:, 0]]
        all_labels[sub] = sub_labels
    else:
        all_labels = sub_labels
    if (all_labels < 0).all():
        raise SkeletonError(
            f"HDBSCAN found no cluster, only noise, even with min_cluster_size lowered to {mcs}; the features "
            "may be constant or too few frames were given"
        )
    if config.alphabet.noise_frames == "nearest" and (all_labels < 0).any():
        all_labels = _noise_to_nearest(z, all_labels)

    # Rename clusters by first appearance in frame order, so c0 is the phase the demos start in
    # and names do not depend on HDBSCAN's internal numbering.
    order: list[int] = []
    for lab in all_labels:
        if lab >= 0 and lab not in order:
            order.append(int(lab))
    rename = {old: new for new, old in enumerate(order)}
    names_per_row = [cluster_symbol(rename[int(lab)]) if lab >= 0 else NOISE_SYMBOL for lab in all_labels]
    symbols = [cluster_symbol(k) for k in range(len(order))]
    if (all_labels < 0).any():
        symbols.append(NOISE_SYMBOL)  # HDBSCAN's noise is kept as one more symbol (ENAP)
    sym_index = {s: i for i, s in enumerate(symbols)}
    sym_rows = np.asarray([sym_index[s] for s in names_per_row], dtype=np.int64)

    centroids = centroids_of(z, names_per_row, symbols)
    keep = stratified_subsample(sym_rows, config.alphabet.max_stored_features)
    alphabet = Alphabet(
        symbols=symbols,
        centroids=centroids,
        features=z[keep].astype(float).tolist(),
        feature_symbols=[symbols[int(i)] for i in sym_rows[keep]],
        mean=mean.astype(float).tolist(),
        std=std.astype(float).tolist(),
        feature_labels=None if labels is None else [sorted(labels[int(i)]) for i in keep],
        feature_frames=[(int(episodes[i]), int(frames[i])) for i in keep],
    ).validate()
    return AlphabetFit(alphabet, z, sym_rows, mcs, ms, len(sub))


def _noise_to_nearest(z: np.ndarray, labels: np.ndarray) -> np.ndarray:
    """``labels`` with every noise frame (-1) given the cluster of its nearest clustered frame.

    The same 1-NN rule the tracker applies to an observation, so a frame keeps its symbol between
    extraction and inference (``extraction.alphabet.noise_frames="nearest"``).
    """
    clustered = np.flatnonzero(labels >= 0)
    noise = np.flatnonzero(labels < 0)
    nn = NearestNeighbors(n_neighbors=1).fit(z[clustered])
    out = labels.copy()
    out[noise] = labels[clustered[nn.kneighbors(z[noise], return_distance=False)[:, 0]]]
    return out


def label_table(
    symbols: Sequence[str], sym_rows: np.ndarray, labels: Sequence[frozenset[str]] | None, label_names: Sequence[str]
) -> dict[str, dict[str, float]]:
    """For each symbol, the fraction of its member frames on which each label holds (empty without labels)."""
    if labels is None:
        return {}
    names = sorted(set(label_names).union(*labels)) if labels else sorted(label_names)
    table: dict[str, dict[str, float]] = {}
    for i, s in enumerate(symbols):
        members = np.flatnonzero(sym_rows == i)
        if len(members) == 0:
            table[s] = {name: 0.0 for name in names}
            continue
        table[s] = {name: float(np.mean([name in labels[int(j)] for j in members])) for name in names}
    return table
