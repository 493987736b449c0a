"""The low-level controller of the ``restruct`` policy (paper, section 3.3, eq. "lowlevel")::

    a_prt = SoftAttn(phi(o_t), a_list)                 # over the active edge's action list
    a_raw = a_prt + MLP(phi(o_t) - phi(c_t), a_prt)
    a     = Clamp(a_raw, a_list)                       # per-dimension [min, max] of the list

``RestructController`` holds the learned parameters (encoders, attention, residual MLP) and, in
non-persistent buffers, everything it derives from the skeleton (padded lists, ranges, centroids, the
alphabet's normalisation) and from the training dataset (each frame's active edge). So its weights do
not depend on the skeleton: a steered policy has bit-identical ones. Which edge is active is the
policy's business (``RestructPolicy`` tracks the PMM); the controller maps ``(z_t, edge)`` to an action.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
import torch
import torch.nn.functional as F  # noqa: N812  (the usual torch alias)
from torch import Tensor, nn

from .configuration_restruct import EntryLists, RestructConfig
from .skeleton import Skeleton, SkeletonError
from .skeleton.episodes import trajectory_behaviour_groups


def build_list_tensors(skeleton: Skeleton, max_len: int, entry_lists: EntryLists = "own") -> dict[str, Tensor]:
    """Pad every edge's action list: actions ``[E, L, A]``, features ``[E, L, D]``, mask ``[E, L]``,
    source episodes and frames ``[E, L]`` (-1 on padding), the behaviour group of each item's demonstration
    ``[E, L]`` (``trajectory_behaviour_groups``; -1 on padding and for an episode no trajectory holds),
    ranges ``[E, A]``, means ``[E, A]``, and the centroid of each edge's base cluster ``[E, D]``
    (``Skeleton.controller_centroid``). ``D`` is the controller's feature width (``Skeleton.controller_dim``).

    An edge with an empty list (edges seen only in non-representative episodes) borrows the
    union of the lists of the edges with the same symbol, else of the edges leaving the same
    state, else every action: the controller always has a non-empty candidate pool.

    With ``entry_lists="with_loop"`` an edge ``q --c--> q'`` into a state that stays on ``c``
    (``q' --c--> q'``) also holds that self-loop's items: the entry edge holds one frame per
    demonstration, the first of the phase, and a rollout enters the phase at other times.
    """
    pmm = skeleton.pmm
    dim, a_dim = skeleton.controller_dim, skeleton.action_dim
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
    frames = np.full((n_e, n_l), -1, np.int64)
    groups = np.full((n_e, n_l), -1, np.int64)
    group_of = trajectory_behaviour_groups(skeleton.trajectories)
    cents = np.zeros((n_e, dim), np.float32)
    for i, (e, items) in enumerate(lists):
        # The base cluster's centroid (in the controller's features), also for a sub-cluster of a steered
        # skeleton: the residual was trained on offsets from it, and a label split (c1 -> c1_1, c1_2) must not
        # move the controller's input.
        cent = np.asarray(skeleton.controller_centroid(e.symbol), np.float32)
        cents[i] = cent
        for j, it in enumerate(items):
            acts[i, j] = it.action
            feats[i, j] = it.feature if it.feature is not None and len(it.feature) == dim else cent
            mask[i, j] = True
            episodes[i, j] = it.episode
            frames[i, j] = it.frame
            groups[i, j] = group_of.get(int(it.episode), -1)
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
        "list_frame": torch.from_numpy(frames),  # where each item came from: for traces, not for training
        "list_group": torch.from_numpy(groups),
        "edge_centroid": torch.from_numpy(cents),
    }


# ---------------------------------------------------------------------------------------------
# Networks
# ---------------------------------------------------------------------------------------------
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


class RestructController(nn.Module):
    """phi (state MLP and camera CNN), SoftAttn over the active edge's list, the residual MLP and the clamp.

    Args:
        config: the policy config (widths, attention, list dropout, loss).
        skeleton: the skeleton whose action lists the controller attends over.
        feature_keys: the observation keys of the skeleton's features, concatenated in this order.
        image_keys: the camera inputs fed through the CNN (empty: none).
        image_channels: the cameras' channel count (with ``image_keys``).
        feature_transform: the skeleton's relative / learned feature map from the raw keys, or its image
            encoder from the camera tensor (``skeleton.extract.transform.feature_transform``), or ``None``
            for plain state features: the alphabet's features, which the policy's tracker reads. The
            controller reads its own (``skeleton.meta["controller"]``) where the skeleton has them.
        frame_edge: training dataset frame ``index`` -> active edge id (``-1``: unknown), or ``None`` when
            the controller is not built for training.
        frame_episode: frame ``index`` -> episode index (``-1``: unknown), with ``frame_edge``.
        episode_group: episode index -> behaviour group (``list_same_behaviour``), or ``None``.
    """

    def __init__(
        self,
        config: RestructConfig,
        skeleton: Skeleton,
        feature_keys: Sequence[str],
        image_keys: Sequence[str] = (),
        image_channels: int = 3,
        feature_transform: nn.Module | None = None,
        frame_edge: np.ndarray | None = None,
        frame_episode: np.ndarray | None = None,
        episode_group: np.ndarray | None = None,
    ) -> None:
        super().__init__()
        self.config = config
        self.feature_keys = list(feature_keys)
        self.feature_transform = feature_transform
        self.image_keys = list(image_keys)
        cfg = config
        d, a = skeleton.controller_dim, skeleton.action_dim
        self.state_encoder = _mlp(d, cfg.encoder_hidden_dims, cfg.embed_dim, cfg.dropout)
        ctx_dim = 0  # the camera embedding's width (context)
        if self.image_keys:
            self.image_encoder = SmallCNN(image_channels, cfg.image_channels, cfg.image_embed_dim)
            ctx_dim = cfg.image_embed_dim * len(self.image_keys)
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

        tensors = build_list_tensors(skeleton, cfg.max_list_len, cfg.entry_lists)
        tensors["feature_mean"] = torch.tensor(skeleton.alphabet.mean, dtype=torch.float32)
        tensors["feature_std"] = torch.tensor(skeleton.alphabet.std, dtype=torch.float32)
        # The controller's own features (extraction.controller_features): map and z-score; the alphabet's otherwise.
        ctrl = skeleton.meta.get("controller")
        self.own_features = ctrl is not None
        self.control_with_alphabet = bool(ctrl is not None and ctrl.get("with_alphabet"))
        self.control_transform = None
        if ctrl is not None:
            from .skeleton.extract.features import RelativeFeatureMap
            from .skeleton.extract.transform import FeatureTransform

            if ctrl.get("feature_map") is not None:
                self.control_transform = FeatureTransform(RelativeFeatureMap.from_dict(ctrl["feature_map"]), None)
            mean, std = skeleton.controller_normalisation()
            tensors["control_mean"] = torch.tensor(mean, dtype=torch.float32)
            tensors["control_std"] = torch.tensor(std, dtype=torch.float32)
        no_rows = np.zeros(0, dtype=np.int64)
        tensors["frame_edge"] = torch.from_numpy(no_rows if frame_edge is None else frame_edge)
        tensors["frame_episode"] = torch.from_numpy(no_rows if frame_episode is None else frame_episode)
        tensors["episode_group"] = torch.from_numpy(no_rows if episode_group is None else episode_group)
        for name, t in tensors.items():
            # Non-persistent: the skeleton (config.json) and the dataset are the single source of these tensors.
            self.register_buffer(name, t, persistent=False)
        self.num_edges = len(skeleton.pmm.edges)
        self.num_list_episodes = int(tensors["list_episode"].max()) + 1  # list dropout's draw size
        self.num_list_groups = int(tensors["list_group"].max()) + 2  # attention_commit's groups, 0: no group

    def control_features(self, batch: dict[str, Tensor], z: Tensor | None = None) -> Tensor:
        """The controller's normalised features ``[B, D]``: its own (``skeleton.meta["controller"]``) from the raw
        observations of ``batch``, else the alphabet's (``z`` when the caller has them, else ``features``)."""
        if not self.own_features:
            return self.features(batch) if z is None else z
        raw = self._flat(self._values(batch))
        x = raw if self.control_transform is None else self.control_transform(raw)
        if self.control_with_alphabet:  # "alphabet+relative": the alphabet's raw features first
            a = raw if self.feature_transform is None else self.feature_transform(raw)
            x = torch.cat([a.to(x.dtype), x], dim=-1)
        return (x.to(self.control_mean.dtype) - self.control_mean) / self.control_std

    def _values(self, batch: dict[str, Tensor]) -> list[Tensor]:
        """The skeleton's feature keys of ``batch``, in order; a missing key is named with what the batch has."""
        try:
            return [batch[k] for k in self.feature_keys]
        except KeyError as e:
            raise KeyError(
                f"restruct needs the observation {e.args[0]!r} (its skeleton's features are {self.feature_keys}); "
                f"the batch has {sorted(batch)}"
            ) from None

    @staticmethod
    def _flat(values: list[Tensor]) -> Tensor:
        """``values`` flattened per row and concatenated ``[B, raw_dim]``."""
        parts = [v.reshape(v.shape[0], -1) for v in values]
        return parts[0] if len(parts) == 1 else torch.cat(parts, dim=-1)

    def features(self, batch: dict[str, Tensor]) -> Tensor:
        """The alphabet-normalised feature ``z`` ``[B, D]`` from the raw observations of ``batch`` (what the
        tracker reads; the controller reads ``control_features``)."""
        values = self._values(batch)
        if getattr(self.feature_transform, "reads_images", False):  # an image skeleton: its camera, unflattened
            x = self.feature_transform(*values)  # (and the joined observation.state, extraction.image.with_state)
        else:
            x = self._flat(values)
            if self.feature_transform is not None:
                x = self.feature_transform(x)
        return (x.to(self.feature_mean.dtype) - self.feature_mean) / self.feature_std

    def context(self, batch: dict[str, Tensor]) -> Tensor | None:
        """The camera embedding ``[B, C]`` (every camera's, concatenated), or ``None`` without cameras."""
        if not self.image_keys:
            return None
        imgs = [batch[k] for k in self.image_keys]
        n, b = len(imgs), imgs[0].shape[0]
        emb = self.image_encoder(torch.cat(imgs, dim=0))
        return emb.reshape(n, b, -1).transpose(0, 1).reshape(b, -1)

    def forward(
        self, z: Tensor, ctx: Tensor | None, edge: Tensor, keep: Tensor | None = None
    ) -> tuple[Tensor, Tensor, Tensor, Tensor, Tensor]:
        """``(a, a_raw, a_prt, lo, hi)`` for the controller's normalised features ``z`` ``[B, D]``
        (``control_features``) under active edges ``edge`` ``[B]``.

        ``ctx`` ``[B, C]`` is the camera context (``context``) or ``None``;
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
            logits = self.attention_logits(z, phi, edge, acts)
            if keep is None and self.config.attention_commit and not self.training:
                keep = mask = self.committed_items(logits, mask, edge)
            w = torch.softmax(logits.masked_fill(~mask, float("-inf")), dim=-1)
            a_prt = torch.einsum("bl,bla->ba", w, acts)
        else:  # ablation "w/o Attention + Clamp": the list's mean action, no clamp
            a_prt = self.list_mean[edge]
        extra = [h - h_c] + ([] if ctx is None else [ctx]) + [a_prt]
        a_raw = a_prt + self.residual(torch.cat(extra, dim=-1))
        if not self.config.use_attention_clamp:
            return a_raw, a_raw, a_prt, a_raw, a_raw
        if self.config.clamp_items is not None and not self.training:
            keep = self.attended_items(w, mask)
        if keep is None:
            lo, hi = self.list_min[edge], self.list_max[edge]
        else:
            big = torch.finfo(acts.dtype).max
            lo = acts.masked_fill(~keep[..., None], big).amin(1)
            hi = acts.masked_fill(~keep[..., None], -big).amax(1)
        a = torch.maximum(torch.minimum(a_raw, hi), lo)
        return a, a_raw, a_prt, lo, hi

    def attended_items(self, w: Tensor, mask: Tensor) -> Tensor:
        """The ``clamp_items`` most attended items ``[B, L]`` of each row (attention weights ``w``)."""
        k = min(int(self.config.clamp_items), w.shape[1])
        top = w.masked_fill(~mask, -1.0).topk(k, dim=-1).indices
        return torch.zeros_like(mask).scatter(1, top, True) & mask

    def committed_items(self, logits: Tensor, mask: Tensor, edge: Tensor) -> Tensor:
        """The items ``[B, L]`` of the one behaviour group that holds most of each row's attention weight.

        A list may hold several behaviours at one observation (a fixed scene's first frames look alike in
        both stacking orders); attending over all of them averages the modes (``attention_commit``).
        Items of episodes in no group (-1) count as one group of their own.
        """
        w = torch.softmax(logits.masked_fill(~mask, float("-inf")), dim=-1)
        group = self.list_group[edge] + 1  # 0: no group
        mass = torch.zeros(w.shape[0], self.num_list_groups, dtype=w.dtype, device=w.device)
        mass.scatter_add_(1, group, w)
        return (group == mass.argmax(1, keepdim=True)) & mask

    def attention_logits(self, z: Tensor, phi: Tensor, edge: Tensor, acts: Tensor) -> Tensor:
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

    def list_dropout(self, edge: Tensor, idx: Tensor) -> Tensor | None:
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

    def training_edges(self, batch: dict[str, Tensor]) -> tuple[Tensor, Tensor]:
        """``(edge, idx)`` ``[B]``: each training frame's active edge, looked up by the batch's frame ``index``."""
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
        return edge, idx
