"""Compositional steering on skill_chain at the skeleton level: does phi1 / phi2 steer, and is every plan in order?

    OMP_NUM_THREADS=1 HF_HUB_OFFLINE=1 .venv/bin/python benchmarks/skill_chain_compositional.py \
        [--episodes 40] [--seed 0] [--root DIR] [--walks 2000]

Generates ``--episodes`` skill_chain demos (``generate_dataset("skill_chain", N, root, seed)``, unless ``--root``
holds a dataset already), extracts the skeleton with the extraction settings of
``configs/policy/skill_chain.json``, and prints:

1. the data: how many demos do all five skills, and how many do them in phi1's / phi2's order back to
   back (the order of the onsets of the persistent skill labels in the ground-truth labels);
2. per preference: the replay used (strict first, then compositional), the join, the steered size,
   the label grounding, and two checks of the steered skeleton:
   - *DFA-consistent*: every steered edge moves the DFA component by the preference's DFA, the initial
     state is ``(q0, s0)`` and every accepting state is DFA-accepting; so every path from the initial
     state to acceptance is a word the DFA accepts (proof, not a sample);
   - *walks in order*: random walks from the initial state to acceptance over the steered edges; for each,
     the order of the first visits of the skills' grounded phase clusters must be the preference's order.
"""

from __future__ import annotations

import argparse
import json
import os
import random
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")

from lerobot_restruct.envs import get_task  # noqa: E402
from lerobot_restruct.envs.generate import generate_dataset  # noqa: E402
from lerobot_restruct.envs.skill_chain import SKILL_LABELS, SKILL_PHASES, SKILLS  # noqa: E402
from lerobot_restruct.skeleton import SteeringError, split_product_state  # noqa: E402
from lerobot_restruct.skeleton.dataset import load_dataset_episodes  # noqa: E402
from lerobot_restruct.skeleton.extract import extract_from_dataset  # noqa: E402
from lerobot_restruct.skeleton.extract.config import ExtractionConfig  # noqa: E402
from lerobot_restruct.steering.pipeline import steer_skeleton  # noqa: E402

CONFIG = Path(__file__).resolve().parent.parent / "configs" / "policy" / "skill_chain.json"
PHASE_OF_LABEL = {SKILL_LABELS[s]: SKILL_PHASES[s] for s in SKILLS}


def onset_order(labels: list[frozenset[str]] | list[set[str]]) -> list[str]:
    """The persistent skill labels in the order they first hold."""
    out: list[str] = []
    for row in labels:
        for lab in sorted(row):
            if lab in PHASE_OF_LABEL and lab not in out:
                out.append(lab)
    return out


def dfa_consistent(result: object) -> bool:
    """Every steered edge follows the DFA; initial (q0, s0); accepting states DFA-accepting."""
    r = result  # SteerResult
    dfa = r.dfa  # type: ignore[attr-defined]
    pmm = r.skeleton.pmm  # type: ignore[attr-defined]
    letter = {a: i for i, a in enumerate(dfa.alphabet)}
    if split_product_state(pmm.initial)[1] != dfa.initial:
        return False
    for e in pmm.edges:
        s, s2 = split_product_state(e.source)[1], split_product_state(e.target)[1]
        if dfa.transitions[s][letter[e.symbol]] != s2:
            return False
    return all(split_product_state(q)[1] in dfa.accepting for q in pmm.accepting or [])


