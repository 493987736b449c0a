"""Where the policy's skeleton comes from, and what it says about the training frames.

The skeleton is ``config.skeleton`` (a checkpoint's ``config.json``), else the file or checkpoint at
``config.skeleton_path``, else extracted from the training dataset (:func:`resolve_skeleton`). For
training, every episode of the dataset is replayed through the skeleton's PMM with the tracker the
policy runs at inference (:func:`frame_active_edges`), so each frame's active edge is the one inference
would see; :func:`episode_behaviour_groups` groups the episodes for ``list_same_behaviour``.
"""

from __future__ import annotations

import json
import logging
from pathlib import Path
from typing import Any

import numpy as np
import torch

from .configuration_restruct import RestructConfig
from .skeleton import Skeleton, SkeletonError, behaviour_signature
from .skeleton.dataset import label_names, read_camera_frames, read_features, read_frames
from .skeleton.tracker import NO_EDGE, PMMTracker

logger = logging.getLogger(__name__)


def load_skeleton_from_path(path: str | Path) -> Skeleton:
    """Load a skeleton JSON file, or the skeleton in a checkpoint folder's ``config.json``.

    A folder may be the ``pretrained_model`` folder itself or its parent.
    """
    path = Path(path)
    if path.is_dir():
        for candidate in (path / "config.json", path / "pretrained_model" / "config.json"):
            if candidate.is_file():
                try:
                    data = json.loads(candidate.read_text())
                except json.JSONDecodeError as e:
                    raise SkeletonError(f"{candidate} does not parse as JSON: {e}") from None
                sk = data.get("skeleton") if isinstance(data, dict) else None
                if sk is None:
                    raise SkeletonError(
                        f"{candidate} holds no restruct skeleton; point skeleton_path at a restruct checkpoint "
                        "or at a skeleton JSON written by `lerobot-restruct extract`"
                    )
                return skeleton_from_json(sk, where=str(candidate))
        raise SkeletonError(f"skeleton_path {path} is a folder without config.json (nor pretrained_model/config.json)")
    if not path.is_file():
        raise SkeletonError(f"skeleton_path {path} does not exist; give a skeleton JSON file or a checkpoint folder")
    try:
        data = json.loads(path.read_text())
    except json.JSONDecodeError as e:
        raise SkeletonError(f"skeleton file {path} does not parse as JSON: {e}") from None
    if isinstance(data, dict) and "pmm" not in data and isinstance(data.get("skeleton"), dict):
        data = data["skeleton"]  # a config.json given as a file
    return skeleton_from_json(data, where=str(path))


def skeleton_from_json(data: Any, where: str) -> Skeleton:
    """``Skeleton.from_json(data)``; a malformed skeleton raises ``SkeletonError`` naming ``where`` and the fix."""
    try:
        return Skeleton.from_json(data)
    except SkeletonError as e:
        raise SkeletonError(
            f"the restruct skeleton in {where} is malformed: {e}. Re-extract it (`lerobot-restruct extract`) and "
            "pass it as --policy.skeleton_path, or retrain the policy"
        ) from None


def _is_distributed() -> bool:
    dist = torch.distributed
    return dist.is_available() and dist.is_initialized() and dist.get_world_size() > 1


def extract_skeleton_for_training(config: RestructConfig, dataset_meta: Any) -> Skeleton:
    """Extract the skeleton from the training dataset (``dataset_meta.root``) with ``config.extraction``.

    Under ``accelerate launch`` / torch.distributed, rank 0 extracts and broadcasts the JSON so that
    every process trains with the very same skeleton (extraction is deterministic for a seed, but
    broadcasting also saves the other ranks the work and removes any doubt about float determinism
    across processes).
    """
    from .skeleton.extract import extract_from_dataset  # lazy: pulls in the RNN training code (torch, sklearn)

    root = getattr(dataset_meta, "root", None)
    if root is None:
        raise SkeletonError("the training dataset metadata has no root folder, so restruct cannot extract a skeleton")
    repo_id = getattr(dataset_meta, "repo_id", None)

    def _extract() -> str:
        result = extract_from_dataset(root, repo_id=repo_id, config=config.extraction)
        sk = getattr(result, "skeleton", result)  # extract_from_dataset may return an ExtractionResult
        return json.dumps(sk.to_json())

    if _is_distributed():
        rank = torch.distributed.get_rank()
        payload: list[str | None] = [_extract() if rank == 0 else None]
        torch.distributed.broadcast_object_list(payload, src=0)
        text = payload[0]
        assert text is not None
    else:
        text = _extract()
    return Skeleton.from_json(text)


