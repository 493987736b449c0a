"""select_action latency at batch 1 on the CPU with state observations: restruct vs LeRobot's ACT and Diffusion.

Usage:
    python benchmarks/policy_bench.py [--policy-path CKPT] [--calls 2000] [--threads 1]

Without ``--policy-path`` restruct runs on a synthetic skeleton of realistic size (5,000 stored
alphabet features, 12 clusters, 24 states, action lists of 256). ACT and Diffusion are built with
LeRobot's default configs on the same input/output features. Both chunk their actions, so their
``select_action`` mostly pops a queue; the table therefore also shows one full model call
(one full model call per policy. Prints a table of median / p90 latencies in milliseconds.
"""

from __future__ import annotations

import argparse
import statistics
import time
from collections.abc import Callable

import numpy as np
import torch
from lerobot.configs import FeatureType, PolicyFeature
from tqdm import tqdm

from lerobot_restruct.configuration_restruct import RestructConfig
from lerobot_restruct.modeling_restruct import RestructPolicy
from lerobot_restruct.skeleton import PMM, Alphabet, Edge, Skeleton, Trajectory, fill_action_lists

STATE_DIM, ENV_DIM, ACTION_DIM = 4, 14, 4


def synthetic_skeleton(n_features: int = 5000, n_clusters: int = 12, n_states: int = 24, seed: int = 0) -> Skeleton:
    """A chain-with-branches skeleton of realistic size (for timing only)."""
    rng = np.random.default_rng(seed)
    dim = STATE_DIM + ENV_DIM
    symbols = [f"c{k}" for k in range(n_clusters)]
    centres = {s: rng.normal(0, 3, dim) for s in symbols}
    syms = [symbols[i % n_clusters] for i in range(n_features)]
    feats = [(centres[s] + rng.normal(0, 0.3, dim)).tolist() for s in syms]
    alphabet = Alphabet(symbols, {s: c.tolist() for s, c in centres.items()}, feats, syms, [0.0] * dim, [1.0] * dim)
    states = [f"q{i}" for i in range(n_states)]
    edges, trajs = [], []
    for i, q in enumerate(states):  # each state: a self-loop and two successors
        a, b = symbols[i % n_clusters], symbols[(i + 1) % n_clusters]
        edges.append(Edge(q, a, q))
        edges.append(Edge(q, b, states[(i + 1) % n_states]))
    pmm = PMM(states, symbols, states[0], edges)
    for ep in range(10):  # walk the chain: 3 steps in each state, then move on
        s_seq, q_seq, acts, feats_t = [], [states[0]], [], []
        for i in range(n_states):
            for sym in [symbols[i % n_clusters]] * 3 + [symbols[(i + 1) % n_clusters]]:
                s_seq.append(sym)
                q_seq.append(q_seq[-1] if sym == symbols[i % n_clusters] else states[(i + 1) % n_states])
                acts.append(rng.uniform(-1, 1, ACTION_DIM).tolist())
                feats_t.append(centres[sym].tolist())
        trajs.append(Trajectory(ep, s_seq, q_seq, acts, list(range(len(s_seq))), feats_t))
    fill_action_lists(pmm, trajs)
    keys = ["observation.state", "observation.environment_state"]
    return Skeleton(pmm, alphabet, trajs, feature_keys=keys).validate()


def _features() -> tuple[dict[str, PolicyFeature], dict[str, PolicyFeature]]:
    inputs = {
        "observation.state": PolicyFeature(FeatureType.STATE, (STATE_DIM,)),
        "observation.environment_state": PolicyFeature(FeatureType.ENV, (ENV_DIM,)),
    }
    return inputs, {"action": PolicyFeature(FeatureType.ACTION, (ACTION_DIM,))}


