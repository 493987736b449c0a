"""Alphabet refinement: split one cluster into sub-clusters (section 3.1 of the paper, issue 4).

When the alphabet is too coarse for a preference (one ``pick`` cluster, but the user
cares whether the red or the blue cube is picked), one cluster ``c3`` is split into
``c3_1 .. c3_K``. Following the paper, only the topology changes: every PMM edge
``(q, c3, q')`` becomes the edges ``(q, c3_k, q')`` with the same probability and the
same (copied) action list. The alphabet's stored features are relabelled, so 1-NN
assignment at run time picks the sub-cluster naturally; the trajectories' steps are
relabelled too, so replay can then ground a preference over the sub-clusters.

Where the assignment comes from:

* a task label name: sub-cluster 1 = member frames where the label holds, 2 = the rest;
* a sequence of sub-cluster indices ``1..K``, one per stored feature row of the cluster
  (in the order of ``member_rows``), e.g. propagated from a VLM's assignment of N
  representative images by ``assignment_from_representatives``;
* a predicate ``f(row) -> bool`` (``True`` -> 1, ``False`` -> 2) or ``f(row) -> int``
  (the index) over the alphabet's stored feature rows.

Pure functions: the input skeleton is never mutated.
"""

from __future__ import annotations

import copy
from collections import Counter
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from .alphabet import Alphabet
from .pmm import PMM, ActionItem, Edge, SkeletonError, Trajectory
from .skeleton import Skeleton

Assignment = Sequence[int] | Callable[[int], bool | int] | str


def subcluster_symbol(symbol: str, k: int) -> str:
    """The name of sub-cluster ``k`` (1-based) of ``symbol``: ``"c3_2"``."""
    return f"{symbol}_{k}"


def member_rows(alphabet: Alphabet, symbol: str) -> list[int]:
    """Indices of the alphabet's stored feature rows whose symbol is ``symbol``, in order."""
    return [i for i, s in enumerate(alphabet.feature_symbols) if s == symbol]


def assignment_from_representatives(
    alphabet: Alphabet, symbol: str, rep_rows: Sequence[int], rep_groups: Sequence[int]
) -> list[int]:
    """Propagate a sub-cluster assignment of a few representatives to all member rows of ``symbol``.

    Args:
        alphabet: the alphabet holding the stored features.
        symbol: the cluster being split.
        rep_rows: stored feature rows (indices into ``alphabet.features``) of the
            representatives, e.g. the N images shown to the VLM; each must belong to ``symbol``.
        rep_groups: the sub-cluster (1..K) given to each representative.

    Returns:
        One sub-cluster index per row of ``member_rows(alphabet, symbol)``: that of the nearest
        representative in the normalised feature space (a representative keeps its own).
    """
    _check_symbol(alphabet, symbol)
    if len(rep_rows) != len(rep_groups):
        raise SkeletonError(
            f"{len(rep_rows)} representative rows but {len(rep_groups)} groups; give one group per representative"
        )
    if not rep_rows:
        raise SkeletonError("no representatives given; pass at least one row per sub-cluster")
    rows = member_rows(alphabet, symbol)
    row_set = set(rows)
    bad = [r for r in rep_rows if r not in row_set]
    if bad:
        raise SkeletonError(
            f"representative rows {bad} are not stored features of {symbol!r}; "
            f"its rows are member_rows(alphabet, {symbol!r}) ({len(rows)} rows)"
        )
    groups = [int(g) for g in rep_groups]
    if min(groups) < 1:
        raise SkeletonError(f"sub-cluster indices start at 1 (names {symbol}_1, {symbol}_2, ...); got {groups}")
    feats = np.asarray(alphabet.features, dtype=np.float64).reshape(-1, alphabet.dim)
    ref = feats[list(rep_rows)]
    own = dict(zip(rep_rows, groups, strict=True))
    d2 = ((feats[rows][:, None, :] - ref[None, :, :]) ** 2).sum(-1)
    nearest = d2.argmin(1)
    return [own.get(r, groups[int(j)]) for r, j in zip(rows, nearest, strict=True)]


