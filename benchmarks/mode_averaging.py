"""Does a policy average the demonstrated modes? Action-level test at the start of the demos.

Usage:
    python benchmarks/mode_averaging.py --task stack_cube --dataset DIR --policy-path CKPT
        [--frames 10] [--mlp-steps 3000]

A multimodal dataset holds, for the same situation, demonstrations of two modes (stack_cube:
red first or green first) whose actions differ. A policy trained by plain behaviour cloning on
MSE is pulled towards the mean of the modes; ReStruct's action is an attention-weighted
combination of demonstrated actions of the active edge, clamped to their range.

For the first ``--frames`` frames of every demonstration, with the demonstration's own
observations fed in order (teacher forcing; restruct's PMM state is tracked from ``q0`` as in
a rollout), each policy's action ``p`` is compared with the mean demonstrated action of each
mode at that frame, ``m_a`` and ``m_b``: ``lambda = (p - m_a).(m_b - m_a) / |m_b - m_a|^2`` is 0
on mode a, 1 on mode b and 0.5 halfway. Reported: the share of frames with lambda in
[0.25, 0.75] ("between the modes"), the mean commitment ``|2 lambda - 1|`` (1 = on a mode, 0 =
the average), both over all frames and at frame 0 alone (where the scene's start state does not
yet show the mode), and the demonstrations' own values (their noise) as a reference. Frames where the
two modes' mean actions are closer than ``--min-gap`` are skipped: the modes do not differ there.
"""

from __future__ import annotations

import argparse

import numpy as np
import torch

# A script here runs with benchmarks/ first on sys.path: the MLP baseline is policy_sr.py's.
from policy_sr import train_mlp


def lambdas(pred: np.ndarray, frames: np.ndarray, mean_a: np.ndarray, mean_b: np.ndarray, ok: np.ndarray) -> np.ndarray:
    """lambda of each prediction row against the mode means at its frame (rows at skipped frames dropped)."""
    keep = ok[frames]
    d = mean_b[frames] - mean_a[frames]
    lam = ((pred - mean_a[frames]) * d).sum(1) / (d * d).sum(1).clip(min=1e-12)
    return lam[keep]


def summary(lam: np.ndarray) -> tuple[float, float]:
    return float(((lam >= 0.25) & (lam <= 0.75)).mean()), float(np.abs(2 * lam - 1).clip(max=1).mean())


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--task", required=True)
    ap.add_argument("--dataset", required=True)
    ap.add_argument("--policy-path", required=True, help="a restruct checkpoint trained on --dataset")
    ap.add_argument("--frames", type=int, default=10)
    ap.add_argument("--mlp-steps", type=int, default=3000)
    ap.add_argument("--min-gap", type=float, default=0.05, help="skip frames whose mode means are closer (L2)")
    args = ap.parse_args(argv)
    torch.set_num_threads(1)

    from lerobot_restruct.evaluate import load_policy
    from lerobot_restruct.skeleton.dataset import load_dataset_episodes

    eps, _, _ = load_dataset_episodes(args.dataset)
    modes = sorted({e.mode for e in eps})
    if len(modes) != 2:
        raise SystemExit(f"{args.dataset}: needs demonstrations of exactly two modes, found {modes}")
    k = min(args.frames, min(len(e) for e in eps))
    acts = {m: np.stack([e.actions[:k] for e in eps if e.mode == m]) for m in modes}
    mean_a, mean_b = acts[modes[0]].mean(0), acts[modes[1]].mean(0)
    ok = np.linalg.norm(mean_b - mean_a, axis=1) >= args.min_gap
    frames = np.tile(np.arange(k), len(eps))
    obs = {key: np.stack([e.feature(key)[:k] for e in eps]).astype(np.float32)
           for key in ("observation.state", "observation.environment_state")}

    rows = [("demonstrations (their own actions)", np.concatenate([e.actions[:k] for e in eps]))]

    policy, pre, post = load_policy(args.policy_path)
    policy.reset()
    out = []
    with torch.inference_mode():
        for t in range(k):  # one batch of all demos, stepped in time: each keeps its own PMM state
            batch = {key: torch.from_numpy(v[:, t]) for key, v in obs.items()}
            out.append(post(policy.select_action(pre(batch))).numpy())
    rows.append((f"ReStruct ({args.policy_path})", np.stack(out, 1).reshape(-1, out[0].shape[-1])))

    mlp = train_mlp(args.dataset, args.mlp_steps)
    with torch.inference_mode():
        x = torch.from_numpy(np.concatenate([obs["observation.state"], obs["observation.environment_state"]], -1))
        rows.append((f"MLP-BC ({args.mlp_steps} steps)", mlp(x.reshape(-1, x.shape[-1])).numpy()))

    print(f"\nmode averaging on {args.task}: first {k} frames of {len(eps)} demos ({modes[0]} = 0, "
          f"{modes[1]} = 1); {int(ok.sum())} of {k} frames have mode means >= {args.min_gap} apart")
    print("| policy | frames between the modes (0.25 <= lambda <= 0.75) | mean commitment abs(2 lambda - 1) | "
          "frame 0: between / commitment |")
    print("|---|---|---|---|")
    first = frames == 0
    for name, pred in rows:
        between, commit = summary(lambdas(pred, frames, mean_a, mean_b, ok))
        b0, c0 = summary(lambdas(pred[first], frames[first], mean_a, mean_b, ok)) if ok[0] else (float("nan"),) * 2
        print(f"| {name} | {100 * between:.1f}% | {commit:.2f} | {100 * b0:.1f}% / {c0:.2f} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
