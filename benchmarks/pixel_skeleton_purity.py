"""Cluster purity against the task labels of a pixel dataset's skeletons, by feature type (issue 21).

Usage:
    python benchmarks/pixel_skeleton_purity.py --root DATA [--task stack_cube]

``DATA`` is made by ``lerobot-restruct generate --task T --episodes N --root DATA --pixels``. No labels reach
extraction (as ``benchmarks/skeleton_structure.py`` measures, whose columns it prints); the extraction settings are
stack_cube's ready config's (``noise_frames=nearest``, ``lstar.deterministic``, seed 0). Rows: the state skeleton
(robot + env state), the robot state alone, the camera alone, and the camera joined with the robot state
(``extraction.image.with_state``): the last two never see the objects' poses (BENCHMARKS.md, "Skeletons from
pixels").
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from skeleton_structure import branch_depth, cluster_stats, table  # noqa: E402

from lerobot_restruct.skeleton.dataset import load_dataset_episodes  # noqa: E402
from lerobot_restruct.skeleton.extract import ExtractionConfig, extract  # noqa: E402

ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
ap.add_argument("--root", required=True, help="a dataset made with generate --pixels")
ap.add_argument("--task", default="stack_cube", help="the task name printed in the table")
args = ap.parse_args()
ROOT = args.root
BASE = {"alphabet": {"noise_frames": "nearest"}, "lstar": {"deterministic": True}, "seed": 0}
VARIANTS = {
    "state (state+env_state)": {"feature_type": "state"},
    "state (observation.state only)": {"feature_type": "state", "state_keys": "observation.state"},
    "image": {"feature_type": "image"},
    "image+state": {"feature_type": "image", "image": {"with_state": True}},
}
rows = []
for name, extra in VARIANTS.items():
    config = ExtractionConfig.from_dict({**BASE, **extra})
    demos, keys, _ = load_dataset_episodes(ROOT, with_images=config.feature_type == "image",
                                           state_keys=config.state_key_list())
    eps = [dataclasses.replace(e, labels=None) for e in demos]
    t = time.perf_counter()
    result = extract(eps, config, ["observation.image"] if config.feature_type == "image" else keys, None,
                     progress=False)
    seconds = time.perf_counter() - t
    labels = [lab for e in demos for lab in e.labels]
    modes = np.concatenate([np.full(len(e), e.mode) for e in demos])
    stats = cluster_stats(result.fit.symbols, result.fit.alphabet.symbols, labels, modes)
    depth, share = branch_depth(result.machine.paths, [e.mode for e in demos])
    row = {"task": args.task, "feature": name, **stats, "states": len(result.skeleton.pmm.states),
           "depth": depth, "path_share": share, "seconds": seconds, "feature_keys": result.skeleton.feature_keys}
    rows.append(row)
    print(json.dumps(row), flush=True)
print(table(rows))
