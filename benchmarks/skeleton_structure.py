"""Skeleton structure by feature type: does the alphabet make phases dense and the PMM branch by mode?

Usage:
    python benchmarks/skeleton_structure.py [--tasks stack_cube,...] [--episodes 60] [--seed 7]
        [--features state,relative,learned,learned+relative] [--root /tmp/skeleton_structure] [--json out.json]

For each task it generates a dataset (``--episodes`` scripted demonstrations at generation seed
``--seed``, kept under ``--root`` and reused when present), extracts a skeleton with each
``extraction.feature_type`` (``learned+relative``: ``feature_type=learned, encoder.input=relative``;
default settings otherwise; no labels are given to extraction: the
episodes' labels are dropped before it runs) and prints one row per (task, feature type):

* purity: per-cluster label purity, the fraction of a cluster's frames that carry its most frequent
  label *set* (the full set of ground-truth labels on the frame), frame-weighted over the clusters
  (noise frames excluded; ``noise`` is their share of all frames);
* sep: clusters whose frames come >= 90% from one expert mode (``expert_mode`` of the dataset),
  out of all clusters (``sep/clusters``);
* states: the number of PMM states of the extracted skeleton;
* depth: where the skeleton branches by mode. Each episode's replayed state path (extraction's own
  replay of every episode through the L* machine) is collapsed to its sequence of distinct
  consecutive states, which starts at q0. A mode's *tracked path* is the most frequent collapsed path
  among its episodes (ties: the lexicographically smallest; ``share`` is the mean over modes of the
  fraction of the mode's episodes that follow it exactly). ``depth`` is the number of transitions from
  q0 to the last state all modes' tracked paths share, i.e. ``len(longest common prefix) - 1``; a
  path that ends where another goes on diverges there too. ``-`` when every mode has the same
  tracked path (the skeleton never branches by mode). Lower is an earlier branch;
* time: extraction wall time in seconds (features + alphabet + RNN + L* + trajectories).

The table and command are in BENCHMARKS.md, "Skeleton structure by feature type".
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys
import time
from collections import Counter
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

TASKS = ["stack_cube", "peg_insert", "seq_push", "skill_chain", "avoid_strip", "can_sorting", "cone_cover"]
SEP_SHARE = 0.9


def collapse(path: Sequence[int]) -> tuple[int, ...]:
    """The path without repeats of the same state in a row."""
    out: list[int] = []
    for q in path:
        if not out or out[-1] != int(q):
            out.append(int(q))
    return tuple(out)


def branch_depth(paths: Sequence[Sequence[int]], modes: Sequence[int]) -> tuple[int | None, float]:
    """``(depth, share)`` as the module docstring defines them (``depth`` is ``None`` for no branch)."""
    by_mode: dict[int, list[tuple[int, ...]]] = {}
    for p, m in zip(paths, modes, strict=True):
        by_mode.setdefault(int(m), []).append(collapse(p))
    tracked, shares = [], []
    for m in sorted(by_mode):
        counts = Counter(by_mode[m])
        best = max(counts.values())
        path = min(p for p, c in counts.items() if c == best)
        tracked.append(path)
        shares.append(best / len(by_mode[m]))
    if len(set(tracked)) <= 1:
        return None, float(np.mean(shares))
    common = 0
    while all(len(p) > common for p in tracked) and len({p[common] for p in tracked}) == 1:
        common += 1
    return common - 1, float(np.mean(shares))


def cluster_stats(
    symbols: np.ndarray, names: Sequence[str], labels: Sequence[frozenset[str]], modes: np.ndarray
) -> dict[str, Any]:
    """Frame-weighted label purity, mode-separating clusters, cluster count and noise share."""
    clusters = [i for i, s in enumerate(names) if s != "noise"]
    pure = total = sep = 0
    for i in clusters:
        rows = np.flatnonzero(symbols == i)
        if len(rows) == 0:
            continue
        top = Counter(labels[int(r)] for r in rows).most_common(1)[0][1]
        pure += top
        total += len(rows)
        mode_top = Counter(int(m) for m in modes[rows]).most_common(1)[0][1]
        sep += int(mode_top >= SEP_SHARE * len(rows))
    noise = [i for i, s in enumerate(names) if s == "noise"]
    noise_frames = int(np.isin(symbols, noise).sum()) if noise else 0
    return {
        "purity": pure / total if total else float("nan"),
        "sep": sep,
        "clusters": len(clusters),
        "noise": noise_frames / len(symbols),
    }


def ensure_dataset(task: str, root: Path, episodes: int, seed: int) -> Path:
    """The dataset of ``task`` under ``root``, generated when absent."""
    from lerobot_restruct.envs.generate import generate_dataset

    path = root / f"{task}_{episodes}_s{seed}"
    if not (path / "meta" / "info.json").is_file():
        t = time.perf_counter()
        generate_dataset(task, episodes, path, seed=seed, progress=False)
        print(f"generated {path} in {time.perf_counter() - t:.0f} s", file=sys.stderr)
    return path


def measure(task: str, path: Path, feature: str) -> dict[str, Any]:
    """Extract ``path`` with ``feature_type=feature`` (no labels) and return the row's numbers."""
    from lerobot_restruct.skeleton.dataset import load_dataset_episodes
    from lerobot_restruct.skeleton.extract import ExtractionConfig, extract
    from lerobot_restruct.skeleton.extract.config import EncoderConfig
    from lerobot_restruct.skeleton.extract.features import read_feature_map

    ftype, _, enc_input = feature.partition("+")  # "learned+relative": the encoder reads relative features
    config = ExtractionConfig(feature_type=ftype, encoder=EncoderConfig(input=enc_input or "state")).validate()
    fmap = read_feature_map(path) if config.reads_feature_map() else None
    demos, keys, _ = load_dataset_episodes(path)
    eps = [dataclasses.replace(e, labels=None) for e in demos]  # no labels reach extraction
    t = time.perf_counter()
    result = extract(eps, config, keys, None, progress=False, feature_map=fmap)
    seconds = time.perf_counter() - t
    truth = {e.episode_index: e for e in demos}
    labels = [lab for e in eps for lab in truth[e.episode_index].labels]
    frame_modes = np.concatenate([np.full(len(e), truth[e.episode_index].mode) for e in eps])
    stats = cluster_stats(result.fit.symbols, result.fit.alphabet.symbols, labels, frame_modes)
    depth, share = branch_depth(result.machine.paths, [truth[e.episode_index].mode for e in eps])
    return {
        "task": task, "feature": feature, "episodes": len(eps), **stats,
        "states": len(result.skeleton.pmm.states), "depth": depth, "path_share": share, "seconds": seconds,
        "encoder_seconds": result.timings.get("features"),
    }


