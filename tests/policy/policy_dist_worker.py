"""One rank of the 2-process check (launched by ``accelerate launch``; not a test module itself).

Builds the policy the way ``lerobot-train`` does (an ``Accelerator`` on the CPU, then
``make_policy(cfg, ds_meta=...)`` with no skeleton, so it is extracted), and writes what this rank
ended up with: a hash of its skeleton JSON and of its frame -> active-edge table, and how many
times this rank ran the extraction itself.

Usage: policy_dist_worker.py DATASET_ROOT OUT_DIR
"""

from __future__ import annotations

import hashlib
import json
import sys
from pathlib import Path

import torch


def main() -> int:
    root, out = Path(sys.argv[1]), Path(sys.argv[2])
    torch.set_num_threads(1)
    from accelerate import Accelerator
    from lerobot.datasets.lerobot_dataset import LeRobotDatasetMetadata
    from lerobot.policies.factory import make_policy

    import lerobot_restruct.skeleton.extract.dataset as extract_dataset
    from lerobot_restruct.configuration_restruct import RestructConfig

    acc = Accelerator(cpu=True)  # as lerobot-train does with --policy.device=cpu: gloo process group
    calls = []
    original = extract_dataset.extract_from_dataset

    def counting(*args, **kwargs):  # counts the extractions this rank runs itself
        calls.append(1)
        return original(*args, **kwargs)

    extract_dataset.extract_from_dataset = counting
    cfg = RestructConfig(device="cpu")
    cfg.extraction.rnn.epochs, cfg.extraction.rnn.steps_per_epoch = 2, 8
    policy = make_policy(cfg, ds_meta=LeRobotDatasetMetadata("local/stack_cube", root=root))
    sk_text = json.dumps(policy.config.skeleton, sort_keys=True)
    result = {
        "rank": acc.process_index,
        "world_size": acc.num_processes,
        "extractions": len(calls),
        "skeleton_sha": hashlib.sha256(sk_text.encode()).hexdigest(),
        "frame_edge_sha": hashlib.sha256(policy.controller.frame_edge.numpy().tobytes()).hexdigest(),
        "num_edges": policy.controller.num_edges,
    }
    (out / f"rank{acc.process_index}.json").write_text(json.dumps(result))
    acc.wait_for_everyone()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
