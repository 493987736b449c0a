"""Table of ``benchmarks/skill_chain_junction.sh`` runs: first k of 5 skills in the asked order, per run and replay.

Usage: python benchmarks/skill_chain_junction_table.py [WORK_DIR]   (default /tmp/skill_chain_junction)

One row per (generation seed, training seed, preference, replay): the replay used (``strict``, or compositional
at the junction threshold ``comp1.5`` / ``compinf``), the share of rollouts that did k of the 5 skills in the
asked order for each k, and the rollouts. Then, per preference and replay, the mean and range over runs of the
share that did all 5 (5/5).
"""

from __future__ import annotations

import json
import re
import sys
from pathlib import Path


def main(work_dir: str = "/tmp/skill_chain_junction") -> None:
    rows = []
    for path in sorted(Path(work_dir).glob("g*_t*/eval_*.json")):
        gen, train = re.match(r"g(\d+)_t(\d+(?:_b\d+)?)", path.parent.name).groups()
        pref, replay = re.match(r"eval_(phi\d)_(.+)\.json", path.name).groups()
        data = json.loads(path.read_text())
        rows.append((int(gen), train, pref, replay, data["k_of_5"], data["episodes"]))
    print("| generation seed | training seed | preference | replay | 1/5 | 2/5 | 3/5 | 4/5 | 5/5 | rollouts |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for gen, train, pref, replay, k, n in rows:
        cells = " | ".join(f"{100 * k[f'{i}/5']:.0f}" for i in range(1, 6))
        print(f"| {gen} | {train} | {pref} | {replay} | {cells} | {n} |")
    print()
    print("| preference | replay | runs | 5/5 mean | 5/5 range |")
    print("|---|---|---|---|---|")
    groups: dict[tuple[str, str], list[float]] = {}
    for _, _, pref, replay, k, _ in rows:
        groups.setdefault((pref, replay), []).append(100 * k["5/5"])
    for (pref, replay), vals in sorted(groups.items()):
        print(f"| {pref} | {replay} | {len(vals)} | {sum(vals) / len(vals):.1f} | {min(vals):.0f}-{max(vals):.0f} |")


if __name__ == "__main__":
    main(*sys.argv[1:])
