"""Skeleton extraction end to end: episodes -> alphabet -> history RNN -> L*-style PMM -> ``Skeleton``."""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from tqdm.auto import tqdm

from ..alphabet import centroids_of
from ..dataset import DEFAULT_STATE_KEYS
from ..episodes import EpisodeArrays
from ..phase import phase_quotient
from ..pmm import PMM, Edge, SkeletonError, Trajectory, fill_action_lists
from ..skeleton import Skeleton
from .alphabet_fit import AlphabetFit, fit_alphabet, label_table
from .config import ExtractionConfig
from .features import RelativeFeatureMap
from .lstar import ExtractedMachine, extract_machine
from .rnn import RNNResult, train_history_rnn

DEFAULT_FEATURE_KEYS = list(DEFAULT_STATE_KEYS)
OBS_STATE_KEY = DEFAULT_STATE_KEYS[0]  # the robot's proprioception, which extraction.image.with_state joins


@dataclass
class ExtractionResult:
    """Everything extraction produced: the skeleton, plus what is needed to inspect or reuse it.

    Attributes:
        skeleton: the extracted ``Skeleton`` (what the policy stores).
        fit: the alphabet fit (per-frame normalised features and symbols).
        machine: the integer-form machine with the replayed paths of all episodes.
        rnn: the trained history RNN and its hidden states.
        image_encoder_state: for ``feature_type="image"``, the encoder's architecture
            arguments and state dict (also stored in ``skeleton.meta["image_encoder"]``).
        timings: seconds spent per stage.
    """

    skeleton: Skeleton
    fit: AlphabetFit
    machine: ExtractedMachine
    rnn: RNNResult
    image_encoder_state: dict[str, Any] | None = None
    timings: dict[str, float] = field(default_factory=dict)


def as_episode_arrays(ep: object) -> EpisodeArrays:
    """``ep`` as an ``EpisodeArrays``: itself, or built from an object with the same attributes
    (``observations``, ``actions``, ``frame_index``, ``episode_index``; ``labels``, ``images`` optional)."""
    if isinstance(ep, EpisodeArrays):
        return ep
    try:
        return EpisodeArrays(
            episode_index=int(ep.episode_index),  # type: ignore[attr-defined]
            observations=np.asarray(ep.observations),  # type: ignore[attr-defined]
            actions=np.asarray(ep.actions),  # type: ignore[attr-defined]
            frame_index=np.asarray(ep.frame_index),  # type: ignore[attr-defined]
            labels=None if getattr(ep, "labels", None) is None else [frozenset(x) for x in ep.labels],  # type: ignore[attr-defined]
            images=getattr(ep, "images", None),
        )
    except AttributeError as e:
        raise SkeletonError(
            f"cannot read an episode from {type(ep).__name__}: {e}; pass skeleton.episodes.EpisodeArrays"
        ) from None


def _check_episodes(episodes: Sequence[EpisodeArrays]) -> None:
    if len(episodes) == 0:
        raise SkeletonError("no episodes given; extraction needs at least one demonstration")
    dims = {(ep.observations.shape[1], ep.actions.shape[1]) for ep in episodes}
    for ep in episodes:
        ep.validate()
    if len(dims) > 1:
        raise SkeletonError(f"episodes disagree on (observation dim, action dim): {sorted(dims)}")
    idx = [ep.episode_index for ep in episodes]
    if len(set(idx)) != len(idx):
        raise SkeletonError("episode indices are not unique; each EpisodeArrays needs its own episode_index")
    with_labels = {ep.labels is not None for ep in episodes}
    if len(with_labels) > 1:
        raise SkeletonError("some episodes have labels and some do not; give labels for all or none")


def _joined_state(episodes: Sequence[EpisodeArrays]) -> np.ndarray:
    """The ``observation.state`` columns of all ``episodes``' observations, float32 ``(N, d)``, for ``with_state``."""
    lacking = [ep.episode_index for ep in episodes if OBS_STATE_KEY not in ep.feature_keys]
    if lacking:
        raise SkeletonError(
            f"extraction.image.with_state joins {OBS_STATE_KEY!r}, but episodes {lacking[:5]} do not hold it (their "
            f"observations are {list(episodes[0].feature_keys) or 'unnamed'}); read them with observation.state "
            "(EpisodeArrays.feature_keys / extraction.state_keys) or set extraction.image.with_state=false"
        )
    return np.concatenate([ep.feature(OBS_STATE_KEY) for ep in episodes]).astype(np.float32)


