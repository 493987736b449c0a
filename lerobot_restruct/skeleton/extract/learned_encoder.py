"""ENAP-style learned state encoder for the alphabet, trained on the demonstrations without labels.

The encoder is a small MLP from a frame's (z-scored) observation to a unit vector ``e``. Three
self-supervised terms train it, so that frames of one phase land together whatever the scene:

* temporal contrastive (InfoNCE): an anchor frame's positive is a frame at most ``encoder.window``
  steps away in the same episode; its negatives are frames of the same episode at least
  ``encoder.far_fraction`` of the episode away. Only frames of the *same* episode are pushed apart,
  so the same phase of two different scenes is never a negative;
* progress: a linear head predicts the frame's normalised time ``t / (T - 1)`` from ``e``;
* action: a head predicts the demonstrated action from ``e`` (what the robot does defines the phase).

The progress and action terms are shared across episodes; they are what pulls the same phase of
different scenes onto the same place. CPU, deterministic for a seed (``torch_settings``).
"""

from __future__ import annotations

import base64
import time
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
from safetensors.torch import load as st_load
from safetensors.torch import save as st_save
from torch import nn
from torch.nn import functional as F
from tqdm.auto import tqdm

from ..pmm import SkeletonError
from .config import ExtractionConfig
from .rnn import torch_settings

ENCODER_FORMAT = "restruct-state-encoder-v1"


class StateEncoder(nn.Module):
    """MLP ``x -> e`` (unit vector of ``out_dim``) with a progress head and an action head."""

    def __init__(self, in_dim: int, action_dim: int, hidden_dim: int = 64, out_dim: int = 8) -> None:
        super().__init__()
        self.in_dim, self.action_dim, self.hidden_dim, self.out_dim = in_dim, action_dim, hidden_dim, out_dim
        self.body = nn.Sequential(
            nn.Linear(in_dim, hidden_dim), nn.SiLU(), nn.Linear(hidden_dim, hidden_dim), nn.SiLU(),
            nn.Linear(hidden_dim, out_dim),
        )
        self.progress_head = nn.Linear(out_dim, 1)
        self.action_head = nn.Sequential(nn.Linear(out_dim, hidden_dim), nn.SiLU(), nn.Linear(hidden_dim, action_dim))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """``x (N, in_dim)`` -> unit embeddings ``(N, out_dim)``."""
        return F.normalize(self.body(x), dim=-1)


@dataclass
class EncoderResult:
    """The trained encoder's output.

    Attributes:
        features: ``(N, out_dim)`` embedding of every frame, in input order.
        state: JSON-able encoder state (``encoder_state``), stored in ``skeleton.meta["state_encoder"]``.
        losses: mean total loss per logged chunk of steps.
        seconds: training time.
    """

    features: np.ndarray
    state: dict[str, Any]
    losses: list[float]
    seconds: float


def _sample_pairs(
    starts: np.ndarray, lengths: np.ndarray, rows: np.ndarray, window: int, far: np.ndarray, k: int,
    rng: np.random.Generator,
) -> tuple[np.ndarray, np.ndarray]:
    """For anchor rows, one positive row (within ``window`` steps) and ``k`` far negatives (same episode)."""
    s, n = starts[rows], lengths[rows]
    t = rows - s
    step = rng.integers(1, window + 1, size=len(rows)) * rng.choice([-1, 1], size=len(rows))
    pos = s + np.clip(t + step, 0, n - 1)
    # Negatives: a uniform frame of the same episode outside [t - far, t + far]; the allowed frames
    # are [0, t - far] and [t + far, n - 1], drawn by one uniform number over their total length.
    left = np.maximum(t - far[rows] + 1, 0)
    right = np.maximum(n - (t + far[rows]), 0)
    total = np.maximum(left + right, 1)
    u = (rng.random((len(rows), k)) * total[:, None]).astype(np.int64)
    neg_t = np.where(u < left[:, None], u, t[:, None] + far[rows][:, None] + (u - left[:, None]))
    neg_t = np.clip(neg_t, 0, n[:, None] - 1)
    return pos, s[:, None] + neg_t


