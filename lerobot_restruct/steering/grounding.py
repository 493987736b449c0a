"""Grounding task labels to clusters: the label-based stand-in for the VLM's refinement query.

A preference over task labels (``F(red_on_green)``) is turned into one over clusters with
the skeleton's label table (built at extraction from the dataset's per-frame labels and
stored in the checkpoint, so no dataset is needed here): each label becomes the
disjunction of the clusters on most of whose frames it holds. Where no cluster carries a
label on a majority of its frames, the cluster holding most of the label's frames is
split by the label (``refine_cluster(..., assignment=label)``, sub-cluster ``_1`` = its
frames where the label holds) and the label grounds to that sub-cluster. Then the grounded
formula is checked against the label formula on the representative trajectories, whose
ground-truth labels are stored: while some trajectory gets a different verdict, the
(cluster, label) pair with the most disagreeing steps on those trajectories is split too
(at most ``max_refinements`` times), so replay keeps exactly the demos that satisfy the
preference on their labels wherever the stored labels allow it. A label that holds on no
demonstrated frame cannot be grounded (``GroundingError``) unless the preference only
forbids it (every occurrence under a negation): then it grounds to ``false``, which is
exact on every demonstrated frame. A label that holds on no demonstrated frame but has a
definition is first rewritten through it (``rewriting.py``); the report says which labels were
rewritten and to what.

Semantics (the approximation the paper makes, written out): on the task-label trace a
label ``p`` holds at step ``t`` iff ``p`` is in the frame's label set, and several labels
may hold at once. On the cluster trace exactly one cluster holds per step, and ``p`` is
replaced by ``c_a | c_b | ...`` (its grounding ``G(p)``). The two traces agree on ``p``
exactly when ``p``'s frames are a union of clusters; otherwise the grounded formula sees
``p`` on the frames of ``G(p)`` that lack it (precision < 1) and misses it on frames
outside ``G(p)`` (recall < 1). The report gives both, measured on the stored features.
Negation is the complement within the alphabet (``!p`` = "a cluster outside ``G(p)``"),
and a conjunction ``p & q`` of two labels can only hold where ``G(p)`` and ``G(q)`` share a
cluster, because one cluster holds per step: the report notes label pairs that co-occur
on frames but are grounded to disjoint clusters. Satisfaction of a preference (SRP) is
still judged on the ground-truth labels, never on this grounding.
"""

from __future__ import annotations

import dataclasses
from collections import Counter
from collections.abc import Iterable
from dataclasses import dataclass, field
from itertools import chain
from typing import Any

from lerobot_restruct.logic import Bottom, atoms, evaluate, next_free, parse
from lerobot_restruct.logic.ast import substitute_atoms
from lerobot_restruct.skeleton import Skeleton, SkeletonError, refine_cluster

from .errors import GroundingError
from .rewriting import atom_polarities, disjunction, rewrite_through_definitions


@dataclass
class LabelGrounding:
    """How one task label was grounded.

    Attributes:
        label: the task label.
        clusters: the clusters whose disjunction replaces the label.
        fractions: for each grounded cluster, the fraction of its frames on which the label holds.
        refined: the clusters that were split by this label to ground it.
        precision: of the stored frames in ``clusters``, the fraction carrying the label.
        recall: of the stored frames carrying the label, the fraction inside ``clusters``.
    """

    label: str
    clusters: list[str]
    fractions: dict[str, float]
    refined: list[str] = field(default_factory=list)
    precision: float | None = None
    recall: float | None = None


