"""Tasks 3-7 of the suite (seq_push, skill_chain, avoid_strip, can_sorting, cone_cover): expert success per mode.

    .venv/bin/python benchmarks/tasks37_bench.py [--tasks seq_push ...] [--episodes 100] [--noise 0.1]

For every task and mode, runs the scripted expert on ``--episodes`` seeded episodes (seeds 0..N-1) and
counts an episode as a success only if the demonstration did what its mode asks:

* the env's own success (or, for experts with ``demo_outcome`` such as skill_chain's subset demos,
  the expert's outcome: its skills done in its order and nothing else), and
* the realised mode equals the requested one (the order of the targets / cans / covered blocks, or
  whether the object passed near the strip).

Prints one table (successes, rate, mean / max episode length, env steps per CPU-second and per
wall-second with the expert in the loop, one single-threaded process: on a shared machine the CPU-second
figure is what one core gives).
"""

from __future__ import annotations

import argparse
import os
import time
from typing import Any

os.environ.setdefault("OMP_NUM_THREADS", "1")  # one core, as the suite's speed targets are stated
os.environ.setdefault("HF_HUB_OFFLINE", "1")

import numpy as np  # noqa: E402
from tqdm import tqdm  # noqa: E402

from lerobot_restruct.envs import get_task, make_env, make_expert  # noqa: E402
from lerobot_restruct.envs.avoid_strip import achieved_mode as avoid_strip_mode  # noqa: E402
from lerobot_restruct.envs.can_sorting import achieved_mode as can_sorting_mode  # noqa: E402
from lerobot_restruct.envs.cone_cover import achieved_mode as cone_cover_mode  # noqa: E402
from lerobot_restruct.envs.seq_push import achieved_mode as seq_push_mode  # noqa: E402

TASKS = ["seq_push", "skill_chain", "avoid_strip", "can_sorting", "cone_cover"]


def realised_mode_ok(task: str, mode: str, env: Any, trace: list[frozenset[str]]) -> bool:
    """Whether the episode realised ``mode`` (skill_chain: checked by the expert's outcome instead)."""
    if task == "seq_push":
        return seq_push_mode(env) == mode
    if task == "avoid_strip":
        return avoid_strip_mode(trace) == mode
    if task == "can_sorting":
        return can_sorting_mode(trace) == mode
    if task == "cone_cover":
        return cone_cover_mode(trace) == mode
    return True


def run_mode(task: str, mode: str, episodes: int, noise: float) -> dict[str, Any]:
    """Expert success of one mode over seeds 0..episodes-1."""
    spec = get_task(task)
    env = make_env(task)
    ok, lengths, steps_total, t_total, cpu_total = 0, [], 0, 0.0, 0.0
    for seed in tqdm(range(episodes), desc=f"{task}/{mode}", leave=False):
        obs, info = env.reset(seed=seed)
        expert = make_expert(spec, env, mode, seed, noise)
        judge = getattr(expert, "demo_outcome", None)
        trace = [info["labels"]]
        success, steps = False, 0
        t0, c0 = time.perf_counter(), time.process_time()
        for _ in range(env._max_episode_steps):
            obs, _, terminated, truncated, info = env.step(expert.act(obs, info))
            steps += 1
            trace.append(info["labels"])
            if judge is not None:
                outcome = judge(info)
                if outcome is not None:
                    success = bool(outcome)
                    break
            else:
                success = success or bool(info["is_success"])
            if terminated or truncated:
                break
        t_total += time.perf_counter() - t0
        cpu_total += time.process_time() - c0
        steps_total += steps
        ok += int(success and realised_mode_ok(task, mode, env, trace))
        lengths.append(steps)
    return {
        "task": task,
        "mode": mode,
        "ok": ok,
        "n": episodes,
        "mean_len": float(np.mean(lengths)),
        "max_len": int(np.max(lengths)),
        "steps_per_s": steps_total / t_total,
        "steps_per_cpu_s": steps_total / cpu_total,
    }


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--tasks", nargs="+", default=TASKS, choices=TASKS)
    p.add_argument("--episodes", type=int, default=100)
    p.add_argument("--noise", type=float, default=0.1)
    args = p.parse_args()
    rows = []
    for task in args.tasks:
        for mode in get_task(task).modes:
            rows.append(run_mode(task, mode, args.episodes, args.noise))
            r = rows[-1]
            print(f"  {task}/{mode}: {r['ok']}/{r['n']}", flush=True)
    print(f"\nexpert success per mode, noise {args.noise}, seeds 0..{args.episodes - 1}, one core")
    head = f"| {'task':<12} | {'mode':<15} | {'success':>9} | {'rate':>6} | {'mean len':>8} | {'max len':>7} |"
    print(head + " steps/CPU-s | steps/wall-s |")
    print(f"|{'-' * 14}|{'-' * 17}|{'-' * 11}|{'-' * 8}|{'-' * 10}|{'-' * 9}|-------------|--------------|")
    for r in rows:
        print(
            f"| {r['task']:<12} | {r['mode']:<15} | {r['ok']:>4}/{r['n']:<4} | {r['ok'] / r['n']:>6.0%} | "
            f"{r['mean_len']:>8.1f} | {r['max_len']:>7d} | {r['steps_per_cpu_s']:>11.0f} | {r['steps_per_s']:>12.0f} |"
        )


if __name__ == "__main__":
    main()
