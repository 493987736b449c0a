"""Steering latency, from formula to steered skeleton / policy, without a VLM (target: median <= 100 ms).

Usage:
    python benchmarks/steer_bench.py [--tasks stack_cube,seq_push,...] [--episodes 100] [--repeat 15]
                                     [--cache outputs/steer_bench] [--skeleton NAME=PATH ...] [--no-policy]

For each task of the suite a skeleton is extracted once, as training builds it (``--episodes``
scripted demos, the extraction settings of ``configs/policy/<task>.json``), and cached as JSON
under ``--cache``; or pass
skeletons directly with ``--skeleton name=path`` (a skeleton JSON or a checkpoint folder).
Then every named preference of the task (LTLf over task labels, so the timing includes
label grounding and any refinement) is steered with strict, compositional and no replay,
and ``policy.steer(formula)`` is timed on a RestructPolicy built for the skeleton.
Each row is the median (and 90th percentile) of ``--repeat`` calls after one warm-up call.
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import time
from pathlib import Path
from typing import Any

os.environ.setdefault("OMP_NUM_THREADS", "1")

import torch  # noqa: E402
from tqdm import tqdm  # noqa: E402

from lerobot_restruct.skeleton import Skeleton  # noqa: E402
from lerobot_restruct.steering import SteeringError, steer_skeleton  # noqa: E402

torch.set_num_threads(1)
MODES = ("strict", "compositional", "none")


def task_extraction(task: str) -> dict[str, Any]:
    """The extraction settings of the task's ready training config (``configs/policy/<task>.json``)."""
    from lerobot_restruct.configs import ready_config

    return dict(ready_config(task).get("policy", {}).get("extraction", {}))


def suite_skeleton(task: str, episodes: int, cache: Path) -> Skeleton:
    """The task's skeleton, as training builds it: ``episodes`` generated demos, the extraction settings
    of ``configs/policy/<task>.json``; from the cache when it is there (else extracted, then cached)."""
    settings = task_extraction(task)
    # The state kind is part of the cache key: a phase skeleton is another skeleton of the same demos.
    states = settings.get("lstar", {}).get("states", "history")
    kind = "" if states == "history" else f"_{states}"
    path = cache / f"{task}_{episodes}{kind}.skeleton.json"
    if path.is_file():
        return Skeleton.load(path)
    from lerobot_restruct.envs.generate import generate_dataset
    from lerobot_restruct.skeleton.extract import ExtractionConfig, extract_from_dataset

    root = cache / f"{task}_{episodes}_dataset"
    if not (root / "meta" / "info.json").is_file():
        generate_dataset(task, episodes, root, seed=0, progress=False)
    sk = extract_from_dataset(root, config=ExtractionConfig.from_dict(settings), progress=False)
    cache.mkdir(parents=True, exist_ok=True)
    sk.save(path)
    return sk


def load_skeleton(path: str) -> Skeleton:
    p = Path(path)
    if p.is_dir():
        from lerobot_restruct.policy_skeleton import load_skeleton_from_path

        return load_skeleton_from_path(p)
    return Skeleton.load(p)


def make_policy(sk: Skeleton, spec: Any) -> Any:
    """A RestructPolicy (default controller) whose inputs are the skeleton's feature keys, sized by the task."""
    from lerobot.configs import FeatureType, PolicyFeature

    from lerobot_restruct.configuration_restruct import RestructConfig
    from lerobot_restruct.modeling_restruct import RestructPolicy

    dims = {"observation.state": (FeatureType.STATE, spec.state_dim),
            "observation.environment_state": (FeatureType.ENV, spec.env_state_dim)}
    keys = sk.feature_keys or ["observation.state", "observation.environment_state"]
    cfg = RestructConfig(
        skeleton=sk.to_json(),
        device="cpu",
        input_features={k: PolicyFeature(dims[k][0], (dims[k][1],)) for k in keys},
        output_features={"action": PolicyFeature(FeatureType.ACTION, (sk.action_dim,))},
    )
    p = RestructPolicy(cfg)
    p.eval()
    return p


