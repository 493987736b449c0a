"""The ``restruct`` policy: a PMM skeleton tracked at every step, and the attention controller of the paper.

Paper, section 3.3 (eq. "lowlevel")::

    a_prt = SoftAttn(phi(o_t), a_list)                 # over the active edge's action list
    a_raw = a_prt + MLP(phi(o_t) - c_t, a_prt)
    a     = Clamp(a_raw, a_list)                       # per-dimension [min, max] of the list

The active edge comes from tracking the PMM: in state ``q_t`` the observation's symbol is the
1-NN over the alphabet's stored features restricted to the symbols with an edge out of ``q_t``;
the edge ``(q_t, symbol) -> q_{t+1}`` is active at ``t`` and ``q_{t+1}`` is the next state. Training
replays every episode the same way, so each frame's active edge is the one inference would see.

The skeleton lives in ``config.skeleton`` (plain JSON, saved in ``config.json``); everything the
controller derives from it (padded lists, ranges, centroids, normalisation, per-state 1-NN
reference sets) is rebuilt at construction and kept in NON-persistent buffers. So
``model.safetensors`` holds only the learned parameters, and a policy with a new (steered)
skeleton (``with_skeleton``) has bit-identical weights.
"""

from __future__ import annotations

import copy
import json
import logging
import math
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import torch
import torch.nn.functional as F  # noqa: N812  (the usual torch alias)
from lerobot.policies.pretrained import PreTrainedPolicy
from lerobot.utils.constants import ACTION, OBS_ENV_STATE, OBS_STATE
from torch import Tensor, nn

from .configuration_restruct import RestructConfig
from .skeleton import Skeleton, SkeletonError, behaviour_signature

if TYPE_CHECKING:  # annotations only: steering is an upper layer, imported lazily where it runs
    from .steering.options import SteerOptions
    from .steering.pipeline import SteerResult

logger = logging.getLogger(__name__)

NO_EDGE = -1


# ---------------------------------------------------------------------------------------------
# Skeleton resolution (config.skeleton | skeleton_path | extraction from the training dataset)
# ---------------------------------------------------------------------------------------------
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
                return _skeleton_from_json(sk, where=str(candidate))
        raise SkeletonError(f"skeleton_path {path} is a folder without config.json (nor pretrained_model/config.json)")
    if not path.is_file():
        raise SkeletonError(f"skeleton_path {path} does not exist; give a skeleton JSON file or a checkpoint folder")
    try:
        data = json.loads(path.read_text())
    except json.JSONDecodeError as e:
        raise SkeletonError(f"skeleton file {path} does not parse as JSON: {e}") from None
    if isinstance(data, dict) and "pmm" not in data and isinstance(data.get("skeleton"), dict):
        data = data["skeleton"]  # a config.json given as a file
    return _skeleton_from_json(data, where=str(path))


def _skeleton_from_json(data: Any, where: str) -> Skeleton:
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
        sk = _skeleton_from_json(config.skeleton, where="the policy config (config.json 'skeleton')")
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