def _time(fn: Callable[[], object], calls: int, reset: Callable[[], None], episode: int, label: str) -> list[float]:
    out = []
    for i in tqdm(range(calls), desc=label, leave=False):
        if i % episode == 0:
            reset()
        t = time.perf_counter()
        fn()
        out.append((time.perf_counter() - t) * 1e3)
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--policy-path", default=None, help="a trained restruct checkpoint (pretrained_model folder)")
    ap.add_argument("--calls", type=int, default=2000)
    ap.add_argument("--chunk-calls", type=int, default=20, help="full model calls timed for ACT")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--diffusion-calls", type=int, default=4,
                    help="Diffusion select_action calls (the first runs the full model: minutes on a busy CPU)")
    args = ap.parse_args(argv)
    torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    inputs, outputs = _features()

    if args.policy_path:
        restruct = RestructPolicy.from_pretrained(args.policy_path)
        inputs = dict(restruct.config.input_features)
    else:
        cfg = RestructConfig(
            skeleton=synthetic_skeleton().to_json(), device="cpu", input_features=inputs, output_features=outputs
        )
        restruct = RestructPolicy(cfg)
    restruct.eval()

    from lerobot.policies.act.configuration_act import ACTConfig
    from lerobot.policies.act.modeling_act import ACTPolicy
    from lerobot.policies.diffusion.configuration_diffusion import DiffusionConfig
    from lerobot.policies.diffusion.modeling_diffusion import DiffusionPolicy

    act = ACTPolicy(ACTConfig(device="cpu", input_features=inputs, output_features=outputs)).eval()
    try:  # Diffusion needs LeRobot's `diffusion` extra (diffusers): `pip install 'lerobot_policy_restruct[bench]'`
        diff = DiffusionPolicy(DiffusionConfig(device="cpu", input_features=inputs, output_features=outputs)).eval()
    except ImportError as e:
        print(f"Diffusion skipped: {e}")
        diff = None

    rng = np.random.default_rng(0)
    obs_pool = [
        {k: torch.from_numpy(rng.normal(0, 1, (1, *ft.shape)).astype(np.float32)) for k, ft in inputs.items()}
        for _ in range(64)
    ]
    counter = iter(range(10**9))

    def obs() -> dict[str, torch.Tensor]:
        return obs_pool[next(counter) % len(obs_pool)]

    rows = []
    with torch.inference_mode():
        for name, pol in (("restruct", restruct), ("ACT (default)", act)):
            sel = _time(lambda p=pol: p.select_action(obs()), args.calls, pol.reset, 100, f"{name} select_action")
            sel = sel[max(1, min(20, len(sel) // 10)) :]  # drop warm-up calls
            rows.append((name, "select_action", len(sel), statistics.median(sel), float(np.percentile(sel, 90))))

        def act_full() -> object:
            act.reset()
            return act.select_action(obs())  # empty queue: one full model call

        full = _time(act_full, args.chunk_calls + 1, lambda: None, 10**9, "ACT full call")[1:]
        rows.append(
            ("ACT (default)", "full model call", len(full), statistics.median(full), float(np.percentile(full, 90)))
        )
        # Diffusion's full call (100 denoising steps of its default UNet) takes minutes on a shared CPU,
        # so it is timed over a few calls only: the first runs the model, the next ones pop its queue.
        _table_header(args)
        for row in rows:
            _table_row(*row)
        if diff is None or args.diffusion_calls < 1:
            return 0
        n = args.diffusion_calls
        sel = _time(lambda: diff.select_action(obs()), n, diff.reset, 10**9, "Diffusion select_action")
        rows.append(("Diffusion (default)", "select_action", len(sel), statistics.median(sel),
                     float(np.percentile(sel, 90))))
        rows.append(("Diffusion (default)", "full model call", 1, sel[0], sel[0]))
        for row in rows[-2:]:
            _table_row(*row)
    return 0


def _table_header(args: argparse.Namespace) -> None:
    print(f"\nselect_action latency at batch 1, CPU, torch threads={args.threads}, state observations "
          f"({'checkpoint ' + args.policy_path if args.policy_path else 'synthetic skeleton: 5000 features'})")
    print(f"| {'policy':<20} | {'what':<16} | {'calls':>6} | {'median ms':>9} | {'p90 ms':>8} |")
    print(f"|{'-' * 22}|{'-' * 18}|{'-' * 8}|{'-' * 11}|{'-' * 10}|", flush=True)


def _table_row(name: str, what: str, n: int, med: float, p90: float) -> None:
    print(f"| {name:<20} | {what:<16} | {n:>6} | {med:>9.3f} | {p90:>8.3f} |", flush=True)


if __name__ == "__main__":
    raise SystemExit(main())
