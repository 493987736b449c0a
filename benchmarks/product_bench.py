"""Product + replay speed on a synthetic skeleton (target: <= 50 ms for 50 states, 30 symbols, 20 x 500 steps).

Usage:
    python benchmarks/product_bench.py [--states 50] [--symbols 30] [--trajectories 20] [--steps 500] [--repeat 7]

The skeleton is a random PMM walked by random trajectories that dwell in each state
(self-loops) before moving on, with 7-D actions and 16-D features on every action item,
as extraction produces. Each row times one call (median of ``--repeat`` after a warm-up;
wall-clock and process CPU time, which a shared, loaded machine disturbs less) of
``product``, ``replay`` (strict / compositional) or ``product_without_replay`` for a
hand-built DFA: ``G !c<k>`` (2 states; ``c<k>`` is the symbol the fewest trajectories read),
``F(c3 & F c7)`` (3 states) and a 10-state DFA counting visits to ``c1`` modulo 10.
"""

from __future__ import annotations

import argparse
import os
import statistics
import time
from collections.abc import Callable
from typing import Any

os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np  # noqa: E402

from lerobot_restruct.logic import DFA  # noqa: E402
from lerobot_restruct.skeleton import (  # noqa: E402
    PMM,
    Alphabet,
    Edge,
    Skeleton,
    SteeringError,
    Trajectory,
    fill_action_lists,
    product,
    product_without_replay,
    replay,
)

ACTION_DIM, FEATURE_DIM = 7, 16


def synthetic_skeleton(
    n_states: int = 50, n_symbols: int = 30, n_traj: int = 20, n_steps: int = 500, seed: int = 0
) -> Skeleton:
    """A random skeleton of the given size, for timing only."""
    rng = np.random.default_rng(seed)
    symbols = [f"c{k}" for k in range(n_symbols)]
    states = [f"q{i}" for i in range(n_states)]
    # Each state dwells on its own symbol and has three exits on other symbols.
    own = {q: symbols[i % n_symbols] for i, q in enumerate(states)}
    exits = {q: [(symbols[int(rng.integers(n_symbols))], states[int(rng.integers(n_states))]) for _ in range(3)]
             for q in states}
    trajs: list[Trajectory] = []
    for ep in range(n_traj):
        q = states[0]
        syms, path, acts, feats = [], [q], [], []
        while len(syms) < n_steps:
            for _ in range(int(rng.integers(3, 15))):
                syms.append(own[q])
                path.append(q)
            sym, q = exits[q][int(rng.integers(3))]
            syms.append(sym)
            path.append(q)
        syms, path = syms[:n_steps], path[: n_steps + 1]
        acts = rng.uniform(-1, 1, (n_steps, ACTION_DIM)).tolist()
        feats = rng.normal(0, 1, (n_steps, FEATURE_DIM)).tolist()
        trajs.append(Trajectory(ep, syms, path, acts, list(range(n_steps)), feats))
    counts: dict[tuple[str, str, str], int] = {}
    for tr in trajs:
        for t, sym in enumerate(tr.symbols):
            key = (tr.states[t], sym, tr.states[t + 1])
            counts[key] = counts.get(key, 0) + 1
    pmm = PMM(states, symbols, states[0], [Edge(*k, probability=float(n)) for k, n in counts.items()]).normalize()
    fill_action_lists(pmm, trajs)
    stored = [(tr, t) for tr in trajs[:4] for t in range(0, n_steps, 2)]
    alphabet = Alphabet(
        symbols=symbols,
        centroids={s: [0.0] * FEATURE_DIM for s in symbols},
        features=[list(tr.features[t]) for tr, t in stored],  # type: ignore[index]
        feature_symbols=[tr.symbols[t] for tr, t in stored],
        mean=[0.0] * FEATURE_DIM,
        std=[1.0] * FEATURE_DIM,
    )
    return Skeleton(pmm, alphabet, trajs, {}, ["observation.state"], {}).validate()


