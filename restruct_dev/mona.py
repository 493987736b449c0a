"""A third, independent LTLf -> DFA compiler, used as an oracle by tests and benchmarks.

ltlf2dfa 2.0.0 translates the formula into MONA's monadic second-order logic
(its own LTLf semantics: ``X`` strong, ``WX`` weak); the ``mona`` binary builds
the DFA. ltlf2dfa's ``to_dfa`` writes ``automa.mona`` into its site-packages
folder, which races when tests or engineers run in parallel, so we only take
the MONA program text from ltlf2dfa, write it to a private temporary file,
and run ``mona`` ourselves (serialised by a process-local lock as well, since
MONA is memory hungry on big formulas).

Normalisations so that the result is comparable with :func:`.compile.compile_dfa`:
* one-hot letters: MONA's DFA reads valuations of all propositions; we read it
  only on the one-hot letters (letter ``c``: ``c`` true, the others false; a
  letter that is not an atom of the formula: all false);
* the empty trace: ltlf2dfa accepts it for some formulas (e.g. ``G a``) by its
  own rules; we set it by :func:`.semantics.empty_trace_value`, as the other
  backends do.
"""

from __future__ import annotations

import functools
import os
import re
import shutil
import subprocess
import tempfile
import threading
from collections.abc import Sequence
from typing import Any

from lerobot_restruct.logic import ast as A
from lerobot_restruct.logic.dfa import DFA
from lerobot_restruct.logic.letter_classes import expand, prepare
from lerobot_restruct.logic.semantics import empty_trace_value

_LOCK = threading.Lock()
MONA_TIMEOUT_S = 60.0


class MonaUnavailableError(RuntimeError):
    """``mona`` is not on PATH or ltlf2dfa is not installed."""


def mona_available() -> bool:
    """Whether both the ``mona`` binary and the ``ltlf2dfa`` package are present."""
    if shutil.which("mona") is None:
        return False
    try:
        import ltlf2dfa  # noqa: F401
    except ImportError:
        return False
    return True


def to_ltlf2dfa_syntax(f: A.Formula, names: dict[str, str]) -> str:
    """``f`` in ltlf2dfa's syntax (lowercase atoms via ``names``; ``W`` expanded, ltlf2dfa lacks it)."""

    def s(g: A.Formula) -> str:
        if isinstance(g, A.Atom):
            return names[g.name]
        if isinstance(g, A.Top):
            return "true"
        if isinstance(g, A.Bottom):
            return "false"
        if isinstance(g, A.WeakUntil):  # l W r == (l U r) | G l
            left, right = s(g.left), s(g.right)
            return f"((({left}) U ({right})) | (G({left})))"
        ops1 = {A.Not: "!", A.Next: "X", A.WeakNext: "WX", A.Eventually: "F", A.Always: "G"}
        for cls, op in ops1.items():
            if isinstance(g, cls):
                return f"{op}({s(g.operand)})"
        ops2 = {A.And: "&", A.Or: "|", A.Implies: "->", A.Iff: "<->", A.Until: "U", A.Release: "R"}
        for cls, op in ops2.items():
            if isinstance(g, cls):
                return f"(({s(g.left)}) {op} ({s(g.right)}))"
        raise TypeError(f"not an LTLf formula node: {g!r}")

    return s(f)


@functools.cache
def _ltlf2dfa_parser() -> Any:  # ltlf2dfa's LTLfParser; cached because building its Lark grammar takes ~20 ms
    from ltlf2dfa.parser.ltlf import LTLfParser

    return LTLfParser()


_STATE_LINE = re.compile(r"^State (\d+): ([01X]*) -> state (\d+)$")


def compile_dfa_mona(formula: A.Formula | str, alphabet: Sequence[str]) -> DFA:
    """The complete minimal DFA of ``formula`` over the one-hot ``alphabet``, built by MONA.

    Raises:
        MonaUnavailableError: ``mona`` or ``ltlf2dfa`` is missing.
        RuntimeError: MONA failed or timed out (the message includes its output).
        UnknownPropositionError, LTLfParseError: as :func:`.compile.compile_dfa`.
    """
    f, letters, used = prepare(formula, alphabet)
    if not mona_available():
        raise MonaUnavailableError(
            "the MONA oracle needs the `mona` binary on PATH (apt-get install mona) and "
            "pip install ltlf2dfa==2.0.0"
        )
    from ltlf2dfa.base import MonaProgram

    names = {a: f"p{i}" for i, a in enumerate(used)}
    program = MonaProgram(_ltlf2dfa_parser()(to_ltlf2dfa_syntax(f, names))).mona_program()
    output = _run_mona(program)

    m = re.search(r"DFA for formula with free variables:[ \t]*([^\n]*)\n", output)
    if not m:
        raise RuntimeError(f"could not read MONA's output:\n{output[:2000]}")
    free = [v.lower() for v in m.group(1).split()]
    acc_m = re.search(r"Accepting states:[ \t]*([^\n]*)\n", output)
    mona_accepting = {int(x) for x in acc_m.group(1).split()} if acc_m else set()
    moves: dict[int, list[tuple[str, int]]] = {}
    for line in output.splitlines():
        sm = _STATE_LINE.match(line.strip())
        if sm:
            moves.setdefault(int(sm.group(1)), []).append((sm.group(2), int(sm.group(3))))
    if 0 not in moves:
        raise RuntimeError(f"MONA's output has no transitions:\n{output[:2000]}")

    n_classes = len(used) + (1 if len(used) < len(letters) else 0)
    # Valuation of MONA's free variables (in its order) for each letter class.
    valuations = []
    for k in range(n_classes):
        valuations.append(["1" if v == f"p{k}" else "0" for v in free])

    def succ(state: int, k: int) -> int:
        val = valuations[k]
        for bits, dst in moves[state]:
            if all(b in ("X", v) for b, v in zip(bits, val, strict=True)):
                return dst
        raise RuntimeError(f"MONA's DFA has no move from state {state} on letter class {k}")

    # MONA's state 0 reads a dummy first letter (ltlf2dfa's encoding); the trace starts after it.
    start = moves[0][0][1]
    ids: dict[int, int] = {}
    order: list[int] = [start]
    rows: list[list[int]] = []
    accepting: set[int] = {0} if empty_trace_value(f) else set()  # state 0: our copy of `start`

    def state_id(s: int) -> int:
        i = ids.get(s)
        if i is None:
            i = ids[s] = len(order)
            order.append(s)
            if s in mona_accepting:
                accepting.add(i)
        return i

    k = 0
    while k < len(order):
        rows.append([state_id(succ(order[k], c)) for c in range(n_classes)])
        k += 1
    return expand(letters, used, rows, accepting, f)


def _run_mona(program: str) -> str:
    with _LOCK:
        fd, path = tempfile.mkstemp(suffix=".mona", prefix="restruct_")
        try:
            with os.fdopen(fd, "w", encoding="utf-8") as fh:
                fh.write(program)
            try:
                proc = subprocess.run(
                    ["mona", "-q", "-u", "-w", path], capture_output=True, text=True, timeout=MONA_TIMEOUT_S
                )
            except subprocess.TimeoutExpired:
                raise RuntimeError(f"MONA timed out after {MONA_TIMEOUT_S:.0f} s") from None
        finally:
            os.unlink(path)
    if proc.returncode != 0:
        raise RuntimeError(f"MONA failed (exit {proc.returncode}):\n{proc.stdout[-2000:]}{proc.stderr[-2000:]}")
    return proc.stdout
