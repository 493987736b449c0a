"""cone_cover's skeleton remembers which block was covered (issue 19, "memory in the PMM state").

The robot goes back to the same cone source twice, and the robot state alone looks alike both times. The
extracted skeleton must still tell "nothing covered yet" (the first pick) from "one block covered" (the
second pick), and "blue covered" from "green covered". Measured on 100 demonstrations at three generation
seeds (BENCHMARKS.md, "cone_cover memory (issue 19)"): the environment state's cone positions and cover
flags put the two picks in different clusters, and the PMM branches by mode at the carry and never merges
again. The test checks the same on a small dataset with the ready config's extraction; no labels reach
extraction (they only describe the frames here).
"""

from __future__ import annotations

import dataclasses
import json
import os
from collections import Counter, defaultdict
from importlib import resources

import numpy as np
import pytest

os.environ.setdefault("OMP_NUM_THREADS", "1")


def blocks_covered_so_far(labels: list[frozenset[str]]) -> list[int]:
    """Per frame, how many blocks the episode has covered up to that frame (0, 1 or 2)."""
    seen: set[str] = set()
    out = []
    for lab in labels:
        seen |= {b for b in ("blue", "green") if f"{b}_covered" in lab}
        out.append(len(seen))
    return out


@pytest.mark.slow
def test_the_cone_cover_skeleton_tells_the_first_pick_from_the_second(tmp_path):
    from lerobot_restruct.envs.cone_cover import achieved_mode
    from lerobot_restruct.envs.generate import generate_dataset
    from lerobot_restruct.skeleton import NOISE_SYMBOL
    from lerobot_restruct.skeleton.dataset import load_dataset_episodes
    from lerobot_restruct.skeleton.extract import ExtractionConfig, extract

    root = generate_dataset("cone_cover", 24, tmp_path / "ds", seed=0, progress=False)
    ready = json.loads(resources.files("lerobot_restruct.configs.policy").joinpath("cone_cover.json").read_text())
    config = ExtractionConfig.from_dict(ready["policy"]["extraction"])
    demos, keys, _ = load_dataset_episodes(root, state_keys=config.state_key_list())
    result = extract([dataclasses.replace(d, labels=None) for d in demos], config, keys, progress=False)
    names = result.fit.alphabet.symbols
    bounds = np.cumsum([0, *[len(d) for d in demos]])

    # 1. Each cluster holds frames from before any block is covered, or from after: the alphabet itself separates
    # the two picks. (A carry's cluster also holds the few frames after its cover flag turns on: < 5%.)
    stages_of_cluster: dict[str, Counter] = defaultdict(Counter)
    # 2. Per PMM state, the (stage, first block) pairs of the frames in it, near the cone source.
    at_source: dict[int, set[tuple[int, str | None]]] = defaultdict(set)
    for i, demo in enumerate(demos):
        labels = [frozenset(x) for x in demo.labels]
        stage = blocks_covered_so_far(labels)
        mode = achieved_mode(labels)
        assert mode is not None  # every demonstration covers both blocks
        symbols = result.fit.symbols[bounds[i] : bounds[i + 1]]
        path = result.machine.paths[i]
        for t, lab in enumerate(labels):
            if names[int(symbols[t])] != NOISE_SYMBOL:
                stages_of_cluster[names[int(symbols[t])]][min(stage[t], 1)] += 1
            if "near_source" in lab and stage[t] < 2:
                # Which block was covered first matters only once one is covered.
                at_source[int(path[t])].add((stage[t], mode if stage[t] else None))
    mixed = {c: dict(s) for c, s in stages_of_cluster.items() if min(s[0], s[1]) >= 0.05 * (s[0] + s[1])}
    assert not mixed, f"clusters holding frames before and after a block is covered: {mixed}"
    # At the source, a PMM state is the first pick, or the second pick after blue, or after green: never two.
    shared = {q: s for q, s in at_source.items() if len(s) > 1}
    assert not shared, f"states at the cone source that do not tell which block is covered: {shared}"
    assert len({pair for s in at_source.values() for pair in s}) == 3  # all three situations were seen
