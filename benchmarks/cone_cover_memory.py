"""Does cone_cover's skeleton remember? Which states tell "first cone placed" from "nothing placed yet".

Usage:
    python benchmarks/cone_cover_memory.py --dataset DIR [--config configs/policy/cone_cover.json]
        [--set alphabet.noise_frames=nearest --set lstar.deterministic=true ...] [--picture out.png] [--json out.json]

Extracts a skeleton from ``DIR`` (no labels reach extraction; ``--config`` reads a ready config's
``policy.extraction``, ``--set`` overrides single settings) and prints, from the ground-truth labels and
the episodes' expert modes:

* the cluster table: per symbol, its frames per mode and per *stage* (how many blocks the episode has
  covered so far: 0, 1 or 2) and its top label sets;
* per PMM state: its frames per mode and stage (extraction's own replay of every episode). A state
  *mixes memory* when >= 10% of its frames are from stage 0 and >= 10% from stage 1;
* per mode, the most frequent collapsed state path and the share of the mode's episodes on it;
* what the policy's tracker does (no RNN: the symbol and the most probable target) when fed each
  demonstration's own features: how many episodes it walks to their last state.

Summary line: states, stage-mixing states, branch depth, tracked-path share, tracker walks.
The numbers are in BENCHMARKS.md, "cone_cover memory (issue 19)".
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
from collections import Counter, defaultdict
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from skeleton_structure import branch_depth, collapse  # noqa: E402

MIX_SHARE = 0.1


def parse_value(text: str) -> Any:
    """A ``--set`` value as JSON when it parses (numbers, true/false), else the string."""
    try:
        return json.loads(text)
    except json.JSONDecodeError:
        return text


def stages_of(labels: list[frozenset[str]]) -> np.ndarray:
    """Per frame, how many blocks the episode has covered so far (monotone: a block covered once counts)."""
    seen: set[str] = set()
    out = np.zeros(len(labels), dtype=np.int64)
    for t, lab in enumerate(labels):
        for b in ("blue", "green"):
            if f"{b}_covered" in lab:
                seen.add(b)
        out[t] = len(seen)
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--dataset", required=True)
    ap.add_argument("--config", default="", help="a ready policy config whose policy.extraction to start from")
    ap.add_argument("--set", action="append", default=[], help="an extraction setting, name=value (repeatable)")
    ap.add_argument("--picture", default="", help="also draw the skeleton with its cluster table here")
    ap.add_argument("--json", default="", help="write the summary to this JSON file")
    ap.add_argument("--quiet", action="store_true", help="print the summary line only")
    args = ap.parse_args(argv)

    from lerobot_restruct.skeleton.dataset import load_dataset_episodes
    from lerobot_restruct.skeleton.extract import ExtractionConfig, extract
    from lerobot_restruct.skeleton.extract.features import read_feature_map
    from lerobot_restruct.skeleton.tracker import PMMTracker

    settings: dict[str, Any] = {}
    if args.config:
        settings.update(json.loads(Path(args.config).read_text())["policy"].get("extraction", {}))
    for item in args.set:
        name, _, value = item.partition("=")
        *groups, field = name.split(".")  # "lstar.deterministic": the nested group's setting
        target = settings
        for group in groups:
            target = target.setdefault(group, {})
        target[field] = parse_value(value)
    config = ExtractionConfig.from_dict(settings)
    fmap = read_feature_map(args.dataset) if config.reads_feature_map() else None
    demos, keys, _ = load_dataset_episodes(args.dataset, state_keys=config.state_key_list())
    eps = [dataclasses.replace(e, labels=None) for e in demos]
    t0 = time.perf_counter()
    result = extract(eps, config, keys, None, progress=False, feature_map=fmap)
    seconds = time.perf_counter() - t0
    truth = {e.episode_index: e for e in demos}
    modes = [truth[e.episode_index].mode for e in eps]
    labels = [[frozenset(x) for x in truth[e.episode_index].labels] for e in eps]
    stages = [stages_of(lab) for lab in labels]
    names = result.fit.alphabet.symbols
    bounds = np.cumsum([0, *[len(e) for e in eps]])
    symbols = [result.fit.symbols[bounds[i] : bounds[i + 1]] for i in range(len(eps))]
    paths = result.machine.paths
    # The skeleton renames the machine's states after pruning; the representatives' paths give the names.
    state_name: dict[int, str] = {}
    for tr in result.skeleton.trajectories:
        i = next(k for k, e in enumerate(eps) if e.episode_index == tr.episode)
        state_name.update({int(q): name for q, name in zip(paths[i], tr.states, strict=True)})

    out = print if not args.quiet else (lambda *a, **k: None)
    out(f"{args.dataset}: {len(eps)} episodes, settings {settings}; extraction {seconds:.0f} s")
    out("\n| symbol | frames | per mode (0/1) | per stage (0/1/2) | top label sets |")
    out("|---|---|---|---|---|")
    for k, name in enumerate(names):
        per_mode, per_stage, labs = Counter(), Counter(), Counter()
        for i in range(len(eps)):
            rows = np.flatnonzero(symbols[i] == k)
            per_mode[modes[i]] += len(rows)
            per_stage.update(int(s) for s in stages[i][rows])
            labs.update(",".join(sorted(labels[i][r])) or "-" for r in rows)
        n = sum(per_mode.values())
        top = "; ".join(f"{lab} {c / max(n, 1):.0%}" for lab, c in labs.most_common(2))
        out(f"| {name} | {n} | {per_mode[0]}/{per_mode[1]} | {per_stage[0]}/{per_stage[1]}/{per_stage[2]} | {top} |")

    # Frames of state q: the state each step is in before reading its symbol (paths[i][t]).
    state_mode: dict[int, Counter] = defaultdict(Counter)
    state_stage: dict[int, Counter] = defaultdict(Counter)
    for i in range(len(eps)):
        for t in range(len(symbols[i])):
            q = int(paths[i][t])
            state_mode[q][modes[i]] += 1
            state_stage[q][int(stages[i][t])] += 1
    mixing = []
    out("\n| state | frames | per mode (0/1) | per stage (0/1/2) | mixes memory |")
    out("|---|---|---|---|---|")
    for q in sorted(state_mode):
        n = sum(state_mode[q].values())
        st = state_stage[q]
        mix = st[0] >= MIX_SHARE * n and st[1] >= MIX_SHARE * n
        if mix:
            mixing.append(q)
        shown = state_name.get(q, f"(pruned m{q})")
        per_mode = f"{state_mode[q][0]}/{state_mode[q][1]}"
        out(f"| {shown} | {n} | {per_mode} | {st[0]}/{st[1]}/{st[2]} | {'yes' if mix else ''} |")

    by_mode: dict[int, Counter] = defaultdict(Counter)
    for i in range(len(eps)):
        by_mode[modes[i]][collapse(paths[i])] += 1
    out("")
    for m in sorted(by_mode):
        path, c = by_mode[m].most_common(1)[0]
        shown = " ".join(state_name.get(q, f"m{q}") for q in path)
        n_eps = sum(by_mode[m].values())
        out(f"mode {m}: {n_eps} episodes, {len(by_mode[m])} distinct paths; most frequent ({c}): {shown}")
    depth, share = branch_depth(paths, modes)

    sk = result.skeleton
    tracker = PMMTracker(sk)
    walked = 0
    for tr in sk.trajectories:
        edges = tracker.track(np.asarray(tr.features, dtype=np.float32))
        walked += sk.pmm.edges[int(edges[-1])].target == tr.states[-1]
    summary = {
        "dataset": args.dataset, "settings": settings, "episodes": len(eps),
        "states": len(result.skeleton.pmm.states), "edges": len(result.skeleton.pmm.edges),
        "clusters": sum(1 for s in names if s != "noise"), "mixing_states": len(mixing), "depth": depth,
        "path_share": share, "tracker_walks": f"{walked}/{len(sk.trajectories)}", "seconds": seconds,
        "timings": {k: round(v, 1) for k, v in result.timings.items()},
    }
    print(json.dumps(summary))
    if args.json:
        Path(args.json).write_text(json.dumps(summary, indent=1))
    if args.picture:
        from lerobot_restruct.skeleton.draw import skeleton_picture

        skeleton_picture(result.skeleton, args.picture)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
