"""Grounding task labels to clusters: the label-based stand-in for the VLM's refinement query.

A preference over task labels (``F(red_on_green)``) is turned into one over clusters with
the skeleton's label table (built at extraction from the dataset's per-frame labels and
stored in the checkpoint, so no dataset is needed here): each label becomes the
disjunction of the clusters on most of whose frames it holds. Where no cluster carries a
label on a majority of its frames, the cluster holding most of the label's frames is
split by the label (``refine_cluster(..., assignment=label)``, sub-cluster ``_1`` = its
frames where the label holds) and the label grounds to that sub-cluster.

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
import functools
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from typing import Any

from lerobot_restruct.logic import Atom, Formula, Or, atoms, parse
from lerobot_restruct.skeleton import Skeleton, SkeletonError, refine_cluster

from .errors import GroundingError, SteeringError


@dataclass
class LabelGrounding:
    """How one task label was grounded.

    Attributes:
        label: the task label.
        clusters: the clusters whose disjunction replaces the label.
        fractions: for each grounded cluster, the fraction of its frames on which the label holds.
        refined: the cluster that was split by this label to ground it, or ``None``.
        precision: of the stored frames in ``clusters``, the fraction carrying the label.
        recall: of the stored frames carrying the label, the fraction inside ``clusters``.
    """

    label: str
    clusters: list[str]
    fractions: dict[str, float]
    refined: str | None = None
    precision: float | None = None
    recall: float | None = None


@dataclass
class GroundingReport:
    """What ``ground_labels`` did: one ``LabelGrounding`` per label, the clusters split, caveats."""

    threshold: float
    labels: dict[str, LabelGrounding] = field(default_factory=dict)
    refined: list[str] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)

    def lines(self) -> list[str]:
        """Human-readable summary, one line per label and note."""
        out = []
        for g in self.labels.values():
            fr = ", ".join(f"{c} {100 * g.fractions.get(c, 0.0):.0f}%" for c in g.clusters)
            pr = "" if g.precision is None else f"; precision {g.precision:.2f}, recall {g.recall:.2f}"
            split = f" (split {g.refined} by the label)" if g.refined else ""
            out.append(f"{g.label} -> {' | '.join(g.clusters)}{split} [{fr}{pr}]")
        return out + [f"note: {n}" for n in self.notes]

    def to_json(self) -> dict[str, Any]:
        return {
            "threshold": self.threshold,
            "labels": {k: dataclasses.asdict(v) for k, v in self.labels.items()},
            "refined": list(self.refined),
            "notes": list(self.notes),
        }


# ---------------------------------------------------------------------------------------
# Label tables
# ---------------------------------------------------------------------------------------
def known_labels(skeleton: Skeleton) -> list[str]:
    """Every task label the skeleton knows of (label table, stored features, trajectories), sorted."""
    labels: set[str] = set()
    for row in skeleton.label_table.values():
        labels.update(row)
    if skeleton.alphabet.feature_labels is not None:
        for labs in skeleton.alphabet.feature_labels:
            labels.update(labs)
    for traj in skeleton.trajectories:
        for labs in traj.labels or []:
            labels.update(labs)
    return sorted(labels)


def stored_label_counts(skeleton: Skeleton) -> tuple[dict[str, int], dict[str, dict[str, int]]] | None:
    """``(size[symbol], count[symbol][label])`` over the stored features, or ``None`` without stored labels."""
    alpha = skeleton.alphabet
    if alpha.feature_labels is None:
        return None
    size: dict[str, int] = {s: 0 for s in alpha.symbols}
    count: dict[str, dict[str, int]] = {s: {} for s in alpha.symbols}
    for sym, labs in zip(alpha.feature_symbols, alpha.feature_labels, strict=True):
        size[sym] += 1
        for lab in set(labs):
            count[sym][lab] = count[sym].get(lab, 0) + 1
    return size, count


def label_fractions(skeleton: Skeleton) -> dict[str, dict[str, float]]:
    """``fraction[symbol][label]``: the skeleton's label table, completed from the stored features.

    The label table (all dataset frames) is preferred; symbols it lacks (e.g. sub-clusters
    made after extraction) get the fractions measured on their stored features.
    """
    table = {s: dict(row) for s, row in skeleton.label_table.items() if s in skeleton.alphabet.symbols}
    counts = stored_label_counts(skeleton)
    if counts is not None:
        size, count = counts
        for sym in skeleton.alphabet.symbols:
            if sym not in table and size[sym] > 0:
                table[sym] = {lab: n / size[sym] for lab, n in count[sym].items()}
    return table


# ---------------------------------------------------------------------------------------
# Formula rewriting
# ---------------------------------------------------------------------------------------
def substitute_atoms(formula: Any, mapping: Mapping[str, Any]) -> Any:
    """Replace each ``Atom(name)`` with ``name`` in ``mapping`` by ``mapping[name]`` (a formula).

    Walks the frozen-dataclass AST generically (every field that holds a sub-formula, or a
    tuple of them), so it does not depend on the arity of the logic layer's ``And``/``Or``.
    """
    if isinstance(formula, Atom):
        return mapping.get(formula.name, formula)
    if not dataclasses.is_dataclass(formula):
        return formula
    changes = {}
    for f in dataclasses.fields(formula):
        value = getattr(formula, f.name)
        if dataclasses.is_dataclass(value) and not isinstance(value, type):
            new = substitute_atoms(value, mapping)
        elif isinstance(value, tuple) and value and all(dataclasses.is_dataclass(v) for v in value):
            new = tuple(substitute_atoms(v, mapping) for v in value)
        else:
            continue
        if new is not value:
            changes[f.name] = new
    return dataclasses.replace(formula, **changes) if changes else formula


def disjunction(symbols: Iterable[str]) -> Formula:
    """The formula ``s1 | (s2 | ...)`` over the given symbols (at least one)."""
    names = list(symbols)
    if not names:
        raise SteeringError("a disjunction needs at least one symbol")
    return functools.reduce(lambda acc, name: Or(acc, Atom(name)), names[1:], Atom(names[0]))


# ---------------------------------------------------------------------------------------
# Grounding
# ---------------------------------------------------------------------------------------
def ground_labels(
    formula: Any, skeleton: Skeleton, threshold: float = 0.5
) -> tuple[Any, Skeleton, GroundingReport]:
    """Ground a formula over task labels to one over clusters (see the module docstring).

    Args:
        formula: the preference over task labels (logic AST, or text in either syntax).
        skeleton: the base skeleton; it is not modified.
        threshold: a label grounds to the clusters on at least this fraction of whose frames
            it holds, in (0, 1]; 0.5 is "most of its frames".

    Returns:
        ``(formula over clusters, skeleton, report)``; the skeleton is a refined copy when a
        cluster had to be split, else the given one.

    Raises:
        GroundingError: a label holds on no frame of any cluster (the message lists the
            labels that can be grounded), or a split is needed but the skeleton stores no
            per-frame labels to split by.
    """
    if not 0.0 < threshold <= 1.0:
        raise ValueError(f"threshold must be in (0, 1], got {threshold}")
    labels_known = known_labels(skeleton)
    if isinstance(formula, str):
        formula = parse(formula, syntax="auto", alphabet=labels_known)
    wanted = sorted(set(atoms(formula)))
    groundable = [lab for lab in labels_known if any(r.get(lab, 0.0) > 0 for r in label_fractions(skeleton).values())]
    report = GroundingReport(threshold=threshold)
    refined_sk = skeleton
    # Split first, ground after: a later split may cut a cluster that an earlier label grounds
    # to, and then that label must ground to all of its parts.
    for label in wanted:
        fractions = label_fractions(refined_sk)
        if any(row.get(label, 0.0) >= threshold for row in fractions.values()):
            continue
        carriers = {s: row[label] for s, row in fractions.items() if row.get(label, 0.0) > 0}
        if not carriers:
            raise GroundingError(
                f"task label {label!r} holds on no frame of any cluster, so no cluster can ground it; "
                f"labels that can be grounded: {', '.join(groundable) or '(none: the skeleton has no label table)'}",
                label=label,
                groundable=groundable,
            )
        counts = stored_label_counts(refined_sk)
        if counts is None:
            raise GroundingError(
                f"task label {label!r} holds on at most {100 * max(carriers.values()):.0f}% of any cluster's "
                f"frames (below the threshold {threshold:g}), and the skeleton stores no per-frame labels to split "
                "a cluster by; re-extract the skeleton from a dataset with labels, or lower the threshold",
                label=label,
                groundable=groundable,
            )
        size, count = counts
        # Split the cluster holding the most of the label's (stored) frames: the one the
        # preference is most about, as the paper's refinement query picks one cluster.
        candidates = [s for s in carriers if count[s].get(label, 0) > 0 and count[s].get(label, 0) < size[s]]
        if not candidates:
            raise GroundingError(
                f"task label {label!r} holds on some frames of {sorted(carriers)}, but on none of their stored "
                "features, so no cluster can be split by it; re-extract with more stored features per cluster",
                label=label,
                groundable=groundable,
            )
        target = max(candidates, key=lambda s: (count[s][label], carriers[s], s))
        try:
            refined_sk = refine_cluster(refined_sk, target, label)
        except SkeletonError as e:
            raise GroundingError(f"splitting cluster {target!r} by task label {label!r} failed: {e}",
                                 label=label, groundable=groundable) from e
        report.refined.append(target)
        report.labels[label] = LabelGrounding(label, [], {}, refined=target)

    fractions = label_fractions(refined_sk)
    counts = stored_label_counts(refined_sk)
    mapping = {}
    for label in wanted:
        clusters = [s for s in refined_sk.alphabet.symbols if fractions.get(s, {}).get(label, 0.0) >= threshold]
        if not clusters:  # cannot happen after the split above; kept as a guard with a clear message
            raise GroundingError(f"task label {label!r} could not be grounded", label=label, groundable=groundable)
        g = report.labels.get(label) or LabelGrounding(label, [], {})
        g.clusters = clusters
        g.fractions = {s: fractions[s][label] for s in clusters}
        if counts is not None:
            size, count = counts
            inside = sum(count[s].get(label, 0) for s in clusters)
            total = sum(c.get(label, 0) for c in count.values())
            members = sum(size[s] for s in clusters)
            g.precision = inside / members if members else 0.0
            g.recall = inside / total if total else 0.0
        report.labels[label] = g
        mapping[label] = disjunction(clusters)
    report.notes.extend(_cooccurrence_notes(refined_sk, report))
    return substitute_atoms(formula, mapping), refined_sk, report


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
