"""Step-by-step trace of one rollout of a (steered) restruct policy: where a steered rollout goes wrong.

Usage:
    python benchmarks/step_trace.py POLICY_PATH TASK [--seed 0] [--from 0] [--to 320] [--env_state] [--top 3]

Prints, for each step in the range: the product state the tracker is in, the target of the active edge,
the length of its action list, the TCP position, the action sent, the attention's ``a_prt``, the largest
attention weight, the clamp range and the ground-truth labels after the step (BENCHMARKS.md, "Why
skill_chain phi1 reads 1/5").
"""

from __future__ import annotations

import argparse
from typing import Any

import numpy as np
import torch
from lerobot.envs.utils import preprocess_observation

from lerobot_restruct.cli_checks import parse_bool
from lerobot_restruct.evaluate import load_policy, make_task_env, reads_cameras, task_spec


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("policy_path")
    ap.add_argument("task")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--from", dest="first", type=int, default=0)
    ap.add_argument("--to", dest="last", type=int, default=10**6)
    ap.add_argument("--env_state", action="store_true",
                    help="also print the observation's environment_state (object poses, flags) before each step")
    ap.add_argument("--top", type=int, default=0,
                    help="also print the K most attended items of the active list as episode:frame(weight)")
    ap.add_argument("--policy.attention_commit", dest="attention_commit", default=None, type=parse_bool,
                    help="true/false: the inference-time attention_commit on the loaded checkpoint, as "
                    "`lerobot-restruct eval --policy.attention_commit` sets it")
    ap.add_argument("--policy.clamp_items", dest="clamp_items", default=None, type=int,
                    help="N: the inference-time clamp_items on the loaded checkpoint (RestructConfig.clamp_items)")
    args = ap.parse_args()

    policy, pre, post = load_policy(args.policy_path)
    if args.attention_commit is not None:
        policy.config.attention_commit = args.attention_commit
    if args.clamp_items is not None:
        policy.config.clamp_items = args.clamp_items
    # A camera policy gets the env's frames, as lerobot-restruct eval decides it.
    # ``task`` is a suite task or a two-moded MetaWorld one (metaworld-button-press-v3), as in lerobot-restruct eval.
    task, env = task_spec(args.task), make_task_env(args.task, pixels=reads_cameras(policy.config))
    edges = policy.skeleton.pmm.edges
    rec: dict[str, Any] = {}
    controller, logits = policy.controller.forward, policy.controller.attention_logits

    def recording_controller(z: torch.Tensor, ctx: Any, edge: torch.Tensor, keep: Any = None) -> Any:
        rec["out"] = controller(z, ctx, edge, keep)
        return rec["out"]

    def recording_logits(z: torch.Tensor, phi: torch.Tensor, edge: torch.Tensor, acts: torch.Tensor) -> torch.Tensor:
        out = logits(z, phi, edge, acts)
        rec["w"] = torch.softmax(out.masked_fill(~policy.controller.list_mask[edge], float("-inf")), -1)
        return out

    policy.controller.forward, policy.controller.attention_logits = recording_controller, recording_logits  # type: ignore[method-assign]
    obs, _ = env.reset(seed=args.seed)
    policy.reset()
    for t in range(task.max_episode_steps):
        batch = preprocess_observation({k: np.stack([v]) for k, v in obs.items()})
        batch["task"] = [task.description]
        with torch.inference_mode():
            action = post(policy.select_action(pre(batch))).numpy()[0]
        e = policy._last_edges[0]
        _, _, a_prt, lo, hi = (x[0].numpy() for x in rec["out"])
        w = rec.get("w")
        tcp = obs["agent_pos"][:3]
        env_state = f" env={np.round(obs['environment_state'], 3)}" if args.env_state else ""
        obs, _, term, trunc, info = env.step(action)
        if args.first <= t <= args.last:
            wmax = "" if w is None else f" wmax={float(w[0].max()):.2f}"
            if w is not None and args.top > 0:
                k = min(args.top, int(policy.controller.list_mask[e].sum()))
                top_w, top_i = torch.topk(w[0], k)
                eps, frames = policy.controller.list_episode[e], policy.controller.list_frame[e]
                wmax += " top=" + ",".join(
                    f"{int(eps[i])}:{int(frames[i])}({float(v):.2f})" for v, i in zip(top_w, top_i, strict=True)
                )
            print(f"t{t:3d} {policy.current_states[0]:14s} ->{edges[e].target:14s} "
                  f"n={int(policy.controller.list_mask[e].sum()):4d} tcp={np.round(tcp, 3)} act={np.round(action, 2)} "
                  f"prt={np.round(a_prt, 2)}{wmax}{env_state} lo={np.round(lo, 2)} hi={np.round(hi, 2)} "
                  f"{sorted(info['labels'])}")
        if term or trunc or info.get("is_success"):
            break
    print(f"end at t{t}: success={bool(info.get('is_success'))} labels={sorted(info['labels'])}")


if __name__ == "__main__":
    main()
