"""Carrying a label across a junction, and keeping the steps that make progress (compositional replay).

**Carried labels.** Steering splits a cluster by a task label where the preference reads one the alphabet
does not tell apart (can_sorting's factored alphabet has one carry whichever can is held; grounding splits it
into ``holding_blue`` and ``holding_red`` sub-clusters). A plan that joins the robot, holding the red can, onto a
carry demonstrated with the blue can does not make the robot hold the blue can: the tracker goes on reading
``holding_red``, so the DFA must read it too, and the stitched carry's actions must sit on the ``holding_red``
edges, the lists the policy reads while it holds the red can. Otherwise the plan is one no robot executes: the
DFA believes the blue can is carried, and while the red can is held the controller attends only over red carries
(BENCHMARKS.md, "can_sorting: the controller reads its own features").

So each demonstrated run of a sub-cluster ``B`` is also replayed as a *carried copy* under each sub-cluster ``A``
*interchangeable* with it, and a plan may join a copy only from a position in ``A`` (``contexts``). Two
sub-clusters of one base cluster are interchangeable when no demonstration passes directly from one to the
other: their label then holds for a whole run (which can is held, while the gripper stays closed), and the
robot's own motion never changes it. Where demonstrations do pass between them (closing on a can, then holding
it; over a bowl, then past it) motion changes the label, and a run of one is not replayed under the other.

**Progress.** In a product state whose DFA still waits for "the red can over the blue bowl", the demonstrated
red carries (to the red bowl) lie on plans too (the DFA cannot tell that the red can, once in the red bowl, is
never picked again), and they look most like the robot holding the red can. An edge's list therefore keeps the
steps that *progress*, those whose own demonstration, run on, brings the DFA closer to acceptance (fewer
letters from it, ``dfa_rank``), wherever the edge has any.
"""

from __future__ import annotations

import math
from collections import deque
from typing import Any

from ...logic.dfa import DFA
from ..alphabet import Alphabet
from ..pmm import Trajectory
from .assembly import StepRows


def interchangeable(alphabet: Alphabet, trajectories: list[Trajectory]) -> dict[str, list[str]]:
    """Per sub-cluster, the sub-clusters of its base cluster whose label a demonstrated run of it may carry.

    Only sub-clusters that the trajectories read count; two are interchangeable when no trajectory steps
    from one directly to the other (module docstring).
    """
    seen: set[str] = set()
    adjacent: set[tuple[str, str]] = set()
    for tr in trajectories:
        seen.update(tr.symbols)
        for a, b in zip(tr.symbols, tr.symbols[1:], strict=False):
            if a != b:
                adjacent.add((a, b))
                adjacent.add((b, a))
    by_root: dict[str, list[str]] = {}
    for a in sorted(seen):
        root = alphabet.base_symbol(a)
        if root != a:
            by_root.setdefault(root, []).append(a)
    out: dict[str, list[str]] = {}
    for subs in by_root.values():
        for b in subs:
            partners = [a for a in subs if a != b and (a, b) not in adjacent]
            if partners:
                out[b] = partners
    return out


def carried_copies(trajectories: list[Trajectory], partners: dict[str, list[str]]) -> list[Trajectory]:
    """For each maximal run of a sub-cluster ``B`` with partners, and each partner ``A``: the trajectory from the
    run's first step to its end, the run read as ``A`` (the rest as demonstrated). Rows are copied."""
    out: list[Trajectory] = []
    for tr in trajectories:
        syms = tr.symbols
        t = 0
        while t < len(syms):
            t1 = t
            while t1 < len(syms) and syms[t1] == syms[t]:
                t1 += 1
            for a in partners.get(syms[t], ()):
                out.append(_copy_from(tr, t, [a] * (t1 - t) + syms[t1:]))
            t = t1
    return out


def _copy_from(tr: Trajectory, t0: int, symbols: list[str]) -> Trajectory:
    return Trajectory(
        episode=tr.episode,
        symbols=symbols,
        states=tr.states[t0:],
        actions=[a[:] for a in tr.actions[t0:]],
        frames=tr.frames[t0:],
        features=None if tr.features is None else [f[:] for f in tr.features[t0:]],
        labels=None if tr.labels is None else [x[:] for x in tr.labels[t0:]],
        controls=None if tr.controls is None else [f[:] for f in tr.controls[t0:]],
    )


