"""The one reader of LeRobotDataset v3 folders: frames as numpy columns, episodes as ``EpisodeArrays``.

The v3 layout (``lerobot/datasets/utils.py``): ``meta/info.json`` lists the features; frames live in
``data/chunk-XXX/file-XXX.parquet``, one row per frame, with the columns ``index`` (global frame index),
``episode_index``, ``frame_index``, ``timestamp`` and one column per feature. Reading the parquet files with
pyarrow is much faster than iterating a ``LeRobotDataset`` (which decodes and converts every item to
torch), and it needs no hub access. Camera frames are read only when asked for (:func:`read_camera_frames`):
from the parquet cells for dtype ``image``, through LeRobot's own video decoding for dtype ``video``.

Users: skeleton extraction (``skeleton.extract.dataset``), the policy's training-time replay
(``policy_skeleton``), the benchmarks and tests that read our generated datasets.
"""

from __future__ import annotations

import io
import json
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from .episodes import EpisodeArrays
from .pmm import SkeletonError

DEFAULT_STATE_KEYS = ("observation.state", "observation.environment_state")  # concatenated in this order
IMAGE_KEYS_PREFERRED = ("observation.image", "observation.images.front", "observation.images.top")
VIDEO_TOLERANCE_S = 1e-4  # LeRobotDataset's default tolerance between a query and a decoded frame's timestamp


def read_features(root: str | Path) -> dict[str, dict[str, Any]]:
    """The feature spec (``meta/info.json``'s ``features``) of the LeRobotDataset v3 at ``root``."""
    info_path = Path(root).expanduser() / "meta" / "info.json"
    if not info_path.is_file():
        raise SkeletonError(f"{root} is not a LeRobotDataset v3 folder: {info_path} does not exist")
    return dict(json.loads(info_path.read_text()).get("features", {}))


def label_names(features: dict[str, dict[str, Any]]) -> list[str]:
    """The ``names`` of the ``labels`` feature (per-frame multi-hot task labels), empty when there is none."""
    if "labels" not in features:
        return []
    names = features["labels"].get("names")
    if isinstance(names, dict):  # LeRobot also allows {"axes": [...]} style names
        names = next(iter(names.values()), [])
    return [str(n) for n in names or []]


LABEL_DEFINITIONS_FILE = "restruct_labels.json"  # beside info.json: {"version": 1, "definitions": {label: LTLf}}


def write_label_definitions(root: str | Path, definitions: dict[str, str]) -> Path:
    """Store compound task labels' definitions (LTLf text over other labels) in the dataset at ``root``."""
    path = Path(root).expanduser() / "meta" / LABEL_DEFINITIONS_FILE
    path.write_text(json.dumps({"version": 1, "definitions": dict(definitions)}, indent=1))
    return path


def read_label_definitions(root: str | Path) -> dict[str, str]:
    """The dataset's label definitions (``write_label_definitions``); empty when it declares none."""
    path = Path(root).expanduser() / "meta" / LABEL_DEFINITIONS_FILE
    if not path.is_file():
        return {}
    return {str(k): str(v) for k, v in json.loads(path.read_text()).get("definitions", {}).items()}


def image_key(features: dict[str, dict[str, Any]]) -> str | None:
    """The camera feature extraction reads: a preferred name if present, else the first by name."""
    images = [k for k, v in features.items() if v.get("dtype") in ("image", "video")]
    for k in IMAGE_KEYS_PREFERRED:
        if k in images:
            return k
    return sorted(images)[0] if images else None


@dataclass
class Frames:
    """Some columns of every frame of a dataset, sorted by ``(episode_index, frame_index)``.

    Attributes:
        index: ``(N,)`` the global frame index (a training batch's ``index``).
        episode_index: ``(N,)``.
        frame_index: ``(N,)`` within the episode.
        columns: each requested numeric column as ``(N, d)`` (its native dtype), each requested raw
            column (image cells) as a list of ``N`` Python values.
    """

    index: np.ndarray
    episode_index: np.ndarray
    frame_index: np.ndarray
    columns: dict[str, Any]

    def stacked(self, keys: Sequence[str]) -> np.ndarray:
        """The numeric columns ``keys`` concatenated per frame, float32 ``(N, sum d)``."""
        if not keys:
            return np.zeros((len(self.index), 0), np.float32)
        return np.concatenate([self.columns[k].astype(np.float32) for k in keys], axis=1)


def _column_array(column: Any) -> np.ndarray:
    """A pyarrow column of scalars or fixed-size lists as ``(N, d)`` numpy (flattened in C, no Python loop)."""
    import pyarrow as pa
    import pyarrow.compute as pc

    n = len(column)
    if pa.types.is_list(column.type) or pa.types.is_fixed_size_list(column.type) or pa.types.is_large_list(
        column.type
    ):
        return pc.list_flatten(column).to_numpy().reshape(n, -1)
    return column.to_numpy().reshape(n, -1)


