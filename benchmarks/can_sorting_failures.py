"""Why can_sorting rollouts fail: the first thing that went wrong in each failing episode, counted.

Usage:
    python benchmarks/can_sorting_failures.py CKPT [--episodes 50] [--seeds 0,1,2]

Runs ``lerobot-restruct eval``'s own rollouts (``evaluate.rollout`` with its ``on_step`` hook: the same seeds
and scenes) and reads each episode's TCP, opening and can positions. The first event of a failing episode is
one of:

- ``pushed``: a standing can moved more than 1.5 cm on the table before the gripper first closed on it;
- ``slipped``: the gripper closed on a standing can (the TCP within 5 cm of it), the hand then rose more than
  2 cm above the can's centre and the can was not lifted: it slid out of the fingers;
- ``missed_grasp``: the gripper closed on a standing can and neither lifted it nor rose without it;
- ``dropped``: a lifted can came down outside every bowl;
- ``thrown``: a can more than 9 cm up with the TCP more than 10 cm away (no finger holds it: the physics threw
  it, BENCHMARKS.md "can_sorting with 4 times the demonstrations");
- ``unfinished``: none of these, and the episode ran out of steps with some can not placed.

Also the lateral TCP-to-can offset at every close: of the grasps that lifted their can (how precise the controller
is where it works) and of the others.
Prints a table and one JSON line.
"""

from __future__ import annotations

import argparse
import json
from collections import Counter

import numpy as np

from lerobot_restruct.envs.can_sorting import BOWL_R, BOWL_XY, CAN_HALF_H, COLORS, OPEN
from lerobot_restruct.evaluate import load_policy, rollout

NEAR_XY = 0.05  # a close with the TCP this near a can (xy) is a grasp of that can
PUSH = 0.015  # a standing can that moved this far (xy) was pushed
LIFTED = CAN_HALF_H + 0.02  # a can's centre this high has been lifted


def classify(
    tcp: np.ndarray, opening: np.ndarray, cans: np.ndarray
) -> tuple[tuple[int, str, int] | None, list[float], list[float]]:
    """``((step, event, can index) of the first event or None, offsets of the other grasps, offsets of lifting
    grasps)`` of one episode.

    ``tcp`` ``[T, 3]``, ``opening`` ``[T]``, ``cans`` ``[T, 3, 3]`` (red, green, blue centres).
    """
    events: list[tuple[int, str, int]] = []
    missed, good = [], []
    n = len(tcp)
    lifted_at = [next((t for t in range(n) if cans[t, k, 2] > LIFTED), n) for k in range(3)]
    first_close = [n, n, n]
    for t in (t for t in range(1, n) if opening[t - 1] >= OPEN > opening[t]):
        standing = [k for k in range(3) if cans[t, k, 2] < LIFTED]
        d = [np.linalg.norm(tcp[t, :2] - cans[t, k, :2]) for k in standing]
        if not standing or min(d) > NEAR_XY:
            continue
        k = standing[int(np.argmin(d))]
        first_close[k] = min(first_close[k], t)
        after = range(t, min(n, t + 30))
        if any(cans[u, k, 2] > LIFTED for u in after):
            good.append(float(min(d)))
            continue
        missed.append(float(min(d)))
        rose = max(tcp[u, 2] - cans[u, k, 2] for u in after) > 0.02
        events.append((t, "slipped" if rose else "missed_grasp", k))
    for k in range(3):
        start = cans[0, k, :2]
        before = min(lifted_at[k], first_close[k])
        moved = np.linalg.norm(cans[:before, k, :2] - start, axis=1) > PUSH
        if moved.any():
            events.append((int(np.argmax(moved)), "pushed", k))
        if lifted_at[k] < n:
            down = [t for t in range(lifted_at[k], n) if cans[t, k, 2] < CAN_HALF_H + 0.01]
            if down:
                t = down[0]
                inside = any(np.linalg.norm(cans[t, k, :2] - BOWL_XY[b]) < BOWL_R for b in COLORS)
                if not inside:
                    events.append((t, "dropped", k))
    flying = (cans[:, :, 2] > 0.09) & (np.linalg.norm(cans - tcp[:, None, :], axis=2) > 0.10)  # [T, 3]
    thrown = np.nonzero(flying.any(1))[0]
    if len(thrown):
        t = int(thrown[0])
        events.append((t, "thrown", int(np.argmax(flying[t]))))
    return (min(events) if events else None), missed, good


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("policy_path")
    ap.add_argument("--episodes", type=int, default=50, help="episodes per seed")
    ap.add_argument("--seeds", default="0,1,2")
    ap.add_argument(
        "--detail",
        action="store_true",
        help="also print each failing episode's first event: step, can, TCP and can positions",
    )
    args = ap.parse_args()
    policy, pre, post = load_policy(args.policy_path)
    seeds = [int(s) for s in args.seeds.split(",")]
    steps: dict[int, list[tuple[np.ndarray, np.ndarray]]] = {}

    def on_step(i: int, obs: dict[str, np.ndarray]) -> None:
        steps.setdefault(i, []).append((obs["agent_pos"][:4].copy(), obs["environment_state"].reshape(3, 3).copy()))

    records = rollout(policy, pre, post, "can_sorting", seeds, args.episodes, on_step=on_step)
    firsts: Counter[str] = Counter()
    missed_all, good_all = [], []
    for i, r in enumerate(records):
        agent = np.stack([a for a, _ in steps[i]])
        cans = np.stack([c for _, c in steps[i]])
        first, missed, good = classify(agent[:, :3], agent[:, 3], cans)
        good_all += good
        missed_all += missed
        if not r.success:
            firsts["unfinished" if first is None else first[1]] += 1
            if args.detail and first is not None:
                t, name, k = first
                print(
                    f"episode {i}: t{t} {name} {COLORS[k]} can; TCP {np.round(agent[t, :3], 3).tolist()} "
                    f"opening {agent[t, 3]:.3f}; can {np.round(cans[t, k], 3).tolist()}, "
                    f"at t0 {np.round(cans[0, k], 3).tolist()}"
                )
    fails = sum(firsts.values())
    print(f"{len(records)} episodes, {fails} failures; first event of each failure:")
    for name in ("pushed", "slipped", "missed_grasp", "dropped", "thrown", "unfinished"):
        print(f"  {name:13s} {firsts[name]:4d}")

    def stats(x: list[float]) -> str:
        if not x:
            return "-"
        return f"{len(x)} grasps, offset median {np.median(x) * 100:.1f} cm, max {max(x) * 100:.1f} cm"

    print(f"lifting grasps: {stats(good_all)}")
    print(f"other grasps:   {stats(missed_all)}")
    print(json.dumps({
        "episodes": len(records),
        "failures": fails,
        "first_event": dict(firsts),
        "lifting_grasp_offset_cm": None if not good_all else round(float(np.median(good_all)) * 100, 2),
        "other_grasp_offset_cm": None if not missed_all else round(float(np.median(missed_all)) * 100, 2),
    }))  # fmt: skip


if __name__ == "__main__":
    main()
