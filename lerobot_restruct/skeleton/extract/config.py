"""``ExtractionConfig``: every setting of skeleton extraction, ENAP's defaults where ENAP has one.

Dataclasses of JSON-able scalars, one nested group per stage (``alphabet``, ``rnn``, ``lstar``,
``representatives``, ``image``, ``encoder``), so that draccus encodes it as the nested field
``RestructConfig.extraction`` of the policy's ``config.json`` and ``lerobot-train`` takes
``--policy.extraction.alphabet.noise_frames=nearest``. Why the defaults are what they are (and what the
alternatives measured): docs/extraction.md and BENCHMARKS.md.

Files written before the groups existed (flat keys such as ``rnn_epochs``: checkpoints' ``config.json``,
skeletons' ``meta["config"]``, ready configs) are read through :data:`FLAT_KEYS`, the one table from the old
flat names to the grouped ones: by :meth:`ExtractionConfig.from_dict`, and by draccus through hidden fields. An old
flat flag (``lerobot-train --policy.extraction.rnn_epochs=3``) still sets its grouped setting, with a logged warning
that names the new flag (``--policy.extraction.rnn.epochs``).
"""

from __future__ import annotations

import argparse
import logging
from collections.abc import Iterable
from dataclasses import Field, asdict, dataclass, field, fields, is_dataclass, make_dataclass
from typing import Any, Literal, get_args

import draccus

from lerobot_restruct.literals import check_literal_fields

FeatureType = Literal["state", "image", "relative", "learned"]
EncoderInput = Literal["state", "relative"]
ActionScale = Literal["maxabs", "none"]
StateKind = Literal["history", "phase"]
NoiseFrames = Literal["symbol", "nearest"]
ControllerFeatures = Literal["alphabet", "state", "relative", "alphabet+relative"]

FEATURE_TYPES: tuple[str, ...] = get_args(FeatureType)
OLD_FLAT_NAME = "restruct_old_flat_name"  # field metadata key that marks ExtractionConfig's hidden old flat names

logger = logging.getLogger(__name__)


def _check_ranges(
    obj: object,
    where: str,
    at_least_one: Iterable[str] = (),
    non_negative: Iterable[str] = (),
    positive: Iterable[str] = (),
) -> None:
    """Raise ``ValueError`` naming the first field of ``obj`` (``where`` prefixes it) out of its range."""
    for names, ok, rule in ((at_least_one, lambda v: v >= 1, ">= 1"), (non_negative, lambda v: v >= 0, ">= 0"),
                            (positive, lambda v: v > 0, "> 0")):
        for name in names:
            if not ok(getattr(obj, name)):
                raise ValueError(f"{where}.{name} must be {rule}, got {getattr(obj, name)}")


@dataclass
class AlphabetConfig:
    """The HDBSCAN alphabet (ENAP: fraction 0.035, floor 10; samples 0.25, floor 2; epsilon 0.05)."""

    # min_cluster_size = max(floor, round(fraction * N)), N the number of clustered frames.
    min_cluster_size_fraction: float = 0.035
    min_cluster_size_floor: int = 10
    # min_samples = max(floor, round(fraction * min_cluster_size)).
    min_samples_fraction: float = 0.25
    min_samples_floor: int = 2
    cluster_selection_epsilon: float = 0.05  # HDBSCAN's epsilon, in z-scored feature units (>= 0)
    # HDBSCAN clusters at most this many frames (evenly spaced); the others take their nearest one's symbol. 0 = all.
    max_cluster_points: int = 8000
    max_stored_features: int = 5000  # features kept in the alphabet for 1-NN assignment (stratified by symbol)
    # HDBSCAN's noise frames: "symbol" (ENAP) one more symbol, "noise"; "nearest" the nearest cluster's symbol.
    noise_frames: NoiseFrames = "symbol"

    def __post_init__(self) -> None:
        check_literal_fields(self, "extraction.alphabet.")

    def validate(self) -> None:
        """Raise ``ValueError`` naming the first setting out of its range."""
        _check_ranges(self, "extraction.alphabet", at_least_one=("min_cluster_size_floor", "min_samples_floor",
                                                                 "max_stored_features"),
                      non_negative=("max_cluster_points", "cluster_selection_epsilon"),
                      positive=("min_cluster_size_fraction", "min_samples_fraction"))
        if 0 < self.max_cluster_points < self.min_cluster_size_floor:
            raise ValueError("extraction.alphabet.max_cluster_points must be 0 (no cap) or >= min_cluster_size_floor")


