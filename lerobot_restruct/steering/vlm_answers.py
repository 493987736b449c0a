"""Strict parsers of the VLM's two answers (pure functions): query 1's NO / YES split, query 2's one formula.

An answer that breaks the format raises ``AnswerError``, whose message is sent back to the VLM on a retry.
"""

from __future__ import annotations

import re
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any


class AnswerError(ValueError):
    """A VLM answer does not follow the required format; the message is sent back to the VLM."""


@dataclass
class Refinement:
    """A parsed ``YES`` answer of query 1: split ``symbol``'s N representatives into ``groups``.

    ``groups[k]`` holds the 1-based representative (image) indices of sub-cluster ``k + 1``;
    the groups partition ``1..N``.
    """

    symbol: str
    groups: list[list[int]]
    criteria: list[str]


def answer_lines(text: str) -> list[str]:
    return [ln.strip() for ln in text.strip().splitlines() if ln.strip()]


def resolve_cluster(name: str, symbols: Sequence[str]) -> str:
    """Map the VLM's cluster name (``c3``, ``C_3``, ``C3``, ``c3_1``) to a symbol, or raise ``AnswerError``."""
    wanted = name.strip().strip("`*").lower()
    lower = {s.lower(): s for s in symbols}
    if wanted in lower:
        return lower[wanted]
    # The paper writes clusters as C_i; our symbols are c{i} (and c{i}_{k} after a split).
    m = re.fullmatch(r"c_(\d+(?:_\d+)*)", wanted)
    if m and f"c{m.group(1)}" in lower:
        return lower[f"c{m.group(1)}"]
    raise AnswerError(f"cluster {name!r} does not exist; the clusters are {', '.join(symbols)}")


_SUB_LINE = re.compile(
    r"^-\s*(?P<cluster>[A-Za-z][\w]*)\s*-\s*(?P<k>\d+)\s*:\s*images?\s*(?P<idx>[\d\s,\[\]]*?)\s*,?\s*"
    r"criterion\s*:\s*(?P<crit>.*)$",
    re.IGNORECASE,
)


def parse_refinement_answer(text: str, counts: dict[str, int]) -> Refinement | None:
    """Parse query 1's answer strictly: ``NO`` -> ``None``; ``YES`` ... -> a ``Refinement``.

    Args:
        text: the VLM's answer.
        counts: for each cluster that was shown, its number N of representatives.

    Raises:
        AnswerError: the answer breaks the format; the message says how.
    """
    lines = answer_lines(text)
    if not lines:
        raise AnswerError("the answer is empty; answer NO, or YES followed by the split")
    head = lines[0].upper()
    if head == "NO":
        if len(lines) > 1:
            raise AnswerError("after NO there must be nothing else; answer exactly 'NO' or the YES format")
        return None
    if head != "YES":
        raise AnswerError(f"the first line must be exactly NO or YES, got {lines[0]!r}")
    if len(lines) < 3:
        raise AnswerError("after YES give 'Cluster: C_i', 'Number of sub-clusters: K' and one line per sub-cluster")
    m = re.fullmatch(r"cluster\s*:\s*(\S+)", lines[1], re.IGNORECASE)
    if not m:
        raise AnswerError(f"the second line must be 'Cluster: C_i', got {lines[1]!r}")
    symbol = resolve_cluster(m.group(1), list(counts))
    m = re.fullmatch(r"number of sub-?clusters\s*:\s*(\d+)", lines[2], re.IGNORECASE)
    if not m:
        raise AnswerError(f"the third line must be 'Number of sub-clusters: K', got {lines[2]!r}")
    k_count = int(m.group(1))
    if k_count < 2:
        raise AnswerError(f"a split needs at least 2 sub-clusters, got K = {k_count}")
    body = lines[3:]
    if body and body[0].lower().startswith("assignment"):
        body = body[1:]  # the optional header line of the template
    if len(body) != k_count:
        raise AnswerError(f"Number of sub-clusters is {k_count} but {len(body)} sub-cluster lines follow")
    n = counts[symbol]
    groups: list[list[int]] = []
    criteria: list[str] = []
    seen: dict[int, int] = {}
    for k, line in enumerate(body, start=1):
        sm = _SUB_LINE.match(line)
        if not sm:
            raise AnswerError(
                f"sub-cluster line {line!r} does not match '- C_i-{k}: images <indices>, criterion: <sentence>'"
            )
        if resolve_cluster(sm.group("cluster"), list(counts)) != symbol:
            raise AnswerError(f"sub-cluster line {line!r} names another cluster than {symbol}")
        if int(sm.group("k")) != k:
            raise AnswerError(f"sub-clusters must be numbered 1..{k_count} in order; line {k} is {line!r}")
        tokens = [t for t in re.split(r"[\s,\[\]]+", sm.group("idx")) if t]
        if not tokens:
            raise AnswerError(f"sub-cluster {symbol}-{k} lists no image")
        idx = [int(t) for t in tokens]
        for i in idx:
            if not 1 <= i <= n:
                raise AnswerError(f"image index {i} is outside 1..{n} (cluster {symbol} has {n} images)")
            if i in seen:
                raise AnswerError(f"image {i} is in sub-cluster {seen[i]} and in sub-cluster {k}; each exactly once")
            seen[i] = k
        groups.append(idx)
        criteria.append(sm.group("crit").strip())
    missing = [i for i in range(1, n + 1) if i not in seen]
    if missing:
        raise AnswerError(f"images {missing} of cluster {symbol} are in no sub-cluster; the split must cover 1..{n}")
    return Refinement(symbol, groups, criteria)


def parse_formula_answer(text: str, symbols: Sequence[str]) -> Any:
    """Parse query 2's answer strictly: exactly one line, a formula whose atoms are all in ``symbols``.

    Returns the parsed formula (logic AST). Raises ``AnswerError`` saying what was wrong.
    """
    from lerobot_restruct.logic import LTLfParseError, UnknownPropositionError, atoms, parse

    lines = answer_lines(text)
    if len(lines) != 1:
        raise AnswerError(
            f"the answer has {len(lines)} lines; respond with exactly one line holding only the formula"
        )
    line = lines[0]
    if len(line) >= 2 and line[0] == line[-1] and line[0] in "\"'":
        line = line[1:-1].strip()  # the prompt's examples quote formulas; one pair of quotes is harmless
    if "`" in line:
        raise AnswerError("the answer contains backticks; give the bare formula without code formatting")
    try:
        formula = parse(line, syntax="auto", alphabet=list(symbols))
    except UnknownPropositionError as e:
        raise AnswerError(f"{e}; the only atomic propositions are {', '.join(symbols)}") from None
    except LTLfParseError as e:
        raise AnswerError(f"the line is not a formula in the required syntax ({e})") from None
    unknown = sorted(set(atoms(formula)) - set(symbols))
    if unknown:
        raise AnswerError(f"unknown propositions {unknown}; the only atomic propositions are {', '.join(symbols)}")
    return formula