def read_frames(
    root: str | Path,
    keys: Sequence[str],
    episodes: Sequence[int] | None = None,
    raw_keys: Sequence[str] = (),
) -> Frames:
    """The columns ``keys`` (numeric) and ``raw_keys`` (kept as Python values) of the frames of ``episodes``.

    Only these columns are read from the parquet files; nothing is decoded. ``episodes`` default: all.
    An empty selection raises ``SkeletonError`` naming the requested episodes.
    """
    import pyarrow as pa
    import pyarrow.compute as pc
    import pyarrow.parquet as pq

    root = Path(root).expanduser()
    files = sorted((root / "data").glob("chunk-*/file-*.parquet"))
    if not files:
        raise SkeletonError(f"{root}: no parquet files matching data/chunk-*/file-*.parquet")
    base = ["index", "episode_index", "frame_index"]
    columns = base + [k for k in dict.fromkeys([*keys, *raw_keys]) if k not in base]
    wanted = None if episodes is None else sorted({int(e) for e in episodes})
    tables = []
    for f in files:
        table = pq.read_table(f, columns=columns)
        if wanted is not None:
            table = table.filter(pc.is_in(table["episode_index"], value_set=pa.array(wanted)))
        if table.num_rows:
            tables.append(table)
    if not tables:
        raise SkeletonError(f"{root}: none of the requested episodes {wanted or []} is in the dataset")
    table = pa.concat_tables(tables)
    index, episode, frame = (table.column(k).to_numpy() for k in base)
    order = np.lexsort((frame, episode))  # stable: by episode, then frame
    if wanted is not None:
        missing = sorted(set(wanted) - set(np.unique(episode).tolist()))
        if missing:
            raise SkeletonError(f"{root}: episodes {missing} are not in the dataset")
    out: dict[str, Any] = {k: _column_array(table.column(k))[order] for k in keys}
    for k in raw_keys:
        cells = table.column(k).to_pylist()
        out[k] = [cells[i] for i in order.tolist()]
    return Frames(index[order], episode[order], frame[order], out)


def read_camera_frames(
    root: str | Path,
    key: str,
    dtype: str,
    episode_index: np.ndarray,
    timestamps: np.ndarray | None = None,
    cells: Sequence[Any] | None = None,
) -> np.ndarray:
    """The camera frames of the given rows of a LeRobotDataset v3, ``(N, H, W, 3)`` uint8, in row order.

    Args:
        root: the dataset root.
        key: the camera feature, e.g. ``observation.image``.
        dtype: the feature's dtype in ``meta/info.json``: ``image`` (PNG bytes in the parquet ``cells``)
            or ``video`` (MP4 files, decoded by LeRobot's ``decode_video_frames`` at each row's
            ``timestamp``, with the PyAV backend where torchcodec cannot load).
        episode_index: each row's episode.
        timestamps: each row's ``timestamp`` column (needed for ``video``).
        cells: each row's parquet cell of ``key`` (needed for ``image``).
    """
    if dtype == "image":
        if cells is None:
            raise ValueError(f"read_camera_frames: {key!r} is stored as images; pass its parquet cells")
        from PIL import Image

        return np.stack([np.asarray(Image.open(io.BytesIO(v["bytes"])).convert("RGB")) for v in cells])
    if dtype != "video":
        raise SkeletonError(f"{root}: {key!r} has dtype {dtype!r}; a camera feature is 'image' or 'video'")
    if timestamps is None:
        raise ValueError(f"read_camera_frames: {key!r} is stored as video; pass the rows' timestamps")
    from lerobot.datasets.lerobot_dataset import LeRobotDatasetMetadata
    from lerobot.datasets.video_utils import decode_video_frames
    from lerobot.utils.import_utils import get_safe_default_video_backend

    root = Path(root).expanduser()
    meta = LeRobotDatasetMetadata("local/dataset", root=root)  # read from root; the id is not looked up
    backend = get_safe_default_video_backend()
    episode_index = np.asarray(episode_index)
    timestamps = np.asarray(timestamps, dtype=np.float64)
    out: np.ndarray | None = None
    for e in np.unique(episode_index):
        rows = np.flatnonzero(episode_index == e)
        ep = meta.episodes[int(e)]
        path = root / meta.get_video_file_path(int(e), key)
        if not path.is_file():
            raise SkeletonError(f"{root}: the video of {key!r} for episode {int(e)} is missing ({path})")
        query = (float(ep[f"videos/{key}/from_timestamp"]) + timestamps[rows]).tolist()
        try:
            frames = decode_video_frames(path, query, VIDEO_TOLERANCE_S, backend, return_uint8=True)
        except Exception as err:  # a decoder error names neither the dataset nor the episode
            raise SkeletonError(f"{root}: could not decode {key!r} of episode {int(e)} from {path}: {err}") from err
        hwc = frames.permute(0, 2, 3, 1).numpy()  # LeRobot decodes (N, C, H, W)
        if out is None:
            out = np.empty((len(episode_index), *hwc.shape[1:]), dtype=np.uint8)
        out[rows] = hwc
    return np.zeros((0, 0, 0, 3), np.uint8) if out is None else out