def walks_in_order(result: object, order: tuple[str, ...], walks: int, seed: int) -> tuple[int, int]:
    """``(walks whose first visits of the grounded phase clusters follow order, walks that reached acceptance)``."""
    r = result
    pmm = r.skeleton.pmm  # type: ignore[attr-defined]
    grounding = r.grounding  # type: ignore[attr-defined]
    cluster_phase = {c: lab for lab, g in grounding.labels.items() for c in g.clusters}
    want = [PHASE_OF_LABEL[lab] for lab in order]
    acc = set(pmm.accepting or [])
    out: dict[str, list] = {}
    for e in pmm.edges:
        out.setdefault(e.source, []).append(e)
    rng = random.Random(seed)
    ok = reached = 0
    for _ in range(walks):
        q, seen = pmm.initial, []
        for _ in range(5000):
            if q in acc and rng.random() < 0.2:
                break
            edges = out.get(q)
            if not edges:
                break
            e = rng.choice(edges)
            ph = cluster_phase.get(e.symbol)
            if ph is not None and ph not in seen:
                seen.append(ph)
            q = e.target
        if q in acc:
            reached += 1
            ok += seen == want
    return ok, reached


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--episodes", type=int, default=40)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--root", default=None, help="dataset folder (generated there if absent or empty)")
    ap.add_argument("--walks", type=int, default=2000)
    ap.add_argument("--save_skeleton", default=None, help="also write the extracted skeleton JSON here")
    args = ap.parse_args(argv)
    root = Path(args.root) if args.root else Path(tempfile.mkdtemp(prefix="sc_comp_")) / "skill_chain"
    t0 = time.perf_counter()
    if not (root / "meta" / "info.json").is_file():
        generate_dataset("skill_chain", args.episodes, root, seed=args.seed)
    t_gen = time.perf_counter() - t0
    # The joins are measured on ENAP's history skeleton (what the table in BENCHMARKS.md shows), whatever
    # state kind the ready config trains with (skill_chain's now trains on the phase skeleton).
    extraction = json.loads(CONFIG.read_text())["policy"]["extraction"]
    extraction["lstar"] = {**extraction.get("lstar", {}), "states": "history"}
    t0 = time.perf_counter()
    sk = extract_from_dataset(root, config=ExtractionConfig.from_dict(extraction))
    t_ext = time.perf_counter() - t0
    if args.save_skeleton:
        sk.save(args.save_skeleton)
    task = get_task("skill_chain")
    eps, _, _ = load_dataset_episodes(root)
    orders = [onset_order(ep.labels) for ep in eps]
    print(f"dataset {root}: {len(eps)} demos (generated in {t_gen:.0f} s), extraction settings {extraction} "
          f"({t_ext:.0f} s): {len(sk.pmm.states)} states, alphabet {sk.alphabet.symbols}, "
          f"{len(sk.trajectories)} representative trajectories")
    print(f"demos doing all five skills: {sum(len(o) == 5 for o in orders)}")
    print()
    print("| preference | demos in this order (all five, back to back) | replay | join | steered states / edges "
          "| segments | grounding agrees | DFA-consistent | walks in order / reached acceptance | steer ms |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    failures = 0
    for name in ("phi1", "phi2"):
        pref = task.preferences[name]
        in_order = sum(tuple(o) == tuple(pref.order) for o in orders)
        result = None
        used = ""
        for mode in ("strict", "compositional"):
            try:
                result = steer_skeleton(sk, pref.formula, vocabulary="labels", replay=mode)
                used = mode
                break
            except SteeringError as e:
                last = str(e)
        if result is None:
            failures += 1
            print(f"| {name} | {in_order} | failed: {last[:200]} | | | | | | | |")
            continue
        rr = result.replay_result
        g = result.grounding
        agree = f"{g.checked - len(g.disagreeing)}/{g.checked}" if g is not None else "-"
        consistent = dfa_consistent(result)
        ok, reached = walks_in_order(result, pref.order, args.walks, args.seed)
        failures += (not consistent) or ok != reached or reached == 0
        print(f"| {name} | {in_order} | {used} | {rr.join or '-'} | {len(result.skeleton.pmm.states)} / "
              f"{len(result.skeleton.pmm.edges)} | {rr.segments} | {agree} | {consistent} | {ok} / {reached} | "
              f"{result.timings['total']:.0f} |")
        if g is not None:
            for line in g.lines():
                print(f"    {name} grounding: {line}")
    return 1 if failures else 0


if __name__ == "__main__":
    sys.exit(main())