@dataclass
class RNNConfig:
    """The history RNN (ENAP: embedding 16, hidden 64, margin 0.5, batch 512, 32 epochs x 128 steps, Adam 3e-4)."""

    embedding_dim: int = 16  # size of the symbol embedding
    hidden_dim: int = 64  # size of the plain RNN's hidden state
    # Phase-aware loss: relu(margin - d) when the symbol changes, d when it stays; d = 1 - cos(h_t, h_t+1).
    contrastive_margin: float = 0.5
    contrastive_weight: float = 1.0  # weight of the phase-aware term (>= 0)
    action_loss_weight: float = 1.0  # weight of the action-prediction term (>= 0)
    symbol_loss_weight: float = 1.0  # weight of the next-symbol term (>= 0)
    batch_size: int = 512  # steps per optimiser step (whole episodes are drawn until this many)
    epochs: int = 12  # training length: epochs x steps_per_epoch optimiser steps, one cosine LR schedule
    steps_per_epoch: int = 32
    lr: float = 3e-3  # Adam learning rate
    prioritized_replay: bool = True  # draw episodes in proportion to their last loss (ENAP), not uniformly

    def validate(self) -> None:
        """Raise ``ValueError`` naming the first setting out of its range."""
        _check_ranges(self, "extraction.rnn", at_least_one=("embedding_dim", "hidden_dim", "batch_size", "epochs",
                                                            "steps_per_epoch"),
                      non_negative=("contrastive_weight", "action_loss_weight", "symbol_loss_weight"),
                      positive=("lr",))


@dataclass
class LStarConfig:
    """The L*-style PMM extraction (ENAP: tau 0.6, tolerance 0.3, the first 10 episodes)."""

    cosine_threshold: float = 0.6  # a hidden state joins a representative at this cosine similarity or more ([-1, 1])
    center_hidden: bool = True  # subtract the mean hidden state before the cosines
    # A hidden state joins a representative only if their actions on the same symbol are within action_tolerance.
    action_consistent_states: bool = True
    action_tolerance: float = 0.3  # L2 distance between actions, in the action_scale space (> 0)
    # "maxabs": each action dim divided by its largest magnitude in the data; "none": raw actions.
    action_scale: ActionScale = "maxabs"
    max_rounds: int = 50  # at most this many closedness / counterexample rounds
    clean_passes: int = 2  # stop after this many equivalence passes in a row without a counterexample (ENAP: 2)
    # Episodes (evenly spaced) the PMM is built from, 0 = all; delta is then re-estimated on every episode.
    pmm_episodes: int = 10
    merge_initial_run: bool = True  # q0 absorbs each episode's first run of symbols (a self-looping phase)
    min_edge_count: int = 1  # edges replayed fewer times than this are pruned (1 keeps every traversed edge)
    # Merge the targets of every (state, symbol) with more than one, so the tracker (no RNN) reaches them all.
    deterministic: bool = False
    # "history": ENAP's history-dependent states; "phase": the skeleton's phase quotient, one state per phase.
    states: StateKind = "history"

    def __post_init__(self) -> None:
        check_literal_fields(self, "extraction.lstar.")

    def validate(self) -> None:
        """Raise ``ValueError`` naming the first setting out of its range."""
        _check_ranges(self, "extraction.lstar", at_least_one=("max_rounds", "clean_passes", "min_edge_count"),
                      non_negative=("pmm_episodes",), positive=("action_tolerance",))
        if not -1.0 <= self.cosine_threshold <= 1.0:
            raise ValueError(f"extraction.lstar.cosine_threshold must be in [-1, 1], got {self.cosine_threshold}")