# ---------------------------------------------------------------------------------------------
# PMM tracking (numpy; shared by inference and by the training-time replay)
# ---------------------------------------------------------------------------------------------
class PMMTracker:
    """Per-state 1-NN reference sets for fast symbol assignment and edge lookup.

    For every state ``q`` it keeps the stored alphabet features whose symbol has an edge out of
    ``q`` (``Alphabet.assign``'s restriction; the centroids of those symbols when no stored
    feature is left), and for each reference row the edge id and target state it leads to. One
    step is then a single distance computation and an argmin.
    """

    def __init__(self, skeleton: Skeleton) -> None:
        pmm, alphabet = skeleton.pmm, skeleton.alphabet
        self.states = list(pmm.states)
        self.state_index = {s: i for i, s in enumerate(self.states)}
        self.initial = self.state_index[pmm.initial]
        edge_id = {e.key: i for i, e in enumerate(pmm.edges)}
        feats = alphabet.feature_array()
        feat_syms = np.asarray(alphabet.feature_symbols, dtype=object)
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
            mask = np.isin(feat_syms, allowed) if len(feat_syms) else np.zeros(0, dtype=bool)
            if mask.any():
                ref, syms = feats[mask], list(feat_syms[mask])
            else:  # same fallback as Alphabet._reference: the allowed symbols' centroids
                names = [a for a in allowed if a in alphabet.centroids]
                if not names:
                    raise SkeletonError(f"state {s!r}: none of its symbols {allowed} has a centroid in the alphabet")
                ref = np.asarray([alphabet.centroids[a] for a in names], dtype=np.float32)
                syms = names
            target_of = {a: pmm.successor(s, a) for a in allowed}
            edges = np.asarray([edge_id[(s, a, target_of[a])] for a in syms], dtype=np.int64)
            nxt = np.asarray([self.state_index[target_of[a]] for a in syms], dtype=np.int64)
            self.ref_feats.append(np.ascontiguousarray(ref))
            self.ref_edge.append(edges)
            self.ref_next.append(nxt)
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
        d = ref - z
        i = int(np.einsum("ij,ij->i", d, d).argmin())
        return int(self.ref_edge[state][i]), int(self.ref_next[state][i])  # type: ignore[index]

    def track(self, z_seq: np.ndarray) -> np.ndarray:
        """The active edge of every step of one episode (rows of normalised features), from ``q0``.

        A state without outgoing edges holds the last edge (as ``select_action`` does).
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


def _read_frames(root: str | Path, keys: Sequence[str]) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """``(index, episode_index, frame_index, features)`` of every frame of a LeRobotDataset v3, sorted by episode/frame.

    Reads the parquet files directly (pyarrow) because only a few columns are needed and
    building a ``LeRobotDataset`` would also decode images/videos.
    """
    import pyarrow.compute as pc
    import pyarrow.parquet as pq

    files = sorted(Path(root).glob("data/*/*.parquet"))
    if not files:
        raise SkeletonError(f"no parquet data files under {root}/data; is it a LeRobotDataset v3 root?")
    idx, ep, fr, cols = [], [], [], []
    for f in files:
        table = pq.read_table(f, columns=["index", "episode_index", "frame_index", *keys])
        idx.append(table.column("index").to_numpy())
        ep.append(table.column("episode_index").to_numpy())
        fr.append(table.column("frame_index").to_numpy())
        parts = []
        for k in keys:
            col = table.column(k)
            flat = pc.list_flatten(col).to_numpy().astype(np.float32)
            parts.append(flat.reshape(len(table), -1))
        cols.append(np.concatenate(parts, axis=1))
    index, episode, frame, x = (np.concatenate(a) for a in (idx, ep, fr, cols))
    order = np.lexsort((frame, episode))
    return index[order], episode[order], frame[order], x[order]


def frame_active_edges(
    skeleton: Skeleton, tracker: PMMTracker, root: str | Path, with_episodes: bool = False
) -> np.ndarray | tuple[np.ndarray, np.ndarray]:
    """Global frame ``index`` -> active edge id, by replaying every episode (``NO_EDGE`` for unknown indices).

    With ``with_episodes``, also global frame ``index`` -> its episode index (-1 for unknown indices).
    """
    keys = skeleton.feature_keys
    index, episode, _, x = _read_frames(root, keys)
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
    info = json.loads(info_path.read_text()) if info_path.is_file() else {}
    names = list(info.get("features", {}).get("labels", {}).get("names") or [])
    if names:
        _, episode, _, hot = _read_frames(root, ["labels"])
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


# ---------------------------------------------------------------------------------------------
# Action lists as padded tensors
# ---------------------------------------------------------------------------------------------
def build_list_tensors(skeleton: Skeleton, max_len: int, entry_lists: str = "own") -> dict[str, Tensor]:
    """Pad every edge's action list: actions ``[E, L, A]``, features ``[E, L, D]``, mask ``[E, L]``,
    source episodes ``[E, L]`` (-1 on padding), ranges ``[E, A]``, means ``[E, A]``, and the centroid
    of each edge's symbol ``[E, D]``.

    An edge with an empty list (edges seen only in non-representative episodes) borrows the
    union of the lists of the edges with the same symbol, else of the edges leaving the same
    state, else every action: the controller always has a non-empty candidate pool.

    With ``entry_lists="with_loop"`` an edge ``q --c--> q'`` into a state that stays on ``c``
    (``q' --c--> q'``) also holds that self-loop's items: the entry edge holds one frame per
    demonstration, the first of the phase, and a rollout enters the phase at other times.
    """
    pmm, alphabet = skeleton.pmm, skeleton.alphabet
    dim, a_dim = alphabet.dim, skeleton.action_dim
    if not pmm.edges:
        raise SkeletonError("the skeleton's PMM has no edges")
    items_all = [it for e in pmm.edges for it in e.actions]
    if not items_all:
        raise SkeletonError("the skeleton's action lists are all empty; fill them (fill_action_lists) before training")
    by_symbol: dict[str, list] = {}
    by_source: dict[str, list] = {}
    for e in pmm.edges:
        by_symbol.setdefault(e.symbol, []).extend(e.actions)
        by_source.setdefault(e.source, []).extend(e.actions)
    loops = {(e.source, e.symbol): e.actions for e in pmm.edges if e.source == e.target}
    lists = []
    for e in pmm.edges:
        items = e.actions or by_symbol.get(e.symbol) or by_source.get(e.source) or items_all
        if entry_lists == "with_loop" and e.source != e.target and loops.get((e.target, e.symbol)):
            items = list(items) + list(loops[(e.target, e.symbol)])
        if len(items) > max_len:  # evenly spaced, deterministic subsample
            pick = np.unique(np.linspace(0, len(items) - 1, max_len).round().astype(int))
            items = [items[i] for i in pick]
        lists.append((e, items))
    n_e, n_l = len(lists), max(len(items) for _, items in lists)
    acts = np.zeros((n_e, n_l, a_dim), np.float32)
    feats = np.zeros((n_e, n_l, dim), np.float32)
    mask = np.zeros((n_e, n_l), bool)
    episodes = np.full((n_e, n_l), -1, np.int64)
    cents = np.zeros((n_e, dim), np.float32)
    for i, (e, items) in enumerate(lists):
        cent = np.asarray(alphabet.centroids[e.symbol], np.float32)
        cents[i] = cent
        for j, it in enumerate(items):
            acts[i, j] = it.action
            feats[i, j] = it.feature if it.feature is not None and len(it.feature) == dim else cent
            mask[i, j] = True
            episodes[i, j] = it.episode
    big = np.float32(np.finfo(np.float32).max)
    lo = np.where(mask[..., None], acts, big).min(1)
    hi = np.where(mask[..., None], acts, -big).max(1)
    mean = (acts * mask[..., None]).sum(1) / mask.sum(1, keepdims=True)
    return {
        "list_actions": torch.from_numpy(acts),
        "list_features": torch.from_numpy(feats),
        "list_mask": torch.from_numpy(mask),
        "list_min": torch.from_numpy(lo),
        "list_max": torch.from_numpy(hi),
        "list_mean": torch.from_numpy(mean.astype(np.float32)),
        "list_episode": torch.from_numpy(episodes),
        "edge_centroid": torch.from_numpy(cents),
    }


# ---------------------------------------------------------------------------------------------
# Networks
# ---------------------------------------------------------------------------------------------
def _context_stats(keys: Sequence[str], dims: Sequence[int], dataset_meta: Any | None) -> tuple[Tensor, Tensor]:
    """Mean and std ``[C]`` of the controller-state keys over the training dataset (``dataset_meta.stats``).

    Without ``dataset_meta`` (a policy about to be loaded) they are 0 and 1 until the weights overwrite them.
    """
    if dataset_meta is None:
        return torch.zeros(sum(dims)), torch.ones(sum(dims))
    stats = getattr(dataset_meta, "stats", None) or {}
    means, stds = [], []
    for k, d in zip(keys, dims, strict=True):
        if k not in stats or "mean" not in stats[k] or "std" not in stats[k]:
            raise ValueError(
                f"the training dataset has no mean/std for {k!r} (controller_state_keys); recompute its "
                "stats (meta/stats.json) or leave the key out"
            )
        means.append(torch.as_tensor(np.asarray(stats[k]["mean"], dtype=np.float32).reshape(d)))
        stds.append(torch.as_tensor(np.asarray(stats[k]["std"], dtype=np.float32).reshape(d)))
    # A constant dimension (std 0) is left unscaled instead of dividing by zero.
    std = torch.cat(stds)
    return torch.cat(means), torch.where(std > 1e-6, std, torch.ones_like(std))


def _mlp(in_dim: int, hidden: Sequence[int], out_dim: int, dropout: float) -> nn.Sequential:
    layers: list[nn.Module] = []
    d = in_dim
    for h in hidden:
        layers += [nn.Linear(d, h), nn.ReLU()]
        if dropout > 0:
            layers.append(nn.Dropout(dropout))
        d = h
    layers.append(nn.Linear(d, out_dim))
    return nn.Sequential(*layers)


class SmallCNN(nn.Module):
    """A small conv encoder for one camera: strided convs, global average pool, linear head."""

    def __init__(self, in_channels: int, channels: Sequence[int], out_dim: int) -> None:
        super().__init__()
        layers: list[nn.Module] = []
        c = in_channels
        for i, ch in enumerate(channels):
            layers += [nn.Conv2d(c, ch, kernel_size=5 if i == 0 else 3, stride=2, padding=1), nn.ReLU()]
            c = ch
        self.conv = nn.Sequential(*layers)
        self.head = nn.Linear(c, out_dim)

    def forward(self, x: Tensor) -> Tensor:
        """Image batch (B, C, H, W) -> embedding (B, out_dim)."""
        return self.head(self.conv(x).mean(dim=(-2, -1)))


# ---------------------------------------------------------------------------------------------
# The policy
# ---------------------------------------------------------------------------------------------
class RestructPolicy(PreTrainedPolicy):
    """ReStruct as a LeRobot policy: PMM skeleton tracking + attention/residual/clamp controller.

    Args:
        config: the policy config; ``config.skeleton`` (or ``skeleton_path``) gives the skeleton.
            Without either, ``dataset_meta`` must be given and the skeleton is extracted from it.
        dataset_stats: unused (normalisation happens in the processors and with the alphabet's stats).
        dataset_meta: the training dataset's metadata (``lerobot-train`` passes it): the source for
            extraction and for each training frame's active edge.
        skeleton: the parsed ``config.skeleton``, when the caller has it (``with_skeleton``).
    """

    config_class = RestructConfig
    name = "restruct"

    def __init__(
        self,
        config: RestructConfig,
        dataset_stats: dict[str, dict[str, Tensor]] | None = None,
        dataset_meta: Any | None = None,
        skeleton: Skeleton | None = None,
        **kwargs: Any,
    ) -> None:
        if not isinstance(config, RestructConfig):
            kind = getattr(config, "type", None) or type(config).__name__
            raise SkeletonError(
                f"the checkpoint is a {kind!r} policy, not a restruct policy, so it has no skeleton to run or steer; "
                "load it with its own policy class (lerobot-eval --policy.path=... picks it from config.json), or "
                "train a restruct policy (lerobot-train --policy.type=restruct)"
            )
        super().__init__(config)
        config.validate_features()
        self.config = config
        # ``skeleton``: the already-parsed form of ``config.skeleton`` (with_skeleton passes it, so
        # steering does not parse back the JSON it just wrote).
        skeleton = resolve_skeleton(config, dataset_meta) if skeleton is None else skeleton
        self._setup_skeleton(skeleton)

        cfg = config
        d, a = self.feature_dim, self.action_dim
        self.image_keys = sorted(cfg.image_features) if cfg.use_images and cfg.input_features else []
        self.state_encoder = _mlp(d, cfg.encoder_hidden_dims, cfg.embed_dim, cfg.dropout)
        ctx_dim = 0  # the context beyond the skeleton's features (_context): images, controller-state keys
        if self.image_keys:
            channels = {cfg.image_features[k].shape[0] for k in self.image_keys}
            if len(channels) != 1:
                raise ValueError(f"restruct's CNN needs one channel count for all cameras, got {sorted(channels)}")
            self.image_encoder = SmallCNN(channels.pop(), cfg.image_channels, cfg.image_embed_dim)
            ctx_dim = cfg.image_embed_dim * len(self.image_keys)
        self.context_keys = self._check_controller_state_keys()
        if self.context_keys:
            dims = [int(np.prod(cfg.input_features[k].shape)) for k in self.context_keys]
            self.context_encoder = _mlp(sum(dims), cfg.encoder_hidden_dims, cfg.embed_dim, cfg.dropout)
            mean, std = _context_stats(self.context_keys, dims, dataset_meta)
            # Persistent: the training dataset's stats travel with the weights (a loaded policy has no dataset).
            self.register_buffer("context_mean", mean)
            self.register_buffer("context_std", std)
            ctx_dim += cfg.embed_dim
        if cfg.use_attention_clamp and cfg.attention_keys == "distance":
            # Per-dimension weights of the squared distance, softplus(raw) > 0; init 1 per dimension.
            self.metric_raw = nn.Parameter(torch.full((d,), math.log(math.e - 1.0)))
        elif cfg.use_attention_clamp:
            self.query = nn.Linear(cfg.embed_dim + ctx_dim, cfg.attention_dim)
            self.key = nn.Linear(d + (a if cfg.attention_keys == "state_action" else 0), cfg.attention_dim)
        self.residual = _mlp(cfg.embed_dim + ctx_dim + a, cfg.residual_hidden_dims, a, cfg.dropout)
        last = self.residual[-1]
        assert isinstance(last, nn.Linear)
        nn.init.normal_(last.weight, std=cfg.residual_init_scale)
        nn.init.zeros_(last.bias)

        if dataset_meta is not None and getattr(dataset_meta, "root", None) is not None:
            table, episodes = frame_active_edges(self.skeleton, self.tracker, dataset_meta.root, with_episodes=True)
            self.register_buffer("frame_edge", torch.from_numpy(table), persistent=False)
            self.register_buffer("frame_episode", torch.from_numpy(episodes), persistent=False)
            groups = (
                episode_behaviour_groups(dataset_meta.root, self.skeleton, table, episodes)
                if cfg.list_same_behaviour > 0
                else np.zeros(0, dtype=np.int64)
            )
            self.register_buffer("episode_group", torch.from_numpy(groups), persistent=False)
        else:
            self.register_buffer("frame_edge", torch.zeros(0, dtype=torch.long), persistent=False)
            self.register_buffer("frame_episode", torch.zeros(0, dtype=torch.long), persistent=False)
            self.register_buffer("episode_group", torch.zeros(0, dtype=torch.long), persistent=False)
        self.__dict__["_base"] = None  # not a submodule: the unsteered policy, set by steering
        self.reset()

    # -- skeleton-derived state ------------------------------------------------------------------
    def _setup_skeleton(self, skeleton: Skeleton) -> None:
        self.skeleton = skeleton
        alphabet = skeleton.alphabet
        keys = list(skeleton.feature_keys)
        inputs = self.config.input_features or {}
        # Skeletons of relative / learned features recompute them from the raw keys (skeleton/extract/transform.py).
        from .skeleton.extract.transform import feature_transform  # lazy, as above

        transform = feature_transform(skeleton.meta)
        self.feature_transform = transform
        if not keys:  # older skeletons: the state then env-state inputs, in that order
            keys = [k for k in (OBS_STATE, OBS_ENV_STATE) if k in inputs]
            if not keys:
                raise SkeletonError(
                    "the skeleton names no feature_keys and the config has no observation.state / "
                    "observation.environment_state input to take them from"
                )
            skeleton.feature_keys = keys
        if inputs:
            missing = [k for k in keys if k not in inputs]
            if missing:
                raise SkeletonError(
                    f"the skeleton's feature keys {missing} are not inputs of this policy ({sorted(inputs)}); "
                    "the skeleton was extracted from a dataset with other observations"
                )
            dim = sum(int(np.prod(inputs[k].shape)) for k in keys)
            if transform is not None and dim != transform.in_dim:
                raise SkeletonError(
                    f"the inputs {keys} have {dim} dims in total but the skeleton's feature transform reads "
                    f"{transform.in_dim}"
                )
            if dim != alphabet.dim and transform is None:
                raise SkeletonError(
                    f"the inputs {keys} have {dim} dims in total but the skeleton's alphabet has {alphabet.dim}"
                )
        self.feature_keys = keys
        self.feature_dim = alphabet.dim
        self.action_dim = skeleton.action_dim
        out = self.config.output_features or {}
        if ACTION in out and int(np.prod(out[ACTION].shape)) != self.action_dim:
            raise SkeletonError(
                f"the skeleton's actions have {self.action_dim} dims but the policy outputs {tuple(out[ACTION].shape)}"
            )
        self.tracker = PMMTracker(skeleton)
        tensors = build_list_tensors(skeleton, self.config.max_list_len, self.config.entry_lists)
        tensors["feature_mean"] = torch.tensor(alphabet.mean, dtype=torch.float32)
        tensors["feature_std"] = torch.tensor(alphabet.std, dtype=torch.float32)
        for name, t in tensors.items():
            # Non-persistent: the skeleton (config.json) is the single source of these tensors.
            self.register_buffer(name, t, persistent=False)
        self.num_edges = len(skeleton.pmm.edges)
        self.num_list_episodes = int(tensors["list_episode"].max()) + 1  # list dropout's draw size

    # -- LeRobot API -----------------------------------------------------------------------------
    def get_optim_params(self) -> Any:
        """The parameters the optimiser updates (all learned ones)."""
        return self.parameters()

    def reset(self) -> None:
        """Back to ``q0`` for every env (the batch size is learnt at the next ``select_action``)."""
        self._states: list[int] | None = None
        self._last_edges: list[int] | None = None

    @property
    def current_states(self) -> list[str] | None:
        """The PMM state of each env (``None`` right after ``reset``)."""
        return None if self._states is None else [self.tracker.states[s] for s in self._states]

    def _features(self, batch: dict[str, Tensor]) -> Tensor:
        """The alphabet-normalised feature ``z`` ``[B, D]`` from the raw observations of ``batch``."""
        try:
            parts = [batch[k].reshape(batch[k].shape[0], -1) for k in self.feature_keys]
        except KeyError as e:
            raise KeyError(
                f"restruct needs the observation {e.args[0]!r} (its skeleton's features are {self.feature_keys}); "
                f"the batch has {sorted(batch)}"
            ) from None
        x = parts[0] if len(parts) == 1 else torch.cat(parts, dim=-1)
        if self.feature_transform is not None:
            x = self.feature_transform(x)
        return (x.to(self.feature_mean.dtype) - self.feature_mean) / self.feature_std

    def _check_controller_state_keys(self) -> list[str]:
        # That they are state inputs of the dataset is checked by config.validate_features().
        keys = list(self.config.controller_state_keys)
        shared = [k for k in keys if k in self.feature_keys]
        if shared:
            raise ValueError(
                f"controller_state_keys {shared} are already the skeleton's features ({self.feature_keys}), "
                "which the controller sees anyway; list only other observations"
            )
        return keys

    def _context(self, batch: dict[str, Tensor]) -> Tensor | None:
        """What the controller sees beyond the skeleton's features ``[B, C]``: the image embedding and the
        embedding of ``controller_state_keys`` (concatenated), or ``None`` when there is neither."""
        parts = []
        if self.image_keys:
            imgs = [batch[k] for k in self.image_keys]
            n, b = len(imgs), imgs[0].shape[0]
            emb = self.image_encoder(torch.cat(imgs, dim=0))
            parts.append(emb.reshape(n, b, -1).transpose(0, 1).reshape(b, -1))
        if self.context_keys:
            try:
                x = torch.cat([batch[k].reshape(batch[k].shape[0], -1) for k in self.context_keys], dim=-1)
            except KeyError as e:
                raise KeyError(
                    f"restruct needs the observation {e.args[0]!r} (its controller_state_keys are "
                    f"{self.context_keys}); the batch has {sorted(batch)}"
                ) from None
            x = (x.to(self.context_mean.dtype) - self.context_mean) / self.context_std
            parts.append(self.context_encoder(x))
        if not parts:
            return None
        return parts[0] if len(parts) == 1 else torch.cat(parts, dim=-1)

    def _controller(
        self, z: Tensor, ctx: Tensor | None, edge: Tensor, keep: Tensor | None = None
    ) -> tuple[Tensor, Tensor, Tensor, Tensor, Tensor]:
        """``(a, a_raw, a_prt, lo, hi)`` for normalised features ``z`` ``[B, D]`` under active edges ``edge`` ``[B]``.

        ``ctx`` ``[B, C]`` is the context (``_context``: images, controller-state keys) or ``None``;
        ``keep`` ``[B, L]`` restricts each row's list to some of its items (training's list dropout);
        ``lo``/``hi`` ``[B, A]`` are the clamp range, over the kept items.
        """
        b = z.shape[0]
        h_both = self.state_encoder(torch.cat([z, self.edge_centroid[edge]], dim=0))
        h, h_c = h_both[:b], h_both[b:]
        # The within-cluster offset phi(o_t) - c_t lives in phi's space: the centroid goes through the
        # same state encoder (phi(c_t)), so the offset is zero at the centroid and both terms train phi.
        phi = h if ctx is None else torch.cat([h, ctx], dim=-1)
        if self.config.use_attention_clamp:
            acts, mask = self.list_actions[edge], self.list_mask[edge] if keep is None else keep
            logits = self._attention_logits(z, phi, edge, acts)
            w = torch.softmax(logits.masked_fill(~mask, float("-inf")), dim=-1)
            a_prt = torch.einsum("bl,bla->ba", w, acts)
        else:  # ablation "w/o Attention + Clamp": the list's mean action, no clamp
            a_prt = self.list_mean[edge]
        extra = [h - h_c] + ([] if ctx is None else [ctx]) + [a_prt]
        a_raw = a_prt + self.residual(torch.cat(extra, dim=-1))
        if not self.config.use_attention_clamp:
            return a_raw, a_raw, a_prt, a_raw, a_raw
        if keep is None:
            lo, hi = self.list_min[edge], self.list_max[edge]
        else:
            big = torch.finfo(acts.dtype).max
            lo = acts.masked_fill(~keep[..., None], big).amin(1)
            hi = acts.masked_fill(~keep[..., None], -big).amax(1)
        a = torch.maximum(torch.minimum(a_raw, hi), lo)
        return a, a_raw, a_prt, lo, hi

    def _attention_logits(self, z: Tensor, phi: Tensor, edge: Tensor, acts: Tensor) -> Tensor:
        """Attention logits ``[B, L]`` over each row's list (``acts``: the gathered list actions)."""
        cfg = self.config
        if cfg.attention_keys == "distance":
            # sum_d w_d (f_d - z_d)^2 expanded as f^2.w - 2 f.(w z) + z^2.w: two matrix products instead of
            # three elementwise passes over the [B, L, D] items (training step 0.35 -> 0.19 s on peg_insert's
            # 4096-item lists; BENCHMARKS.md, "Controller training speed").
            w = F.softplus(self.metric_raw)
            feats = self.list_features[edge]
            if z.shape[0] < self.num_edges:
                f_sq = (feats * feats) @ w
            else:
                f_sq = ((self.list_features * self.list_features) @ w)[edge]
            cross = torch.bmm(feats, (w * z)[:, :, None]).squeeze(-1)
            dist = f_sq - 2.0 * cross + ((z * z) @ w)[:, None]
            return -dist / cfg.attention_temperature
        with_action = cfg.attention_keys == "state_action"
        if z.shape[0] < self.num_edges:  # fewer rows: gather the items first, then project them
            feats = self.list_features[edge]
            keys = self.key(torch.cat([feats, acts], dim=-1) if with_action else feats)
        else:  # project every list once, then gather
            feats = self.list_features
            keys = self.key(torch.cat([feats, self.list_actions], dim=-1) if with_action else feats)[edge]
        q = self.query(phi)
        return torch.einsum("bd,bld->bl", q, keys) / (math.sqrt(q.shape[-1]) * cfg.attention_temperature)

    def _list_dropout(self, edge: Tensor, idx: Tensor) -> Tensor | None:
        """Training's item mask ``[B, L]`` (``None``: whole lists).

        With ``list_leave_one_out`` the frame's own demonstration is left out of its list (a rollout
        is never in the lists it attends over, so the controller must not learn to copy its own
        frame); each other demonstration is dropped with probability ``list_dropout``. A row left
        with no item keeps its whole list.
        """
        cfg = self.config
        p, loo, p_same = cfg.list_dropout, cfg.list_leave_one_out, cfg.list_same_behaviour
        if not self.training or not cfg.use_attention_clamp or self.frame_episode.numel() == 0:
            return None
        if p <= 0 and not loo and p_same <= 0:
            return None
        mask, eps = self.list_mask[edge], self.list_episode[edge]
        own_ep = self.frame_episode[idx]
        own = eps == own_ep[:, None]
        if p > 0:
            kept_ep = torch.rand(edge.shape[0], self.num_list_episodes, device=edge.device) >= p
            keep = kept_ep.gather(1, eps.clamp(min=0)) & mask
        else:
            keep = mask.clone()
        if p_same > 0 and self.episode_group.numel() > 0:
            # Steering's replay keeps the demonstrations of the preferred behaviour: some rows see
            # only the items of their own behaviour group, so the controller learns to follow a
            # list that holds one behaviour instead of choosing one from the state alone.
            groups = self.episode_group
            item_group = torch.where(eps >= 0, groups[eps.clamp(min=0, max=groups.numel() - 1)], -2)
            same = item_group == groups[own_ep.clamp(min=0)][:, None]
            rows = torch.rand(edge.shape[0], 1, device=edge.device) < p_same
            keep = torch.where(rows, keep & same, keep)
        keep = keep & ~own if loo else keep | (own & mask)
        empty = ~keep.any(1)
        return torch.where(empty[:, None], mask, keep)

    def forward(self, batch: dict[str, Tensor]) -> tuple[Tensor, dict[str, float]]:
        """Behaviour-cloning loss on a training batch; each frame's active edge is looked up by its ``index``."""
        if "index" not in batch:
            raise KeyError("restruct's forward needs the dataset's frame 'index' to find each frame's active edge")
        if self.frame_edge.numel() == 0:
            raise RuntimeError(
                "restruct was built without its training dataset (dataset_meta), so it knows no frame's active "
                "edge; build it through lerobot-train / make_policy(cfg, ds_meta=...)"
            )
        idx = batch["index"].reshape(-1).long().to(self.frame_edge.device)
        if int(idx.max()) >= self.frame_edge.numel() or int(idx.min()) < 0:
            raise IndexError(f"frame index out of the training dataset's range 0..{self.frame_edge.numel() - 1}")
        edge = self.frame_edge[idx]
        if bool((edge < 0).any()):
            raise IndexError("some frames of the batch are not in the dataset restruct replayed at construction")
        z = self._features(batch)
        a, a_raw, a_prt, lo, hi = self._controller(z, self._context(batch), edge, self._list_dropout(edge, idx))
        target = batch[ACTION].reshape(a.shape).to(a.dtype)
        dist = F.mse_loss if self.config.loss == "mse" else F.l1_loss
        if self.config.use_attention_clamp:
            # The clamped action can only reach the list's range, so a_raw is trained towards the demo
            # action projected onto that range. (A straight-through clamp on the raw target diverges: for
            # demo actions outside the range it pushes a_raw outwards forever without changing the output.)
            goal = torch.maximum(torch.minimum(target, hi), lo)
            loss_act = dist(a_raw, goal)
        else:
            loss_act = dist(a_raw, target)
        loss_prt = dist(a_prt, target)
        loss = loss_act + self.config.prototype_loss_weight * loss_prt
        with torch.no_grad():
            mse = F.mse_loss(a, target).item()
            mse_prt = F.mse_loss(a_prt, target).item()
        return loss, {"loss": float(loss.item()), "mse": mse, "mse_prt": mse_prt}

    def _active_edges(self, z: Tensor) -> Tensor:
        """Advance every env's PMM state by one step and return the active edge ids ``[B]``."""
        b = z.shape[0]
        if self._states is not None and len(self._states) != b:
            # Restarting the tracker at q0 here would silently forget where every env is in its task.
            raise RuntimeError(
                f"the batch size changed from {len(self._states)} to {b} during an episode; restruct tracks each "
                "env's skeleton state, so call policy.reset() when starting new episodes with another batch size"
            )
        if self._states is None:
            self._states = [self.tracker.initial] * b
            self._last_edges = [NO_EDGE] * b
        assert self._last_edges is not None
        z_np = z.detach().to("cpu", torch.float32).numpy()
        edges = self._last_edges
        keep_previous = self.config.dead_end_edge == "previous"
        for i in range(b):
            e, self._states[i] = self.tracker.step(self._states[i], z_np[i])
            if e == NO_EDGE:  # a state without outgoing edges holds the last edge
                continue
            if keep_previous and edges[i] != NO_EDGE and self.tracker.is_dead_end(self._states[i]):
                continue  # entered a goal state early: keep the edge that leads there (see the config)
            edges[i] = e
        return torch.tensor(edges, dtype=torch.long, device=z.device)

    @torch.no_grad()
    def predict_action_chunk(self, batch: dict[str, Tensor], **kwargs: Any) -> Tensor:
        """One action per env as a chunk of length 1: ``[B, 1, A]`` (advances the PMM state)."""
        return self.select_action(batch)[:, None]

    def _check_batch(self, batch: Any) -> None:
        """Refuse an observation batch the controller would misread: not tensors, no batch dim, NaN or inf."""
        if not isinstance(batch, dict):
            raise TypeError(
                f"select_action takes a dict of observation tensors (e.g. {{'observation.state': tensor[B, D]}}), "
                f"got {type(batch).__name__}"
            )
        for key in [*self.feature_keys, *self.context_keys]:
            value = batch.get(key)
            if value is None:
                continue  # _features / _context name the missing key
            if not isinstance(value, Tensor):
                raise TypeError(
                    f"observation {key!r} must be a torch tensor of shape [batch, ...], got {type(value).__name__}; "
                    "convert it with torch.as_tensor(x, dtype=torch.float32) (LeRobot's preprocessor does)"
                )
            if value.dim() < 2:
                raise ValueError(
                    f"observation {key!r} has shape {tuple(value.shape)}, without a batch dimension; restruct takes "
                    f"[batch, ...] (one row per env): pass x[None] for a single env"
                )
            if not bool(torch.isfinite(value).all()):
                bad = (~torch.isfinite(value.reshape(value.shape[0], -1))).any(1).nonzero().flatten().tolist()
                raise ValueError(
                    f"observation {key!r} holds NaN or infinite values (batch rows {bad}); the skeleton cannot "
                    "assign a symbol to them and the actions would be NaN. Check the env or sensor that produced them"
                )
        expected = {k: int(np.prod(self.config.input_features[k].shape)) for k in (self.config.input_features or {})}
        for key in [*self.feature_keys, *self.context_keys]:
            value = batch.get(key)
            if isinstance(value, Tensor) and key in expected and int(np.prod(value.shape[1:])) != expected[key]:
                raise ValueError(
                    f"observation {key!r} has shape {tuple(value.shape)}, but this policy was trained on "
                    f"{tuple(self.config.input_features[key].shape)} per env; is it the policy for this task?"
                )

    @torch.no_grad()
    def select_action(self, batch: dict[str, Tensor], **kwargs: Any) -> Tensor:
        """Track each env's PMM state, pick the active edge, and return the clamped action ``[B, A]``."""
        self._check_batch(batch)
        z = self._features(batch)
        edge = self._active_edges(z)
        return self._controller(z, self._context(batch), edge)[0]

    # -- skeleton swaps and steering --------------------------------------------------------------
    def with_skeleton(self, skeleton: Skeleton, keep_base: bool = True) -> RestructPolicy:
        """A new policy with ``skeleton`` and a deep copy of this policy's parameters (bit-identical).

        Args:
            skeleton: the new (e.g. steered) skeleton; its feature dimension and action dimension
                must match this policy's. The new policy keeps this object (its JSON goes into the
                new config): do not modify it afterwards.
            keep_base: remember this policy's base (``unsteer()`` returns it).
        """
        skeleton.validate()
        if skeleton.alphabet.dim != self.feature_dim or skeleton.action_dim != self.action_dim:
            raise SkeletonError(
                f"the new skeleton has features of {skeleton.alphabet.dim} dims and actions of "
                f"{skeleton.action_dim}; this policy needs {self.feature_dim} and {self.action_dim}"
            )
        # The old skeleton JSON is replaced below: leave it out of the deep copy (memo maps it to None),
        # which is most of the time of a copy (steering latency).
        memo = {id(self.config.skeleton): None}
        if self.config.base_skeleton is not None:
            memo[id(self.config.base_skeleton)] = None
        config = copy.deepcopy(self.config, memo)
        config.skeleton = skeleton.to_json()
        config.skeleton_path = None
        # The unsteered skeleton travels in the steered checkpoint's config.json, so unsteer() works after
        # loading it (shared read-only with this policy's config: configs are never mutated in place).
        config.base_skeleton = (self.config.base_skeleton or self.config.skeleton) if keep_base else None
        new = type(self)(config, skeleton=skeleton)
        # strict: the parameters do not depend on the skeleton, so every key must match exactly.
        new.load_state_dict({k: v.detach().clone() for k, v in self.state_dict().items()}, strict=True)
        device = next(self.parameters()).device
        new.to(device)
        new.train(self.training)
        if keep_base:
            new.__dict__["_base"] = self.__dict__.get("_base") or self
        return new

    # What steering computed for this policy; set by the steering layer on the copy it returns.
    _steer_result: SteerResult | None = None

    def steer(self, preference: Any, options: SteerOptions | None = None, **overrides: Any) -> RestructPolicy:
        """A steered copy of this policy for ``preference`` (LTLf over clusters or task labels, or natural language).

        ``options`` holds the steering settings (``lerobot_restruct.steering.SteerOptions``); keyword ``overrides``
        of its fields (``vocabulary="clusters"``, ``replay="compositional"``, ...) apply on top, and an unknown
        keyword raises ``TypeError``. This policy is unchanged; ``steered.unsteer()`` returns it.
        """
        from . import steering  # lazy: steering is an upper layer

        return steering.steer_policy(self, preference, options, **overrides)

    @property
    def steer_result(self) -> SteerResult | None:
        """What steering computed for this policy (formula, DFA, replay, timings); ``None`` unless it was steered here.

        A steered policy loaded from a checkpoint has none (its ``steering.json`` records the same).
        """
        return self._steer_result

    def unsteer(self) -> RestructPolicy:
        """The base (unsteered) policy this one was steered from, or itself when it is not steered.

        A steered policy loaded from a checkpoint has no base object; its config's ``base_skeleton`` rebuilds
        the base (same weights, the unsteered skeleton).
        """
        base = self.__dict__.get("_base")
        if base is not None:
            return base
        if self.config.base_skeleton is None:
            return self
        sk = _skeleton_from_json(self.config.base_skeleton, where="the policy config (config.json 'base_skeleton')")
        base = self.with_skeleton(sk, keep_base=False)
        self.__dict__["_base"] = base
        return base
