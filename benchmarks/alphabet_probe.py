"""Do the alphabet's clusters separate the demonstrated modes? HDBSCAN on a dataset's state features.

Usage:
    python benchmarks/alphabet_probe.py --dataset DIR [--episodes N] [--max-points 8000]

Clusters the z-scored ``observation.state`` + ``observation.environment_state`` of every frame with
ENAP's HDBSCAN settings (as extraction does), twice: on the raw z-scores, and with each dimension
weighted by the share of its variance that lies within episodes (dimensions constant within an
episode, such as a randomised wall pose or peg size, get weight 0, so only what changes during
an episode shapes the clusters). For each cluster it prints its size, how many of its frames
come from each expert mode, and its most frequent task labels. Steering can only tell modes apart
where some cluster holds frames of one mode only (see BENCHMARKS.md, "Policy, second stop").
"""

from __future__ import annotations

import argparse
from collections import Counter

import numpy as np
from sklearn.cluster import HDBSCAN

from lerobot_restruct.skeleton.dataset import load_dataset_episodes
from lerobot_restruct.skeleton.extract.alphabet_fit import even_subsample


def within_episode_weights(z: np.ndarray, lengths: list[int]) -> np.ndarray:
    """sqrt(within-episode variance / total variance) per dimension of ``z``."""
    within = np.zeros(z.shape[1])
    start = 0
    for n in lengths:
        part = z[start : start + n]
        within += ((part - part.mean(0)) ** 2).sum(0)
        start += n
    return np.sqrt(within / len(z) / np.maximum(z.var(0), 1e-12))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--dataset", required=True)
    ap.add_argument("--episodes", type=int, default=0, help="use the first N episodes (0: all)")
    ap.add_argument("--max-points", type=int, default=8000, help="HDBSCAN runs on at most this many frames")
    args = ap.parse_args(argv)
    eps, _, _ = load_dataset_episodes(args.dataset)
    eps = eps[: args.episodes] if args.episodes else eps
    raw = np.concatenate([e.observations for e in eps])
    labels = [frozenset(lab) for e in eps for lab in e.labels]
    modes = np.concatenate([e.expert_mode for e in eps])
    z = (raw - raw.mean(0)) / np.maximum(raw.std(0), 1e-6)
    w = within_episode_weights(z, [len(e) for e in eps])
    print(f"{args.dataset}: {len(eps)} episodes, {len(z)} frames; within-episode weights {np.round(w, 2).tolist()}")
    sub = even_subsample(len(z), args.max_points)
    mcs = max(10, round(0.035 * len(sub)))
    for name, feats in (("raw z-scores", z), ("within-episode weighted", z * w)):
        lab = HDBSCAN(min_cluster_size=mcs, min_samples=max(2, round(0.25 * mcs)),
                      cluster_selection_epsilon=0.05).fit(feats[sub]).labels_
        noise = float((lab < 0).mean())
        print(f"\n{name}: {int(lab.max()) + 1} clusters, noise {100 * noise:.0f}% of {len(sub)} frames "
              f"(min_cluster_size {mcs})")
        print("| cluster | frames | frames per expert mode | top labels (share of frames) |")
        print("|---|---|---|---|")
        for k in range(int(lab.max()) + 1):
            idx = sub[lab == k]
            per_mode = dict(sorted(Counter(int(m) for m in modes[idx]).items()))
            top = Counter(x for i in idx for x in labels[i]).most_common(4)
            tops = ", ".join(f"{x} {n / len(idx):.2f}" for x, n in top)
            print(f"| c{k} | {len(idx)} | {per_mode} | {tops} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
