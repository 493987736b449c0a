"""The VLM's two prompts (modelled on the paper's Prompt 1 and Prompt 2; wording is our own) and what they show.

Query 1 (cluster refinement) shows the skeleton's clusters (N representatives of each: camera images, or
state vectors in text when the dataset has none), a few representative trajectories and the preference;
query 2 (LTL translation) asks for one formula over the (refined) clusters.
"""

from __future__ import annotations

import base64
import io
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from lerobot_restruct.skeleton import Skeleton

IMAGE_KEY = "observation.image"


@dataclass
class Representatives:
    """The N representatives of one cluster shown to the VLM.

    Attributes:
        symbol: the cluster.
        rows: indices into ``alphabet.features`` (representative ``i + 1`` is ``rows[i]``).
        images: PNG bytes of each representative's frame, or ``None`` (text-only prompt).
    """

    symbol: str
    rows: list[int]
    images: list[bytes] | None = None


def pick_representatives(skeleton: Skeleton, symbol: str, n: int) -> list[int]:
    """``n`` stored-feature rows of ``symbol`` spread over the cluster (farthest-point sampling).

    Starts at the member nearest the centroid, then repeatedly adds the member farthest from
    those chosen, so the images cover the cluster's variety (what a split would separate),
    not n near-duplicates. Deterministic.
    """
    alpha = skeleton.alphabet
    rows = [i for i, s in enumerate(alpha.feature_symbols) if s == symbol]
    if not rows:
        return []
    feats = np.asarray([alpha.features[i] for i in rows], dtype=np.float64).reshape(len(rows), -1)
    centre = np.asarray(alpha.centroids[symbol], dtype=np.float64)
    chosen = [int(np.argmin(((feats - centre) ** 2).sum(1)))]
    dist = ((feats - feats[chosen[0]]) ** 2).sum(1)
    while len(chosen) < min(n, len(rows)):
        nxt = int(np.argmax(dist))
        if dist[nxt] <= 0 and len(set(map(tuple, feats.tolist()))) <= len(chosen):
            break  # only duplicates are left
        chosen.append(nxt)
        dist = np.minimum(dist, ((feats - feats[nxt]) ** 2).sum(1))
    return [rows[i] for i in chosen]


def load_frame_images(
    root: str | Path, frames: Sequence[tuple[int, int]], image_key: str = IMAGE_KEY, repo_id: str | None = None
) -> list[bytes] | None:
    """PNG bytes of ``image_key`` at each ``(episode, frame)`` of the LeRobot dataset at ``root``.

    Returns ``None`` when the dataset has no such image feature (the prompt is then text-only).
    """
    from lerobot.datasets.lerobot_dataset import LeRobotDataset
    from PIL import Image

    ds = LeRobotDataset(repo_id or f"local/{Path(root).name}", root=root)
    if image_key not in ds.meta.features:
        return None
    starts = ds.meta.episodes["dataset_from_index"]
    out = []
    for ep, fr in frames:
        img = ds[int(starts[ep]) + int(fr)][image_key]
        arr = np.asarray(img)
        if arr.ndim == 3 and arr.shape[0] in (1, 3, 4) and arr.shape[-1] not in (1, 3, 4):
            arr = np.transpose(arr, (1, 2, 0))  # CHW -> HWC
        if arr.dtype != np.uint8:
            arr = np.clip(arr * 255.0 if arr.max() <= 1.0 else arr, 0, 255).astype(np.uint8)
        if arr.ndim == 3 and arr.shape[-1] == 1:
            arr = arr[..., 0]
        buf = io.BytesIO()
        Image.fromarray(arr).save(buf, format="PNG")
        out.append(buf.getvalue())
    return out


REFINEMENT_INTRO = """\
You are an analyst examining state clusters learned from robot manipulation demonstrations. Decide whether \
one cluster must be split into sub-clusters so that the user preference below can be enforced on the learned \
skeleton.

# Background
- A state-machine skeleton was learned from demonstrations. Each cluster groups similar states; transitions \
between clusters form the skeleton.
- A cluster needs a split when the preference treats two parts of it differently, e.g. some of its states \
satisfy the preference and others violate it. If every cluster is already either fully relevant or fully \
irrelevant to the preference, no split is needed.

# Inputs
## Task
{task}

## Cluster representatives
There are M = {m} clusters: {names}. Each cluster C_i comes with N representatives ({kind}), indexed 1 to N \
within that cluster.
"""