@dataclass
class RepresentativesConfig:
    """The representative trajectories (paper: 1/50 to 1/10 of the demonstrations)."""

    # Keep max(min_episodes, ceil(fraction * N)) of the N episodes (all if fewer), drawn with the seed.
    fraction: float = 0.1  # in (0, 1]
    min_episodes: int = 10
    prune_unrepresented: bool = True  # drop edges no representative traverses (they would have empty action lists)

    def validate(self) -> None:
        """Raise ``ValueError`` naming the first setting out of its range."""
        _check_ranges(self, "extraction.representatives", at_least_one=("min_episodes",))
        if not 0.0 < self.fraction <= 1.0:
            raise ValueError(f"extraction.representatives.fraction must be in (0, 1], got {self.fraction}")


@dataclass
class ImageConfig:
    """The conv autoencoder of ``feature_type="image"`` (ENAP: PCA to 10 dims)."""

    size: int = 64  # frames are resized to size x size pixels (a multiple of 8)
    latent_dim: int = 32  # bottleneck size
    epochs: int = 5
    batch_size: int = 64  # frames per optimiser step
    lr: float = 1e-3  # Adam learning rate
    pca_dims: int = 10  # PCA of the bottleneck to this many dims (0 = none)
    # Join the proprioception: the features are [image features, observation.state] (the robot's own state, never
    # observation.environment_state); the skeleton's feature_keys name both, in that order.
    with_state: bool = False

    def validate(self) -> None:
        """Raise ``ValueError`` naming the first setting out of its range."""
        _check_ranges(self, "extraction.image", at_least_one=("size", "latent_dim", "epochs", "batch_size"),
                      non_negative=("pca_dims",), positive=("lr",))


@dataclass
class EncoderConfig:
    """The learned state encoder of ``feature_type="learned"`` (skeleton/extract/learned_encoder.py)."""

    input: EncoderInput = "state"  # "state": the z-scored raw state; "relative": the relative features
    dim: int = 8  # embedding size
    hidden_dim: int = 64  # MLP width
    steps: int = 500  # optimiser steps (Adam, cosine schedule)
    batch_size: int = 256  # anchors per step
    lr: float = 3e-3
    window: int = 3  # a positive is at most this many steps from its anchor (same episode)
    far_fraction: float = 0.15  # negatives: same episode, at least this fraction of its length away ((0, 1))
    negatives: int = 8  # negatives per anchor
    temperature: float = 0.1  # InfoNCE temperature (> 0)
    contrastive_weight: float = 1.0  # loss weights (>= 0, not all 0)
    progress_weight: float = 1.0
    action_weight: float = 1.0

    def __post_init__(self) -> None:
        check_literal_fields(self, "extraction.encoder.")

    def validate(self) -> None:
        """Raise ``ValueError`` naming the first setting out of its range."""
        _check_ranges(self, "extraction.encoder", at_least_one=("dim", "hidden_dim", "steps", "batch_size", "window",
                                                                "negatives"),
                      non_negative=("contrastive_weight", "progress_weight", "action_weight"),
                      positive=("lr", "temperature"))
        if not 0.0 < self.far_fraction < 1.0:
            raise ValueError(f"extraction.encoder.far_fraction must be in (0, 1), got {self.far_fraction}")
        if self.contrastive_weight + self.progress_weight + self.action_weight <= 0:
            raise ValueError("extraction.encoder.*_weight: at least one of the three loss weights must be > 0")


