"""One skeleton picture per task, extracted with the task's ready config (docs/images/skeletons/<task>.png).

Usage:
    python benchmarks/skeleton_pictures.py --data stack_cube=DIR [--data peg_insert=DIR ...]
        [--out docs/images/skeletons] [--json_dir DIR]

For each ``TASK=DIR`` it runs ``lerobot-restruct extract --dataset.root=DIR --picture=OUT/TASK.png`` with the
``policy.extraction`` settings of ``configs/policy/TASK.json`` as ``--extraction.<field>`` flags (so the
picture is the skeleton the ready config trains on), keeps the skeleton JSON beside the picture's folder in
``--json_dir`` (default: a temporary folder) and prints one line per task: states, edges, clusters. The
datasets are ``lerobot-restruct generate --task TASK --episodes 100 --seed 0`` (docs/skeletons.md).
"""

from __future__ import annotations

import argparse
import json
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parent.parent


def extraction_flags(task: str) -> list[str]:
    """The ready config's ``policy.extraction`` as ``--extraction.<group>.<field>=VALUE`` flags."""
    config = json.loads((ROOT / "configs" / "policy" / f"{task}.json").read_text())

    def flags(settings: dict[str, Any], prefix: str) -> list[str]:
        out = []
        for key, value in settings.items():
            if isinstance(value, dict):  # a nested group (alphabet, rnn, lstar, ...)
                out += flags(value, f"{prefix}{key}.")
            else:
                out.append(f"--extraction.{prefix}{key}={json.dumps(value) if isinstance(value, bool) else value}")
        return out

    return flags(config["policy"].get("extraction", {}), "")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data", action="append", required=True, help="TASK=DATASET_DIR (repeatable)")
    ap.add_argument("--out", default=str(ROOT / "docs" / "images" / "skeletons"))
    ap.add_argument("--json_dir", default="", help="where to keep each skeleton's JSON (default: discarded)")
    args = ap.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    keep = Path(args.json_dir) if args.json_dir else None
    exe = shutil.which("lerobot-restruct") or str(Path(sys.executable).parent / "lerobot-restruct")
    for item in args.data:
        task, _, root = item.partition("=")
        picture = out / f"{task}.png"
        picture.unlink(missing_ok=True)  # extract never replaces a file
        with tempfile.TemporaryDirectory() as tmp:
            sk_path = Path(tmp) / f"{task}.json"
            cmd = [exe, "extract", f"--dataset.root={root}", f"--output={sk_path}", f"--picture={picture}",
                   "--no-progress", *extraction_flags(task)]
            subprocess.run(cmd, check=True)
            sk = json.loads(sk_path.read_text())
            if keep is not None:
                keep.mkdir(parents=True, exist_ok=True)
                shutil.copy(sk_path, keep / sk_path.name)
        pmm = sk["pmm"]
        clusters = sum(1 for s in pmm["alphabet"] if s != "noise")
        print(f"{task}: {len(pmm['states'])} states, {len(pmm['edges'])} edges, {clusters} clusters -> {picture}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
