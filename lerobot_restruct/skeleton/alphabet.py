"""The observation alphabet Sigma: clusters of normalised features, and 1-NN symbol assignment."""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .pmm import SkeletonError

NOISE_SYMBOL = "noise"


def cluster_symbol(label: int) -> str:
    """HDBSCAN label -> symbol name: ``-1`` is ``noise``, ``k`` is ``c{k}``."""
    return NOISE_SYMBOL if label < 0 else f"c{label}"


@dataclass
class Alphabet:
    """Clusters of normalised features, with the stored features used for 1-NN assignment.

    Attributes:
        symbols: symbol names, in a fixed order.
        centroids: ``centroids[symbol]`` is the mean normalised feature of its members. A refined
            alphabet also keeps the centroid of every cluster it split (its ``parents``' values).
        features: stored normalised features (rows), the 1-NN reference set.
        feature_symbols: the symbol of each stored feature row.
        mean, std: the feature normalisation, ``z = (x - mean) / std``, applied by ``normalize``.
        parents: for a refined sub-cluster (``c3_1``), the cluster it was split from.
        feature_labels: the task labels that held on each stored feature's frame (for
            grounding and label-based refinement without the dataset); ``None`` if unknown.
        feature_frames: ``(episode, frame)`` of each stored feature, ``None`` if unknown.
    """

    symbols: list[str]
    centroids: dict[str, list[float]]
    features: list[list[float]]
    feature_symbols: list[str]
    mean: list[float]
    std: list[float]
    parents: dict[str, str] = field(default_factory=dict)
    feature_labels: list[list[str]] | None = None
    feature_frames: list[tuple[int, int]] | None = None

    def __post_init__(self) -> None:
        self._cache: dict[frozenset[str] | None, tuple[np.ndarray, np.ndarray]] = {}
        # Per allowed set: (features, symbol indices, squared norms); ``assign`` ranks by
        # ||f||^2 - 2 f.z (one BLAS mat-vec, no (N, D) temporary) to stay well under 0.2 ms per step.
        self._norms: dict[frozenset[str] | None, np.ndarray] = {}
        self._by_allowed: dict[object, frozenset[str] | None] = {}
        self._feats: np.ndarray | None = None

    def feature_array(self) -> np.ndarray:
        """The stored features as one ``(N, D)`` float32 array (cached; treat it as read-only)."""
        if self._feats is None:
            self._feats = np.asarray(self.features, dtype=np.float32).reshape(-1, self.dim)
        return self._feats

    def share_feature_array(self, other: Alphabet) -> Alphabet:
        """Reuse ``other``'s cached feature array when this alphabet stores the very same rows (a copy
        that shares them); returns ``self``."""
        if other._feats is not None and len(self.features) == len(other.features) and all(
            a is b for a, b in zip(self.features, other.features, strict=True)
        ):
            self._feats = other._feats
        return self

    @property
    def dim(self) -> int:
        """The feature dimension."""
        return len(self.mean)

    def validate(self) -> Alphabet:
        """Check the structure; raise ``SkeletonError`` naming the first problem found."""
        if len(set(self.symbols)) != len(self.symbols):
            raise SkeletonError(f"duplicate symbols in alphabet {self.symbols}")
        missing = [s for s in self.symbols if s not in self.centroids]
        if missing:
            raise SkeletonError(f"alphabet symbols {missing} have no centroid")
        if len(self.features) != len(self.feature_symbols):
            raise SkeletonError(
                f"alphabet stores {len(self.features)} features but {len(self.feature_symbols)} feature symbols"
            )
        unknown = sorted(set(self.feature_symbols) - set(self.symbols))
        if unknown:
            raise SkeletonError(f"stored features carry unknown symbols {unknown}; alphabet is {self.symbols}")
        for name, extra in (("feature_labels", self.feature_labels), ("feature_frames", self.feature_frames)):
            if extra is not None and len(extra) != len(self.features):
                raise SkeletonError(f"alphabet stores {len(self.features)} features but {len(extra)} {name}")
        if len(self.std) != len(self.mean):
            raise SkeletonError(f"normalisation mean has {len(self.mean)} dims but std has {len(self.std)}")
        # The policy divides by std: a zero, negative or non-finite one makes every action NaN (issue 17 item 6).
        bad_std = [i for i, v in enumerate(self.std) if not (math.isfinite(v) and v > 0)]
        if bad_std:
            raise SkeletonError(
                f"the alphabet's normalisation std must be finite and > 0 in every dimension; dimensions {bad_std} "
                f"have {[self.std[i] for i in bad_std]}. Re-extract the skeleton (extraction floors each std at "
                "std_floor), or set those dimensions' std to 1"
            )
        bad_mean = [i for i, v in enumerate(self.mean) if not math.isfinite(v)]
        if bad_mean:
            raise SkeletonError(f"the alphabet's normalisation mean is not finite in dimensions {bad_mean}")
        wrong = next((i for i, f in enumerate(self.features) if len(f) != self.dim), None)
        if wrong is not None:
            raise SkeletonError(
                f"stored feature {wrong} has {len(self.features[wrong])} dims; the alphabet has {self.dim}"
            )
        for s, c in self.centroids.items():
            if len(c) != self.dim:
                raise SkeletonError(f"centroid of {s!r} has {len(c)} dims, expected {self.dim}")
            if not all(math.isfinite(v) for v in c):
                raise SkeletonError(f"centroid of {s!r} has a NaN or infinite value: {c}")
        return self

    def normalize(self, x: np.ndarray) -> np.ndarray:
        """Raw feature(s) -> normalised feature(s)."""
        return (np.asarray(x, dtype=np.float32) - np.asarray(self.mean, np.float32)) / np.asarray(
            self.std, np.float32
        )

    def reference(self, allowed: frozenset[str] | None) -> tuple[np.ndarray, np.ndarray]:
        """The 1-NN reference set for the symbols ``allowed`` (``None``: all): ``(features (N, D), symbol
        indices (N,))``, the stored features of those symbols, or their centroids when none is stored.

        Cached per set; ``assign`` and ``skeleton.tracker.PMMTracker`` both search it. Treat it as read-only.
        """
        ref = self._cache.get(allowed)
        if ref is None:
            self.feature_array()
            sym_idx = np.asarray([self.symbols.index(s) for s in self.feature_symbols], dtype=np.int64)
            if allowed is None:
                mask = np.ones(len(sym_idx), dtype=bool)
            else:
                allowed_idx = [self.symbols.index(s) for s in allowed if s in self.symbols]
                mask = np.isin(sym_idx, allowed_idx)
            feats = self._feats[mask]
            if len(feats) == 0:
                # No stored feature of the allowed symbols (e.g. all pruned): fall back to centroids.
                names = [s for s in self.symbols if allowed is None or s in allowed]
                if not names:
                    raise SkeletonError(f"no symbol of {sorted(allowed or [])} is in the alphabet {self.symbols}")
                feats = np.asarray([self.centroids[s] for s in names], dtype=np.float32)
                idx = np.asarray([self.symbols.index(s) for s in names], dtype=np.int64)
            else:
                idx = sym_idx[mask]
            ref = (np.ascontiguousarray(feats), idx)
            self._cache[allowed] = ref
        return ref

    def assign(self, z: np.ndarray, allowed: Iterable[str] | None = None) -> str:
        """The symbol of the nearest stored feature to normalised feature ``z`` (1-NN).

        Only stored features whose symbol is in ``allowed`` (the symbols valid in the
        current PMM state) are considered, as in ENAP.
        """
        if allowed is None:
            key = None
        elif isinstance(allowed, frozenset):
            key = allowed
        else:
            # Callers pass the same list of valid symbols for a state again and again: memoise its
            # frozenset by the list's contents so the per-step cost stays a dict lookup.
            t = tuple(allowed)
            key = self._by_allowed.get(t)
            if key is None:
                key = self._by_allowed[t] = frozenset(t)
        feats, idx = self.reference(key)
        norms = self._norms.get(key)
        if norms is None:
            norms = self._norms[key] = np.einsum("ij,ij->i", feats, feats)
        scores = norms - 2.0 * (feats @ np.asarray(z, dtype=np.float32).reshape(-1))
        return self.symbols[int(idx[int(scores.argmin())])]

    def assign_many(self, z: np.ndarray, allowed: Iterable[str] | None = None) -> list[str]:
        """``assign`` for each row of ``z`` (same restriction for all rows)."""
        feats, idx = self.reference(None if allowed is None else frozenset(allowed))
        z = np.asarray(z, dtype=np.float32).reshape(-1, self.dim)
        d2 = (z * z).sum(1, keepdims=True) - 2 * z @ feats.T + (feats * feats).sum(1)[None, :]
        return [self.symbols[int(i)] for i in idx[d2.argmin(1)]]

    def base_centroid(self, symbol: str) -> list[float]:
        """The centroid of ``symbol``'s unrefined cluster (``base_symbol``), the one the controller was trained
        on; a sub-cluster's own centroid when the alphabet does not keep its parent's (refined before they were
        kept)."""
        return self.centroids.get(self.base_symbol(symbol), self.centroids[symbol])

    def base_symbol(self, symbol: str) -> str:
        """The unrefined cluster a (sub-)symbol descends from."""
        while symbol in self.parents:
            symbol = self.parents[symbol]
        return symbol

    def to_json(self) -> dict[str, Any]:
        """The lossless JSON form (plain lists, dicts and numbers)."""
        return {
            "symbols": list(self.symbols),
            "centroids": {k: list(v) for k, v in self.centroids.items()},
            "features": [list(f) for f in self.features],
            "feature_symbols": list(self.feature_symbols),
            "mean": list(self.mean),
            "std": list(self.std),
            "parents": dict(self.parents),
            "feature_labels": None if self.feature_labels is None else [list(x) for x in self.feature_labels],
            "feature_frames": None if self.feature_frames is None else [list(x) for x in self.feature_frames],
        }

    @classmethod
    def from_json(cls, d: dict[str, Any]) -> Alphabet:
        """Read the JSON form back and validate it; a problem raises an error naming it."""
        try:
            return cls(
                symbols=[str(s) for s in d["symbols"]],
                centroids={str(k): [float(x) for x in v] for k, v in d["centroids"].items()},
                features=[[float(x) for x in f] for f in d["features"]],
                feature_symbols=[str(s) for s in d["feature_symbols"]],
                mean=[float(x) for x in d["mean"]],
                std=[float(x) for x in d["std"]],
                parents={str(k): str(v) for k, v in d.get("parents", {}).items()},
                feature_labels=None
                if d.get("feature_labels") is None
                else [[str(x) for x in row] for row in d["feature_labels"]],
                feature_frames=None
                if d.get("feature_frames") is None
                else [(int(e), int(f)) for e, f in d["feature_frames"]],
            ).validate()
        except KeyError as e:
            raise SkeletonError(f"alphabet JSON is missing the field {e.args[0]!r}") from None


def centroids_of(features: np.ndarray, symbols: Sequence[str], names: Sequence[str]) -> dict[str, list[float]]:
    """Mean feature of each symbol in ``names`` over the rows labelled with it."""
    symbols_arr = np.asarray(symbols)
    out: dict[str, list[float]] = {}
    for name in names:
        rows = features[symbols_arr == name]
        if len(rows) == 0:
            raise SkeletonError(f"symbol {name!r} has no member frames, so it has no centroid")
        out[name] = rows.mean(0).astype(float).tolist()
    return out
