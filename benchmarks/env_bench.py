"""Task suite benchmark: env speed, demo generation time, and scripted-expert success per mode.

    .venv/bin/python benchmarks/env_bench.py [--tasks stack_cube peg_insert] [--episodes 100]
        [--steps 20000] [--demos 100] [--noise 0.1]

Prints three tables:

1. env steps/s on one core (state observations only) with random actions and with the scripted
   expert in the loop;
2. wall time to generate ``--demos`` stack_cube demonstrations with ``lerobot-restruct generate``'s
   function (LeRobotDataset v3, state only);
3. expert success per mode over ``--episodes`` seeded episodes (seeds 0..N-1), with mean episode length.
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")  # one core, as the targets are stated
os.environ.setdefault("HF_HUB_OFFLINE", "1")

import numpy as np  # noqa: E402
from tqdm import tqdm  # noqa: E402

from lerobot_restruct.envs import get_task, make_env, make_expert  # noqa: E402
from lerobot_restruct.envs.generate import generate_dataset  # noqa: E402


def steps_per_second(task: str, steps: int, expert: bool) -> tuple[float, float]:
    """Env steps per CPU second and per wall second (state observations) over ``steps`` steps, resets included.

    CPU seconds (``time.process_time``) measure what one core gives this single-threaded loop; wall
    seconds are lower whenever the machine is shared.
    """
    spec = get_task(task)
    env = make_env(task)
    rng = np.random.default_rng(0)
    actions = rng.uniform(-1, 1, size=(steps, spec.action_dim)).astype(np.float32)
    episode = 0
    obs, info = env.reset(seed=episode)
    ex = make_expert(spec, env, spec.modes[episode % len(spec.modes)], episode, 0.1) if expert else None
    c0, t0 = time.process_time(), time.perf_counter()
    for i in range(steps):
        a = ex.act(obs, info) if ex is not None else actions[i]
        obs, _, terminated, truncated, info = env.step(a)
        if terminated or truncated:
            episode += 1
            obs, info = env.reset(seed=episode)
            if expert:
                ex = make_expert(spec, env, spec.modes[episode % len(spec.modes)], episode, 0.1)
    return steps / (time.process_time() - c0), steps / (time.perf_counter() - t0)


def expert_success(task: str, episodes: int, noise: float) -> list[tuple[str, int, int, float, float]]:
    """(mode, successes, episodes, mean length, max length) per mode over seeds 0..episodes-1."""
    spec = get_task(task)
    env = make_env(task)
    rows = []
    for mode in spec.modes:
        ok, lengths = 0, []
        for seed in tqdm(range(episodes), desc=f"{task}/{mode}", leave=False):
            obs, info = env.reset(seed=seed)
            ex = make_expert(spec, env, mode, seed, noise)
            steps = 0
            success = False
            while True:
                obs, _, terminated, truncated, info = env.step(ex.act(obs, info))
                steps += 1
                success = success or info["is_success"]
                if terminated or truncated:
                    break
            ok += int(success)
            lengths.append(steps)
        rows.append((mode, ok, episodes, float(np.mean(lengths)), float(np.max(lengths))))
    return rows


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--tasks", nargs="+", default=["stack_cube", "peg_insert"])
    p.add_argument("--episodes", type=int, default=100)
    p.add_argument("--steps", type=int, default=20000)
    p.add_argument("--demos", type=int, default=100)
    p.add_argument("--noise", type=float, default=0.1)
    args = p.parse_args()

    print("## env speed (one core, state observations)")
    print("| task | random actions: steps/CPU-s (steps/wall-s) | expert in the loop: steps/CPU-s (steps/wall-s) |")
    print("|---|---|---|")
    for task in args.tasks:
        rc, rw = steps_per_second(task, args.steps, expert=False)
        ec, ew = steps_per_second(task, args.steps, expert=True)
        print(f"| {task} | {rc:,.0f} ({rw:,.0f}) | {ec:,.0f} ({ew:,.0f}) |")

    print(f"\n## generating {args.demos} stack_cube demonstrations (state only)")
    import lerobot.datasets.lerobot_dataset  # noqa: F401  (import time is not generation time)

    with tempfile.TemporaryDirectory() as tmp:
        c0, t0 = time.process_time(), time.perf_counter()
        generate_dataset("stack_cube", args.demos, Path(tmp) / "ds", seed=0, noise=args.noise, progress=False)
        dc, dt = time.process_time() - c0, time.perf_counter() - t0
    print(f"| demos | CPU seconds | wall seconds |\n|---|---|---|\n| {args.demos} | {dc:.1f} | {dt:.1f} |")

    print(f"\n## expert success per mode ({args.episodes} seeded episodes, noise {args.noise})")
    print("| task | mode | success | mean steps | max steps |\n|---|---|---|---|---|")
    for task in args.tasks:
        for mode, ok, n, mean_len, max_len in expert_success(task, args.episodes, args.noise):
            print(f"| {task} | {mode} | {ok}/{n} ({100 * ok / n:.0f}%) | {mean_len:.1f} | {max_len:.0f} |")


if __name__ == "__main__":
    main()
