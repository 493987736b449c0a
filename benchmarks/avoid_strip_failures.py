"""Where avoid_strip rollouts of a (steered) restruct policy end: one line per episode, and a tally.

Usage:
    python benchmarks/avoid_strip_failures.py POLICY_PATH [--seeds 0-49] [--all] [--xy_plot FILE.png]

For each env seed (``lerobot-restruct eval``'s episode ``e`` of eval seed ``s`` is env seed ``s * 100003 + e``)
it rolls the policy out and reports: the strip's side, whether the object came near the strip, success, and
for a failure where it ended: the object's final xy and height, whether the fingers still touch it, the step
at which the gripper was first commanded open after the lift (or "never"), and the tracker's last product
state with the length and gripper clamp range of the list it acts on (BENCHMARKS.md, "avoid_strip (issue
19)"). ``--xy_plot`` draws the object's xy paths, successes green and failures red, strip rectangles grey.
"""

from __future__ import annotations

import argparse
from collections import Counter
from typing import Any

import numpy as np
import torch
from lerobot.envs.utils import preprocess_observation

from lerobot_restruct.envs import get_task, make_env
from lerobot_restruct.envs.avoid_strip import GOAL, GOAL_TOL, STRIP_HALF
from lerobot_restruct.evaluate import load_policy


def _seeds(text: str) -> list[int]:
    out: list[int] = []
    for part in text.split(","):
        lo, _, hi = part.partition("-")
        out += list(range(int(lo), int(hi) + 1)) if hi else [int(lo)]
    return out


def rollout(policy: Any, pre: Any, post: Any, env: Any, task: Any, seed: int) -> dict[str, Any]:
    """One episode: the object's path, labels seen, when it was let go, and the tracker's last list."""
    inner = env.unwrapped
    obs, _ = env.reset(seed=seed)
    policy.reset()
    path, near, lifted, released, success = [], False, False, None, False
    t = 0
    for t in range(task.max_episode_steps):
        batch = preprocess_observation({k: np.stack([v]) for k, v in obs.items()})
        batch["task"] = [task.description]
        with torch.inference_mode():
            action = post(policy.select_action(pre(batch))).numpy()[0]
        obs, _, term, trunc, info = env.step(action)
        labels = info["labels"]
        near |= "near_obstacle" in labels
        lifted |= "object_lifted" in labels
        if lifted and released is None and action[-1] < 0:  # the first opening command after the lift
            released = t
        path.append(inner.pot_pos()[:2].copy())
        if info.get("is_success"):
            success = True
            break
        if term or trunc:
            break
    e = policy._last_edges[0]
    mask = policy.controller.list_mask[e]
    grips = policy.controller.list_actions[e][mask][:, -1]
    pot = inner.pot_pos()
    return {
        "seed": seed, "side": "+y" if inner.strip_xy[1] > 0 else "-y", "strip": inner.strip_xy, "near": near,
        "success": success, "steps": t + 1, "pot": pot, "goal_dist": float(np.linalg.norm(pot[:2] - GOAL)),
        "held": inner.finger_touching(inner._pot_geoms), "released": released,
        "state": policy.current_states[0], "list_n": int(mask.sum()),
        "list_grip": (float(grips.min()), float(grips.max())), "path": np.array(path),
    }


def kind(r: dict[str, Any]) -> str:
    """A short class of a failed episode."""
    where = "in the goal region" if r["goal_dist"] < GOAL_TOL else "outside the goal region"
    if r["released"] is None:
        return f"never opens, fingers {'on' if r['held'] else 'off'} the object, {where}"
    return f"opens {where}"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("policy_path")
    ap.add_argument("--seeds", type=_seeds, default=_seeds("0-49"), help="env seeds, e.g. 0-49 or 0,2,5-9")
    ap.add_argument("--all", action="store_true", help="print successes too")
    ap.add_argument("--xy_plot", default=None, help="save the object's xy paths to this PNG")
    args = ap.parse_args()

    policy, pre, post = load_policy(args.policy_path)
    task, env = get_task("avoid_strip"), make_env("avoid_strip")
    results = [rollout(policy, pre, post, env, task, s) for s in args.seeds]
    tally: Counter[tuple[str, str]] = Counter()
    for r in results:
        what = "success" if r["success"] else kind(r)
        tally[(r["side"], what)] += 1
        if args.all or not r["success"]:
            grip = f" list grip [{r['list_grip'][0]:+.0f}, {r['list_grip'][1]:+.0f}]"
            print(f"seed {r['seed']:6d} strip {r['side']} near={r['near']!s:5s} {what:55s} steps {r['steps']:3d} "
                  f"object ({r['pot'][0]:.3f}, {r['pot'][1]:+.3f}, {r['pot'][2]:.3f}) goal dist {r['goal_dist']:.3f} "
                  f"released at {r['released']} state {r['state']} list n={r['list_n']}{grip}")
    print(f"\n{args.policy_path}: {sum(r['success'] for r in results)} / {len(results)} successes; "
          f"near pass in {sum(r['near'] for r in results)}")
    for (side, what), n in sorted(tally.items()):
        print(f"  strip {side}: {what:55s} {n}")
    if args.xy_plot:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
        from matplotlib.patches import Circle, Rectangle

        fig, axes = plt.subplots(1, 2, figsize=(12, 5), sharey=True)
        for ax, side in zip(axes, ("+y", "-y"), strict=True):
            for r in results:
                if r["side"] != side:
                    continue
                sx, sy = r["strip"]
                ax.add_patch(Rectangle((sx - STRIP_HALF[0], sy - STRIP_HALF[1]), 2 * STRIP_HALF[0], 2 * STRIP_HALF[1],
                                       color="0.85", zorder=0))
                p = r["path"]
                ax.plot(p[:, 0], p[:, 1], color="tab:green" if r["success"] else "tab:red", lw=0.8, alpha=0.7)
                if not r["success"]:
                    ax.plot(p[-1, 0], p[-1, 1], "x", color="tab:red")
            ax.add_patch(Circle(tuple(GOAL), GOAL_TOL, fill=False, ls="--"))
            ax.set_title(f"strip at {side}")
            ax.set_xlabel("x (m)")
            ax.set_aspect("equal")
        axes[0].set_ylabel("y (m)")
        fig.suptitle(f"{args.policy_path}\nobject xy: success green, failure red (x: where it ended)", fontsize=8)
        fig.savefig(args.xy_plot, dpi=110, bbox_inches="tight")
        print(f"xy plot: {args.xy_plot}")


if __name__ == "__main__":
    main()