def refine_cluster(
    skeleton: Skeleton, symbol: str, assignment: Assignment, *, num_subclusters: int | None = None
) -> Skeleton:
    """Split cluster ``symbol`` of ``skeleton`` into sub-clusters ``symbol_1 .. symbol_K``.

    Args:
        skeleton: the skeleton to refine; not modified.
        symbol: the cluster to split; must be in the alphabet.
        assignment: a task label name, a sequence of sub-cluster indices (1..K) aligned with
            ``member_rows(alphabet, symbol)``, or a predicate over stored feature rows (see the
            module docstring).
        num_subclusters: K; by default the largest index used (2 for a label or a boolean predicate).

    Returns:
        A new skeleton with the refined alphabet, PMM, trajectories and label table; its
        ``meta["refinements"]`` records the split.

    Raises:
        SkeletonError: unknown symbol, malformed assignment, an empty sub-cluster, or a
            trajectory step that cannot be assigned to a sub-cluster.
    """
    alpha = skeleton.alphabet
    _check_symbol(alpha, symbol)
    rows = member_rows(alpha, symbol)
    if not rows:
        raise SkeletonError(
            f"cluster {symbol!r} has no stored features in the alphabet, so its frames cannot be split"
        )
    label = assignment if isinstance(assignment, str) else None
    groups = _groups(alpha, symbol, rows, assignment)
    k = num_subclusters if num_subclusters is not None else max(max(groups), 2)
    subs = [subcluster_symbol(symbol, i) for i in range(1, k + 1)]
    if k < 2:
        raise SkeletonError(f"a split needs at least 2 sub-clusters, got num_subclusters={k}")
    out_of_range = sorted({g for g in groups if not 1 <= g <= k})
    if out_of_range:
        raise SkeletonError(f"sub-cluster indices {out_of_range} are outside 1..{k} (the names {subs[0]}..{subs[-1]})")
    clash = [s for s in subs if s in alpha.symbols]
    if clash:
        raise SkeletonError(f"the alphabet already has symbols {clash}; refine a different cluster or rename them")
    sizes = Counter(groups)
    empty = [subs[i - 1] for i in range(1, k + 1) if sizes[i] == 0]
    if empty:
        how = f"label {label!r}" if label is not None else "the assignment"
        raise SkeletonError(
            f"splitting {symbol!r} by {how} leaves sub-clusters {empty} empty "
            f"(sizes {[sizes[i] for i in range(1, k + 1)]} of {len(rows)} stored frames); "
            "choose an assignment that uses every sub-cluster, or fewer sub-clusters"
        )
    row_group = dict(zip(rows, groups, strict=True))

    new_alpha = _refine_alphabet(alpha, symbol, subs, row_group)
    new_pmm = _refine_pmm(skeleton.pmm, symbol, subs)
    frame_group = (
        {}
        if alpha.feature_frames is None
        else {tuple(alpha.feature_frames[r]): g for r, g in row_group.items()}
    )
    member_feats = alpha.feature_array()[rows].astype(np.float64)  # the rows are float32 values
    member_groups = np.asarray(groups)
    trajectories = [
        _refine_trajectory(tr, symbol, subs, label, frame_group, member_feats, member_groups)
        for tr in skeleton.trajectories
    ]
    label_table = _refine_label_table(skeleton.label_table, symbol, subs, new_alpha, trajectories)
    meta = copy.deepcopy(skeleton.meta)
    history: list[Any] = list(meta.get("refinements", []))
    history.append(
        {
            "symbol": symbol,
            "subclusters": subs,
            "sizes": [sizes[i] for i in range(1, k + 1)],
            "by": f"label:{label}" if label is not None else ("predicate" if callable(assignment) else "assignment"),
        }
    )
    meta["refinements"] = history
    # Items and paths are the input's (validated), with the symbol renamed in both: check the topology.
    return Skeleton(new_pmm, new_alpha, trajectories, label_table, list(skeleton.feature_keys), meta).validate(
        deep=False
    )