def contexts(trajectories: list[Trajectory], partners: dict[str, list[str]]) -> list[list[str | None]]:
    """Per trajectory and position (``0..len``), the carried label the robot is in there: the sub-cluster with
    partners of the step before it, else of the step after it, else ``None``. Only positions of one context
    join (``junction_plan``)."""
    out: list[list[str | None]] = []
    for tr in trajectories:
        syms = tr.symbols
        row: list[str | None] = []
        for t in range(len(syms) + 1):
            if t > 0 and syms[t - 1] in partners:
                row.append(syms[t - 1])
            elif t < len(syms) and syms[t] in partners:
                row.append(syms[t])
            else:
                row.append(None)
        out.append(row)
    return out


def bridges(
    alphabet: Alphabet, trajectories: list[Trajectory], partners: dict[str, list[str]], threshold: float
) -> list[list[tuple[str, ...]]]:
    """Per trajectory and step, the other sub-clusters of its base cluster whose lists also get the step.

    Where a run of a base cluster passes from one sub-cluster to another by the robot's own motion (closing on
    the red can, then holding it; interchangeable ones, ``partners``, never do), the frames either side of the
    boundary look alike, and a robot that has closed on the can and waits may be read on either side. So the
    steps either side of each such boundary whose observation is within ``threshold`` of the boundary's (the
    distance at which a junction is physically valid, in the alphabet's normalised features; contiguous from
    the boundary) also go into the other side's list: the list read while waiting then has the lift in it (the
    close-and-wait stall of BENCHMARKS.md otherwise), and a carry's list stays a carry's.
    """
    out: list[list[tuple[str, ...]]] = []
    for tr in trajectories:
        syms = tr.symbols
        extra: list[set[str]] = [set() for _ in syms]
        feats = None if tr.features is None or len(tr.features) != len(syms) else tr.features
        for t in range(1, len(syms)):
            a, b = syms[t - 1], syms[t]
            if a == b or alphabet.base_symbol(a) != alphabet.base_symbol(b) or b in partners.get(a, ()):
                continue
            for side, other, steps in ((b, a, range(t - 1, -1, -1)), (a, b, range(t, len(syms)))):
                for k in steps:
                    if syms[k] != other or (feats is not None and math.dist(feats[k], feats[t]) > threshold):
                        break
                    extra[k].add(side)
        out.append([tuple(sorted(x)) for x in extra])
    return out


def dfa_rank(dfa: DFA) -> list[float]:
    """Per DFA state, the fewest letters that lead from it to an accepting state (``inf`` where none do)."""
    preds: list[set[int]] = [set() for _ in range(dfa.num_states)]
    for s, row in enumerate(dfa.transitions):
        for s2 in row:
            preds[s2].add(s)
    rank = [float("inf")] * dfa.num_states
    queue = deque(sorted(dfa.accepting))
    for s in queue:
        rank[s] = 0.0
    while queue:
        s2 = queue.popleft()
        for s in preds[s2]:
            if rank[s] == float("inf"):
                rank[s] = rank[s2] + 1
                queue.append(s)
    return rank


def progressing(
    trajectories: list[Trajectory], rows: list[StepRows], dfa: DFA, letter: dict[str, int]
) -> tuple[list[StepRows], int]:
    """``rows`` with, on every product edge that has a progressing step, only its progressing steps.

    A step kept from DFA state ``s`` progresses when the DFA, run on over the rest of its trajectory from
    there, reaches a state of lower ``dfa_rank`` than ``s``. Returns ``(rows, edges whose list was narrowed)``.
    """
    rank = dfa_rank(dfa)
    trans = dfa.transitions
    states = range(dfa.num_states)
    marks: list[list[dict[int, bool]]] = []
    has_progress: set[Any] = set()
    for tr, trows in zip(trajectories, rows, strict=True):
        n = len(tr.symbols)
        low = list(rank)  # low[s]: the lowest rank the DFA reaches from s at position t + 1 (s itself included)
        tmarks: list[dict[int, bool]] = [{} for _ in range(n)]
        for t in range(n - 1, -1, -1):
            a = letter[tr.symbols[t]]
            nxt = [trans[s][a] for s in states]
            for s, key in trows[t].items():
                tmarks[t][s] = ok = low[nxt[s]] < rank[s]
                if ok:
                    has_progress.add(key)
            low = [min(rank[s], low[nxt[s]]) for s in states]
        marks.append(tmarks)
    out: list[StepRows] = []
    narrowed: set[Any] = set()
    for trows, tmarks in zip(rows, marks, strict=True):
        kept_rows = []
        for row, m in zip(trows, tmarks, strict=True):
            kept = {}
            for s, key in row.items():
                if key not in has_progress or m[s]:
                    kept[s] = key
                else:
                    narrowed.add(key)
            kept_rows.append(kept)
        out.append(kept_rows)
    return out, len(narrowed)