REFINEMENT_RULES = """\
## Representative trajectories
Each trajectory is a sequence of (cluster, action) pairs from a demonstration (consecutive steps in the same \
cluster are shown once, with the action at the start of the stay):
{trajectories}

## User preference
{preference}

# Rules
- Split AT MOST ONE cluster. If several could be split, pick the one the preference is most directly about.
- A split PARTITIONS the N representatives of that cluster into K >= 2 sub-clusters C_i-1 ... C_i-K: every \
index from 1 to N appears in exactly one sub-cluster.
- Judge from the representatives and the trajectories together: trajectories show how a cluster is used over \
time, representatives show what its states look like.

# Output format
Respond in EXACTLY one of the two formats below, with no other text.

[Case 1] No cluster needs splitting:
NO

[Case 2] Cluster C_i is split into K sub-clusters:
YES
Cluster: C_i
Number of sub-clusters: K
Assignment (indices in [1, N]; each index appears in exactly one sub-cluster):
- C_i-1: images <indices>, criterion: <one sentence>
- C_i-2: images <indices>, criterion: <one sentence>
...
- C_i-K: images <indices>, criterion: <one sentence>

Write the cluster name exactly as listed above (for example {example}).
"""

TRANSLATION_INTRO = """\
You are an analyst translating a user preference about a robot manipulation task into a Linear Temporal Logic \
formula over finite traces (LTLf) whose atomic propositions are the task's learned clusters.

# Background
A state-machine skeleton was learned from demonstrations. At every control step the robot is in exactly one \
cluster. The formula is compiled to a DFA and composed with the skeleton, so that only behaviour satisfying \
the preference remains.

# Inputs
## Task
{task}

## Clusters
There are M = {m} clusters: {names}. Each comes with representatives ({kind}):
"""

TRANSLATION_RULES = """\
## User preference
{preference}

# Procedure
- Infer each cluster's role from its representatives and the task (e.g. "grasp red cube", "place on green"). \
These names are for your reasoning only; they must NOT appear in the answer.
- Decide which clusters the preference constrains and how over time (avoid, require, order, until, ...).
- Write the preference as an LTLf formula over the cluster identifiers.

# LTL syntax (use EXACTLY this notation)
Atomic propositions: {names}
Operators (joined by underscores; group with parentheses):
- "not_X"      X does not hold
- "G_X"        X holds at every step (always)
- "F_X"        X holds at some step (eventually)
- "X_U_Y"      X holds until Y holds
- "X_to_Y"     X implies Y
- "X_and_Y"    both
- "X_or_Y"     either
Examples:
- "never enter {a}" -> G_not_{a}
- "eventually reach {b}" -> F_{b}
- "visit {a} before {b}" -> (not_{b}_U_{a})_and_F_{b}

# Output format
Respond with EXACTLY ONE LINE: the formula in the syntax above. No prose, reasoning, quotes, code fences \
or markdown.
"""


def _fmt(v: Sequence[float], digits: int = 2, max_dims: int = 12) -> str:
    vals = [f"{float(x):.{digits}f}" for x in list(v)[:max_dims]]
    return "[" + ", ".join(vals) + (", ..." if len(v) > max_dims else "") + "]"


def trajectories_text(skeleton: Skeleton, max_trajectories: int = 3, max_segments: int = 24) -> str:
    """Representative trajectories as run-length compressed (cluster, action) sequences."""
    lines = []
    for k, traj in enumerate(skeleton.trajectories[:max_trajectories], start=1):
        segs: list[str] = []
        for t, sym in enumerate(traj.symbols):
            if t == 0 or sym != traj.symbols[t - 1]:
                segs.append(f"({sym}, {_fmt(traj.actions[t])})")
        if len(segs) > max_segments:
            segs = segs[: max_segments - 1] + ["...", segs[-1]]
        lines.append(f"Trajectory {k}: " + " -> ".join(segs))
    return "\n".join(lines) if lines else "(no representative trajectory is stored)"


