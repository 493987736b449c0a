"""The skeleton's data model: a Probabilistic Mealy Machine with ReStruct's action-list bridge.

Definition 2.1 of the paper: ``M = (Q, Sigma, Gamma, delta, lambda, q0)``. The
output ``lambda`` is represented by ReStruct's bridge: each edge ``(q, sigma) -> q'``
keeps the raw list of demonstrated actions that performed it (an
``ActionItem`` per frame), not a single mean action.

Everything here is plain data (lists, dicts, floats) with a lossless JSON form,
so a skeleton can live inside a LeRobot ``config.json``. No torch.
"""

from __future__ import annotations

import copy
import json
import math
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, field
from typing import Any

PMM_SCHEMA_VERSION = 1
PROBABILITY_TOLERANCE = 1e-6


class SkeletonError(ValueError):
    """A skeleton (PMM, trajectory, alphabet) is malformed; the message says where and how to fix it."""


@dataclass(frozen=True)
class ActionItem:
    """One entry of an edge's action list: a demonstrated action and the frame it came from.

    Frozen, and never modified in place: copies of a skeleton (refinement, product, replay) share
    their items, which keeps steering fast on skeletons with tens of thousands of items.

    Attributes:
        action: the action vector taken at that frame.
        episode: the dataset episode index of the source frame.
        frame: the frame index inside that episode.
        feature: the controller's feature of the source frame, the key its attention compares the observation
            with: the alphabet's normalised feature, or the skeleton's own controller feature where it has one
            (``Trajectory.controls``, ``skeleton.meta["controller"]``); ``None`` if not stored.
    """

    action: list[float]
    episode: int
    frame: int
    feature: list[float] | None = None

    def to_json(self) -> dict[str, Any]:
        """The lossless JSON form (plain lists, dicts and numbers)."""
        d: dict[str, Any] = {"action": list(self.action), "episode": self.episode, "frame": self.frame}
        if self.feature is not None:
            d["feature"] = list(self.feature)
        return d

    @classmethod
    def from_json(cls, d: dict[str, Any]) -> ActionItem:
        """Read the JSON form back and validate it; a problem raises an error naming it."""
        return cls(
            action=[float(x) for x in d["action"]],
            episode=int(d["episode"]),
            frame=int(d["frame"]),
            feature=None if d.get("feature") is None else [float(x) for x in d["feature"]],
        )


@dataclass
class Edge:
    """A transition ``(source, symbol) -> target`` with probability ``delta(target | source, symbol)``."""

    source: str
    symbol: str
    target: str
    probability: float = 1.0
    actions: list[ActionItem] = field(default_factory=list)

    @property
    def key(self) -> tuple[str, str, str]:
        """``(source, symbol, target)``, unique within a PMM."""
        return (self.source, self.symbol, self.target)

    def to_json(self) -> dict[str, Any]:
        """The lossless JSON form (plain lists, dicts and numbers)."""
        return {
            "source": self.source,
            "symbol": self.symbol,
            "target": self.target,
            "probability": self.probability,
            "actions": [a.to_json() for a in self.actions],
        }

    @classmethod
    def from_json(cls, d: dict[str, Any]) -> Edge:
        """Read the JSON form back and validate it; a problem raises an error naming it."""
        return cls(
            source=str(d["source"]),
            symbol=str(d["symbol"]),
            target=str(d["target"]),
            probability=float(d.get("probability", 1.0)),
            actions=[ActionItem.from_json(a) for a in d.get("actions", [])],
        )


