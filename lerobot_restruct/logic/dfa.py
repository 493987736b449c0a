"""A complete deterministic finite automaton over a one-hot alphabet.

Each letter is exactly one symbol of ``alphabet`` (one cluster per control
step), so transitions are a dense table ``transitions[state][letter_index]``
rather than BDD guards as in Spot. The data type is immutable and small, in
the spirit of AALpy's automata classes: easy to print, test and serialise.
"""

from __future__ import annotations

import json
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from typing import Any

DFA_SCHEMA_VERSION = 1


class DFAError(ValueError):
    """A DFA is malformed, or is used with a letter outside its alphabet."""


@dataclass(frozen=True)
class DFA:
    """Complete DFA ``(S, s0, Sigma, delta, F)`` over a one-hot alphabet.

    Attributes:
        alphabet: the letters, in a fixed order; letter ``i`` is ``alphabet[i]``.
        transitions: ``transitions[s][i]`` is the successor of state ``s`` on
            letter ``alphabet[i]``; every state has every letter (complete).
        accepting: the accepting states ``F``.
        initial: the start state ``s0``.
        formula: the formula this DFA was compiled from, for display only.
    """

    alphabet: tuple[str, ...]
    transitions: tuple[tuple[int, ...], ...]
    accepting: frozenset[int]
    initial: int = 0
    formula: str | None = field(default=None, compare=False)

    def __post_init__(self) -> None:
        n = len(self.transitions)
        if n == 0:
            raise DFAError("a DFA needs at least one state")
        if len(set(self.alphabet)) != len(self.alphabet):
            raise DFAError(f"duplicate letters in alphabet {list(self.alphabet)}")
        if not 0 <= self.initial < n:
            raise DFAError(f"initial state {self.initial} is not a state (0..{n - 1})")
        for s, row in enumerate(self.transitions):
            if len(row) != len(self.alphabet):
                raise DFAError(
                    f"state {s} has {len(row)} transitions, expected one per letter ({len(self.alphabet)})"
                )
            for t in row:
                if not 0 <= t < n:
                    raise DFAError(f"state {s} has a transition to {t}, which is not a state (0..{n - 1})")
        bad = [s for s in self.accepting if not 0 <= s < n]
        if bad:
            raise DFAError(f"accepting states {bad} are not states (0..{n - 1})")
        object.__setattr__(self, "_index", {a: i for i, a in enumerate(self.alphabet)})

    # -- queries -----------------------------------------------------------
    @property
    def num_states(self) -> int:
        """The number of states."""
        return len(self.transitions)

    def letter_index(self, letter: str) -> int:
        """The index of ``letter`` in the alphabet; an unknown letter raises ``DFAError``."""
        try:
            return self._index[letter]  # type: ignore[attr-defined]
        except KeyError:
            raise DFAError(
                f"letter {letter!r} is not in the DFA's alphabet; valid letters: {list(self.alphabet)}"
            ) from None

    def step(self, state: int, letter: str) -> int:
        """The successor of ``state`` on ``letter``."""
        return self.transitions[state][self.letter_index(letter)]

    def run(self, trace: Iterable[str], state: int | None = None) -> int:
        """The state reached after reading ``trace`` from ``state`` (default ``initial``)."""
        s = self.initial if state is None else state
        for letter in trace:
            s = self.step(s, letter)
        return s

    def accepts(self, trace: Iterable[str]) -> bool:
        """Whether the finite one-hot trace (one letter per step) is accepted."""
        return self.is_accepting(self.run(trace))

    def is_accepting(self, state: int) -> bool:
        """Whether ``state`` is accepting."""
        return state in self.accepting

    def live_states(self) -> frozenset[int]:
        """States from which some accepting state is reachable (co-reachable set)."""
        preds: list[set[int]] = [set() for _ in range(self.num_states)]
        for s, row in enumerate(self.transitions):
            for t in row:
                preds[t].add(s)
        return frozenset(reachable(self.accepting, preds))

    def is_dead(self, state: int) -> bool:
        """A rejecting sink: no accepting state is reachable from it."""
        return state not in self.live_states()

    # -- algorithms ----------------------------------------------------------
    def minimize(self) -> DFA:
        """The minimal equivalent DFA (unreachable states removed, Moore partition refinement).

        States are renumbered in breadth-first order from the initial state, so two
        minimal DFAs of the same language over the same alphabet are equal.
        """
        reach = self._reachable()
        # Moore: refine {F, S\F} until stable; block ids are canonicalised each round.
        block = {s: int(s in self.accepting) for s in reach}
        while True:
            sig = {s: (block[s], tuple(block[t] for t in self.transitions[s])) for s in reach}
            ids: dict[tuple, int] = {}
            new_block = {s: ids.setdefault(sig[s], len(ids)) for s in sorted(reach)}
            if len(ids) == len(set(block.values())):
                block = new_block
                break
            block = new_block
        # Renumber blocks in BFS order from the initial block.
        order: dict[int, int] = {block[self.initial]: 0}
        queue = [self.initial]
        rep: dict[int, int] = {block[self.initial]: self.initial}
        while queue:
            s = queue.pop(0)
            for t in self.transitions[s]:
                b = block[t]
                if b not in order:
                    order[b] = len(order)
                    rep[b] = t
                    queue.append(t)
        by_new = sorted(order, key=order.get)  # type: ignore[arg-type]
        transitions = tuple(tuple(order[block[t]] for t in self.transitions[rep[b]]) for b in by_new)
        accepting = frozenset(order[b] for b in by_new if rep[b] in self.accepting)
        return DFA(self.alphabet, transitions, accepting, 0, self.formula)

    def _reachable(self) -> set[int]:
        return reachable([self.initial], self.transitions)

    # -- serialisation and display ------------------------------------------
    def to_json(self) -> dict[str, Any]:
        """The lossless JSON form (plain lists, dicts and numbers)."""
        return {
            "schema_version": DFA_SCHEMA_VERSION,
            "alphabet": list(self.alphabet),
            "initial": self.initial,
            "accepting": sorted(self.accepting),
            "transitions": [list(row) for row in self.transitions],
            "formula": self.formula,
        }

    @classmethod
    def from_json(cls, data: dict[str, Any] | str) -> DFA:
        """Read the JSON form back and validate it; a problem raises an error naming it."""
        if isinstance(data, str):
            data = json.loads(data)
        if not isinstance(data, dict):
            raise DFAError(f"a DFA's JSON form is an object, got {type(data).__name__}")
        version = data.get("schema_version")
        if version != DFA_SCHEMA_VERSION:
            raise DFAError(f"DFA schema_version {version!r} is not supported (expected {DFA_SCHEMA_VERSION})")
        try:
            return cls(
                alphabet=tuple(data["alphabet"]),
                transitions=tuple(tuple(int(t) for t in row) for row in data["transitions"]),
                accepting=frozenset(int(s) for s in data["accepting"]),
                initial=int(data["initial"]),
                formula=data.get("formula"),
            )
        except KeyError as e:
            raise DFAError(f"DFA JSON is missing the field {e.args[0]!r}") from None

    def to_dot(self, name: str = "dfa") -> str:
        """Graphviz DOT; parallel letters between two states are merged into one label."""
        lines = [f"digraph {name} {{", "  rankdir=LR;", '  node [shape=circle, fontname="Helvetica"];']
        if self.formula:
            lines.append(f'  labelloc="t"; label={json.dumps(self.formula)};')
        lines.append('  __start [shape=point, label=""];')
        dead = {s for s in range(self.num_states) if self.is_dead(s)}
        for s in range(self.num_states):
            shape = "doublecircle" if s in self.accepting else "circle"
            style = ', style=dashed, color=gray' if s in dead else ""
            lines.append(f'  s{s} [label="s{s}", shape={shape}{style}];')
        lines.append(f"  __start -> s{self.initial};")
        for s, row in enumerate(self.transitions):
            groups: dict[int, list[str]] = {}
            for i, t in enumerate(row):
                groups.setdefault(t, []).append(self.alphabet[i])
            for t, letters in groups.items():
                label = _compact(letters, self.alphabet)
                lines.append(f"  s{s} -> s{t} [label={json.dumps(label)}];")
        lines.append("}")
        return "\n".join(lines)

    def __str__(self) -> str:
        head = f"DFA({self.num_states} states, {len(self.alphabet)} letters, accepting={sorted(self.accepting)})"
        rows = []
        for s, row in enumerate(self.transitions):
            mark = ("->" if s == self.initial else "  ") + ("*" if s in self.accepting else " ")
            moves = ", ".join(f"{a}:{t}" for a, t in zip(self.alphabet, row, strict=True))
            rows.append(f"  {mark} s{s}: {moves}")
        return "\n".join([head, *rows])


def reachable(seeds: Iterable[int], successors: Sequence[Iterable[int]]) -> set[int]:
    """The nodes reachable from ``seeds`` (themselves included) in the graph ``successors[node]``."""
    seen = set(seeds)
    stack = list(seen)
    while stack:
        for t in successors[stack.pop()]:
            if t not in seen:
                seen.add(t)
                stack.append(t)
    return seen


def _compact(letters: Sequence[str], alphabet: Sequence[str]) -> str:
    """Edge label: the letters, or 'else' style '!{...}' when most letters share the edge."""
    if len(letters) == len(alphabet):
        return "true"
    rest = [a for a in alphabet if a not in set(letters)]
    if len(letters) > len(rest) and len(letters) > 3:
        return "!{" + ",".join(rest) + "}"
    return ",".join(letters)
