"""Pictures of skeletons and DFAs through Graphviz, with the cluster table (issue 4).

``pmm_to_dot`` writes DOT text (no dependency); ``render`` runs Graphviz's ``dot``
binary to make a PNG or SVG. The graphviz command line is used directly rather than a
Python binding: the bindings only shell out to the same binary, and one fewer
dependency keeps the plugin light. Parallel edges between two states are merged into
one edge with a multi-line label (``c3 (n=42)`` per symbol) so large skeletons stay
readable; the cluster table (size and most frequent task labels of each cluster) is
drawn as an HTML-like table node next to the machine, as in the paper's figures.
"""

from __future__ import annotations

import html
import json
import shutil
import subprocess
import tempfile
from collections import Counter
from pathlib import Path

from ..logic.dfa import DFA
from .alphabet import Alphabet
from .pmm import PMM, Edge
from .skeleton import Skeleton

RENDER_FORMATS = {".png": "png", ".svg": "svg", ".pdf": "pdf"}
TOP_LABELS = 3  # labels shown per cluster; more clutters the table
MAX_EDGE_LINES = 6  # symbols listed on one merged edge before "+k more"
RENDER_TIMEOUT_S = 120


class GraphvizError(RuntimeError):
    """Graphviz is missing or failed to draw a picture."""


def _q(text: str) -> str:
    """A DOT double-quoted string (JSON escaping is a subset DOT accepts)."""
    return json.dumps(text)


def _cluster_rows(
    alphabet: Alphabet | None, label_table: dict[str, dict[str, float]] | None, symbols: list[str]
) -> list[tuple[str, str, str]]:
    """(symbol, stored frames, top labels) for each symbol."""
    sizes = Counter(alphabet.feature_symbols) if alphabet is not None else Counter()
    rows = []
    for s in symbols:
        labels = (label_table or {}).get(s, {})
        top = sorted(labels.items(), key=lambda kv: (-kv[1], kv[0]))[:TOP_LABELS]
        name = s
        if alphabet is not None and s in alphabet.parents:
            name = f"{s} (of {alphabet.parents[s]})"
        size = str(sizes[s]) if alphabet is not None else "?"
        rows.append((name, size, ", ".join(f"{lab} {frac:.2f}" for lab, frac in top) or "-"))
    return rows


def cluster_table(skeleton: Skeleton) -> str:
    """A text table of the clusters: stored frames per cluster and its most frequent task labels with fractions."""
    symbols = list(skeleton.alphabet.symbols)
    symbols += [s for s in skeleton.pmm.alphabet if s not in set(symbols)]
    rows = [("cluster", "frames", "labels (fraction of frames)")]
    rows += _cluster_rows(skeleton.alphabet, skeleton.label_table, symbols)
    w0 = max(len(r[0]) for r in rows)
    w1 = max(len(r[1]) for r in rows)
    lines = [f"{a:<{w0}}  {b:>{w1}}  {c}" for a, b, c in rows]
    lines.insert(1, "-" * max(len(line) for line in lines))
    return "\n".join(lines)