# The old flat option names (before the groups) -> (group, name in the group); the top-level names are unchanged.
FLAT_KEYS: dict[str, tuple[str, str]] = {
    **{name: ("alphabet", name) for name in (
        "min_cluster_size_fraction", "min_cluster_size_floor", "min_samples_fraction", "min_samples_floor",
        "cluster_selection_epsilon", "max_cluster_points", "max_stored_features", "noise_frames")},
    "rnn_embedding_dim": ("rnn", "embedding_dim"),
    "rnn_hidden_dim": ("rnn", "hidden_dim"),
    "contrastive_margin": ("rnn", "contrastive_margin"),
    "contrastive_weight": ("rnn", "contrastive_weight"),
    "action_loss_weight": ("rnn", "action_loss_weight"),
    "symbol_loss_weight": ("rnn", "symbol_loss_weight"),
    "rnn_batch_size": ("rnn", "batch_size"),
    "rnn_epochs": ("rnn", "epochs"),
    "rnn_steps_per_epoch": ("rnn", "steps_per_epoch"),
    "rnn_lr": ("rnn", "lr"),
    "prioritized_replay": ("rnn", "prioritized_replay"),
    **{name: ("lstar", name) for name in (
        "cosine_threshold", "center_hidden", "action_consistent_states", "action_tolerance", "action_scale",
        "max_rounds", "clean_passes", "pmm_episodes", "merge_initial_run", "min_edge_count", "deterministic",
        "states")},
    "representative_fraction": ("representatives", "fraction"),
    "representative_min": ("representatives", "min_episodes"),
    "prune_unrepresented": ("representatives", "prune_unrepresented"),
    **{f"image_{name}": ("image", name) for name in ("size", "latent_dim", "epochs", "batch_size", "lr", "pca_dims")},
    **{f"encoder_{name}": ("encoder", name) for name in (
        "input", "dim", "hidden_dim", "steps", "batch_size", "lr", "window", "far_fraction", "negatives",
        "temperature", "contrastive_weight", "progress_weight", "action_weight")},
}


class _OldFlatFlag(argparse.Action):
    """An old flat flag (``--policy.extraction.rnn_epochs=3``): its value goes to the grouped flag's destination
    (``policy.extraction.rnn.epochs``) and a warning names the new flag. draccus builds one per hidden field."""

    def __init__(self, option_strings: list[str], dest: str, grouped_name: str, **kwargs: Any) -> None:
        # draccus hands a custom action every option it made for the field; argparse.Action takes these of them.
        kwargs = {k: v for k, v in kwargs.items() if k in ("default", "required", "help", "metavar", "type")}
        super().__init__(option_strings, dest, **kwargs)
        prefix, _, _ = dest.rpartition(".")  # "policy.extraction" under lerobot-train, "extraction" in RestructConfig
        self.grouped_dest = f"{prefix}.{grouped_name}" if prefix else grouped_name

    def __call__(self, parser: argparse.ArgumentParser, namespace: argparse.Namespace, values: Any,
                 option_string: str | None = None) -> None:
        logger.warning("%s is deprecated; it is now --%s", option_string, self.grouped_dest)
        setattr(namespace, self.grouped_dest, values)


# The old flat names as hidden fields of ExtractionConfig (keyword-only, never compared, printed or saved, and hidden
# from --help): draccus decodes an old config.json's flat ``extraction`` through them (ExtractionConfig moves each value
# into its group), and takes an old flat flag through _OldFlatFlag.
_OldFlatKeys = make_dataclass("_OldFlatKeys", [
    (old, Any, field(default=None, kw_only=True, repr=False, compare=False, metadata={
        OLD_FLAT_NAME: True,
        "custom_args": {"action": _OldFlatFlag, "grouped_name": f"{group}.{name}", "help": argparse.SUPPRESS}}))
    for old, (group, name) in FLAT_KEYS.items()
])