def check_skeleton_fits_dataset(skeleton: Skeleton, dataset_meta: Any, where: str = "the skeleton") -> None:
    """Refuse a skeleton extracted from another dataset: other feature shapes, or another task's labels.

    ``dataset_meta.features`` (LeRobot's feature spec) gives each key's shape and the label names; a
    skeleton records its feature keys, its alphabet's dimension and the label names it was extracted with.
    """
    features = getattr(dataset_meta, "features", None) or {}
    if not isinstance(features, dict) or not features:
        return
    missing = [k for k in skeleton.feature_keys if k not in features]
    if missing:
        raise SkeletonError(
            f"{where} reads the observations {missing}, which the training dataset does not have (it has "
            f"{sorted(k for k in features if k.startswith('observation'))}); it was extracted from another dataset. "
            "Extract a skeleton from this dataset (`lerobot-restruct extract`) or leave skeleton_path unset"
        )
    meta = skeleton.meta if isinstance(skeleton.meta, dict) else {}
    cfg = meta.get("config") if isinstance(meta.get("config"), dict) else {}
    # Only plain state features have the dataset's dims (relative / learned / image ones are computed).
    if skeleton.feature_keys and cfg.get("feature_type", "state") == "state":
        dim = sum(int(np.prod(features[k].get("shape", ()))) for k in skeleton.feature_keys)
        if dim != skeleton.alphabet.dim:
            raise SkeletonError(
                f"{where} has features of {skeleton.alphabet.dim} dims, but the training dataset's "
                f"{skeleton.feature_keys} have {dim}: it was extracted from another dataset. Extract a skeleton "
                "from this dataset (`lerobot-restruct extract`) or leave skeleton_path unset"
            )
    names = (features.get("labels") or {}).get("names") if isinstance(features.get("labels"), dict) else None
    known = meta.get("label_names")
    if names and known and sorted(map(str, names)) != sorted(map(str, known)):
        raise SkeletonError(
            f"{where} was extracted from a dataset with the task labels {sorted(known)}, but the training dataset's "
            f"labels are {sorted(names)}: it belongs to another task. Extract a skeleton from this dataset "
            "(`lerobot-restruct extract`) or leave skeleton_path unset"
        )


def resolve_skeleton(config: RestructConfig, dataset_meta: Any | None) -> Skeleton:
    """The policy's skeleton: ``config.skeleton``, else ``config.skeleton_path``, else extracted from the dataset.

    Stores the result in ``config.skeleton`` so that ``config.json`` carries it.
    """
    if config.skeleton is not None:
        sk = skeleton_from_json(config.skeleton, where="the policy config (config.json 'skeleton')")
    elif config.skeleton_path:
        sk = load_skeleton_from_path(config.skeleton_path)
        if dataset_meta is not None:
            check_skeleton_fits_dataset(sk, dataset_meta, where=f"skeleton_path {config.skeleton_path}")
        config.skeleton = sk.to_json()
    elif dataset_meta is not None:
        logger.info("restruct: no skeleton given; extracting one from the training dataset %s", dataset_meta.root)
        sk = extract_skeleton_for_training(config, dataset_meta)
        config.skeleton = sk.to_json()
    else:
        raise SkeletonError(
            "restruct has no skeleton: the config (config.json) holds none, no skeleton_path is set and there is "
            "no training dataset to extract one from. Load a trained restruct checkpoint (--policy.path=...), or "
            "pass --policy.skeleton_path=skeleton.json, or train with a dataset"
        )
    return sk