def pmm_to_dot(
    pmm: PMM,
    alphabet: Alphabet | None = None,
    label_table: dict[str, dict[str, float]] | None = None,
    title: str | None = None,
) -> str:
    """Graphviz DOT of ``pmm``.

    States are circles (accepting ones double circles); each edge is labelled by its symbol
    and action-list size, ``c3 (n=42)``, plus ``p=..`` where the transition is not
    deterministic; parallel edges between the same two states share one multi-line
    label. With ``alphabet`` or ``label_table``, a cluster table is drawn next to the machine.
    """
    lines = [
        "digraph pmm {",
        "  rankdir=LR;",
        '  graph [fontname="Helvetica", nodesep=0.4, ranksep=0.6];',
        '  node [shape=circle, fontname="Helvetica", fontsize=12];',
        '  edge [fontname="Helvetica", fontsize=10];',
    ]
    if title:
        lines.append(f'  labelloc="t"; fontsize=16; label={_q(title)};')
    accepting = set(pmm.accepting or [])
    lines.append('  __start [shape=point, label=""];')
    for q in pmm.states:
        shape = "doublecircle" if q in accepting else "circle"
        lines.append(f"  {_q(q)} [shape={shape}];")
    lines.append(f"  __start -> {_q(pmm.initial)};")
    groups: dict[tuple[str, str], list[Edge]] = {}
    order = {s: i for i, s in enumerate(pmm.alphabet)}
    for e in sorted(pmm.edges, key=lambda e: (order.get(e.symbol, len(order)), e.symbol)):
        groups.setdefault((e.source, e.target), []).append(e)
    for (src, dst), group in groups.items():
        texts = [_edge_text(e) for e in group[: MAX_EDGE_LINES if len(group) <= MAX_EDGE_LINES else MAX_EDGE_LINES - 1]]
        rest = group[len(texts) :]
        if rest:
            texts.append(f"+{len(rest)} more (n={sum(len(e.actions) for e in rest)})")
        lines.append(f"  {_q(src)} -> {_q(dst)} [label={_q(chr(10).join(texts))}];")
    if alphabet is not None or label_table:
        symbols = list(pmm.alphabet)
        rows = _cluster_rows(alphabet, label_table, symbols)
        cells = ['<TR><TD><B>cluster</B></TD><TD><B>frames</B></TD><TD><B>labels</B></TD></TR>']
        for a, b, c in rows:
            esc = [html.escape(x) for x in (a, b, c)]
            cells.append(f'<TR><TD ALIGN="LEFT">{esc[0]}</TD><TD ALIGN="RIGHT">{esc[1]}</TD>'
                         f'<TD ALIGN="LEFT">{esc[2]}</TD></TR>')
        table = '<TABLE BORDER="0" CELLBORDER="1" CELLSPACING="0" CELLPADDING="4">' + "".join(cells) + "</TABLE>"
        lines.append(f"  __clusters [shape=plaintext, fontsize=10, label=<{table}>];")
    lines.append("}")
    return "\n".join(lines)


def _edge_text(e: Edge) -> str:
    """``c3 (n=42)``, with ``p=..`` where the transition is not deterministic."""
    if e.probability < 1.0 - 1e-9:
        return f"{e.symbol} (n={len(e.actions)}, p={e.probability:.2f})"
    return f"{e.symbol} (n={len(e.actions)})"


def render(dot_or_pmm: str | PMM, path: str | Path) -> Path:
    """Draw DOT text (or a PMM, via ``pmm_to_dot``) to ``path``; the suffix picks PNG, SVG or PDF.

    Writes atomically (a temporary file in the same folder, then a rename), so a failed
    render leaves no partial picture behind.

    Raises:
        GraphvizError: ``dot`` is not installed or fails.
        ValueError: unsupported suffix.
    """
    path = Path(path)
    fmt = RENDER_FORMATS.get(path.suffix.lower())
    if fmt is None:
        raise ValueError(f"cannot render {path}: use one of the suffixes {sorted(RENDER_FORMATS)}")
    dot = shutil.which("dot")
    if dot is None:
        raise GraphvizError("Graphviz's `dot` was not found on PATH; install graphviz (apt-get install graphviz)")
    text = pmm_to_dot(dot_or_pmm) if isinstance(dot_or_pmm, PMM) else dot_or_pmm
    path.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.NamedTemporaryFile(dir=path.parent, suffix=path.suffix, delete=False) as tmp:
        tmp_path = Path(tmp.name)
    try:
        proc = subprocess.run(
            [dot, f"-T{fmt}", "-o", str(tmp_path)],
            input=text.encode(),
            capture_output=True,
            timeout=RENDER_TIMEOUT_S,
            check=False,
        )
        if proc.returncode != 0:
            raise GraphvizError(f"dot failed to draw {path} (exit {proc.returncode}): {proc.stderr.decode().strip()}")
        tmp_path.replace(path)
    finally:
        tmp_path.unlink(missing_ok=True)
    return path


def skeleton_picture(skeleton: Skeleton, path: str | Path, title: str | None = None) -> Path:
    """Draw a skeleton's PMM with its cluster table to ``path`` (PNG/SVG/PDF by suffix)."""
    return render(pmm_to_dot(skeleton.pmm, skeleton.alphabet, skeleton.label_table, title), path)


def dfa_picture(dfa: DFA, path: str | Path) -> Path:
    """Draw a DFA (``DFA.to_dot``) to ``path`` (PNG/SVG/PDF by suffix)."""
    return render(dfa.to_dot(), path)