def table(rows: Sequence[dict[str, Any]]) -> str:
    """The markdown table of the rows."""
    out = ["| task | features | purity | sep/clusters | noise | states | depth (share) | time (s) |",
           "|---|---|---|---|---|---|---|---|"]
    for r in rows:
        depth = "-" if r["depth"] is None else str(r["depth"])
        out.append(
            f"| {r['task']} | {r['feature']} | {r['purity']:.2f} | {r['sep']}/{r['clusters']} "
            f"| {100 * r['noise']:.0f}% | {r['states']} | {depth} ({r['path_share']:.2f}) | {r['seconds']:.0f} |"
        )
    return "\n".join(out)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--tasks", default=",".join(TASKS))
    ap.add_argument("--episodes", type=int, default=60)
    ap.add_argument("--seed", type=int, default=7, help="dataset generation seed")
    ap.add_argument("--features", default="state,relative,learned")
    ap.add_argument("--root", default="/tmp/skeleton_structure", help="where the datasets are kept")
    ap.add_argument("--json", default="", help="also write the rows to this JSON file")
    args = ap.parse_args(argv)
    tasks = [t for t in args.tasks.split(",") if t]
    features = [f for f in args.features.split(",") if f]
    bad = [t for t in tasks if t not in TASKS]
    if bad:
        ap.error(f"unknown tasks {bad}; valid: {TASKS}")
    from lerobot_restruct.skeleton.extract.config import FEATURE_TYPES

    bad = [f for f in features if f.split("+")[0] not in FEATURE_TYPES or f.startswith("image")]
    if bad:
        ap.error(f"unknown or unsupported feature types {bad}; valid: state, relative, learned, learned+relative")
    os.environ.setdefault("MUJOCO_GL", "egl")
    root = Path(args.root)
    rows = []
    for task in tasks:
        path = ensure_dataset(task, root, args.episodes, args.seed)
        for feature in features:
            row = measure(task, path, feature)
            rows.append(row)
            print(json.dumps(row), file=sys.stderr, flush=True)
            if args.json:
                Path(args.json).write_text(json.dumps(rows, indent=1))
    print(table(rows))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
