"""How many can_sorting rollouts fail with a can thrown by the physics (no finger near it), not by the policy.

Usage:
    python benchmarks/can_sorting_ejections.py CKPT [--episodes 50] [--seeds 0,1,2]

Runs ``lerobot-restruct eval``'s own rollouts (``evaluate.rollout`` with its ``on_step`` hook, the same
seeds and scenes) and flags an episode when, at some step, a can's centre is more than ``--height`` above the
table while the TCP is more than ``--far`` from it: a can that leaves a bowl or the table without being held
(BENCHMARKS.md, "can_sorting with 4 times the demonstrations"). Prints one JSON line.
"""

from __future__ import annotations

import argparse
import json

import numpy as np

from lerobot_restruct.evaluate import load_policy, rollout


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("policy_path")
    ap.add_argument("--episodes", type=int, default=50, help="episodes per seed")
    ap.add_argument("--seeds", default="0,1,2")
    ap.add_argument("--height", type=float, default=0.09, help="a can's centre this high (m): in the air")
    ap.add_argument("--far", type=float, default=0.10, help="the TCP at least this far from it (m): not held")
    args = ap.parse_args()
    policy, pre, post = load_policy(args.policy_path)
    seeds = [int(s) for s in args.seeds.split(",")]
    thrown: dict[int, bool] = {}

    def on_step(i: int, obs: dict[str, np.ndarray]) -> None:
        cans = obs["environment_state"].reshape(3, 3)  # red, green, blue can centres
        away = np.linalg.norm(cans - obs["agent_pos"][None, :3], axis=1) > args.far
        thrown[i] = thrown.get(i, False) or bool(np.any((cans[:, 2] > args.height) & away))

    records = rollout(policy, pre, post, "can_sorting", seeds, args.episodes, on_step=on_step)
    failures = [i for i, r in enumerate(records) if not r.success]
    print(json.dumps({
        "episodes": len(records),
        "failures": len(failures),
        "failures_with_a_thrown_can": sum(thrown.get(i, False) for i in failures),
        "episodes_with_a_thrown_can": sum(thrown.values()),
    }))  # fmt: skip


if __name__ == "__main__":
    main()