@dataclass
class GroundingReport:
    """What ``ground_labels`` did: one ``LabelGrounding`` per label, the clusters split, caveats.

    ``checked`` representative trajectories carry ground-truth labels; on those of
    ``disagreeing`` (episodes) the grounded formula's verdict differs from the label formula's.
    """

    threshold: float
    labels: dict[str, LabelGrounding] = field(default_factory=dict)
    refined: list[str] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)
    checked: int = 0
    disagreeing: list[int] = field(default_factory=list)
    rewritten: dict[str, str] = field(default_factory=dict)

    def lines(self) -> list[str]:
        """Human-readable summary, one line per label and note."""
        out = [f"{lab} holds on no demonstrated frame: rewritten through its definition to {text}"
               for lab, text in self.rewritten.items()]
        for g in self.labels.values():
            fr = ", ".join(f"{c} {100 * g.fractions.get(c, 0.0):.0f}%" for c in g.clusters)
            pr = "" if g.precision is None else f"; precision {g.precision:.2f}, recall {g.recall:.2f}"
            split = f" (split {', '.join(g.refined)} by the label)" if g.refined else ""
            target = " | ".join(g.clusters) if g.clusters else "false (never observed)"
            out.append(f"{g.label} -> {target}{split} [{fr}{pr}]")
        if self.checked:
            agree = self.checked - len(self.disagreeing)
            out.append(f"grounded formula agrees with the label formula on {agree}/{self.checked} representative "
                       "trajectories (ground-truth labels)")
        return out + [f"note: {n}" for n in self.notes]

    def to_json(self) -> dict[str, Any]:
        """The JSON form, for steering records and reports."""
        return {
            "threshold": self.threshold,
            "labels": {k: dataclasses.asdict(v) for k, v in self.labels.items()},
            "refined": list(self.refined),
            "notes": list(self.notes),
            "checked": self.checked,
            "disagreeing": list(self.disagreeing),
            "rewritten": dict(self.rewritten),
        }


# ---------------------------------------------------------------------------------------
# Label tables
# ---------------------------------------------------------------------------------------
def known_labels(skeleton: Skeleton) -> list[str]:
    """Every task label the skeleton knows of (label table, stored features, trajectories), sorted."""
    labels: set[str] = set()
    for row in skeleton.label_table.values():
        labels.update(row)
    # Frames repeat a few label sets many times: collect the distinct sets first (hashable tuples).
    rows: set[tuple[str, ...]] = set()
    if skeleton.alphabet.feature_labels is not None:
        rows.update(map(tuple, skeleton.alphabet.feature_labels))
    for traj in skeleton.trajectories:
        rows.update(map(tuple, traj.labels or []))
    labels.update(chain.from_iterable(rows))
    return sorted(labels)


def stored_label_counts(
    skeleton: Skeleton, symbols: Iterable[str] | None = None
) -> tuple[dict[str, int], dict[str, dict[str, int]]] | None:
    """``(size[symbol], count[symbol][label])`` over the stored features, or ``None`` without stored labels.

    ``symbols``: count only these symbols' rows (default: every symbol of the alphabet).
    """
    alpha = skeleton.alphabet
    if alpha.feature_labels is None:
        return None
    names = list(alpha.symbols if symbols is None else symbols)
    wanted = set(names)
    size: dict[str, int] = {s: 0 for s in names}
    size.update(Counter(sym for sym in alpha.feature_symbols if sym in wanted))
    pairs = Counter((sym, lab) for sym, labs in zip(alpha.feature_symbols, alpha.feature_labels, strict=True)
                    if sym in wanted for lab in set(labs))
    count: dict[str, dict[str, int]] = {s: {} for s in names}
    for (sym, lab), n in pairs.items():
        count[sym][lab] = n
    return size, count


class _Counts:
    """``stored_label_counts`` memoised per skeleton object for one grounding call (it refines step by step)."""

    def __init__(self) -> None:
        self._memo: dict[int, tuple[Skeleton, Any]] = {}

    def __call__(self, sk: Skeleton) -> tuple[dict[str, int], dict[str, dict[str, int]]] | None:
        hit = self._memo.get(id(sk))
        if hit is None or hit[0] is not sk:
            hit = (sk, stored_label_counts(sk))
            self._memo[id(sk)] = hit
        return hit[1]

    def refined(self, parent: Skeleton, child: Skeleton, symbol: str) -> None:
        """Memoise ``child``'s counts from ``parent``'s: a split of ``symbol`` changes only its rows."""
        old = self(parent)
        if old is None:
            return
        size = {k: v for k, v in old[0].items() if k != symbol}
        count = {k: dict(v) for k, v in old[1].items() if k != symbol}
        fresh = stored_label_counts(child, [x for x in child.alphabet.symbols if x not in size])
        if fresh is None:
            return
        size.update(fresh[0])
        count.update(fresh[1])
        self._memo[id(child)] = (child, (size, count))


