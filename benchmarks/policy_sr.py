"""Base success rate of restruct checkpoints vs a plain MLP trained by behaviour cloning on the same demos.

Usage:
    python benchmarks/policy_sr.py --task stack_cube --dataset DIR [--policy-path CKPT ...]
        [--mlp-steps 3000] [--episodes 50] [--seeds 0,1,2]

Every policy is rolled out by the project's evaluator (``lerobot_restruct.evaluate``) on the same
seeded episodes. The MLP baseline (state -> action, z-scored inputs, 2 x 256 ReLU, MSE) is the
plain behaviour-cloning policy that averages the demonstrated modes; LeRobot ships no such
policy, so it is defined here. Prints a table of SR per seed and the mean.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn
from tqdm import tqdm

from lerobot_restruct.evaluate import evaluate

KEYS = ["observation.state", "observation.environment_state"]


class MLPPolicy(nn.Module):
    """Plain behaviour cloning: an MLP from the z-scored state to the action (no structure, no modes)."""

    def __init__(self, mean: np.ndarray, std: np.ndarray, a_dim: int, hidden: int = 256) -> None:
        super().__init__()
        self.register_buffer("mean", torch.from_numpy(mean.astype(np.float32)))
        self.register_buffer("std", torch.from_numpy(std.astype(np.float32)))
        d = len(mean)
        self.net = nn.Sequential(nn.Linear(d, hidden), nn.ReLU(), nn.Linear(hidden, hidden), nn.ReLU(),
                                 nn.Linear(hidden, a_dim))
        self.config = type("Cfg", (), {"input_features": {k: None for k in KEYS}})()

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.net((x - self.mean) / self.std)

    def reset(self) -> None:
        """Stateless."""

    def select_action(self, batch: dict[str, torch.Tensor]) -> torch.Tensor:
        return self(torch.cat([batch[k].float() for k in KEYS], dim=-1))


def _read(root: str) -> tuple[np.ndarray, np.ndarray]:
    import pyarrow.compute as pc
    import pyarrow.parquet as pq

    xs, ys = [], []
    for f in sorted(Path(root).glob("data/*/*.parquet")):
        t = pq.read_table(f, columns=[*KEYS, "action"])
        cols = [pc.list_flatten(t.column(k)).to_numpy().reshape(len(t), -1) for k in [*KEYS, "action"]]
        xs.append(np.concatenate(cols[:-1], 1))
        ys.append(cols[-1])
    return np.concatenate(xs).astype(np.float32), np.concatenate(ys).astype(np.float32)


def train_mlp(root: str, steps: int, batch: int = 256, seed: int = 0) -> MLPPolicy:
    x, y = _read(root)
    torch.manual_seed(seed)
    pol = MLPPolicy(x.mean(0), np.maximum(x.std(0), 1e-6), y.shape[1])
    opt = torch.optim.AdamW(pol.parameters(), lr=1e-3, weight_decay=1e-4)
    sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, steps)
    xt, yt = torch.from_numpy(x), torch.from_numpy(y)
    gen = torch.Generator().manual_seed(seed)
    for _ in tqdm(range(steps), desc="train MLP-BC", leave=False):
        idx = torch.randint(0, len(xt), (batch,), generator=gen)
        loss = nn.functional.mse_loss(pol(xt[idx]), yt[idx])
        opt.zero_grad()
        loss.backward()
        opt.step()
        sched.step()
    return pol.eval()


def _identity(x: Any) -> Any:
    return x


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--task", required=True)
    ap.add_argument("--dataset", default=None, help="dataset root (needed for the MLP baseline)")
    ap.add_argument("--policy-path", action="append", default=[], help="restruct checkpoint(s) to evaluate")
    ap.add_argument("--mlp-steps", type=int, default=3000, help="0 = no MLP baseline")
    ap.add_argument("--episodes", type=int, default=50)
    ap.add_argument("--seeds", default="0,1,2")
    ap.add_argument("--batch-size", type=int, default=10)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--preference", default=None,
                    help="also report SRP of this named preference (with a base policy: the share of one mode)")
    args = ap.parse_args(argv)
    torch.set_num_threads(args.threads)
    seeds = [int(s) for s in args.seeds.split(",")]
    rows = []
    for path in args.policy_path:
        t = time.perf_counter()
        r = evaluate(path, args.task, args.preference, episodes=args.episodes, seeds=seeds, batch_size=args.batch_size)
        rows.append((f"restruct {path}", r.sr_per_seed, r.sr, r.srp, r.episodes, time.perf_counter() - t))
    if args.mlp_steps > 0 and args.dataset:
        t = time.perf_counter()
        mlp = train_mlp(args.dataset, args.mlp_steps)
        train_s = time.perf_counter() - t
        r = evaluate("mlp-bc", args.task, args.preference, episodes=args.episodes, seeds=seeds,
                     batch_size=args.batch_size, policy=(mlp, _identity, _identity))
        rows.append((f"MLP-BC ({args.mlp_steps} steps, {train_s:.0f} s)", r.sr_per_seed, r.sr, r.srp, r.episodes,
                     time.perf_counter() - t))
    print(f"\nbase SR on {args.task}: {args.episodes} episodes x seeds {seeds}")
    pref = f"SRP {args.preference}" if args.preference else "SRP"
    print(f"| {'policy':<60} | {'SR per seed':<24} | {'mean SR':>7} | {pref:>12} | {'episodes':>8} | {'wall s':>6} |")
    print(f"|{'-' * 62}|{'-' * 26}|{'-' * 9}|{'-' * 14}|{'-' * 10}|{'-' * 8}|")
    for name, per_seed, sr, srp, n, wall in rows:
        ps = ", ".join(f"{100 * s:.0f}%" for s in per_seed)
        srp_s = f"{100 * srp:.1f}%" if args.preference else "-"
        print(f"| {name[-60:]:<60} | {ps:<24} | {100 * sr:>6.1f}% | {srp_s:>12} | {n:>8} | {wall:>6.0f} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