@dataclass
class PMM:
    """A Probabilistic Mealy Machine over a finite symbol alphabet.

    Attributes:
        states: state names, e.g. ``["q0", "q1"]``; product states are named ``"q1|s0"``.
        alphabet: the input symbols (clusters ``c0``, sub-clusters ``c3_1``, ``noise``).
        initial: the initial state ``q0``.
        edges: the transitions; for each ``(source, symbol)`` the probabilities of
            its targets sum to 1.
        accepting: accepting states (a product with a DFA has ``Q x F``); ``None``
            for a plain skeleton, where every state may end an episode.
    """

    states: list[str]
    alphabet: list[str]
    initial: str
    edges: list[Edge]
    accepting: list[str] | None = None

    def __post_init__(self) -> None:
        self._index: dict[tuple[str, str], list[Edge]] | None = None

    # -- lookup -------------------------------------------------------------
    def _edge_index(self) -> dict[tuple[str, str], list[Edge]]:
        if self._index is None:
            index: dict[tuple[str, str], list[Edge]] = {}
            for e in self.edges:
                index.setdefault((e.source, e.symbol), []).append(e)
            self._index = index
        return self._index

    def invalidate(self) -> None:
        """Call after mutating ``edges`` in place."""
        self._index = None

    def edges_from(self, state: str, symbol: str | None = None) -> list[Edge]:
        """Edges leaving ``state`` (on ``symbol`` only, when given)."""
        if symbol is not None:
            return self._edge_index().get((state, symbol), [])
        return [e for e in self.edges if e.source == state]

    def symbols_from(self, state: str) -> list[str]:
        """The symbols with an edge out of ``state``, in alphabet order."""
        present = {sym for (src, sym) in self._edge_index() if src == state}
        return [s for s in self.alphabet if s in present]

    def successor(self, state: str, symbol: str) -> str | None:
        """The most probable target of ``(state, symbol)``, or ``None`` if there is no edge."""
        options = self.edges_from(state, symbol)
        if not options:
            return None
        return max(options, key=lambda e: (e.probability, -self.states.index(e.target))).target

    def is_accepting(self, state: str) -> bool:
        """Whether ``state`` is accepting."""
        return self.accepting is None or state in self.accepting

    def reachable_states(self) -> list[str]:
        """States reachable from ``initial``, in ``states`` order."""
        seen = {self.initial}
        stack = [self.initial]
        out: dict[str, list[str]] = {}
        for e in self.edges:
            out.setdefault(e.source, []).append(e.target)
        while stack:
            s = stack.pop()
            for t in out.get(s, []):
                if t not in seen:
                    seen.add(t)
                    stack.append(t)
        return [s for s in self.states if s in seen]

    def num_actions(self) -> int:
        """The number of action items over all edges."""
        return sum(len(e.actions) for e in self.edges)

    def iter_action_items(self) -> Iterator[tuple[Edge, ActionItem]]:
        """Every ``(edge, action item)`` pair."""
        for e in self.edges:
            for a in e.actions:
                yield e, a

    # -- validation -----------------------------------------------------------
    def validate(self, check_actions: bool = True) -> PMM:
        """Check the structure; raise ``SkeletonError`` naming the first problem found.

        ``check_actions=False`` skips the per-value finiteness check of the action lists, for
        callers that only rewired edges whose (already validated) items they kept.
        """
        if len(set(self.states)) != len(self.states):
            raise SkeletonError(f"duplicate state names in {self.states}")
        if len(set(self.alphabet)) != len(self.alphabet):
            raise SkeletonError(f"duplicate symbols in alphabet {self.alphabet}")
        states, symbols = set(self.states), set(self.alphabet)
        if self.initial not in states:
            raise SkeletonError(f"initial state {self.initial!r} is not one of the states {self.states}")
        seen: set[tuple[str, str, str]] = set()
        totals: dict[tuple[str, str], float] = {}
        dims: set[int] = set()
        for i, e in enumerate(self.edges):
            where = f"edge {i} ({e.source!r} --{e.symbol}--> {e.target!r})"
            if e.source not in states:
                raise SkeletonError(f"{where}: dangling source state {e.source!r}; states are {self.states}")
            if e.target not in states:
                raise SkeletonError(f"{where}: dangling target state {e.target!r}; states are {self.states}")
            if e.symbol not in symbols:
                raise SkeletonError(f"{where}: unknown symbol {e.symbol!r}; the alphabet is {self.alphabet}")
            if e.key in seen:
                raise SkeletonError(f"{where}: duplicate edge; merge the two into one")
            seen.add(e.key)
            if not (math.isfinite(e.probability) and 0.0 < e.probability <= 1.0 + PROBABILITY_TOLERANCE):
                raise SkeletonError(f"{where}: probability {e.probability} is not in (0, 1]")
            totals[(e.source, e.symbol)] = totals.get((e.source, e.symbol), 0.0) + e.probability
            for a in e.actions if check_actions else ():
                dims.add(len(a.action))
                # A sum is finite iff its terms are (barring overflow near 1e308, re-checked term by
                # term): one C-level pass instead of a generator per value keeps steering fast.
                if not math.isfinite(sum(a.action)) and not all(math.isfinite(x) for x in a.action):
                    raise SkeletonError(f"{where}: action from episode {a.episode} frame {a.frame} is not finite")
        for (src, sym), total in totals.items():
            if abs(total - 1.0) > PROBABILITY_TOLERANCE * max(1, len(self.edges_from(src, sym))):
                raise SkeletonError(
                    f"the probabilities of the edges ({src!r}, {sym!r}) -> * sum to {total:.6f}, not 1; "
                    "renormalise them (PMM.normalize())"
                )
        if len(dims) > 1:
            raise SkeletonError(f"action lists mix action dimensions {sorted(dims)}")
        if self.accepting is not None:
            bad = [s for s in self.accepting if s not in states]
            if bad:
                raise SkeletonError(f"accepting states {bad} are not states {self.states}")
        return self

    def normalize(self) -> PMM:
        """Rescale each ``(source, symbol)``'s probabilities to sum to 1 (in place)."""
        totals: dict[tuple[str, str], float] = {}
        for e in self.edges:
            totals[(e.source, e.symbol)] = totals.get((e.source, e.symbol), 0.0) + e.probability
        for e in self.edges:
            e.probability = e.probability / totals[(e.source, e.symbol)]
        return self

    # -- serialisation ----------------------------------------------------------
    def to_json(self) -> dict[str, Any]:
        """The lossless JSON form (plain lists, dicts and numbers)."""
        return {
            "schema_version": PMM_SCHEMA_VERSION,
            "states": list(self.states),
            "alphabet": list(self.alphabet),
            "initial": self.initial,
            "accepting": None if self.accepting is None else list(self.accepting),
            "edges": [e.to_json() for e in self.edges],
        }

    @classmethod
    def from_json(cls, data: dict[str, Any] | str) -> PMM:
        """Read the JSON form back and validate it; a problem raises an error naming it."""
        return decode_json(data, "PMM", lambda d: cls(
            states=[str(s) for s in d["states"]],
            alphabet=[str(s) for s in d["alphabet"]],
            initial=str(d["initial"]),
            edges=[Edge.from_json(e) for e in d["edges"]],
            accepting=None if d.get("accepting") is None else [str(s) for s in d["accepting"]],
        )).validate()

    def copy(self) -> PMM:
        """A deep copy (the original is never shared)."""
        return copy.deepcopy(self)

    def __str__(self) -> str:
        lines = [
            f"PMM({len(self.states)} states, {len(self.alphabet)} symbols, {len(self.edges)} edges, "
            f"{self.num_actions()} actions, initial={self.initial})"
        ]
        for e in sorted(self.edges, key=lambda e: (self.states.index(e.source), e.symbol, e.target)):
            acc = "*" if self.accepting is not None and e.target in self.accepting else " "
            lines.append(
                f"  {e.source} --{e.symbol} [p={e.probability:.2f}, n={len(e.actions)}]--> {e.target}{acc}"
            )
        return "\n".join(lines)


