"""Benchmark of skeleton extraction: time and peak memory on stack_cube demos, and 1-NN assignment latency.

    OMP_NUM_THREADS=1 HF_HUB_OFFLINE=1 .venv/bin/python benchmarks/extract_bench.py --demos 100 [--root DIR]

Without ``--root`` the demos are generated first (``envs.generate``, not timed) into a temporary
folder. Extraction runs in a child process so its peak RSS (``getrusage``) is its own; targets:
<= 120 s and <= 2 GB on 2 CPU cores for 100 demos, and <= 0.2 ms per ``Alphabet.assign`` with 5,000
stored features.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("HF_HUB_OFFLINE", "1")


def child(root: str, seed: int, out: str) -> None:
    """Extract in this (fresh) process and write timings, counts and the skeleton path."""
    import tracemalloc

    from lerobot_restruct.skeleton.dataset import load_dataset_episodes
    from lerobot_restruct.skeleton.extract import ExtractionConfig, extract

    rss_imports = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    tracemalloc.start()
    t0 = time.perf_counter()
    eps, keys, names = load_dataset_episodes(root)
    t_read = time.perf_counter() - t0
    res = extract(eps, ExtractionConfig(seed=seed), keys, names, progress=False)
    total = time.perf_counter() - t0
    _, py_peak = tracemalloc.get_traced_memory()
    res.skeleton.save(Path(out).with_suffix(".skeleton.json"))
    Path(out).write_text(
        json.dumps(
            {
                "read_s": t_read,
                "total_s": total,
                "timings": res.timings,
                "counts": res.skeleton.meta["counts"],
                "rss_after_imports_mb": rss_imports,
                "rss_peak_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
                "tracemalloc_peak_mb": py_peak / 2**20,
            }
        )
    )


def assign_latency(skeleton_path: Path, n_features: int = 5000, steps: int = 5000) -> list[tuple[str, float]]:
    """Median-of-3 mean latency of ``Alphabet.assign`` with ``n_features`` stored features."""
    import numpy as np

    from lerobot_restruct.skeleton import Alphabet, Skeleton

    sk = Skeleton.load(skeleton_path)
    a = sk.alphabet
    rng = np.random.default_rng(0)
    base = np.asarray(a.features, dtype=np.float32)
    # Grow the extracted reference set to n_features (jittered copies), keeping its symbols.
    rows = rng.integers(0, len(base), size=n_features)
    feats = base[rows] + rng.normal(0, 0.05, size=(n_features, a.dim)).astype(np.float32)
    big = Alphabet(
        symbols=a.symbols, centroids=a.centroids, features=feats.tolist(),
        feature_symbols=[a.feature_symbols[i] for i in rows], mean=a.mean, std=a.std,
    )
    queries = feats[rng.integers(0, n_features, size=steps)] + rng.normal(0, 0.1, size=(steps, a.dim)).astype(
        np.float32
    )
    out = []
    allowed_sets = [("all symbols", None)]
    widest = max(sk.pmm.states, key=lambda q: len(sk.pmm.symbols_from(q)))
    allowed_sets.append((f"symbols valid in {widest}", sk.pmm.symbols_from(widest)))
    for name, allowed in allowed_sets:
        big.assign(queries[0], allowed)  # warm the per-set cache
        runs = []
        for _ in range(3):
            t = time.perf_counter()
            for z in queries:
                big.assign(z, allowed)
            runs.append((time.perf_counter() - t) / steps * 1e3)
        out.append((name, sorted(runs)[1]))
    return out


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--demos", type=int, default=100)
    p.add_argument("--root", default=None, help="existing stack_cube dataset (default: generate --demos)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--child", default=None, help=argparse.SUPPRESS)
    args = p.parse_args()
    if args.child:
        child(args.root, args.seed, args.child)
        return 0
    with tempfile.TemporaryDirectory() as tmp:
        root = args.root
        if root is None:
            from lerobot_restruct.envs.generate import generate_dataset

            root = str(generate_dataset("stack_cube", args.demos, Path(tmp) / "ds", seed=args.seed))
        out = Path(tmp) / "result.json"
        subprocess.run(
            [sys.executable, __file__, "--root", root, "--seed", str(args.seed), "--child", str(out)], check=True
        )
        r = json.loads(out.read_text())
        lat = assign_latency(out.with_suffix(".skeleton.json"))
    c, t = r["counts"], r["timings"]
    print(f"## Skeleton extraction: {c['episodes']} stack_cube demos, {c['frames']} frames, seed {args.seed}")
    print("| stage | seconds |")
    print("|---|---|")
    print(f"| read parquet | {r['read_s']:.2f} |")
    for k in ("alphabet", "rnn", "lstar", "trajectories"):
        print(f"| {k} | {t[k]:.2f} |")
    print(f"| **total** | **{r['total_s']:.2f}** |")
    print()
    print("| memory | MB |")
    print("|---|---|")
    print(f"| peak RSS of the extraction process | {r['rss_peak_mb']:.0f} |")
    print(f"| RSS after imports (torch, sklearn) | {r['rss_after_imports_mb']:.0f} |")
    print(f"| tracemalloc peak (Python/numpy heap) | {r['tracemalloc_peak_mb']:.0f} |")
    print()
    print(f"result: {c['clusters']} clusters (+noise: {c['noise_frames']} frames), {c['states']} states, "
          f"{c['edges']} edges, L* rounds {c['lstar_rounds']}")
    print()
    print("| Alphabet.assign, 5,000 stored features | ms per step |")
    print("|---|---|")
    for name, ms in lat:
        print(f"| {name} | {ms:.4f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
