"""L*-style PMM extraction over history-RNN hidden states, after ENAP.

States are groups of hidden states (leader clustering with a cosine threshold tau),
not the clusters themselves. The loop:

1. closedness: a prefix set ``S`` of demo prefixes grows until every step's hidden state
   is within tau (cosine) of a state representative; a step that is not opens a new
   state (leader clustering) and its prefix joins ``S``;
2. hypothesis: edges ``(state(h_t), sigma_t, state(h_t+1))`` for the prefixes in ``S``,
   counted, with the demonstrated actions stored per ``(state, symbol)``;
3. equivalence: each demo runs through the hypothesis as an NFA; a state survives a step
   only if one of its stored actions for the step's symbol is within the action tolerance
   of the demonstrated action; when the set empties, the demo's prefixes up to that step
   are a counterexample and join ``S`` (as in L*, all prefixes of a counterexample);
4. after ``clean_passes`` consecutive passes without a counterexample: merge the states a
   run of one symbol passes through into one self-looping phase, replay all demos to
   rebuild delta from counts, and keep what is reachable from q0.

Replay rule (ENAP): no edge -> stay; one edge -> follow; several -> the target whose
representative is closest (cosine) to the hidden state reached.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
from tqdm.auto import tqdm

from .config import ExtractionConfig


@dataclass
class ExtractedMachine:
    """The extracted transition structure, in integer form (the pipeline names states and symbols).

    Attributes:
        n_states: number of states; state 0 is the initial state; states are numbered in
            breadth-first order from it.
        counts: ``(source, symbol, target) -> number of replay traversals over all episodes``.
        paths: per episode, the replayed state path ``(T + 1,)``.
        stay_steps: how many replay steps found no edge and stayed (each such ``(q, sigma)``
            got a self-loop so every step is an edge of the PMM).
        rounds: closedness/equivalence rounds run; ``counterexamples``: prefixes added by them.
        representatives: number of leader-clustering representatives before merging.
        converged: whether the loop ended with clean passes (not at ``max_rounds``).
        block_reps: per final state, the (centred, unit) hidden-state representatives it holds.
        rep_paths: per build episode, the representative each hidden state was assigned to
            (diagnostics: compare with a generating machine's states).
        rep_block: per representative, the final state it opened as a run entry, or -1.
    """

    n_states: int
    counts: dict[tuple[int, int, int], int]
    paths: list[np.ndarray]
    stay_steps: int = 0
    rounds: int = 0
    counterexamples: int = 0
    representatives: int = 0
    converged: bool = True
    block_reps: list[np.ndarray] = field(default_factory=list)
    rep_paths: list[np.ndarray] = field(default_factory=list)
    rep_block: list[int] = field(default_factory=list)


def _unit(h: np.ndarray, center: np.ndarray | None) -> np.ndarray:
    x = h if center is None else h - center
    return x / np.maximum(np.linalg.norm(x, axis=-1, keepdims=True), 1e-8)


def determinize(
    edges: dict[tuple[int, int], set[int]], members: dict[int, set[int]]
) -> tuple[dict[tuple[int, int], set[int]], dict[int, set[int]]]:
    """Merge the targets of every ``(state, symbol)`` with several, and fold on, until each has one.

    The merged state keeps the smallest id (so the initial state 0 stays 0), the union of the
    merged states' edges and of their hidden-state representatives (``members``). Merging two
    targets can give their sources' symbols new clashes, hence the loop (as RPNI's merge-and-fold).
    A split by symbol (the modes of a task read different clusters) is untouched: only targets of
    one symbol are merged.
    """
    parent: dict[int, int] = {}

    def find(b: int) -> int:
        while parent.get(b, b) != b:
            b = parent[b]
        return b

    while True:
        folded: dict[tuple[int, int], set[int]] = {}
        for (q, s), targets in edges.items():
            folded.setdefault((find(q), s), set()).update(find(t) for t in targets)
        clashes = [sorted(t) for t in folded.values() if len(t) > 1]
        if not clashes:
            break
        for group in clashes:
            root = find(group[0])
            for b in group[1:]:
                b = find(b)
                if b != root:
                    lo, hi = min(root, b), max(root, b)
                    parent[hi] = lo
                    root = lo
        edges = folded
    merged: dict[int, set[int]] = {}
    for b, m in members.items():
        merged.setdefault(find(b), set()).update(m)
    return folded, merged


def extract_machine(
    symbols: Sequence[np.ndarray],
    actions: Sequence[np.ndarray],
    hidden: Sequence[np.ndarray],
    config: ExtractionConfig,
    progress: bool = True,
) -> ExtractedMachine:
    """Run the L*-style loop on ``config.lstar.pmm_episodes`` evenly spaced episodes, then replay all of them.

    Args:
        symbols: per episode ``(T,)`` symbol indices.
        actions: per episode ``(T, A)`` actions in the scaled space of the tolerance.
        hidden: per episode ``(T + 1, H)`` history-RNN hidden states (``hidden[e][0]`` is h0).
        config: tau, tolerance, rounds, merging and pruning settings.
    """
    n_build = len(symbols) if config.lstar.pmm_episodes <= 0 else min(config.lstar.pmm_episodes, len(symbols))
    # ENAP builds the PMM from the first 10 episodes; we take them evenly spaced over the dataset
    # instead, so that a dataset recorded mode after mode still shows every mode to the L* loop.
    build = [int(i) for i in np.unique(np.linspace(0, len(symbols) - 1, n_build).round().astype(np.int64))]
    center = np.concatenate([hidden[e] for e in build]).mean(0) if config.lstar.center_hidden else None
    units = [_unit(np.asarray(h, dtype=np.float64), center) for h in hidden]
    tau, tol = config.lstar.cosine_threshold, config.lstar.action_tolerance

    reps: list[np.ndarray] = [units[0][0]]  # q0: the empty prefix (h0 is the same for every demo)
    # Per representative, the first action seen for each symbol (its "output row"): with
    # ``action_consistent_states`` a hidden state joins a representative only if, for the symbol it
    # reads, it acts within the tolerance of that action -- as L* tells rows apart by their outputs.
    rep_out: list[dict[int, np.ndarray]] = [{}]
    prefix_set: set[tuple[int, int]] = {(e, 0) for e in build}

    def step_of(e: int, t: int) -> tuple[int, np.ndarray] | None:
        # The state after an episode's last step reads nothing; it is matched as if it read the
        # last symbol again with the last action (demos end inside their final phase), so that it
        # is not joined to a look-alike state of another phase.
        t = min(t, len(symbols[e]) - 1)
        return (int(symbols[e][t]), actions[e][t]) if t >= 0 else None

    def consistent(j: int, step: tuple[int, np.ndarray] | None) -> bool:
        if not config.lstar.action_consistent_states or step is None:
            return True
        own = rep_out[j].get(step[0])
        return own is None or float(np.linalg.norm(own - step[1])) <= tol

    def nearest(u: np.ndarray, step: tuple[int, np.ndarray] | None) -> tuple[int, float]:
        """The most similar representative the step is consistent with, and its cosine (-2 if none)."""
        sims = np.stack(reps) @ u
        for j in np.argsort(-sims, kind="stable"):
            if sims[j] < tau:
                break
            if consistent(int(j), step):
                return int(j), float(sims[j])
        return int(np.argmax(sims)), -2.0

    def close() -> None:
        """Closedness: every step's hidden state of the build demos is within tau of (and consistent
        with) a representative; a step that is not opens a new state and its prefix joins S."""
        for e in build:
            # t = 0 is the empty prefix: q0 by definition (every demo starts there, whatever it does first).
            for t in range(1, len(units[e])):
                step = step_of(e, t)
                j, sim = nearest(units[e][t], step)
                if sim < tau:
                    reps.append(units[e][t])
                    rep_out.append({})
                    j = len(reps) - 1
                    prefix_set.add((e, t))
                if step is not None:
                    rep_out[j].setdefault(step[0], step[1])

    def assign(e: int) -> np.ndarray:
        return np.asarray([0] + [nearest(units[e][t], step_of(e, t))[0] for t in range(1, len(units[e]))])

    rounds = counterexamples = clean = 0
    converged = False
    bar = tqdm(total=config.lstar.max_rounds, desc="L* rounds", disable=not progress, leave=False)
    while rounds < config.lstar.max_rounds:
        rounds += 1
        bar.update(1)
        close()
        states = {e: assign(e) for e in build}
        targets: dict[tuple[int, int], set[int]] = {}
        stored: dict[tuple[int, int], list[np.ndarray]] = {}
        for e, t in prefix_set:
            if t < len(symbols[e]):
                key = (int(states[e][t]), int(symbols[e][t]))
                targets.setdefault(key, set()).add(int(states[e][t + 1]))
                stored.setdefault(key, []).append(actions[e][t])
        stored_arr = {k: np.stack(v) for k, v in stored.items()}
        found = 0
        for e in build:
            current = {0}
            for t in range(len(symbols[e])):
                sym, act = int(symbols[e][t]), actions[e][t]
                nxt: set[int] = set()
                for q in current:
                    acts = stored_arr.get((q, sym))
                    if acts is not None and float(np.min(np.linalg.norm(acts - act, axis=1))) <= tol:
                        nxt |= targets[(q, sym)]
                if not nxt:
                    # Counterexample: all prefixes of this demo up to the failing step join S.
                    new = {(e, k) for k in range(t + 1)} - prefix_set
                    prefix_set.update(new)
                    counterexamples += len(new)
                    found += 1
                    break
                current = nxt
        bar.set_postfix(states=len(reps), cex=found)
        if found == 0:
            clean += 1
            # The check is deterministic, so a second clean pass confirms the hypothesis is a fixed point.
            if clean >= config.lstar.clean_passes:
                converged = True
                break
        else:
            clean = 0
    bar.close()
    if not converged:
        # Out of rounds: complete the table with every prefix of the build demos, which makes
        # the hypothesis cover them (each demo's own path is then in the NFA).
        prefix_set.update((e, t) for e in build for t in range(len(symbols[e]) + 1))
        close()

    n_reps = len(reps)
    rep_arr = np.stack(reps)
    states = {e: assign(e) for e in build}

    # Merge into self-looping phases: every step of a run of one symbol stays in the state the
    # run's first step entered (the run's other hidden states are relabelled to it, so the phase
    # self-loops); the initial state absorbs each demo's first run when configured. Relabelling
    # rather than union-ing the run's states keeps two phases apart when their runs merely pass
    # through a look-alike hidden state (e.g. a noise frame in either branch of a task).
    phase_paths: dict[int, np.ndarray] = {}
    members: dict[int, set[int]] = {0: {0}}
    for e in build:
        sym, st = symbols[e], states[e]
        path = np.zeros(len(sym) + 1, dtype=np.int64)
        t = 0
        while t < len(sym):
            end = t
            while end + 1 < len(sym) and sym[end + 1] == sym[t]:
                end += 1
            entry = 0 if (t == 0 and config.lstar.merge_initial_run) else int(st[t + 1])
            path[t + 1 : end + 2] = entry
            members.setdefault(entry, set()).update(int(x) for x in st[t + 1 : end + 2])
            t = end + 1
        phase_paths[e] = path
    edges: dict[tuple[int, int], set[int]] = {}
    for e in build:
        blocks = phase_paths[e]
        for t, s in enumerate(symbols[e]):
            edges.setdefault((int(blocks[t]), int(s)), set()).add(int(blocks[t + 1]))
    if config.lstar.deterministic:
        edges, members = determinize(edges, members)
    member_arr = {b: rep_arr[sorted(m)] for b, m in members.items()}

    def block_score(u: np.ndarray, b: int) -> float:
        return float(np.max(member_arr[b] @ u))

    def replay(edge_map: dict[tuple[int, int], set[int]]) -> tuple[dict[tuple[int, int, int], int], list, int]:
        counts: dict[tuple[int, int, int], int] = {}
        paths: list[np.ndarray] = []
        stays = 0
        for e in range(len(symbols)):
            q = 0
            path = [0]
            for t, s in enumerate(symbols[e]):
                cands = sorted(edge_map.get((q, int(s)), ()))
                if not cands:
                    nq = q  # ENAP: no edge -> stay; the self-loop is added to the PMM below.
                    stays += 1
                elif len(cands) == 1:
                    nq = cands[0]
                else:
                    u = units[e][t + 1]
                    nq = max(cands, key=lambda b: (block_score(u, b), -b))
                key = (q, int(s), nq)
                counts[key] = counts.get(key, 0) + 1
                q = nq
                path.append(q)
            paths.append(np.asarray(path, dtype=np.int64))
        return counts, paths, stays

    counts, paths, stays = replay(edges)
    if config.lstar.min_edge_count > 1:
        rare = {k for k, c in counts.items() if c < config.lstar.min_edge_count and k[0] != k[2]}
        if rare:
            pruned = {k: {t for t in v if (k[0], k[1], t) not in rare} for k, v in edges.items()}
            counts, paths, stays = replay({k: v for k, v in pruned.items() if v})

    # Keep the reachable part (every state a replay visits) and number it breadth-first from q0.
    out: dict[int, list[tuple[int, int]]] = {}
    for (q, s, nq) in sorted(counts):
        out.setdefault(q, []).append((s, nq))
    order = [0]
    seen = {0}
    i = 0
    while i < len(order):
        for _, nq in out.get(order[i], []):
            if nq not in seen:
                seen.add(nq)
                order.append(nq)
        i += 1
    renum = {b: k for k, b in enumerate(order)}
    counts = {(renum[q], s, renum[nq]): c for (q, s, nq), c in counts.items()}
    paths = [np.asarray([renum[int(q)] for q in p], dtype=np.int64) for p in paths]
    block_reps = [member_arr[b].astype(np.float32) for b in order]
    return ExtractedMachine(
        n_states=len(order),
        counts=counts,
        paths=paths,
        stay_steps=stays,
        rounds=rounds,
        counterexamples=counterexamples,
        representatives=n_reps,
        converged=converged,
        block_reps=block_reps,
        rep_paths=[states[e] for e in build],
        rep_block=[renum.get(j, -1) for j in range(n_reps)],
    )