# -- helpers ------------------------------------------------------------------------


def _check_symbol(alphabet: Alphabet, symbol: str) -> None:
    if symbol not in alphabet.symbols:
        raise SkeletonError(f"cannot refine {symbol!r}: it is not in the alphabet {alphabet.symbols}")


def _groups(alpha: Alphabet, symbol: str, rows: list[int], assignment: Assignment) -> list[int]:
    if isinstance(assignment, str):
        if alpha.feature_labels is None:
            raise SkeletonError(
                f"cannot split {symbol!r} by label {assignment!r}: the alphabet stores no per-frame labels "
                "(feature_labels); extract the skeleton from a dataset with task labels, or pass an assignment"
            )
        return [1 if assignment in alpha.feature_labels[r] else 2 for r in rows]
    if callable(assignment):
        out = []
        for r in rows:
            v = assignment(r)
            if isinstance(v, bool | np.bool_):
                out.append(1 if v else 2)
            elif isinstance(v, int | np.integer):
                out.append(int(v))
            else:
                raise SkeletonError(f"the predicate returned {v!r} for row {r}; return a bool or a sub-cluster index")
        return out
    values = list(assignment)
    if len(values) != len(rows):
        raise SkeletonError(
            f"the assignment has {len(values)} entries but {symbol!r} has {len(rows)} stored feature rows; "
            f"give one sub-cluster index per row of member_rows(alphabet, {symbol!r})"
        )
    try:
        ints = [int(v) for v in values]
    except (TypeError, ValueError):
        raise SkeletonError(f"the assignment must hold integer sub-cluster indices, got {values[:5]}...") from None
    if any(i != v for i, v in zip(ints, values, strict=True)):
        raise SkeletonError(f"the assignment must hold integer sub-cluster indices, got {values[:5]}...")
    if ints and min(ints) < 1:
        raise SkeletonError(f"sub-cluster indices start at 1 (names {symbol}_1, {symbol}_2, ...); got {min(ints)}")
    return ints


def _replace(seq: list[str], symbol: str, subs: list[str]) -> list[str]:
    i = seq.index(symbol)
    return [*seq[:i], *subs, *seq[i + 1 :]]


def _refine_alphabet(alpha: Alphabet, symbol: str, subs: list[str], row_group: dict[int, int]) -> Alphabet:
    feature_symbols = [subs[row_group[i] - 1] if i in row_group else s for i, s in enumerate(alpha.feature_symbols)]
    # The split cluster's own centroid stays: the frozen controller measures each frame's offset from
    # the centroid of the cluster it was trained on (``Alphabet.base_symbol``), not from a sub-cluster's.
    centroids = {k: list(v) for k, v in alpha.centroids.items()}
    feats = alpha.feature_array()
    for g, sub in enumerate(subs, start=1):
        idx = [r for r, gg in row_group.items() if gg == g]  # only the split cluster's rows
        centroids[sub] = feats[idx].astype(np.float64).mean(0).astype(float).tolist()
    parents = dict(alpha.parents)
    parents.update({sub: symbol for sub in subs})
    return Alphabet(
        symbols=_replace(alpha.symbols, symbol, subs),
        centroids=centroids,
        features=list(alpha.features),  # rows are shared, never mutated in place (see _copy_items)
        feature_symbols=feature_symbols,
        mean=list(alpha.mean),
        std=list(alpha.std),
        parents=parents,
        feature_labels=None if alpha.feature_labels is None else list(alpha.feature_labels),
        feature_frames=None if alpha.feature_frames is None else list(alpha.feature_frames),
    ).share_feature_array(alpha)


