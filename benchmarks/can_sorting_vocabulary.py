"""can_sorting at skeleton level (issue 20): the cluster table and phi1 / phi2 steered strict and compositional.

    python benchmarks/can_sorting_vocabulary.py --skeleton sk.json --dataset data/can_sorting

Prints, per cluster, its size and the labels on at least half of its frames; then, per pair of cans, how
close the carries of the two cans come in the skeleton's normalised features (where a stitched plan could
hand a held can over from one demonstration's carry to another's: the junction check's distance); then, per
preference and replay mode, whether steering succeeds, the rewritten labels, the steered skeleton's size
and, for each stored segment, the demonstration (episode, mode) it comes from and its cluster sequence.
Results: BENCHMARKS.md, sections "can_sorting: a vocabulary that composes (issue 20)" and "can_sorting: a
factored alphabet".
"""

from __future__ import annotations

import argparse
import itertools
import time

import numpy as np

from lerobot_restruct.envs import get_task
from lerobot_restruct.envs.can_sorting import COLORS
from lerobot_restruct.skeleton import Skeleton
from lerobot_restruct.skeleton.dataset import load_dataset_episodes
from lerobot_restruct.skeleton.extract.features import RelativeFeatureMap
from lerobot_restruct.skeleton.replay import DEFAULT_JUNCTION_THRESHOLD
from lerobot_restruct.steering import steer_skeleton
from lerobot_restruct.steering.errors import SteeringError
from lerobot_restruct.steering.grounding import label_fractions

MAJORITY = 0.5


def collapse(symbols: list[str]) -> list[str]:
    """The cluster sequence with repeats collapsed."""
    return [s for i, s in enumerate(symbols) if i == 0 or s != symbols[i - 1]]


def carry_distances(sk: Skeleton, episodes: list) -> None:
    """Per pair of cans: how near the carries of the two come in the skeleton's normalised features.

    A carry frame holds the can and is over no bowl. Prints the nearest distance, the share of the first
    can's carry frames with a carry frame of the second within the default junction threshold, and the
    TCP where they come nearest.
    """
    if sk.meta.get("state_encoder") or sk.meta.get("image_encoder"):
        print("\n(carry distances: only for state and relative skeletons; this one has an encoder)")
        return
    x = np.concatenate([ep.observations for ep in episodes]).astype(np.float64)
    fmap = sk.meta.get("feature_map")
    feats = RelativeFeatureMap.from_dict(fmap).apply(x) if fmap else x
    z = sk.alphabet.normalize(np.asarray(feats, dtype=np.float64))
    labels = [lab for ep in episodes for lab in ep.labels]
    over_bowl = np.array([any(f"above_{b}_bowl" in lab for b in COLORS) for lab in labels])
    carry = {c: np.array([f"holding_{c}" in lab for lab in labels]) & ~over_bowl for c in COLORS}
    thr = DEFAULT_JUNCTION_THRESHOLD
    print(f"\n| carry of | to a carry of | frames | nearest | share within {thr} | TCP there (m) |")
    print("|---|---|---|---|---|---|")
    for a, b in itertools.permutations(COLORS, 2):
        za, zb = z[carry[a]], z[carry[b]]
        d = np.full(len(za), np.inf)
        for i in range(0, len(zb), 512):  # chunks keep the distance matrix small
            d = np.minimum(d, np.linalg.norm(za[:, None, :] - zb[None, i:i + 512, :], axis=2).min(1))
        k = int(d.argmin())
        print(f"| {a} | {b} | {len(za)} / {len(zb)} | {d[k]:.2f} | {(d <= thr).mean():.2f} | "
              f"{np.round(x[carry[a]][k, :3], 3).tolist()} |")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--skeleton", required=True)
    ap.add_argument("--dataset", required=True, help="the dataset it was extracted from (for the episodes' modes)")
    args = ap.parse_args()
    spec = get_task("can_sorting")
    sk = Skeleton.load(args.skeleton)
    episodes, _, _ = load_dataset_episodes(args.dataset)
    mode_of = {ep.episode_index: spec.modes[ep.mode] for ep in episodes if ep.mode is not None}
    fractions = label_fractions(sk)
    sizes = {s: n for s, n in zip(*_symbol_sizes(sk), strict=True)}
    print(f"skeleton: {len(sk.pmm.states)} states, {len(sk.pmm.edges)} edges, {len(sk.alphabet.symbols)} symbols, "
          f"{len(sk.trajectories)} representative trajectories; definitions in meta: "
          f"{len(sk.meta.get('label_definitions') or {})}")
    print("| cluster | stored frames | labels on >= 50% of its frames |\n|---|---|---|")
    for sym in sk.alphabet.symbols:
        held = sorted((lab for lab, f in fractions.get(sym, {}).items() if f >= MAJORITY),
                      key=lambda lab: -fractions[sym][lab])
        shown = ", ".join(f"{lab} {100 * fractions[sym][lab]:.0f}%" for lab in held)
        print(f"| {sym} | {sizes.get(sym, 0)} | {shown} |")
    carry_distances(sk, episodes)
    for name in ("phi1", "phi2"):
        formula = spec.preferences[name].formula
        for replay in ("strict", "compositional"):
            t0 = time.perf_counter()
            try:
                result = steer_skeleton(sk, formula, vocabulary="labels", replay=replay)
            except SteeringError as e:
                print(f"\n{name} {replay}: FAILED ({time.perf_counter() - t0:.1f} s): {type(e).__name__}: {e}")
                continue
            steered = result.skeleton
            print(f"\n{name} {replay}: ok ({time.perf_counter() - t0:.1f} s); steered {len(steered.pmm.states)} "
                  f"states, {len(steered.pmm.edges)} edges, {len(steered.trajectories)} segments/trajectories")
            print("\n".join("  " + line for line in result.summary().splitlines()[:40]))
            for tr in steered.trajectories[:12]:
                print(f"  from episode {tr.episode} ({mode_of.get(tr.episode, '?')}): {' '.join(collapse(tr.symbols))}")


def _symbol_sizes(sk: Skeleton) -> tuple[list[str], list[int]]:
    """Each symbol and its number of stored feature rows."""
    names = list(sk.alphabet.symbols)
    rows = list(sk.alphabet.feature_symbols)
    return names, [rows.count(s) for s in names]


if __name__ == "__main__":
    main()