def settings(cls: type) -> list[Field[Any]]:
    """The fields of an extraction settings dataclass, without ExtractionConfig's hidden old flat names."""
    return [f for f in fields(cls) if not f.metadata.get(OLD_FLAT_NAME)]


@dataclass
class ExtractionConfig(_OldFlatKeys):
    """Settings of ENAP-style skeleton extraction: features, then one group per stage."""

    # "state": z-scored observation.state + observation.environment_state; "image": a conv autoencoder's
    # bottleneck (joined with observation.state when image.with_state); "relative": object-relative coordinates
    # (the dataset's meta/restruct_features.json); "learned": an MLP embedding trained on the demonstrations
    # (input: encoder.input).
    feature_type: FeatureType = "state"
    # Which of the dataset's relative-feature maps "relative" features read: "default" is
    # meta/restruct_features.json, another name meta/restruct_features.<name>.json (the task suite declares
    # variants, envs.registry.RELATIVE_FEATURE_VARIANTS; `generate` writes them all).
    feature_map: str = "default"
    # What the controller reads (attention keys, residual input): "alphabet" the alphabet's own features; "state"
    # the z-scored raw observations; "relative" the dataset's relative-feature map controller_feature_map;
    # "alphabet+relative" both, side by side. With another than "alphabet", the skeleton's phases and junctions
    # (steering's stitching) live in the alphabet's features while the controller keeps what tells objects apart:
    # can_sorting's factored alphabet shares one carry between the cans (so a plan can hand a held can over to
    # another can's carry), its controller also sees which can it holds and where each is. Stored in
    # skeleton.meta["controller"] and with every action item.
    controller_features: ControllerFeatures = "alphabet"
    controller_feature_map: str = "default"  # the map of controller_features="relative" (as feature_map)
    std_floor: float = 1e-6  # smallest per-dimension std of the z-score (> 0)
    # Comma-separated observation keys of the state feature; empty: observation.state and environment_state.
    state_keys: str = ""
    alphabet: AlphabetConfig = field(default_factory=AlphabetConfig)
    rnn: RNNConfig = field(default_factory=RNNConfig)
    lstar: LStarConfig = field(default_factory=LStarConfig)
    representatives: RepresentativesConfig = field(default_factory=RepresentativesConfig)
    image: ImageConfig = field(default_factory=ImageConfig)
    encoder: EncoderConfig = field(default_factory=EncoderConfig)
    seed: int = 0  # seeds numpy and torch: the same seed and data give the same skeleton JSON
    num_threads: int = 1  # torch intra-op threads (1 keeps shared CPUs usable and results exact)

    def __post_init__(self) -> None:
        for old in [old for old in FLAT_KEYS if old in self.__dict__]:  # given to __init__, before the groups
            setattr(self, old, self.__dict__.pop(old))  # now into their groups
        check_literal_fields(self, "extraction.")

    def __setattr__(self, name: str, value: Any) -> None:
        if name in FLAT_KEYS:  # an old flat key (see _OldFlatKeys): the value goes into its group
            group, key = FLAT_KEYS[name]
            if value is None:  # the hidden field's default, which __init__ sets
                return
            if group not in self.__dict__:  # __init__ sets the hidden fields first: __post_init__ moves the value
                self.__dict__[name] = value
                return
            group_settings = getattr(self, group)
            setattr(group_settings, key, value)
            check_literal_fields(group_settings, f"extraction.{group}.")
            return
        super().__setattr__(name, value)

    def validate(self) -> ExtractionConfig:
        """Raise ``ValueError`` naming the first bad setting."""
        for group in _GROUPS:
            getattr(self, group).validate()
        _check_ranges(self, "extraction", at_least_one=("num_threads",), positive=("std_floor",))
        if self.image.with_state and self.feature_type != "image":
            raise ValueError(
                f"extraction.image.with_state joins observation.state to image features, but feature_type is "
                f"{self.feature_type!r}; set extraction.feature_type=image or drop extraction.image.with_state"
            )
        for name in ("feature_map", "controller_feature_map"):
            value = getattr(self, name)
            if not value or not all(ch.isalnum() or ch in "_-" for ch in value):
                raise ValueError(
                    f"extraction.{name} names a relative-feature map of the dataset (letters, digits, '_' or '-'; "
                    f"'default' is meta/restruct_features.json), got {value!r}"
                )
        if self.controller_features != "alphabet" and self.feature_type in ("image", "learned"):
            raise ValueError(
                f"extraction.controller_features={self.controller_features!r} needs state observations next to the "
                f"alphabet's computed again in torch, which feature_type={self.feature_type!r} is not (yet); use "
                "controller_features='alphabet' or a state / relative alphabet"
            )
        if self.reads_feature_map() and self.state_keys:
            raise ValueError(
                "extraction.state_keys must be empty with feature_type='relative': the dataset's relative-feature "
                "map names the observations it reads"
            )
        return self

    def reads_feature_map(self) -> bool:
        """Whether the alphabet's features need a relative-feature map of the dataset (``feature_map``)."""
        return self.feature_type == "relative" or (self.feature_type == "learned" and self.encoder.input == "relative")

    def reads_controller_map(self) -> bool:
        """Whether the controller's features need a relative-feature map of the dataset (``controller_feature_map``)."""
        return self.controller_features in ("relative", "alphabet+relative")

    def state_key_list(self) -> list[str] | None:
        """``state_keys`` as a list, or ``None`` for the default keys."""
        keys = [k.strip() for k in self.state_keys.split(",") if k.strip()]
        return keys or None

    def to_dict(self) -> dict[str, Any]:
        """Plain nested dict of the settings (for ``Skeleton.meta`` and ``config.json``)."""
        return {f.name: _plain(getattr(self, f.name)) for f in settings(self)}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> ExtractionConfig:
        """Inverse of ``to_dict``, validated; old flat keys are read through :data:`FLAT_KEYS`. Unknown keys are
        an error (a typo would otherwise be ignored)."""
        return _build(cls, nest_flat_keys(d), "extraction").validate()


