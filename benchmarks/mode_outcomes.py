"""Do closed-loop rollouts end between the demonstrated modes? Restruct vs a plain MLP (behaviour cloning).

Usage:
    python benchmarks/mode_outcomes.py --task peg_insert --dataset DIR --policy-path CKPT
        [--mlp-steps 12000] [--episodes 50] [--seeds 0,1,2] [--picture PNG]

On a multimodal task the same start is demonstrated in two modes whose motions differ. A policy
trained by plain behaviour cloning (MSE) is pulled to the mean of the two motions where the
observation does not tell the modes apart; in closed loop that shows as rollouts that end in
neither mode. Each task has a scalar "mode coordinate" read from the final observation's
``environment_state``, +1 on one mode and -1 on the other:

- ``peg_insert``: the cosine between the peg's orange-end axis and the hole axis (in the table
  plane): +1 = orange end points into the hole, -1 = white end; an average of the two
  turns leaves the peg across the hole (near 0). "between" = |c| < 0.5 (more than 60 degrees
  off both modes).
- ``seq_push``: the puck's y over the targets' y (A at +1, B at -1); for rollouts that reached
  no target, "between" = |c| < 0.5 (the puck was pushed towards the gap between the targets).

Both policies are rolled out by the project's evaluator on the same seeded episodes; the
demonstrations' own final frames are the reference. Prints a table and, with ``--picture``,
draws the histograms of the mode coordinate.
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import torch

# A script here runs with benchmarks/ first on sys.path: the MLP baseline is policy_sr.py's.
from policy_sr import train_mlp


def peg_coordinate(env_state: np.ndarray) -> float:
    """Cosine of the peg's orange-end axis with the hole axis, in the table plane."""
    axis, hole_axis = env_state[3:5], env_state[9:11]
    return float(axis @ hole_axis / max(np.linalg.norm(axis) * np.linalg.norm(hole_axis), 1e-9))


def seq_push_coordinate(env_state: np.ndarray) -> float:
    """The puck's y over the targets' y: +1 at target A, -1 at target B."""
    from lerobot_restruct.envs.seq_push import TARGET_A

    return float(env_state[1] / TARGET_A[1])


# task -> (mode coordinate of a final environment_state, does this final state count as "between")
COORDINATES: dict[str, tuple[Callable[[np.ndarray], float], Callable[[np.ndarray, float], bool]]] = {
    "peg_insert": (peg_coordinate, lambda s, c: abs(c) < 0.5),
    "seq_push": (seq_push_coordinate, lambda s, c: s[2] < 0.5 and s[3] < 0.5 and abs(c) < 0.5),
}


def closed_loop(
    policy: tuple, task: str, episodes: int, seeds: list[int], batch_size: int
) -> tuple[np.ndarray, np.ndarray]:
    """(final environment_state of every rollout, its success flags)."""
    from lerobot_restruct.evaluate import rollout

    final: dict[int, np.ndarray] = {}

    def keep_last(i: int, obs: dict[str, np.ndarray]) -> None:
        final[i] = np.asarray(obs["environment_state"], dtype=np.float64)

    records = rollout(*policy, task, seeds, episodes, batch_size=batch_size, on_step=keep_last)
    return np.stack([final[i] for i in range(len(records))]), np.array([r.success for r in records])


def _identity(x):
    return x


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--task", required=True, choices=sorted(COORDINATES))
    ap.add_argument("--dataset", required=True, help="the demonstrations both policies were trained on")
    ap.add_argument("--policy-path", required=True, help="a restruct checkpoint trained on --dataset")
    ap.add_argument("--mlp-steps", type=int, default=12000)
    ap.add_argument("--episodes", type=int, default=50)
    ap.add_argument("--seeds", default="0,1,2")
    ap.add_argument("--batch-size", type=int, default=25)
    ap.add_argument("--picture", default=None, help="write histograms of the mode coordinate to this PNG")
    args = ap.parse_args(argv)
    torch.set_num_threads(1)
    seeds = [int(s) for s in args.seeds.split(",")]
    coordinate, between = COORDINATES[args.task]

    from lerobot_restruct.evaluate import load_policy
    from lerobot_restruct.skeleton.dataset import load_dataset_episodes

    eps, _, _ = load_dataset_episodes(args.dataset)
    final_env_states = np.stack([e.feature("observation.environment_state")[-1] for e in eps])
    rows = [("demonstrations (final frames)", final_env_states, np.ones(len(eps), bool), 0.0)]
    t = time.perf_counter()
    states, ok = closed_loop(load_policy(args.policy_path), args.task, args.episodes, seeds, args.batch_size)
    rows.append(("ReStruct", states, ok, time.perf_counter() - t))
    t = time.perf_counter()
    mlp = train_mlp(args.dataset, args.mlp_steps)
    states, ok = closed_loop((mlp, _identity, _identity), args.task, args.episodes, seeds, args.batch_size)
    rows.append((f"MLP-BC ({args.mlp_steps} steps)", states, ok, time.perf_counter() - t))

    print(f"\nclosed-loop mode outcomes on {args.task}: {args.episodes} episodes x seeds {seeds}; "
          f"policy {args.policy_path}; demos {args.dataset} ({len(eps)})")
    print("| policy | episodes | SR | ended between the modes | of the failures | mode coordinate > 0 / < 0 | wall s |")
    print("|---|---|---|---|---|---|---|")
    hist = []
    for name, states, ok, wall in rows:
        c = np.array([coordinate(s) for s in states])
        mid = np.array([between(s, x) for s, x in zip(states, c, strict=True)])
        fail = ~ok
        of_fail = f"{int((mid & fail).sum())}/{int(fail.sum())}" if fail.any() else "-"
        print(f"| {name} | {len(c)} | {100 * ok.mean():.1f}% | {100 * mid.mean():.1f}% | {of_fail} | "
              f"{100 * (c > 0).mean():.0f}% / {100 * (c < 0).mean():.0f}% | {wall:.0f} |")
        hist.append((name, c))
    if args.picture:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, axes = plt.subplots(1, len(hist), figsize=(4 * len(hist), 3), sharex=True)
        for ax, (name, c) in zip(axes, hist, strict=True):
            ax.hist(c, bins=np.linspace(-1.2, 1.2, 25), color="tab:blue")
            ax.axvspan(-0.5, 0.5, color="tab:red", alpha=0.1)
            ax.set_title(name, fontsize=9)
            ax.set_xlabel("mode coordinate at the end (+1 / -1 = a mode)")
        axes[0].set_ylabel("episodes")
        fig.suptitle(f"{args.task}: where rollouts end (red band: between the modes)", fontsize=10)
        fig.tight_layout()
        Path(args.picture).parent.mkdir(parents=True, exist_ok=True)
        fig.savefig(args.picture, dpi=110)
        print(f"picture: {args.picture}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