def _scale_actions(actions: Sequence[np.ndarray], mode: str) -> list[np.ndarray]:
    """Actions in the space of the action tolerance (``maxabs``: each dim divided by its max magnitude)."""
    if mode == "none":
        return [a.astype(np.float32) for a in actions]
    scale = np.max(np.abs(np.concatenate(actions)), axis=0)
    scale = np.where(scale > 1e-8, scale, 1.0)
    return [(a / scale).astype(np.float32) for a in actions]


def choose_representatives(n: int, config: ExtractionConfig) -> list[int]:
    """Indices (sorted) of the representative episodes: ``max(min, ceil(fraction n))`` drawn with the seed."""
    k = min(n, max(config.representatives.min_episodes, math.ceil(config.representatives.fraction * n)))
    rng = np.random.default_rng(config.seed)
    return sorted(int(i) for i in rng.choice(n, size=k, replace=False))


def extract(
    episodes: Sequence[EpisodeArrays],
    config: ExtractionConfig | None = None,
    feature_keys: Sequence[str] | None = None,
    label_names: Sequence[str] | None = None,
    progress: bool = True,
    dataset: dict[str, Any] | None = None,
    feature_map: RelativeFeatureMap | None = None,
    controller_map: RelativeFeatureMap | None = None,
) -> ExtractionResult:
    """Extract the skeleton and return it with the intermediate results (see ``extract_skeleton``).

    ``feature_map`` is the relative-feature map over the episodes' observations, needed by
    ``feature_type="relative"`` (and by ``"learned"`` with ``encoder.input="relative"``); ``controller_map`` the
    one of ``controller_features="relative"``.
    """
    config = (config or ExtractionConfig()).validate()
    episodes = [as_episode_arrays(ep) for ep in episodes]
    _check_episodes(episodes)
    timings: dict[str, float] = {}
    t0 = time.perf_counter()
    stages = tqdm(total=4, desc="extract skeleton", disable=not progress)

    lengths = [len(ep) for ep in episodes]
    ep_rows = np.concatenate([np.full(n, ep.episode_index) for n, ep in zip(lengths, episodes, strict=True)])
    frame_rows = np.concatenate([ep.frame_index for ep in episodes])
    labels = None if episodes[0].labels is None else [lab for ep in episodes for lab in ep.labels]
    image_state: dict[str, Any] | None = None
    feature_meta: dict[str, Any] = {}
    if config.feature_type == "image":
        from .image_encoder import encode_episodes

        raw, image_state = encode_episodes(episodes, config, progress=progress)
        keys = ["observation.image"] if feature_keys is None else list(feature_keys)
        if config.image.with_state:
            # Proprioception only (a real robot has no object poses): the policy's ImageFeatureTransform joins
            # the same columns, in this order, after the camera's features.
            state = _joined_state(episodes)
            raw = np.concatenate([raw, state], axis=1)
            image_state = {**image_state, "joined_state": {"key": OBS_STATE_KEY, "dim": int(state.shape[1])}}
            keys = [*keys[:1], OBS_STATE_KEY]
    elif config.feature_type in ("relative", "learned"):
        raw, feature_meta = _state_features(episodes, config, feature_map, progress)
        keys = list(DEFAULT_FEATURE_KEYS if feature_keys is None else feature_keys)
        timings["features"] = time.perf_counter() - t0
    else:
        raw = np.concatenate([ep.observations for ep in episodes])
        keys = list(DEFAULT_FEATURE_KEYS if feature_keys is None else feature_keys)
    stages.set_postfix_str("alphabet (HDBSCAN)")
    fit = fit_alphabet(raw, config, ep_rows, frame_rows, labels)
    timings["alphabet"] = time.perf_counter() - t0
    stages.update(1)

    bounds = np.cumsum([0, *lengths])
    controls = None
    if config.controller_features != "alphabet":
        controls, feature_meta["controller"] = controller_features(episodes, config, controller_map, fit, raw)
    sym_eps = [fit.symbols[bounds[i] : bounds[i + 1]] for i in range(len(episodes))]
    z_eps = [fit.z[bounds[i] : bounds[i + 1]] for i in range(len(episodes))]
    scaled = _scale_actions([ep.actions for ep in episodes], config.lstar.action_scale)

    t1 = time.perf_counter()
    stages.set_postfix_str("history RNN")
    rnn = train_history_rnn(sym_eps, scaled, len(fit.alphabet.symbols), config, progress=progress)
    timings["rnn"] = time.perf_counter() - t1
    stages.update(1)

    t2 = time.perf_counter()
    stages.set_postfix_str("L* PMM")
    machine = extract_machine(sym_eps, scaled, rnn.hidden, config, progress=progress)
    timings["lstar"] = time.perf_counter() - t2
    stages.update(1)

    t3 = time.perf_counter()
    stages.set_postfix_str("trajectories")
    symbols = fit.alphabet.symbols
    reps = choose_representatives(len(episodes), config)
    counts = dict(machine.counts)
    if config.representatives.prune_unrepresented:
        used = {
            (int(machine.paths[i][t]), int(s), int(machine.paths[i][t + 1]))
            for i in reps
            for t, s in enumerate(sym_eps[i])
        }
        counts = {k: c for k, c in counts.items() if k in used}
    totals: dict[tuple[int, int], int] = {}
    for (q, s, _), c in counts.items():
        totals[(q, s)] = totals.get((q, s), 0) + c
    reachable = _reachable(counts)
    name = {q: f"q{k}" for k, q in enumerate(reachable)}
    edges = [
        Edge(name[q], symbols[s], name[nq], probability=c / totals[(q, s)])
        for (q, s, nq), c in sorted(counts.items(), key=lambda kv: (reachable.index(kv[0][0]), kv[0][1], kv[0][2]))
        if q in name
    ]
    pmm = PMM(states=[name[q] for q in reachable], alphabet=list(symbols), initial="q0", edges=edges)
    trajectories = []
    for i in reps:
        ep = episodes[i]
        trajectories.append(
            Trajectory(
                episode=ep.episode_index,
                symbols=[symbols[int(s)] for s in sym_eps[i]],
                states=[name[int(q)] for q in machine.paths[i]],
                actions=ep.actions.astype(float).tolist(),
                frames=[int(f) for f in ep.frame_index],
                features=z_eps[i].astype(float).tolist(),
                labels=None if ep.labels is None else [sorted(lab) for lab in ep.labels],
                controls=None if controls is None else controls[bounds[i] : bounds[i + 1]].astype(float).tolist(),
            )
        )
    fill_action_lists(pmm, trajectories)
    pmm.validate()
    names = list(label_names) if label_names is not None else sorted(set().union(*labels)) if labels else []
    meta: dict[str, Any] = {
        "extractor": "enap-lstar",
        "seed": config.seed,
        "config": config.to_dict(),
        "dataset": dataset or {},
        "label_names": names,
        "counts": {
            "episodes": len(episodes),
            "frames": int(sum(lengths)),
            "clusters": sum(1 for s in symbols if s != "noise"),
            "noise_frames": int(np.sum(np.asarray(symbols)[fit.symbols] == "noise")),
            "hdbscan_min_cluster_size": fit.min_cluster_size,
            "hdbscan_min_samples": fit.min_samples,
            "clustered_frames": fit.clustered,
            "representatives": machine.representatives,
            "lstar_rounds": machine.rounds,
            "lstar_counterexample_prefixes": machine.counterexamples,
            "lstar_converged": machine.converged,
            "replay_stay_steps": machine.stay_steps,
            "states": len(pmm.states),
            "edges": len(pmm.edges),
            "representative_episodes": [episodes[i].episode_index for i in reps],
            "rnn_final_loss": rnn.losses[-1] if rnn.losses else None,
        },
    }
    if image_state is not None:
        meta["image_encoder"] = image_state
    meta.update(feature_meta)
    skeleton = Skeleton(
        pmm=pmm,
        alphabet=fit.alphabet,
        trajectories=trajectories,
        label_table=label_table(symbols, fit.symbols, labels, names),
        feature_keys=keys,
        meta=meta,
    ).validate()
    if config.lstar.states == "phase":
        skeleton = phase_quotient(skeleton).validate()
    timings["trajectories"] = time.perf_counter() - t3
    timings["total"] = time.perf_counter() - t0
    stages.update(1)
    stages.close()
    return ExtractionResult(skeleton, fit, machine, rnn, image_state, timings)