def load_dataset_episodes(
    root: str | Path,
    episodes: Sequence[int] | None = None,
    with_images: bool = False,
    state_keys: Sequence[str] | None = None,
) -> tuple[list[EpisodeArrays], list[str], list[str]]:
    """Read a LeRobotDataset v3 folder into per-episode arrays.

    Args:
        root: the dataset root (holding ``meta/info.json`` and ``data/``).
        episodes: episode indices to read (default all).
        with_images: also decode the camera frames (:func:`image_key`'s camera); else no frame is decoded.
        state_keys: the observation keys to concatenate (in this order) instead of the default ones.

    Returns:
        ``(episodes, feature_keys, label_names)``: ``feature_keys`` are the state keys read
        (default: ``observation.state`` and/or ``observation.environment_state``, concatenated in that
        order); ``label_names`` are the ``names`` of a ``labels`` feature (empty if absent). Each
        episode also carries its frames' global ``index`` and, in our generated datasets, ``expert_mode``.
    """
    root = Path(root).expanduser()
    feats = read_features(root)
    keys = [k for k in DEFAULT_STATE_KEYS if k in feats]
    if state_keys is not None:
        missing = [k for k in state_keys if k not in feats]
        if missing or not state_keys:
            raise SkeletonError(
                f"{root}: the state keys {list(state_keys)} are not all features of the dataset (missing: {missing}; "
                f"features: {sorted(feats)}); fix extraction.state_keys"
            )
        keys = list(state_keys)
    if not keys and not with_images:
        raise SkeletonError(
            f"{root}: the dataset has neither 'observation.state' nor 'observation.environment_state' "
            f"(features: {sorted(feats)}); use feature_type='image' for an image-only dataset"
        )
    if "action" not in feats:
        raise SkeletonError(f"{root}: the dataset has no 'action' feature (features: {sorted(feats)})")
    camera = image_key(feats) if with_images else None
    if with_images and camera is None:
        raise SkeletonError(f"{root}: feature_type='image' but the dataset has no image feature")
    names = label_names(feats)
    numeric = ["action", *keys, *(["labels"] if names else []), *(["expert_mode"] if "expert_mode" in feats else [])]
    camera_dtype = feats[camera]["dtype"] if camera is not None else None
    if camera_dtype == "video":  # decoded from the MP4 files at these timestamps
        numeric.append("timestamp")
    raw = [camera] if camera_dtype == "image" and camera is not None else []
    frames = read_frames(root, numeric, episodes, raw_keys=raw)
    obs = frames.stacked(keys)
    act = frames.stacked(["action"])
    hot = frames.columns["labels"] if names else None
    modes = frames.columns["expert_mode"].reshape(-1).astype(np.int64) if "expert_mode" in frames.columns else None
    imgs = None
    if camera is not None:
        imgs = read_camera_frames(
            root,
            camera,
            str(camera_dtype),
            frames.episode_index,
            timestamps=frames.columns["timestamp"].reshape(-1) if camera_dtype == "video" else None,
            cells=frames.columns[camera] if camera_dtype == "image" else None,
        )
    dims = [frames.columns[k].shape[1] for k in keys]
    out: list[EpisodeArrays] = []
    bounds = np.flatnonzero(np.diff(frames.episode_index)) + 1
    for sel in np.split(np.arange(len(frames.index)), bounds):
        labels = None
        if hot is not None:
            labels = [frozenset(n for n, v in zip(names, hot[j], strict=True) if v > 0.5) for j in sel]
        out.append(
            EpisodeArrays(
                episode_index=int(frames.episode_index[sel[0]]),
                observations=obs[sel],
                actions=act[sel],
                frame_index=frames.frame_index[sel],
                labels=labels,
                images=None if imgs is None else imgs[sel],
                index=frames.index[sel],
                expert_mode=None if modes is None else modes[sel],
                feature_keys=tuple(keys),
                feature_dims=tuple(dims),
            )
        )
    return out, keys, names
