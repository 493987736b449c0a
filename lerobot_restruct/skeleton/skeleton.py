"""``Skeleton``: everything the policy needs of the task structure, as one JSON-able bundle.

It is what ``RestructConfig.skeleton`` stores in ``config.json``: the PMM (with its
per-edge action lists), the alphabet used to assign symbols, the representative
trajectories kept for replay, and the label table that grounds task labels to
clusters. Steering returns a new ``Skeleton``; the old one is never mutated.
"""

from __future__ import annotations

import copy
import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from .alphabet import Alphabet
from .pmm import PMM, PMM_SCHEMA_VERSION, SkeletonError, Trajectory, decode_json


@dataclass
class Skeleton:
    """The task-structure bundle.

    Attributes:
        pmm: the (possibly steered) PMM; its edges carry the action lists.
        alphabet: clusters, centroids and 1-NN reference features.
        trajectories: representative trajectories (cluster sequence, PMM path, actions, frames).
        label_table: for each symbol, the fraction of its member frames on which each
            task label holds (from the dataset's per-frame labels); empty if the
            dataset has no labels.
        feature_keys: the observation keys concatenated (in order) into the alphabet feature,
            e.g. ``["observation.state", "observation.environment_state"]``.
        meta: free-form provenance (dataset, seed, extraction settings, steering history).
    """

    pmm: PMM
    alphabet: Alphabet
    trajectories: list[Trajectory]
    label_table: dict[str, dict[str, float]] = field(default_factory=dict)
    feature_keys: list[str] = field(default_factory=list)
    meta: dict[str, Any] = field(default_factory=dict)

    def validate(self, deep: bool = True) -> Skeleton:
        """Check the structure; raise ``SkeletonError`` naming the first problem found.

        ``deep=False`` checks the PMM's topology and the alphabet only, not every action value or
        every trajectory's path: for transformations that keep those valid by construction
        (a refinement renames a symbol in both the edges and the trajectories).
        """
        self.pmm.validate(check_actions=deep)
        self.alphabet.validate()
        missing = sorted(set(self.pmm.alphabet) - set(self.alphabet.symbols))
        if missing:
            raise SkeletonError(f"PMM symbols {missing} are not in the alphabet {self.alphabet.symbols}")
        if deep:
            for traj in self.trajectories:
                traj.validate(self.pmm)
        self._validate_controller(deep)
        return self

    def _validate_controller(self, deep: bool) -> None:
        """``meta["controller"]`` (the controller's own features) agrees with the alphabet and the trajectories."""
        ctrl = self.meta.get("controller")
        if ctrl is None:
            return
        where = "the skeleton's controller features (meta['controller'])"
        if not isinstance(ctrl, dict) or not all(k in ctrl for k in ("mean", "std", "centroids")):
            raise SkeletonError(f"{where} need 'mean', 'std' and 'centroids'; re-extract the skeleton")
        dim = len(ctrl["mean"])
        if len(ctrl["std"]) != dim or any(not (float(v) > 0) for v in ctrl["std"]):
            raise SkeletonError(f"{where}: std must have {dim} values, each > 0")
        lacking = sorted({self.alphabet.base_symbol(s) for s in self.pmm.alphabet} - set(ctrl["centroids"]))
        if lacking:
            raise SkeletonError(f"{where} have no centroid for the clusters {lacking}; re-extract the skeleton")
        if not deep:
            return
        for traj in self.trajectories:
            if traj.controls is None or any(len(row) != dim for row in traj.controls):
                raise SkeletonError(
                    f"{where} have {dim} dims, but the trajectory of episode {traj.episode} has "
                    f"{'no controller features' if traj.controls is None else 'rows of another width'}"
                )

    @property
    def controller_dim(self) -> int:
        """The width of the controller's features: its own (``meta["controller"]``) or the alphabet's."""
        ctrl = self.meta.get("controller")
        return self.alphabet.dim if ctrl is None else len(ctrl["mean"])

    def controller_normalisation(self) -> tuple[list[float], list[float]]:
        """``(mean, std)`` of the controller's z-score: its own or the alphabet's."""
        ctrl = self.meta.get("controller")
        return (self.alphabet.mean, self.alphabet.std) if ctrl is None else (ctrl["mean"], ctrl["std"])

    def controller_centroid(self, symbol: str) -> list[float]:
        """The centroid, in the controller's features, of ``symbol``'s unrefined cluster (the residual's offset
        ``phi(o) - phi(c)`` was trained on it; a steered sub-cluster keeps it)."""
        ctrl = self.meta.get("controller")
        if ctrl is None:
            return self.alphabet.base_centroid(symbol)
        return ctrl["centroids"][self.alphabet.base_symbol(symbol)]

    def copy(self) -> Skeleton:
        """A deep copy (the original is never shared)."""
        return copy.deepcopy(self)

    @property
    def action_dim(self) -> int:
        """The action dimension of the skeleton's action lists."""
        for _, item in self.pmm.iter_action_items():
            return len(item.action)
        for traj in self.trajectories:
            if traj.actions:
                return len(traj.actions[0])
        raise SkeletonError("the skeleton holds no action, so its action dimension is unknown")

    def to_json(self) -> dict[str, Any]:
        """The lossless JSON form (plain lists, dicts and numbers)."""
        return {
            "schema_version": PMM_SCHEMA_VERSION,
            "pmm": self.pmm.to_json(),
            "alphabet": self.alphabet.to_json(),
            "trajectories": [t.to_json() for t in self.trajectories],
            "label_table": {k: dict(v) for k, v in self.label_table.items()},
            "feature_keys": list(self.feature_keys),
            "meta": copy.deepcopy(self.meta),
        }

    @classmethod
    def from_json(cls, data: dict[str, Any] | str) -> Skeleton:
        """Read the JSON form back and validate it; a problem raises an error naming it."""
        return decode_json(data, "skeleton", lambda d: cls(
            pmm=PMM.from_json(d["pmm"]),
            alphabet=Alphabet.from_json(d["alphabet"]),
            trajectories=[Trajectory.from_json(t) for t in d.get("trajectories", [])],
            label_table={str(k): {str(a): float(b) for a, b in v.items()} for k, v in d.get("label_table", {}).items()},
            feature_keys=[str(k) for k in d.get("feature_keys", [])],
            meta=dict(d.get("meta", {})),
        )).validate()

    def save(self, path: str | Path) -> Path:
        """Write the JSON form atomically (a temporary file, then a rename)."""
        path = Path(path)
        tmp = path.with_suffix(path.suffix + ".tmp")
        try:
            tmp.write_text(json.dumps(self.to_json()))
            tmp.replace(path)
        except BaseException:
            tmp.unlink(missing_ok=True)  # e.g. path is a folder: leave nothing behind
            raise
        return path

    @classmethod
    def load(cls, path: str | Path) -> Skeleton:
        """Read a skeleton JSON file written by ``save`` (or ``lerobot-restruct extract``)."""
        path = Path(path)
        if not path.is_file():
            raise SkeletonError(f"skeleton file {path} does not exist")
        return cls.from_json(path.read_text())