def label_fractions(
    skeleton: Skeleton, counts: tuple[dict[str, int], dict[str, dict[str, int]]] | None = None
) -> dict[str, dict[str, float]]:
    """``fraction[symbol][label]``: the skeleton's label table, completed from the stored features.

    The label table (all dataset frames) is preferred; symbols it lacks (e.g. sub-clusters
    made after extraction) get the fractions measured on their stored features.
    """
    table = {s: dict(row) for s, row in skeleton.label_table.items() if s in skeleton.alphabet.symbols}
    if counts is None:
        counts = stored_label_counts(skeleton)
    if counts is not None:
        size, count = counts
        for sym in skeleton.alphabet.symbols:
            if sym not in table and size[sym] > 0:
                table[sym] = {lab: n / size[sym] for lab, n in count[sym].items()}
    return table


# ---------------------------------------------------------------------------------------
# Grounding
# ---------------------------------------------------------------------------------------
def ground_labels(
    formula: Any,
    skeleton: Skeleton,
    threshold: float = 0.5,
    max_refinements: int = 16,
    labels_known: list[str] | None = None,
    definitions: dict[str, str] | None = None,
) -> tuple[Any, Skeleton, GroundingReport]:
    """Ground a formula over task labels to one over clusters (see the module docstring).

    Args:
        formula: the preference over task labels (logic AST, or text in either syntax).
        skeleton: the base skeleton; it is not modified.
        threshold: a label grounds to the clusters on at least this fraction of whose frames
            it holds, in (0, 1]; 0.5 is "most of its frames".
        max_refinements: at most this many extra splits to make the grounded formula agree
            with the label formula on the representative trajectories (0: none).
        labels_known: ``known_labels(skeleton)`` when the caller has it already.
        definitions: compound labels' definitions, LTLf text over other labels (default: the
            skeleton's ``meta["label_definitions"]``); a label on no frame is rewritten through its own.

    Returns:
        ``(formula over clusters, skeleton, report)``; the skeleton is a refined copy when a
        cluster had to be split, else the given one.

    Raises:
        GroundingError: a label (after rewriting through definitions) holds on no frame of any
            cluster (the message lists the labels that can be grounded), or a split is needed but the skeleton stores no
            per-frame labels to split by.
    """
    if not 0.0 < threshold <= 1.0:
        raise ValueError(f"threshold must be in (0, 1], got {threshold}")
    if labels_known is None:
        labels_known = known_labels(skeleton)
    cnt = _Counts()
    if isinstance(formula, str):
        formula = parse(formula, syntax="auto", alphabet=labels_known)
    base_fractions = label_fractions(skeleton, cnt(skeleton))
    groundable = [lab for lab in labels_known if any(r.get(lab, 0.0) > 0 for r in base_fractions.values())]
    report = GroundingReport(threshold=threshold)
    if definitions is None:
        definitions = dict(skeleton.meta.get("label_definitions") or {})
    if definitions:
        formula, report.rewritten = rewrite_through_definitions(formula, definitions, set(groundable), labels_known)
    wanted = sorted(set(atoms(formula)))
    refined_sk = skeleton
    polarity = atom_polarities(formula)
    never: set[str] = set()

    def split(sk: Skeleton, target: str, label: str) -> Skeleton:
        try:
            out = refine_cluster(sk, target, label)
            cnt.refined(sk, out, target)
        except SkeletonError as e:
            raise GroundingError(f"splitting cluster {target!r} by task label {label!r} failed: {e}",
                                 label=label, groundable=groundable) from e
        report.refined.append(target)
        report.labels.setdefault(label, LabelGrounding(label, [], {})).refined.append(target)
        return out

    # 1. Labels that no cluster carries on a majority: split the cluster holding most of them.
    # Split first, ground after: a later split may cut a cluster that an earlier label grounds
    # to, and then that label must ground to all of its parts.
    for label in wanted:
        fractions = label_fractions(refined_sk, cnt(refined_sk))
        if any(row.get(label, 0.0) >= threshold for row in fractions.values()):
            continue
        carriers = {s: row[label] for s, row in fractions.items() if row.get(label, 0.0) > 0}
        if not carriers and polarity.get(label) == {-1}:
            # Never observed, and the preference only forbids it: ``false`` is exact on every
            # demonstration frame, and avoiding it is all the demonstrations can show.
            never.add(label)
            report.notes.append(
                f"task label {label!r} holds on no demonstrated frame; the preference only forbids it, so it is "
                "grounded to false (the demonstrations never do it; the policy cannot be steered further away)"
            )
            continue
        if not carriers:
            raise GroundingError(
                f"task label {label!r} holds on no frame of any cluster, so no cluster can ground it; "
                f"labels that can be grounded: {', '.join(groundable) or '(none: the skeleton has no label table)'}",
                label=label,
                groundable=groundable,
            )
        counts = cnt(refined_sk)
        if counts is None:
            raise GroundingError(
                f"task label {label!r} holds on at most {100 * max(carriers.values()):.0f}% of any cluster's "
                f"frames (below the threshold {threshold:g}), and the skeleton stores no per-frame labels to split "
                "a cluster by; re-extract the skeleton from a dataset with labels, or lower the threshold",
                label=label,
                groundable=groundable,
            )
        size, count = counts
        # The cluster holding the most of the label's (stored) frames: the one the preference
        # is most about, as the paper's refinement query picks one cluster.
        candidates = [s for s in carriers if 0 < count[s].get(label, 0) < size[s]]
        if not candidates:
            raise GroundingError(
                f"task label {label!r} holds on some frames of {sorted(carriers)}, but on none of their stored "
                "features, so no cluster can be split by it; re-extract with more stored features per cluster",
                label=label,
                groundable=groundable,
            )
        target = max(candidates, key=lambda s: (count[s][label], carriers[s], s))
        refined_sk = split(refined_sk, target, label)

    # 2. Faithfulness on the representative trajectories (their ground-truth labels): while the
    # grounded formula's verdict differs from the label formula's on some trajectory, split the
    # cluster whose steps disagree most with a label (misses and false positives alike).
    tried: set[tuple[str, str]] = set()
    label_verdicts: dict[int, bool] = {}
    while True:
        groundings = _groundings(refined_sk, wanted, threshold, groundable, cnt, never)
        mapping = {lab: disjunction(cl) if cl else Bottom() for lab, cl in groundings.items()}
        grounded = substitute_atoms(formula, mapping)
        bad, mismatch = _disagreements(formula, grounded, refined_sk, groundings, label_verdicts)
        counts = cnt(refined_sk)
        if not bad or counts is None or len(tried) >= max_refinements:
            break
        size, count = counts
        options = [(n, c, lab) for (c, lab), n in mismatch.items()
                   if (c, lab) not in tried and 0 < count.get(c, {}).get(lab, 0) < size.get(c, 0)]
        if not options:
            break
        _, target, label = max(options)
        tried.add((target, label))
        refined_sk = split(refined_sk, target, label)

    with_labels = [tr for tr in refined_sk.trajectories if tr.labels is not None]
    report.checked = len(with_labels)
    report.disagreeing = bad
    if bad:
        report.notes.append(
            f"on {len(bad)} of {len(with_labels)} representative trajectories (episodes {bad}) the grounded formula's "
            "verdict differs from the label formula's on their ground-truth labels, so replay may keep or drop "
            "them wrongly; a finer alphabet (more clusters) or a VLM refinement would separate them"
        )
    counts = cnt(refined_sk)
    fractions = label_fractions(refined_sk, cnt(refined_sk))
    for label, clusters in groundings.items():
        g = report.labels.setdefault(label, LabelGrounding(label, [], {}))
        g.clusters = clusters
        g.fractions = {s: fractions[s][label] for s in clusters}
        if counts is not None and clusters:
            size, count = counts
            inside = sum(count[s].get(label, 0) for s in clusters)
            total = sum(c.get(label, 0) for c in count.values())
            members = sum(size[s] for s in clusters)
            g.precision = inside / members if members else 0.0
            g.recall = inside / total if total else 0.0
    report.labels = {lab: report.labels[lab] for lab in wanted}
    report.notes.extend(_cooccurrence_notes(refined_sk, report))
    return grounded, refined_sk, report