def _dfa(symbols: list[str], table: dict[int, dict[str, int]], accepting: set[int], n: int, formula: str) -> DFA:
    rows = tuple(tuple(table.get(s, {}).get(a, s) for a in symbols) for s in range(n))
    return DFA(tuple(symbols), rows, frozenset(accepting), 0, formula)


def preferences(sk: Skeleton) -> list[DFA]:
    """The benchmark's DFAs (2, 3 and 10 states); the first avoids the symbol fewest trajectories read."""
    symbols = sk.pmm.alphabet
    used = {s: sum(s in set(tr.symbols) for tr in sk.trajectories) for s in symbols}
    rare = min((s for s in symbols if used[s] > 0), key=lambda s: (used[s], s))
    return [
        _dfa(symbols, {0: {rare: 1}}, {0}, 2, f"G !{rare}"),
        _dfa(symbols, {0: {"c3": 1}, 1: {"c7": 2}}, {2}, 3, "F(c3 & F c7)"),
        _dfa(symbols, {s: {"c1": (s + 1) % 10} for s in range(10)}, {0, 5}, 10, "#c1 mod 10 in {0, 5}"),
    ]


def _time(fn: Callable[[], Any], repeat: int) -> tuple[float, float, Any]:
    """Median wall-clock and process-CPU milliseconds of ``fn`` (CPU time is less disturbed by a shared box)."""
    out = fn()  # warm-up
    wall, cpu = [], []
    for _ in range(repeat):
        t0, c0 = time.perf_counter(), time.process_time()
        out = fn()
        wall.append((time.perf_counter() - t0) * 1000)
        cpu.append((time.process_time() - c0) * 1000)
    return statistics.median(wall), statistics.median(cpu), out


def product_replay_table(
    n_states: int = 50, n_symbols: int = 30, n_traj: int = 20, n_steps: int = 500, repeat: int = 7
) -> str:
    """Time product / replay / w/o replay on the synthetic skeleton; return the table as text."""
    sk = synthetic_skeleton(n_states, n_symbols, n_traj, n_steps)
    header = (
        f"skeleton: {len(sk.pmm.states)} states, {len(sk.pmm.alphabet)} symbols, {len(sk.pmm.edges)} edges, "
        f"{len(sk.trajectories)} trajectories x {n_steps} steps, {sk.pmm.num_actions()} action items"
    )
    rows = [("preference", "DFA", "operation", "product states", "kept states", "accepted", "wall ms", "CPU ms")]
    for dfa in preferences(sk):
        ops: list[tuple[str, Callable[[], Any]]] = [
            ("product", lambda d=dfa: product(sk.pmm, d)),
            ("replay strict", lambda d=dfa: replay(sk, d)),
            ("replay compositional", lambda d=dfa: replay(sk, d, mode="compositional")),
            ("w/o replay", lambda d=dfa: product_without_replay(sk, d)),
        ]
        for name, fn in ops:
            try:
                ms, cpu, out = _time(fn, repeat)
            except SteeringError:
                rows.append((dfa.formula or "", str(dfa.num_states), name, "-", "-", "0 (SteeringError)", "-", "-"))
                continue
            if isinstance(out, PMM):
                n_prod, kept, acc = len(out.states), len(out.states), "-"
            else:
                n_prod, kept, acc = out.product_states, len(out.skeleton.pmm.states), str(len(out.accepted))
            rows.append(
                (dfa.formula or "", str(dfa.num_states), name, str(n_prod), str(kept), acc, f"{ms:.1f}", f"{cpu:.1f}")
            )
    widths = [max(len(r[i]) for r in rows) for i in range(len(rows[0]))]
    lines = [" | ".join(c.ljust(w) for c, w in zip(r, widths, strict=True)) for r in rows]
    lines.insert(1, "-|-".join("-" * w for w in widths))
    return "\n".join([header, *lines])


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--states", type=int, default=50)
    ap.add_argument("--symbols", type=int, default=30)
    ap.add_argument("--trajectories", type=int, default=20)
    ap.add_argument("--steps", type=int, default=500)
    ap.add_argument("--repeat", type=int, default=7)
    args = ap.parse_args(argv)
    print(product_replay_table(args.states, args.symbols, args.trajectories, args.steps, args.repeat))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