@dataclass
class Trajectory:
    """A representative trajectory kept for replay (section 3.2).

    ``states[t]`` is the PMM state before step ``t`` and ``states[t+1]`` the state
    after reading ``symbols[t]``; so ``len(states) == len(symbols) + 1`` and
    ``states[0]`` is the initial state. ``actions[t]`` was taken at
    ``frames[t]`` of ``episode``; ``features[t]`` is that frame's alphabet feature and
    ``labels[t]`` the task labels that held there (ground truth from the dataset).
    ``controls[t]`` is the frame's controller feature when the skeleton's controller reads other features
    than its alphabet (``skeleton.meta["controller"]``: the alphabet shares one phase between objects, the
    controller tells them apart); ``None``: the controller reads ``features``.
    """

    episode: int
    symbols: list[str]
    states: list[str]
    actions: list[list[float]]
    frames: list[int]
    features: list[list[float]] | None = None
    labels: list[list[str]] | None = None
    controls: list[list[float]] | None = None

    def __len__(self) -> int:
        return len(self.symbols)

    @property
    def item_features(self) -> list[list[float]] | None:
        """The rows its action items carry (``ActionItem.feature``): ``controls`` if any, else ``features``."""
        return self.features if self.controls is None else self.controls

    def validate(self, pmm: PMM | None = None) -> Trajectory:
        """Check the structure; raise ``SkeletonError`` naming the first problem found."""
        n = len(self.symbols)
        where = f"trajectory of episode {self.episode}"
        if len(self.states) != n + 1:
            raise SkeletonError(f"{where}: {len(self.states)} states for {n} symbols; expected {n + 1}")
        if len(self.actions) != n or len(self.frames) != n:
            raise SkeletonError(
                f"{where}: {n} symbols but {len(self.actions)} actions and {len(self.frames)} frames"
            )
        if self.features is not None and len(self.features) != n:
            raise SkeletonError(f"{where}: {n} symbols but {len(self.features)} features")
        if self.labels is not None and len(self.labels) != n:
            raise SkeletonError(f"{where}: {n} symbols but {len(self.labels)} label sets")
        if self.controls is not None and len(self.controls) != n:
            raise SkeletonError(f"{where}: {n} symbols but {len(self.controls)} controller features")
        if pmm is not None:
            symbols, states = set(pmm.alphabet), set(pmm.states)
            for t, sym in enumerate(self.symbols):
                if sym not in symbols:
                    raise SkeletonError(f"{where}, step {t}: unknown symbol {sym!r}; alphabet is {pmm.alphabet}")
            for t, q in enumerate(self.states):
                if q not in states:
                    raise SkeletonError(f"{where}, step {t}: unknown state {q!r}; states are {pmm.states}")
        return self

    def action_item(self, t: int) -> ActionItem:
        """Step ``t`` as an action-list entry (action, source frame, the controller's feature)."""
        rows = self.item_features
        feature = None if rows is None else list(rows[t])
        return ActionItem(list(self.actions[t]), self.episode, self.frames[t], feature)

    def to_json(self) -> dict[str, Any]:
        """The lossless JSON form (plain lists, dicts and numbers)."""
        d: dict[str, Any] = {
            "episode": self.episode,
            "symbols": list(self.symbols),
            "states": list(self.states),
            "actions": [list(a) for a in self.actions],
            "frames": list(self.frames),
        }
        if self.features is not None:
            d["features"] = [list(f) for f in self.features]
        if self.labels is not None:
            d["labels"] = [list(x) for x in self.labels]
        if self.controls is not None:
            d["controls"] = [list(f) for f in self.controls]
        return d

    @classmethod
    def from_json(cls, d: dict[str, Any]) -> Trajectory:
        """Read the JSON form back and validate it; a problem raises an error naming it."""
        try:
            return cls(
                episode=int(d["episode"]),
                symbols=[str(s) for s in d["symbols"]],
                states=[str(s) for s in d["states"]],
                actions=[[float(x) for x in a] for a in d["actions"]],
                frames=[int(f) for f in d["frames"]],
                features=None if d.get("features") is None else [[float(x) for x in f] for f in d["features"]],
                labels=None if d.get("labels") is None else [[str(x) for x in s] for s in d["labels"]],
                controls=None if d.get("controls") is None else [[float(x) for x in f] for f in d["controls"]],
            ).validate()
        except KeyError as e:
            raise SkeletonError(f"trajectory JSON is missing the field {e.args[0]!r}") from None