def _state_features(
    episodes: Sequence[EpisodeArrays], config: ExtractionConfig, feature_map: RelativeFeatureMap | None,
    progress: bool,
) -> tuple[np.ndarray, dict[str, Any]]:
    """Per-frame features of ``feature_type`` ``"relative"`` / ``"learned"`` and what ``skeleton.meta`` keeps of
    them (the map, the encoder's weights) so the same features can be computed again."""
    raw = np.concatenate([ep.observations for ep in episodes])
    meta: dict[str, Any] = {}
    if config.reads_feature_map():
        raw, meta["feature_map"] = _apply_map(
            raw, feature_map, "the relative-feature map",
            f"extraction.feature_type={config.feature_type!r} with relative features needs a relative-feature map "
            "over the observations; pass feature_map= (extract_from_dataset reads the dataset's map "
            "extraction.feature_map)",
        )
    if config.feature_type == "learned":
        from .learned_encoder import train_state_encoder  # lazy: torch

        bounds = np.cumsum([0, *[len(ep) for ep in episodes]])
        inputs = [raw[bounds[i] : bounds[i + 1]] for i in range(len(episodes))]
        scaled = _scale_actions([ep.actions for ep in episodes], config.lstar.action_scale)
        enc = train_state_encoder(inputs, scaled, config, progress=progress)
        raw = enc.features
        meta["state_encoder"] = enc.state
    return raw, meta


