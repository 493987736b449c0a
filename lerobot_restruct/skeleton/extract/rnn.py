"""ENAP's history RNN: symbols + actions -> hidden states that give the PMM states their meaning.

Input per step: ``embedding(symbol) ++ action``; a plain (tanh) RNN. Heads: the next
symbol from the history (cross-entropy) and the action from the history and the current
symbol (MSE; the Mealy output lambda(q, sigma)). A phase-aware contrastive term on
consecutive hidden states, ``d = 1 - cos(h_t, h_t+1)``: ``d`` when the symbol stays the
same, ``relu(margin - d)`` when it changes. Prioritised replay over episodes, Adam with a
cosine schedule. CPU only, deterministic for a seed.
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator, Sequence
from dataclasses import dataclass

import numpy as np
import torch
from torch import nn
from torch.nn import functional as F
from tqdm.auto import tqdm

from .config import ExtractionConfig


class HistoryRNN(nn.Module):
    """The history RNN; ``forward`` returns all hidden states ``H[:, 0..T]`` (``H[:, 0]`` is the learned h0)."""

    def __init__(self, n_symbols: int, action_dim: int, embedding_dim: int = 16, hidden_dim: int = 64) -> None:
        super().__init__()
        self.embed = nn.Embedding(n_symbols, embedding_dim)
        self.rnn = nn.RNN(embedding_dim + action_dim, hidden_dim, nonlinearity="tanh", batch_first=True)
        # A learned initial state instead of zeros: the cosine of a zero vector is undefined, and
        # the initial PMM state must be comparable with the others.
        self.h0 = nn.Parameter(torch.empty(hidden_dim).uniform_(-0.5, 0.5))
        self.symbol_head = nn.Linear(hidden_dim, n_symbols)
        self.action_head = nn.Sequential(
            nn.Linear(hidden_dim + embedding_dim, hidden_dim), nn.Tanh(), nn.Linear(hidden_dim, action_dim)
        )

    def forward(self, symbols: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        """``symbols (B, T)`` long, ``actions (B, T, A)`` -> hidden states ``(B, T + 1, H)``."""
        b = symbols.shape[0]
        x = torch.cat([self.embed(symbols), actions], dim=-1)
        h0 = torch.tanh(self.h0).expand(1, b, -1).contiguous()
        out, _ = self.rnn(x, h0)
        return torch.cat([h0.transpose(0, 1), out], dim=1)

    def losses(
        self, symbols: torch.Tensor, actions: torch.Tensor, mask: torch.Tensor, margin: float
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
        """Per-episode (symbol CE, action MSE, contrastive) means and the hidden states."""
        hs = self(symbols, actions)
        prev = hs[:, :-1]  # history before step t
        m = mask.float()
        denom = m.sum(1).clamp_min(1.0)
        logits = self.symbol_head(prev)
        ce = F.cross_entropy(logits.transpose(1, 2), symbols, reduction="none")
        pred = self.action_head(torch.cat([prev, self.embed(symbols)], dim=-1))
        mse = ((pred - actions) ** 2).mean(-1)
        # Contrastive term between h_t and h_t+1 (after steps t-1 and t): same symbol -> pull together.
        h_a, h_b = hs[:, 1:-1], hs[:, 2:]
        d = 1.0 - F.cosine_similarity(h_a, h_b, dim=-1)
        same = (symbols[:, 1:] == symbols[:, :-1]).float()
        con = same * d + (1.0 - same) * F.relu(margin - d)
        m2 = m[:, 1:] * m[:, :-1]
        con_mean = (con * m2).sum(1) / m2.sum(1).clamp_min(1.0)
        return (ce * m).sum(1) / denom, (mse * m).sum(1) / denom, con_mean, hs


@dataclass
class RNNResult:
    """The trained RNN, the hidden states of every episode (``(T_e + 1, H)`` each) and the loss history."""

    model: HistoryRNN
    hidden: list[np.ndarray]
    losses: list[float]


@contextlib.contextmanager
def torch_settings(seed: int, num_threads: int) -> Iterator[None]:
    """Seed torch, set its thread count and deterministic algorithms; restore them afterwards."""
    old_threads = torch.get_num_threads()
    old_det = torch.are_deterministic_algorithms_enabled()
    torch.set_num_threads(num_threads)
    torch.use_deterministic_algorithms(True)
    try:
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(seed)
            yield
    finally:
        torch.set_num_threads(old_threads)
        torch.use_deterministic_algorithms(old_det)


def _pad(seqs: Sequence[np.ndarray], idx: Sequence[int], dtype: torch.dtype) -> torch.Tensor:
    t = max(len(seqs[i]) for i in idx)
    first = seqs[idx[0]]
    out = np.zeros((len(idx), t, *first.shape[1:]), dtype=first.dtype)
    for row, i in enumerate(idx):
        out[row, : len(seqs[i])] = seqs[i]
    return torch.as_tensor(out, dtype=dtype)


def train_history_rnn(
    symbols: Sequence[np.ndarray],
    actions: Sequence[np.ndarray],
    n_symbols: int,
    config: ExtractionConfig,
    progress: bool = True,
) -> RNNResult:
    """Train the history RNN on all episodes and return every episode's hidden states.

    Args:
        symbols: per episode, ``(T,)`` symbol indices.
        actions: per episode, ``(T, A)`` scaled actions.
        n_symbols: alphabet size.
        config: RNN sizes, loss weights, training length, seed.
    """
    action_dim = actions[0].shape[1]
    lengths = np.asarray([len(s) for s in symbols])
    with torch_settings(config.seed, config.num_threads):
        rng = np.random.default_rng(config.seed)
        model = HistoryRNN(n_symbols, action_dim, config.rnn.embedding_dim, config.rnn.hidden_dim)
        opt = torch.optim.Adam(model.parameters(), lr=config.rnn.lr)
        total = config.rnn.epochs * config.rnn.steps_per_epoch
        sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, T_max=total)
        priority = np.ones(len(symbols))
        history: list[float] = []
        bar = tqdm(range(total), desc="history RNN", disable=not progress, leave=False)
        for _ in bar:
            # Whole episodes (the state depends on the full history) until the batch has enough steps.
            p = priority / priority.sum() if config.rnn.prioritized_replay else None
            perm = rng.choice(len(symbols), size=len(symbols), replace=False, p=p)
            steps = np.cumsum(lengths[perm])
            k = int(np.searchsorted(steps, config.rnn.batch_size)) + 1
            idx = sorted(int(i) for i in perm[: min(k, len(perm))])
            sym = _pad(symbols, idx, torch.long)
            act = _pad(actions, idx, torch.float32)
            mask = torch.arange(sym.shape[1])[None, :] < torch.as_tensor(lengths[idx])[:, None]
            ce, mse, con, _ = model.losses(sym, act, mask, config.rnn.contrastive_margin)
            rnn = config.rnn
            per_ep = rnn.symbol_loss_weight * ce + rnn.action_loss_weight * mse + rnn.contrastive_weight * con
            loss = per_ep.mean()
            opt.zero_grad()
            loss.backward()
            nn.utils.clip_grad_norm_(model.parameters(), 1.0)
            opt.step()
            sched.step()
            priority[idx] = per_ep.detach().numpy().astype(np.float64) + 1e-3
            history.append(float(loss.detach()))
            bar.set_postfix(loss=f"{history[-1]:.3f}")
        model.eval()
        hidden: list[np.ndarray] = []
        with torch.no_grad():
            for start in range(0, len(symbols), 64):
                idx = list(range(start, min(start + 64, len(symbols))))
                hs = model(_pad(symbols, idx, torch.long), _pad(actions, idx, torch.float32)).numpy()
                hidden.extend(hs[row, : lengths[i] + 1].astype(np.float32) for row, i in enumerate(idx))
    return RNNResult(model, hidden, history)
