"""Object-relative features for the alphabet: gripper to each object, object to each target.

On randomised scenes the z-scored raw state spreads one phase ("gripper over the peg") over as many
places as there are peg poses, so HDBSCAN finds no dense region. Differences of positions ("where is
the peg from the gripper", "where is the hole from the peg") are the same in every scene at the same
phase, so the phases become dense.

A dataset says how to compute them with a *relative-feature map*, plain JSON stored next to its
``meta/info.json`` as ``meta/restruct_features.json`` (``write_feature_map``; ``lerobot-restruct
generate`` writes it for the task suite, whose maps ``lerobot_restruct.envs.registry`` declares)::

    {"version": 1,
     "keys": ["observation.state", "observation.environment_state"],   # the raw vector x is their concatenation
     "dims": [9, 6],                                                    # their sizes (checked on load)
     "terms": [
        {"name": "tcp_to_red", "kind": "diff", "a": [0, 1, 2], "b": [9, 10, 11]},
        {"name": "red_to_goal", "kind": "diff", "a": [9, 10], "b": [-1, -1], "offset": [0.22, 0.0]},
        {"name": "opening", "kind": "keep", "a": [3]},
        {"name": "axis_along_hole", "kind": "dot", "a": [12, 13], "b": [18, 19]},
        {"name": "tcp_to_nearest_can", "kind": "nearest", "a": [0, 1, 2], "b": [9, 10, 11, 12, 13, 14]}]}

Each term adds components to the feature vector (indices are into ``x``):

* ``diff``: ``x[b_j] + offset_j - x[a_j]`` per component ``j`` (the vector from ``a`` to ``b``; an index
  of ``-1`` reads as 0, so ``b = [-1, -1], offset = target`` is the vector to a fixed target);
* ``keep``: ``x[a_j]`` (a raw value worth keeping, e.g. the gripper opening or a "done" flag);
* ``dot``: ``sum_j x[a_j] * x[b_j]`` (one component; e.g. how well the peg's axis points into the hole);
* ``nearest``: ``b`` lists ``k`` objects of ``len(a)`` indices each; the vector from ``a`` to the nearest of
  them (Euclidean), ``len(a)`` components. It says where *an* object is from the gripper without saying
  which one, so a phase ("close on a can", "lift the held can") is one symbol whichever can it is: the
  factored alphabet of ``can_sorting`` (which can is held is left to the skeleton's states and the labels).
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..pmm import SkeletonError

FEATURE_MAP_FILE = "restruct_features.json"
TERM_KINDS = ("diff", "keep", "dot", "nearest")


@dataclass(frozen=True)
class FeatureTerm:
    """One named term of a relative-feature map (see the module docstring for the kinds)."""

    name: str
    kind: str
    a: tuple[int, ...]
    b: tuple[int, ...] = ()
    offset: tuple[float, ...] = ()

    @property
    def size(self) -> int:
        """Number of feature components the term adds."""
        return 1 if self.kind == "dot" else len(self.a)

    def component_names(self) -> list[str]:
        """One name per component: ``name`` for a single one, ``name[j]`` otherwise."""
        return [self.name] if self.size == 1 else [f"{self.name}[{j}]" for j in range(self.size)]


@dataclass(frozen=True)
class RelativeFeatureMap:
    """How to compute object-relative features from the concatenated raw observations ``x``.

    Attributes:
        keys: the observation keys whose concatenation (in this order) is ``x``.
        dims: the size of each key.
        terms: the feature terms, in output order.
    """

    keys: tuple[str, ...]
    dims: tuple[int, ...]
    terms: tuple[FeatureTerm, ...] = field(default_factory=tuple)

    @property
    def raw_dim(self) -> int:
        """Length of ``x``."""
        return int(sum(self.dims))

    @property
    def dim(self) -> int:
        """Length of the feature vector."""
        return int(sum(t.size for t in self.terms))

    def names(self) -> list[str]:
        """The name of every feature component."""
        return [n for t in self.terms for n in t.component_names()]

    def validate(self) -> RelativeFeatureMap:
        """Raise ``SkeletonError`` naming the first malformed part of the map."""
        if not self.keys or len(self.keys) != len(self.dims):
            raise SkeletonError(
                f"relative-feature map: keys {list(self.keys)} and dims {list(self.dims)} must be non-empty and "
                "of the same length"
            )
        if any(d < 1 for d in self.dims):
            raise SkeletonError(f"relative-feature map: every dim must be >= 1, got {list(self.dims)}")
        if not self.terms:
            raise SkeletonError("relative-feature map: no terms; list at least one diff/keep/dot term")
        seen: set[str] = set()
        n = self.raw_dim
        for t in self.terms:
            where = f"relative-feature map term {t.name!r}"
            if t.name in seen:
                raise SkeletonError(f"{where}: the name is used twice; term names must be unique")
            seen.add(t.name)
            if t.kind not in TERM_KINDS:
                raise SkeletonError(f"{where}: kind must be one of {TERM_KINDS}, got {t.kind!r}")
            if not t.a:
                raise SkeletonError(f"{where}: 'a' lists no index")
            if t.kind in ("diff", "dot") and len(t.b) != len(t.a):
                raise SkeletonError(f"{where}: 'a' and 'b' must have the same length, got {len(t.a)} and {len(t.b)}")
            if t.kind == "nearest" and (not t.b or len(t.b) % len(t.a)):
                raise SkeletonError(
                    f"{where}: 'b' must list one or more objects of len(a) = {len(t.a)} indices each, got {len(t.b)}"
                )
            if t.kind == "keep" and t.b:
                raise SkeletonError(f"{where}: a keep term takes only 'a'")
            if t.offset and (t.kind != "diff" or len(t.offset) != len(t.a)):
                raise SkeletonError(f"{where}: 'offset' is only for diff terms and needs one value per index of 'a'")
            lowest = -1 if t.kind == "diff" else 0  # -1 (= 0) only where a diff reads a fixed target
            for i in (*t.a, *t.b):
                if not lowest <= i < n:
                    raise SkeletonError(
                        f"{where}: index {i} is outside the raw vector of {n} values ({list(self.keys)} = "
                        f"{list(self.dims)})"
                    )
        return self

    def apply(self, x: np.ndarray) -> np.ndarray:
        """The features ``(N, dim)`` of raw rows ``x`` ``(N, raw_dim)``."""
        x = np.asarray(x, dtype=np.float64)
        if x.ndim != 2 or x.shape[1] != self.raw_dim:
            raise SkeletonError(
                f"relative features need rows of {self.raw_dim} values ({list(self.keys)} = {list(self.dims)}), "
                f"got shape {x.shape}"
            )
        # A zero column stands for index -1, so a diff to a fixed target reads its offset only.
        xp = np.concatenate([x, np.zeros((len(x), 1))], axis=1)
        out = []
        for t in self.terms:
            a = xp[:, list(t.a)]
            if t.kind == "keep":
                out.append(a)
            elif t.kind == "diff":
                off = np.asarray(t.offset or [0.0] * len(t.a), dtype=np.float64)
                out.append(xp[:, list(t.b)] + off - a)
            elif t.kind == "nearest":
                objs = xp[:, list(t.b)].reshape(len(x), -1, len(t.a)) - a[:, None, :]
                near = np.argmin((objs * objs).sum(-1), axis=1)
                out.append(objs[np.arange(len(x)), near])
            else:
                out.append((a * xp[:, list(t.b)]).sum(1, keepdims=True))
        return np.concatenate(out, axis=1).astype(np.float32)

    def to_dict(self) -> dict[str, Any]:
        """The JSON form (see the module docstring)."""
        terms = []
        for t in self.terms:
            d: dict[str, Any] = {"name": t.name, "kind": t.kind, "a": list(t.a)}
            if t.b:
                d["b"] = list(t.b)
            if t.offset:
                d["offset"] = list(t.offset)
            terms.append(d)
        return {"version": 1, "keys": list(self.keys), "dims": list(self.dims), "terms": terms}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> RelativeFeatureMap:
        """Inverse of ``to_dict``; a malformed map raises ``SkeletonError`` saying what is wrong."""
        if not isinstance(d, dict):
            raise SkeletonError(f"a relative-feature map is a JSON object, got {type(d).__name__}")
        missing = [k for k in ("keys", "dims", "terms") if k not in d]
        if missing:
            raise SkeletonError(f"relative-feature map: missing {missing} (has {sorted(d)})")
        try:
            terms = tuple(
                FeatureTerm(
                    name=str(t["name"]),
                    kind=str(t["kind"]),
                    a=tuple(int(i) for i in t["a"]),
                    b=tuple(int(i) for i in t.get("b", ())),
                    offset=tuple(float(v) for v in t.get("offset", ())),
                )
                for t in d["terms"]
            )
        except (KeyError, TypeError, ValueError) as e:
            raise SkeletonError(
                f"relative-feature map: a term is malformed ({e!r}); each needs name, kind and a"
            ) from None
        return cls(tuple(str(k) for k in d["keys"]), tuple(int(v) for v in d["dims"]), terms).validate()


def diff(
    name: str, a: Sequence[int], b: Sequence[int] | None = None, offset: Sequence[float] | None = None
) -> FeatureTerm:
    """A ``diff`` term: from ``a`` to ``b`` (``None``: to the fixed point ``offset``)."""
    b = [-1] * len(a) if b is None else list(b)
    return FeatureTerm(name, "diff", tuple(a), tuple(b), tuple(offset or ()))


def keep(name: str, a: Sequence[int]) -> FeatureTerm:
    """A ``keep`` term."""
    return FeatureTerm(name, "keep", tuple(a))


def dot(name: str, a: Sequence[int], b: Sequence[int]) -> FeatureTerm:
    """A ``dot`` term."""
    return FeatureTerm(name, "dot", tuple(a), tuple(b))


def nearest(name: str, a: Sequence[int], objects: Sequence[Sequence[int]]) -> FeatureTerm:
    """A ``nearest`` term: from ``a`` to the nearest of ``objects`` (each as many indices as ``a``)."""
    return FeatureTerm(name, "nearest", tuple(a), tuple(i for obj in objects for i in obj))


def feature_map_path(root: str | Path, name: str = "default") -> Path:
    """Where a dataset keeps its relative-feature map ``name``: ``meta/restruct_features.json`` for the default,
    ``meta/restruct_features.<name>.json`` for another (``extraction.feature_map``)."""
    meta = Path(root).expanduser() / "meta"
    return meta / (FEATURE_MAP_FILE if name == "default" else FEATURE_MAP_FILE.replace(".json", f".{name}.json"))


def feature_map_names(root: str | Path) -> list[str]:
    """The names of the relative-feature maps the dataset at ``root`` holds (``"default"`` first)."""
    meta = Path(root).expanduser() / "meta"
    stem = FEATURE_MAP_FILE.removesuffix(".json")
    named = sorted(p.name[len(stem) + 1 : -len(".json")] for p in meta.glob(f"{stem}.*.json"))
    return (["default"] if (meta / FEATURE_MAP_FILE).is_file() else []) + named


def write_feature_map(root: str | Path, fmap: RelativeFeatureMap, name: str = "default") -> Path:
    """Store ``fmap`` in the dataset at ``root`` as its map ``name`` (``feature_map_path``); returns the file."""
    path = feature_map_path(root, name)
    if not path.parent.is_dir():
        raise SkeletonError(f"{root} is not a LeRobotDataset folder: {path.parent} does not exist")
    path.write_text(json.dumps(fmap.validate().to_dict(), indent=1))
    return path


def read_feature_map(root: str | Path, name: str = "default") -> RelativeFeatureMap:
    """The relative-feature map ``name`` of the dataset at ``root``; a clear error if it has none."""
    path = feature_map_path(root, name)
    if not path.is_file():
        if name != "default":
            raise SkeletonError(
                f"{root}: the dataset has no relative-feature map {name!r} ({path} does not exist); it has "
                f"{feature_map_names(root) or 'none'}. For a task of the suite, write it with `python -c \"from "
                "lerobot_restruct.envs.registry import write_relative_feature_map as w; "
                f"w('{root}', '<task>', '{name}', name='{name}')\"` (the variants: envs.registry."
                "RELATIVE_FEATURE_VARIANTS), or set extraction.feature_map / controller_feature_map to one it has"
            )
        raise SkeletonError(
            f"{root}: extraction.feature_type='relative' needs the dataset's relative-feature map {path}, which "
            "does not exist. Datasets of the task suite get it from `lerobot-restruct generate`; for an older one, "
            "run `python -c \"from lerobot_restruct.envs.registry import write_relative_feature_map as w; "
            f"w('{root}', '<task>')\"`; for another dataset, write one (see "
            "lerobot_restruct.skeleton.extract.features), or use extraction.feature_type='state'"
        )
    try:
        data = json.loads(path.read_text())
    except json.JSONDecodeError as e:
        raise SkeletonError(f"{path} is not valid JSON ({e}); rewrite it with write_feature_map") from None
    return RelativeFeatureMap.from_dict(data)


def check_map_matches(fmap: RelativeFeatureMap, keys: Sequence[str], dims: Sequence[int]) -> None:
    """Raise if the observation keys/dims read from a dataset are not those the map was written for."""
    if list(keys) != list(fmap.keys) or [int(d) for d in dims] != list(fmap.dims):
        raise SkeletonError(
            f"the relative-feature map is over {list(fmap.keys)} = {list(fmap.dims)} values, but the dataset gives "
            f"{list(keys)} = {[int(d) for d in dims]}; regenerate the map for this dataset"
        )