def train_state_encoder(
    inputs: Sequence[np.ndarray],
    actions: Sequence[np.ndarray],
    config: ExtractionConfig,
    progress: bool = True,
) -> EncoderResult:
    """Train the encoder on per-episode inputs ``(T_i, D)`` and actions ``(T_i, A)``; embed every frame.

    The inputs are z-scored over all frames inside (the mean and std are part of the encoder state).
    """
    if len(inputs) != len(actions) or not inputs:
        raise SkeletonError(f"the learned encoder needs as many action sequences as inputs ({len(inputs)}), "
                            f"got {len(actions)}")
    lengths_ep = np.asarray([len(x) for x in inputs], dtype=np.int64)
    if (lengths_ep < 2).any():
        raise SkeletonError("the learned encoder needs episodes of at least 2 frames (its positives are neighbours)")
    x = np.concatenate(inputs).astype(np.float64)
    a = np.concatenate(actions).astype(np.float32)
    mean, std = x.mean(0), np.maximum(x.std(0), config.std_floor)
    xz = ((x - mean) / std).astype(np.float32)
    starts_ep = np.concatenate([[0], np.cumsum(lengths_ep)[:-1]])
    starts = np.repeat(starts_ep, lengths_ep)
    lengths = np.repeat(lengths_ep, lengths_ep)
    progress_target = ((np.arange(len(x)) - starts) / np.maximum(lengths - 1, 1)).astype(np.float32)
    far = np.maximum(config.encoder.window + 1, np.ceil(config.encoder.far_fraction * lengths)).astype(np.int64)
    t0 = time.perf_counter()
    rng = np.random.default_rng(config.seed)
    losses: list[float] = []
    with torch_settings(config.seed, config.num_threads):
        model = StateEncoder(x.shape[1], a.shape[1], config.encoder.hidden_dim, config.encoder.dim)
        opt = torch.optim.Adam(model.parameters(), lr=config.encoder.lr)
        sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, T_max=config.encoder.steps)
        xt, at, pt = torch.from_numpy(xz), torch.from_numpy(a), torch.from_numpy(progress_target)
        k = config.encoder.negatives
        bar = tqdm(range(config.encoder.steps), desc="state encoder", disable=not progress, leave=False)
        chunk: list[float] = []
        for step in bar:
            rows = rng.integers(0, len(x), size=config.encoder.batch_size)
            pos, neg = _sample_pairs(starts, lengths, rows, config.encoder.window, far, k, rng)
            idx = torch.from_numpy(np.concatenate([rows, pos, neg.reshape(-1)]))
            e = model(xt[idx])
            b = len(rows)
            ea, ep, en = e[:b], e[b : 2 * b], e[2 * b :].reshape(b, k, -1)
            logits = torch.cat([(ea * ep).sum(-1, keepdim=True), torch.einsum("bd,bkd->bk", ea, en)], dim=1)
            nce = F.cross_entropy(logits / config.encoder.temperature, torch.zeros(b, dtype=torch.long))
            anchors = torch.from_numpy(rows)
            prog = F.mse_loss(torch.sigmoid(model.progress_head(ea)).squeeze(-1), pt[anchors])
            act = F.mse_loss(model.action_head(ea), at[anchors])
            loss = (config.encoder.contrastive_weight * nce + config.encoder.progress_weight * prog
                    + config.encoder.action_weight * act)
            opt.zero_grad()
            loss.backward()
            opt.step()
            sched.step()
            chunk.append(float(loss.detach()))
            if len(chunk) == 100 or step == config.encoder.steps - 1:
                losses.append(float(np.mean(chunk)))
                bar.set_postfix(loss=f"{losses[-1]:.3f}")
                chunk = []
        model.eval()
        with torch.no_grad():
            feats = torch.cat([model(xt[i : i + 4096]) for i in range(0, len(xt), 4096)]).numpy()
    state = encoder_state(model, mean, std)
    return EncoderResult(feats.astype(np.float32), state, losses, time.perf_counter() - t0)


def encoder_state(model: StateEncoder, mean: np.ndarray, std: np.ndarray) -> dict[str, Any]:
    """JSON-able form: sizes, the input z-score, base64 safetensors of the weights."""
    tensors = {k: v.detach().contiguous() for k, v in model.state_dict().items()}
    return {
        "format": ENCODER_FORMAT,
        "in_dim": model.in_dim,
        "action_dim": model.action_dim,
        "hidden_dim": model.hidden_dim,
        "out_dim": model.out_dim,
        "input_mean": mean.astype(float).tolist(),
        "input_std": std.astype(float).tolist(),
        "weights_safetensors_b64": base64.b64encode(st_save(tensors)).decode("ascii"),
    }


class StateFeaturizer:
    """Raw encoder inputs ``(N, in_dim)`` -> embeddings, as at extraction (rebuilt by ``load_state_featurizer``)."""

    def __init__(self, model: StateEncoder, mean: np.ndarray, std: np.ndarray) -> None:
        self.model, self.mean, self.std = model.eval(), mean, std

    def __call__(self, x: np.ndarray) -> np.ndarray:
        x = np.asarray(x, dtype=np.float64)
        if x.ndim != 2 or x.shape[1] != self.model.in_dim:
            raise SkeletonError(f"the state encoder takes rows of {self.model.in_dim} values, got shape {x.shape}")
        with torch.no_grad():
            return self.model(torch.from_numpy(((x - self.mean) / self.std).astype(np.float32))).numpy()


def load_state_featurizer(state: dict[str, Any]) -> StateFeaturizer:
    """Rebuild the featurizer from ``encoder_state`` output (e.g. ``skeleton.meta["state_encoder"]``)."""
    if not isinstance(state, dict) or state.get("format") != ENCODER_FORMAT:
        raise SkeletonError(f"not a state encoder of format {ENCODER_FORMAT!r}; pass skeleton.meta['state_encoder']")
    model = StateEncoder(int(state["in_dim"]), int(state["action_dim"]), int(state["hidden_dim"]),
                         int(state["out_dim"]))
    model.load_state_dict(st_load(base64.b64decode(state["weights_safetensors_b64"])))
    mean = np.asarray(state["input_mean"], dtype=np.float64)
    std = np.asarray(state["input_std"], dtype=np.float64)
    return StateFeaturizer(model, mean, std)