def controller_features(
    episodes: Sequence[EpisodeArrays], config: ExtractionConfig, controller_map: RelativeFeatureMap | None,
    fit: AlphabetFit,
    alphabet_raw: np.ndarray,
) -> tuple[np.ndarray, dict[str, Any]]:
    """The controller's normalised features ``(N, Dc)`` of every frame (``controller_features`` other than
    ``"alphabet"``) and what ``skeleton.meta["controller"]`` keeps to compute them again: the map (none for
    ``"state"``), the z-score, and the centroid of each of the alphabet's clusters in the controller's space
    (the residual's ``phi(o) - phi(c)`` offset; a steered sub-cluster keeps its base cluster's).
    ``alphabet_raw`` are the alphabet's raw features, which ``"alphabet+relative"`` puts first."""
    raw = np.concatenate([ep.observations for ep in episodes]).astype(np.float64)
    meta: dict[str, Any] = {"features": config.controller_features}
    if config.reads_controller_map():
        raw, meta["feature_map"] = _apply_map(
            raw, controller_map, "the controller's relative-feature map",
            f"extraction.controller_features={config.controller_features!r} needs a relative-feature map over the "
            "observations; pass controller_map= (extract_from_dataset reads the dataset's map "
            "extraction.controller_feature_map)",
        )
        raw = raw.astype(np.float64)
    if config.controller_features == "alphabet+relative":
        raw = np.concatenate([np.asarray(alphabet_raw, dtype=np.float64), raw], axis=1)
        meta["with_alphabet"] = True
    mean = raw.mean(0)
    std = np.maximum(raw.std(0), config.std_floor)
    z = ((raw - mean) / std).astype(np.float32)
    names = fit.alphabet.symbols
    meta["mean"] = mean.astype(float).tolist()
    meta["std"] = std.astype(float).tolist()
    meta["centroids"] = centroids_of(z, [names[int(i)] for i in fit.symbols], names)
    return z, meta


def _apply_map(
    raw: np.ndarray, fmap: RelativeFeatureMap | None, what: str, missing: str
) -> tuple[np.ndarray, dict[str, Any]]:
    """``fmap`` applied to the observation rows ``raw``, and its JSON form for ``skeleton.meta``; ``missing`` is the
    error when there is no map, ``what`` names it when it reads another width than the observations'."""
    if fmap is None:
        raise SkeletonError(missing)
    fmap = fmap.validate()
    if raw.shape[1] != fmap.raw_dim:
        raise SkeletonError(
            f"{what} reads {fmap.raw_dim} values ({list(fmap.keys)}), but the episodes' observations have "
            f"{raw.shape[1]}"
        )
    return fmap.apply(raw), fmap.to_dict()


def _reachable(counts: dict[tuple[int, int, int], int]) -> list[int]:
    out: dict[int, list[int]] = {}
    for q, _, nq in sorted(counts):
        out.setdefault(q, []).append(nq)
    order, seen, i = [0], {0}, 0
    while i < len(order):
        for nq in out.get(order[i], []):
            if nq not in seen:
                seen.add(nq)
                order.append(nq)
        i += 1
    return order


def extract_skeleton(
    episodes: Sequence[EpisodeArrays],
    config: ExtractionConfig | None = None,
    feature_keys: Sequence[str] | None = None,
    label_names: Sequence[str] | None = None,
    progress: bool = True,
) -> Skeleton:
    """Learn the skeleton from demonstrations as ENAP does.

    Args:
        episodes: the demonstrations (raw state features, actions, frames, optional labels/images).
        config: extraction settings (``ExtractionConfig()`` = ENAP's defaults).
        feature_keys: the observation keys concatenated into ``observations`` (recorded in the
            skeleton so the policy builds the same feature); defaults to state + environment state.
        label_names: all task-label names (columns of the label table); defaults to those seen.
        progress: show progress bars.

    Returns:
        the ``Skeleton``: PMM with per-edge action lists from the representative trajectories,
        alphabet with stored 1-NN features, trajectories, label table and provenance in ``meta``.
    """
    return extract(episodes, config, feature_keys, label_names, progress).skeleton
