"""Copy a trained restruct checkpoint with another skeleton (e.g. re-extracted with more representatives).

Usage:
    python benchmarks/swap_skeleton.py CHECKPOINT SKELETON.json OUT_DIR [--max_list_len 4096]

The controller's weights do not depend on the skeleton (``controller.py``: the lists are non-persistent
buffers), so the copy has the same weights and acts on the new skeleton's action lists: a test of what the
skeleton alone changes, without retraining. The new skeleton must come from the same dataset and extraction
settings (its alphabet is checked against the old one; only the representatives may differ). ``OUT_DIR``
can be given as ``WORK/runs/n<N>_g<G>_s<S>/train/checkpoints/last/pretrained_model`` so that
``benchmarks/robustness.py --work_dir WORK`` steers and evaluates it without training (BENCHMARKS.md,
"avoid_strip (issue 19)").
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
from pathlib import Path
from typing import Any


def _skeleton(value: Any) -> dict[str, Any]:
    return json.loads(value) if isinstance(value, str) else value


def main(argv: list[str] | None = None) -> int:
    """The command-line entry point; returns the exit status."""
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("checkpoint", type=Path, help="a pretrained_model folder of a restruct policy")
    ap.add_argument("skeleton", type=Path, help="skeleton JSON (lerobot-restruct extract --output)")
    ap.add_argument("out_dir", type=Path, help="new folder for the copy (must not exist)")
    ap.add_argument("--max_list_len", type=int, default=None, help="also set the config's max_list_len")
    args = ap.parse_args(argv)

    cfg = json.loads((args.checkpoint / "config.json").read_text())
    old, new = _skeleton(cfg["skeleton"]), json.loads(args.skeleton.read_text())
    if json.dumps(old["alphabet"], sort_keys=True) != json.dumps(new["alphabet"], sort_keys=True):
        print(f"{args.skeleton}: its alphabet differs from the checkpoint's; extract it from the same dataset "
              "with the same settings", file=sys.stderr)
        return 1
    shutil.copytree(args.checkpoint, args.out_dir)
    cfg["skeleton"] = json.dumps(new) if isinstance(cfg["skeleton"], str) else new
    if args.max_list_len is not None:
        cfg["max_list_len"] = args.max_list_len
    (args.out_dir / "config.json").write_text(json.dumps(cfg, indent=4))
    print(f"{args.out_dir}: {len(old['trajectories'])} -> {len(new['trajectories'])} representative trajectories")
    return 0


if __name__ == "__main__":
    sys.exit(main())
