"""Time of one restruct training step (forward, backward, AdamW) on a trained checkpoint's skeleton.

Usage:
    python benchmarks/train_step_bench.py --policy-path CKPT --dataset-root DIR [--batch 256] [--steps 20]

``CKPT`` is a ``pretrained_model`` folder saved by ``lerobot-train`` (its config holds the skeleton), ``DIR``
the dataset it was trained on (for each frame's active edge). Frames are drawn uniformly from the
dataset's parquet files, as LeRobot's sampler does, without the dataloader (whose time is reported by
``lerobot-train`` as ``data_s``). With ``attention_keys="distance"`` the table compares the policy's
attention logits with the direct formula ``-sum_d w_d (f_d - z_d)^2`` (three elementwise passes over the
``[B, L, D]`` items, the code before the expanded form), patched in for the second row.
"""

from __future__ import annotations

import argparse
import glob
import statistics
import time
from pathlib import Path

import numpy as np
import pandas as pd
import torch
import torch.nn.functional as F
from lerobot.configs.policies import PreTrainedConfig
from lerobot.datasets.lerobot_dataset import LeRobotDatasetMetadata
from tqdm import tqdm

from lerobot_restruct.controller import RestructController
from lerobot_restruct.modeling_restruct import RestructPolicy


def _direct_logits(self: RestructController, z: torch.Tensor, phi: torch.Tensor, edge: torch.Tensor,
                   acts: torch.Tensor) -> torch.Tensor:
    diff = self.list_features[edge] - z[:, None, :]
    return -(diff * diff * F.softplus(self.metric_raw)).sum(-1) / self.config.attention_temperature


def time_steps(policy: RestructPolicy, frames: dict[str, np.ndarray], batch: int, steps: int, desc: str) -> list[float]:
    """Seconds per training step over ``steps`` timed steps (after 3 warm-up steps)."""
    opt = torch.optim.AdamW(policy.parameters(), lr=1e-3)
    rng = np.random.default_rng(0)
    n = len(frames["index"])
    out = []
    for i in tqdm(range(steps + 3), desc=desc, leave=False):
        rows = rng.integers(0, n, batch)
        b = {k: torch.from_numpy(v[rows]) for k, v in frames.items()}
        t = time.perf_counter()
        loss, _ = policy.forward(b)
        opt.zero_grad()
        loss.backward()
        opt.step()
        if i >= 3:
            out.append(time.perf_counter() - t)
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--policy-path", required=True, type=Path)
    ap.add_argument("--dataset-root", required=True, type=Path)
    ap.add_argument("--batch", type=int, default=256)
    ap.add_argument("--steps", type=int, default=20)
    ap.add_argument("--threads", type=int, default=1)
    args = ap.parse_args()
    torch.set_num_threads(args.threads)

    cfg = PreTrainedConfig.from_pretrained(args.policy_path)
    policy = RestructPolicy(cfg, dataset_meta=LeRobotDatasetMetadata("local/bench", root=args.dataset_root))
    policy.train()
    files = sorted(glob.glob(str(args.dataset_root / "data" / "*" / "*.parquet")))
    df = pd.concat([pd.read_parquet(f) for f in files])
    keys = [*policy.feature_keys, "action"]
    frames = {k: np.stack(df[k].to_numpy()).astype(np.float32) for k in keys}
    frames["index"] = df["index"].to_numpy().astype(np.int64)

    rows = [("policy (expanded distance)" if cfg.attention_keys == "distance" else "policy", None)]
    if cfg.attention_keys == "distance":
        rows.append(("direct distance (before)", _direct_logits))
    e, length, dim = policy.controller.list_features.shape
    print(f"lists: {e} edges x {length} items x {dim} dims; batch {args.batch}; torch threads {args.threads}\n")
    print("| attention | median s/step | mean s/step | steps |")
    print("|---|---|---|---|")
    for name, patch in rows:
        if patch is not None:
            policy.controller.attention_logits = patch.__get__(policy.controller)  # type: ignore[method-assign]
        ts = time_steps(policy, frames, args.batch, args.steps, name)
        print(f"| {name} | {statistics.median(ts):.3f} | {statistics.mean(ts):.3f} | {len(ts)} |")


if __name__ == "__main__":
    main()
