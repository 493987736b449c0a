"""Extract the skeleton of a LeRobotDataset v3 folder (the reader is ``skeleton.dataset``)."""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from ..dataset import image_key, load_dataset_episodes, read_label_definitions
from ..skeleton import Skeleton
from .config import ExtractionConfig
from .features import check_map_matches, read_feature_map
from .pipeline import extract


def extract_from_dataset(
    root: str | Path,
    repo_id: str | None = None,
    config: ExtractionConfig | None = None,
    episodes: Sequence[int] | None = None,
    progress: bool = True,
) -> Skeleton:
    """Read the LeRobotDataset v3 at ``root`` and extract its skeleton (see ``extract_skeleton``).

    Args:
        root: dataset folder.
        repo_id: the dataset's repo id, recorded in ``skeleton.meta["dataset"]`` (the folder is read as is).
        config: extraction settings.
        episodes: episode indices to use (default all).
        progress: show progress bars.
    """
    config = (config or ExtractionConfig()).validate()
    fmap = cmap = None
    state_keys = config.state_key_list()
    if config.reads_feature_map():
        fmap = read_feature_map(root, config.feature_map)
        state_keys = list(fmap.keys)
    if config.reads_controller_map():
        cmap = read_feature_map(root, config.controller_feature_map)
        state_keys = state_keys or list(cmap.keys)
    eps, keys, label_names = load_dataset_episodes(
        root, episodes, with_images=config.feature_type == "image", state_keys=state_keys
    )
    for m in (fmap, cmap):
        if m is not None:
            check_map_matches(m, keys, _key_dims(root, keys))
    dataset = {"root": str(Path(root).expanduser().resolve()), "repo_id": repo_id, "episodes": len(eps)}
    feature_keys = keys
    if config.feature_type == "state":
        # One name per feature dimension: steering's junction check finds the gripper dims by name.
        spec = json.loads((Path(root).expanduser() / "meta" / "info.json").read_text()).get("features", {})
        names = [n for k in keys for n in (spec.get(k, {}).get("names") or [])]
        if len(names) == len(eps[0].observations[0]) if eps else False:
            dataset["feature_names"] = [str(n) for n in names]
    if config.feature_type == "image":
        info = json.loads((Path(root).expanduser() / "meta" / "info.json").read_text())
        feature_keys = [str(image_key(info.get("features", {})))]
    skeleton = extract(eps, config, feature_keys, label_names or None, progress, dataset=dataset,
                       feature_map=fmap, controller_map=cmap).skeleton
    definitions = read_label_definitions(root)
    if definitions:  # steering grounds a compound label no frame shows through these, without the task spec
        skeleton.meta["label_definitions"] = definitions
    return skeleton


def _key_dims(root: str | Path, keys: Sequence[str]) -> list[int]:
    """The flat size of each feature ``keys`` in the dataset's ``meta/info.json``."""
    feats = json.loads((Path(root).expanduser() / "meta" / "info.json").read_text()).get("features", {})
    return [int(np.prod(feats[k]["shape"])) for k in keys]