def _copy_items(items: list[ActionItem]) -> list[ActionItem]:
    # A new list of the same items: no layer mutates an ActionItem or its vectors in place (replay
    # and extraction build new items), so sharing them keeps a refinement's copy cheap; label
    # grounding may refine several times per steering call.
    return list(items)


def _refine_pmm(pmm: PMM, symbol: str, subs: list[str]) -> PMM:
    edges: list[Edge] = []
    for e in pmm.edges:
        if e.symbol == symbol:
            # Section 3.1: topology only; each sub-edge inherits the parent edge's action list.
            edges.extend(Edge(e.source, sub, e.target, e.probability, _copy_items(e.actions)) for sub in subs)
        else:
            edges.append(Edge(e.source, e.symbol, e.target, e.probability, _copy_items(e.actions)))
    alphabet = _replace(pmm.alphabet, symbol, subs) if symbol in pmm.alphabet else list(pmm.alphabet)
    accepting = None if pmm.accepting is None else list(pmm.accepting)
    return PMM(list(pmm.states), alphabet, pmm.initial, edges, accepting)


def _refine_trajectory(
    tr: Trajectory,
    symbol: str,
    subs: list[str],
    label: str | None,
    frame_group: dict[tuple[int, int], int],
    member_feats: np.ndarray,
    member_groups: np.ndarray,
) -> Trajectory:
    if symbol not in tr.symbols:
        return tr  # nothing to rename; trajectories are never mutated in place, so sharing it is safe
    symbols = list(tr.symbols)
    for t, sym in enumerate(symbols):
        if sym != symbol:
            continue
        if label is not None and tr.labels is not None:
            g = 1 if label in tr.labels[t] else 2
        elif (tr.episode, tr.frames[t]) in frame_group:
            g = frame_group[(tr.episode, tr.frames[t])]
        elif tr.features is not None:
            # Trajectory features live in the alphabet's normalised space, like the stored rows.
            d = ((member_feats - np.asarray(tr.features[t], dtype=np.float64)[None, :]) ** 2).sum(1)
            g = int(member_groups[int(d.argmin())])
        else:
            raise SkeletonError(
                f"trajectory of episode {tr.episode}, step {t} (frame {tr.frames[t]}) reads {symbol!r} but has no "
                "label, stored frame or feature to assign it to a sub-cluster; store trajectory features or labels"
            )
        symbols[t] = subs[g - 1]
    # Only the symbols change. The other lists (and their rows) are shared with the input: no layer
    # mutates a trajectory's lists in place (replay and refinement build new ones), and copying them
    # for every trajectory on every split was a large part of label grounding's time.
    return Trajectory(
        episode=tr.episode,
        symbols=symbols,
        states=tr.states,
        actions=tr.actions,
        frames=tr.frames,
        features=tr.features,
        labels=tr.labels,
        controls=tr.controls,
    )


def _refine_label_table(
    table: dict[str, dict[str, float]],
    symbol: str,
    subs: list[str],
    alpha: Alphabet,
    trajectories: list[Trajectory],
) -> dict[str, dict[str, float]]:
    """Copy of ``table`` without ``symbol``, with label fractions of each sub-cluster where labels are known."""
    out = {k: dict(v) for k, v in table.items() if k != symbol}
    sub_set = set(subs)
    members: dict[str, list[list[str]]] = {s: [] for s in subs}
    if alpha.feature_labels is not None:
        for s, labels in zip(alpha.feature_symbols, alpha.feature_labels, strict=True):
            if s in sub_set:
                members[s].append(labels)
    else:
        for tr in trajectories:
            if tr.labels is None:
                continue
            for s, labels in zip(tr.symbols, tr.labels, strict=True):
                if s in sub_set:
                    members[s].append(labels)
    for s, rows in members.items():
        if rows:
            counts = Counter(lab for labels in rows for lab in set(labels))
            out[s] = {lab: n / len(rows) for lab, n in sorted(counts.items())}
    return out