def fill_action_lists(pmm: PMM, trajectories: Iterable[Trajectory]) -> PMM:
    """Rebuild every edge's action list from the steps of ``trajectories`` (in place).

    Step ``t`` of a trajectory traverses ``(states[t], symbols[t]) -> states[t+1]``;
    its action goes into that edge's list. Steps over missing edges are an error.
    """
    by_key = {e.key: e for e in pmm.edges}
    for e in pmm.edges:
        e.actions = []
    for traj in trajectories:
        for t, sym in enumerate(traj.symbols):
            key = (traj.states[t], sym, traj.states[t + 1])
            edge = by_key.get(key)
            if edge is None:
                raise SkeletonError(
                    f"trajectory of episode {traj.episode}, step {t}: the PMM has no edge "
                    f"{key[0]!r} --{key[1]}--> {key[2]!r}"
                )
            edge.actions.append(traj.action_item(t))
    return pmm


def _load(data: dict[str, Any] | str, what: str) -> dict[str, Any]:
    if isinstance(data, str):
        try:
            data = json.loads(data)
        except json.JSONDecodeError as e:
            raise SkeletonError(f"{what} JSON does not parse: {e}") from None
    if not isinstance(data, dict):
        raise SkeletonError(f"{what} JSON must be an object, got {type(data).__name__}")
    return data


def _check_version(data: dict[str, Any], what: str) -> None:
    version = data.get("schema_version")
    if version != PMM_SCHEMA_VERSION:
        raise SkeletonError(
            f"{what} schema_version {version!r} is not supported by this version of lerobot_restruct "
            f"(expected {PMM_SCHEMA_VERSION})"
        )


def decode_json[Decoded](
    data: dict[str, Any] | str, what: str, build: Callable[[dict[str, Any]], Decoded]
) -> Decoded:
    """``build`` applied to the JSON object ``data`` (or its text), after its schema version is checked.

    A missing field or a malformed value raises a ``SkeletonError`` that names ``what`` was being read; one raised
    by a nested part (the skeleton's PMM) passes through with its own message.
    """
    data = _load(data, what)
    _check_version(data, what)
    try:
        return build(data)
    except KeyError as e:
        raise SkeletonError(f"{what} JSON is missing the field {e.args[0]!r}") from None
    except SkeletonError:
        raise
    except (TypeError, AttributeError, ValueError) as e:  # ValueError: float("x") of a non-number
        raise SkeletonError(f"{what} JSON has a malformed value: {e}") from None