def cluster_summary(skeleton: Skeleton, symbol: str) -> str:
    """Text description of a cluster for state-only datasets: size, task-label fractions, centroid."""
    alpha = skeleton.alphabet
    total = max(1, len(alpha.feature_symbols))
    size = sum(1 for s in alpha.feature_symbols if s == symbol)
    parts = [f"{size} stored states ({100.0 * size / total:.0f}% of all)"]
    labels = skeleton.label_table.get(symbol, {})
    held = {k: v for k, v in sorted(labels.items()) if v > 0}
    if held:
        parts.append("task labels hold on " + ", ".join(f"{k} {100 * v:.0f}%" for k, v in held.items()))
    keys = f" over {'+'.join(skeleton.feature_keys)}" if skeleton.feature_keys else ""
    parts.append(f"mean normalised feature{keys} {_fmt(alpha.centroids[symbol])}")
    return "; ".join(parts)


def cluster_parts(skeleton: Skeleton, reps: list[Representatives]) -> list[dict[str, Any]]:
    """Content parts presenting each cluster: its images (data URLs) or numbered state vectors."""
    parts: list[dict[str, Any]] = []
    for r in reps:
        if r.images is not None:
            head = f"\n[IMAGES: {r.symbol}] ({len(r.rows)} images, 1..{len(r.rows)})"
            parts.append({"type": "text", "text": head})
            for i, png in enumerate(r.images, start=1):
                parts.append({"type": "text", "text": f"{r.symbol} image {i}:"})
                url = "data:image/png;base64," + base64.b64encode(png).decode()
                parts.append({"type": "image_url", "image_url": {"url": url}})
        else:
            feats = skeleton.alphabet.features
            lines = [f"\n[CLUSTER: {r.symbol}] {cluster_summary(skeleton, r.symbol)}"]
            frames = skeleton.alphabet.feature_frames
            labels = skeleton.alphabet.feature_labels
            for i, row in enumerate(r.rows, start=1):
                where = f" (episode {frames[row][0]}, frame {frames[row][1]})" if frames else ""
                lab = f" labels {sorted(labels[row])}" if labels is not None and labels[row] else ""
                lines.append(f"  {r.symbol} image {i}{where}: state {_fmt(feats[row])}{lab}")
            parts.append({"type": "text", "text": "\n".join(lines)})
    return parts


def user_message(parts: list[dict[str, Any]]) -> dict[str, Any]:
    """One user message of ``parts``: plain text when every part is text."""
    if all(p["type"] == "text" for p in parts):  # text-only servers may not accept content parts
        return {"role": "user", "content": "\n".join(p["text"] for p in parts)}
    return {"role": "user", "content": parts}


def refinement_messages(skeleton: Skeleton, preference: str, reps: list[Representatives], task: str) -> list[dict]:
    """Query 1's chat messages."""
    names = ", ".join(r.symbol for r in reps)
    kind = "images" if reps and reps[0].images is not None else "states described in text, called images"
    intro = REFINEMENT_INTRO.format(task=task, m=len(reps), names=names, kind=kind)
    rules = REFINEMENT_RULES.format(
        trajectories=trajectories_text(skeleton), preference=preference, example=reps[0].symbol if reps else "c0"
    )
    parts = [{"type": "text", "text": intro}, *cluster_parts(skeleton, reps), {"type": "text", "text": rules}]
    return [user_message(parts)]


def translation_messages(skeleton: Skeleton, preference: str, reps: list[Representatives], task: str) -> list[dict]:
    """Query 2's chat messages (on the refined alphabet)."""
    symbols = skeleton.alphabet.symbols
    names = ", ".join(symbols)
    kind = "images" if reps and reps[0].images is not None else "states described in text"
    intro = TRANSLATION_INTRO.format(task=task, m=len(symbols), names=names, kind=kind)
    a = symbols[0]
    b = symbols[-1] if len(symbols) > 1 else symbols[0]
    rules = TRANSLATION_RULES.format(preference=preference, names=names, a=a, b=b)
    parts = [{"type": "text", "text": intro}, *cluster_parts(skeleton, reps), {"type": "text", "text": rules}]
    return [user_message(parts)]