def timed(fn: Any, repeat: int) -> tuple[list[float], list[float], Any]:
    """Wall-clock and process CPU milliseconds of ``repeat`` calls (after one warm-up call)."""
    out = fn()  # warm-up (imports, caches)
    wall, cpu = [], []
    for _ in range(repeat):
        t0, c0 = time.perf_counter(), time.process_time()
        out = fn()
        wall.append(1e3 * (time.perf_counter() - t0))
        cpu.append(1e3 * (time.process_time() - c0))
    return wall, cpu, out


def p90(xs: list[float]) -> float:
    s = sorted(xs)
    return s[min(len(s) - 1, int(round(0.9 * (len(s) - 1))))]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--tasks", default="stack_cube,seq_push,skill_chain,can_sorting,cone_cover,avoid_strip,peg_insert")
    ap.add_argument("--episodes", type=int, default=100, help="demos per task (the training configs' 100)")
    ap.add_argument("--repeat", type=int, default=15)
    ap.add_argument("--cache", default="outputs/steer_bench")
    ap.add_argument("--skeleton", action="append", default=[], help="NAME=PATH: time this skeleton instead")
    ap.add_argument("--no-policy", action="store_true", help="skip timing policy.steer()")
    args = ap.parse_args(argv)

    from lerobot_restruct.envs import get_task

    jobs: list[tuple[str, Skeleton, Any]] = []
    if args.skeleton:
        for item in args.skeleton:
            name, _, path = item.partition("=")
            jobs.append((name, load_skeleton(path), get_task(name)))
    else:
        for task in tqdm(args.tasks.split(","), desc="skeletons", file=sys.stderr):
            jobs.append((task, suite_skeleton(task, args.episodes, Path(args.cache)), get_task(task)))

    print("| task | skeleton Q/E/symbols/trajs | pref | replay | DFA states | product states | accepted/rejected | "
          "median ms | p90 ms | median CPU ms | of which DFA ms |")
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    medians: list[float] = []
    policy_medians: list[float] = []
    for task, sk, spec in jobs:
        size = f"{len(sk.pmm.states)}/{len(sk.pmm.edges)}/{len(sk.alphabet.symbols)}/{len(sk.trajectories)}"
        policy = None if args.no_policy else make_policy(sk, spec)
        for pname, formula in [(p.name, p.formula) for p in spec.preferences.values()]:
            for mode in MODES:
                try:
                    times, cpu, r = timed(lambda f=formula, m=mode, s=sk: steer_skeleton(s, f, replay=m), args.repeat)
                except SteeringError as e:
                    print(f"| {task} | {size} | {pname} | {mode} | - | - | - | {type(e).__name__}: "
                          f"{str(e).splitlines()[0][:70].replace('|', '∨')} | | | |")  # keep the table intact
                    continue
                rr = r.replay_result
                dfa_ms = r.timings["dfa"]
                med = statistics.median(times)
                medians.append(med)
                print(f"| {task} | {size} | {pname} | {mode} | {r.dfa.num_states} | {rr.product_states} | "
                      f"{len(rr.accepted)}/{len(rr.rejected)} | {med:.1f} | {p90(times):.1f} | "
                      f"{statistics.median(cpu):.1f} | {dfa_ms:.1f} |")
            if policy is not None:
                try:
                    times, cpu, _ = timed(lambda f=formula, p=policy: p.steer(f), args.repeat)
                except SteeringError:
                    continue
                med = statistics.median(times)
                policy_medians.append(med)
                print(f"| {task} | {size} | {pname} | policy.steer (strict) | | | | {med:.1f} | {p90(times):.1f} | "
                      f"{statistics.median(cpu):.1f} | |")
    for what, ms in (("steer_skeleton", medians), ("policy.steer", policy_medians)):
        if ms:
            print(f"\n{what}: median of the row medians {statistics.median(ms):.1f} ms, worst row median "
                  f"{max(ms):.1f} ms ({len(ms)} rows)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