def _groundings(
    sk: Skeleton, wanted: list[str], threshold: float, groundable: list[str], cnt: _Counts, never: set[str]
) -> dict[str, list[str]]:
    """Each label's clusters: those on at least ``threshold`` of whose frames it holds (none: ``false``)."""
    fractions = label_fractions(sk, cnt(sk))
    out: dict[str, list[str]] = {}
    for label in wanted:
        if label in never:
            out[label] = []
            continue
        clusters = [s for s in sk.alphabet.symbols if fractions.get(s, {}).get(label, 0.0) >= threshold]
        if not clusters:  # cannot happen after the splits; kept as a guard with a clear message
            raise GroundingError(f"task label {label!r} could not be grounded", label=label, groundable=groundable)
        out[label] = clusters
    return out


def _collapse_repeats(trace: list[Any]) -> list[Any]:
    """``trace`` with runs of equal consecutive letters collapsed to one."""
    return [x for i, x in enumerate(trace) if i == 0 or x != trace[i - 1]]


def _disagreements(
    label_formula: Any,
    cluster_formula: Any,
    sk: Skeleton,
    groundings: dict[str, list[str]],
    label_verdicts: dict[int, bool] | None = None,
) -> tuple[list[int], dict[tuple[str, str], int]]:
    """Episodes whose verdicts differ, and per (cluster, label) the number of their steps that disagree.

    ``label_verdicts`` memoises the label formula's verdict per episode across calls (refinement
    changes the cluster traces, never the labels).
    """
    bad: list[int] = []
    mismatch: dict[tuple[str, str], int] = {}
    sets = {lab: set(cl) for lab, cl in groundings.items()}
    memo = {} if label_verdicts is None else label_verdicts
    # Without X, LTLf is stutter-insensitive: evaluate on traces with repeats collapsed (phases last
    # tens of steps, so this is most of grounding's time saved).
    collapse = next_free(label_formula) and next_free(cluster_formula)
    by_trace: dict[tuple[str, ...], bool] = {}
    by_labels: dict[tuple[tuple[str, ...], ...], bool] = {}
    for tr in sk.trajectories:
        if tr.labels is None:
            continue
        verdict = memo.get(tr.episode)
        if verdict is None:
            label_trace = [set(x) for x in tr.labels]
            if collapse:
                label_trace = _collapse_repeats(label_trace)
            key = tuple(tuple(sorted(x)) for x in label_trace)
            verdict = by_labels.get(key)
            if verdict is None:
                verdict = by_labels[key] = evaluate(label_formula, label_trace)
            memo[tr.episode] = verdict
        symbols = tuple(_collapse_repeats(tr.symbols) if collapse else tr.symbols)
        # Few distinct cluster traces recur across many trajectories: evaluate each once.
        cluster_verdict = by_trace.get(symbols)
        if cluster_verdict is None:
            cluster_verdict = by_trace[symbols] = evaluate(cluster_formula, [{s} for s in symbols])
        if verdict == cluster_verdict:
            continue
        bad.append(tr.episode)
        for sym, labs in zip(tr.symbols, tr.labels, strict=True):
            for lab, clusters in sets.items():
                if (lab in labs) != (sym in clusters):
                    mismatch[(sym, lab)] = mismatch.get((sym, lab), 0) + 1
    return bad, mismatch


def _cooccurrence_notes(skeleton: Skeleton, report: GroundingReport) -> list[str]:
    """Label pairs that hold together on frames but ground to disjoint clusters (``p & q`` becomes false)."""
    labs = skeleton.alphabet.feature_labels
    if labs is None:
        return []
    notes = []
    names = sorted(report.labels)
    for i, a in enumerate(names):
        for b in names[i + 1:]:
            if set(report.labels[a].clusters) & set(report.labels[b].clusters):
                continue
            both = sum(1 for row in labs if a in row and b in row)
            if both:
                notes.append(
                    f"{a!r} and {b!r} hold together on {both} stored frames but ground to disjoint clusters, so "
                    f"'{a} & {b}' can never hold on the cluster trace (one cluster per step)"
                )
    return notes