_GROUPS: dict[str, type] = {
    "alphabet": AlphabetConfig, "rnn": RNNConfig, "lstar": LStarConfig, "representatives": RepresentativesConfig,
    "image": ImageConfig, "encoder": EncoderConfig,
}

def nest_flat_keys(d: dict[str, Any]) -> dict[str, Any]:
    """``d`` with every old flat key (``rnn_epochs``) moved into its group (``{"rnn": {"epochs": ...}}``)."""
    out: dict[str, Any] = {}
    for key, value in d.items():
        if key in FLAT_KEYS:
            group, name = FLAT_KEYS[key]
            out.setdefault(group, {})[name] = value
        elif key in _GROUPS and isinstance(value, dict):
            out.setdefault(key, {}).update(value)
        else:
            out[key] = value
    return out


def _build(cls: type, d: dict[str, Any], where: str) -> Any:
    """``cls(**d)``, the group dicts of an ``ExtractionConfig`` built into their dataclasses; unknown keys raise."""
    if not isinstance(d, dict):
        raise ValueError(f"{where} must be a JSON object of settings, got {type(d).__name__}")
    names = {f.name for f in settings(cls)}
    unknown = sorted(set(d) - names)
    if unknown:
        raise ValueError(f"unknown extraction settings {unknown} in {where}; valid ones are {sorted(names)}")
    groups = _GROUPS if cls is ExtractionConfig else {}
    return cls(**{k: _build(groups[k], v, f"{where}.{k}") if k in groups else v for k, v in d.items()})


def _plain(value: Any) -> Any:
    return asdict(value) if is_dataclass(value) else value


# config.json holds the groups only, not the hidden old names (draccus would write each as null).
draccus.encode.register(ExtractionConfig, lambda config, declared_type=None: config.to_dict())