def frame_active_edges(
    skeleton: Skeleton, tracker: PMMTracker, root: str | Path, with_episodes: bool = False
) -> np.ndarray | tuple[np.ndarray, np.ndarray]:
    """Global frame ``index`` -> active edge id, by replaying every episode (``NO_EDGE`` for unknown indices).

    With ``with_episodes``, also global frame ``index`` -> its episode index (-1 for unknown indices).
    An image skeleton's features come from the dataset's camera frames through its stored encoder (the only
    case that decodes frames).
    """
    keys = skeleton.feature_keys
    if skeleton.meta.get("image_encoder") is not None:
        index, episode, x = _image_features(skeleton, root)
    else:  # no camera frame is decoded
        frames = read_frames(root, keys)
        index, episode, x = frames.index, frames.episode_index, frames.stacked(keys)
        from .skeleton.extract.transform import feature_transform  # lazy: the extraction package pulls sklearn

        transform = feature_transform(skeleton.meta)  # relative / learned features: computed from the raw keys
        if transform is not None and x.shape[1] == transform.in_dim:
            with torch.no_grad():
                x = transform(torch.from_numpy(x)).numpy()
    if x.shape[1] != skeleton.alphabet.dim:
        raise SkeletonError(
            f"the dataset's {keys} have {x.shape[1]} dims but the skeleton's alphabet has {skeleton.alphabet.dim}; "
            "the skeleton was extracted from a different dataset"
        )
    z = skeleton.alphabet.normalize(x)
    table = np.full(int(index.max()) + 1, NO_EDGE, dtype=np.int64)
    bounds = np.flatnonzero(np.diff(episode)) + 1
    for rows in np.split(np.arange(len(index)), bounds):
        table[index[rows]] = tracker.track(z[rows])
    if not with_episodes:
        return table
    episodes = np.full(len(table), -1, dtype=np.int64)
    episodes[index] = episode
    return table, episodes


def _image_features(skeleton: Skeleton, root: str | Path) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(index, episode_index, raw features)`` of every frame of an image skeleton's dataset: its camera decoded
    as extraction decodes it (``read_camera_frames``) and encoded by the skeleton's stored ``ImageFeaturizer``,
    then the joined ``observation.state`` columns of ``extraction.image.with_state`` (as extraction joins them)."""
    from .skeleton.extract.image_encoder import load_image_featurizer  # lazy: the extraction package pulls sklearn

    camera, *joined = skeleton.feature_keys  # joined: the observation.state of extraction.image.with_state
    spec = read_features(root).get(camera)
    if spec is None or spec.get("dtype") not in ("image", "video"):
        raise SkeletonError(
            f"the skeleton's features are computed from the camera {camera!r}, which the dataset at {root} does not "
            "record; train on the dataset the skeleton was extracted from (or one generated with --pixels)"
        )
    video = spec["dtype"] == "video"
    frames = read_frames(root, ["timestamp", *joined] if video else joined, raw_keys=[] if video else [camera])
    state = frames.stacked(joined)  # (N, 0) without a joined state
    featurize = load_image_featurizer(skeleton.meta["image_encoder"])
    parts = []
    bounds = np.flatnonzero(np.diff(frames.episode_index)) + 1
    for rows in np.split(np.arange(len(frames.index)), bounds):  # one episode's frames in memory at a time
        images = read_camera_frames(
            root, camera, spec["dtype"], frames.episode_index[rows],
            timestamps=frames.columns["timestamp"].reshape(-1)[rows] if video else None,
            cells=None if video else [frames.columns[camera][r] for r in rows.tolist()],
        )
        parts.append(np.concatenate([featurize(images), state[rows]], axis=1))
    return frames.index, frames.episode_index, np.concatenate(parts)


def episode_behaviour_groups(
    root: str | Path, skeleton: Skeleton, frame_edge: np.ndarray, frame_episode: np.ndarray
) -> np.ndarray:
    """Episode index -> behaviour group id (-1 for indices with no episode), for ``list_same_behaviour``.

    Two episodes are in one group when their :func:`behaviour_signature` is the same: the order in
    which the dataset's per-frame ``labels`` first hold, or, for a dataset without labels, the order
    in which the skeleton's symbols first occur on the episode's active edges (``frame_edge``;
    ``frame_episode`` maps the same global frame indices to episodes, in frame order).
    """
    info_path = Path(root) / "meta" / "info.json"
    names = label_names(read_features(root)) if info_path.is_file() else []
    if names:
        labelled = read_frames(root, ["labels"])
        episode, hot = labelled.episode_index, labelled.columns["labels"].astype(np.float32)
        steps = [frozenset(n for n, h in zip(names, row > 0.5, strict=True) if h) for row in hot]
    else:
        index = np.flatnonzero(frame_episode >= 0)
        episode = frame_episode[index]
        symbols = [e.symbol for e in skeleton.pmm.edges]
        steps = [frozenset() if e < 0 else frozenset([symbols[e]]) for e in frame_edge[index].tolist()]
    groups = np.full(int(episode.max()) + 1, -1, dtype=np.int64)
    ids: dict[tuple[str, ...], int] = {}
    bounds = np.flatnonzero(np.diff(episode)) + 1
    for rows in np.split(np.arange(len(episode)), bounds):
        sig = behaviour_signature([steps[r] for r in rows])
        groups[episode[rows[0]]] = ids.setdefault(sig, len(ids))
    return groups
