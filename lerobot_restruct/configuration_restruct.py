"""Configuration of the ``restruct`` policy type (LeRobot convention: ``configuration_<type>.py``)."""

from __future__ import annotations

import json
import logging
import numbers
import tempfile
import threading
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import draccus
from lerobot.configs import NormalizationMode, PreTrainedConfig
from lerobot.optim import AdamWConfig, CosineDecayWithWarmupSchedulerConfig

from .literals import check_literal_fields
from .skeleton.extract.config import ExtractionConfig
from .skeleton.replay import DEFAULT_JUNCTION_THRESHOLD, check_junction_threshold

logger = logging.getLogger(__name__)

AttentionKeys = Literal["state_action", "state", "distance"]
EntryLists = Literal["own", "with_loop"]
BCLoss = Literal["mse", "l1"]

RETRAIN = "retrain the policy without it, or use the release it was trained with"

# Options a config.json may still hold, each with the only value it can be dropped at, why it went, and what
# to do with a checkpoint that has another value (their measurements stay in BENCHMARKS.md, "RestructConfig
# options: where their defaults were measured").
RETIRED_OPTIONS: dict[str, tuple[Any, str, str]] = {
    "n_action_steps": (1, "restruct acts one step at a time (the PMM state advances every step)", RETRAIN),
    "controller_state_keys": (
        [],
        "the controller sees only the skeleton's features and the cameras (the env state in the controller "
        "measured worse on skill_chain)",
        RETRAIN,
    ),
    "dead_end_edge": (
        "previous",
        "once tracking enters a state without outgoing edges, the edge the rollout was on keeps acting (the "
        "edge that led there, 'entering', measured worse on steered peg_insert)",
        # Training never read it: the same weights run with the kept behaviour.
        "set it to 'previous' in config.json to run these weights with the kept behaviour, or use the release "
        "it was trained with",
    ),
}


@PreTrainedConfig.register_subclass("restruct")
@dataclass
class RestructConfig(PreTrainedConfig):
    """ReStruct: a PMM skeleton with per-edge action lists, and an attention controller over them.

    The controller (paper, eq. "lowlevel") is ``a_prt = SoftAttn(phi(z_t), list)``,
    ``a_raw = a_prt + MLP(phi(z_t) - phi(c_t), a_prt)``, ``a = clamp(a_raw, range(list))``, where the list
    is the action list of the PMM edge active at ``t``. Where each default was measured: BENCHMARKS.md,
    "RestructConfig options: where their defaults were measured".

    Args:
        skeleton: the task structure as JSON (``Skeleton.to_json()``), saved in ``config.json``; ``None``
            until extracted or loaded from ``skeleton_path``. Wins over ``skeleton_path``.
        skeleton_path: a skeleton JSON file, or a checkpoint folder (or its parent) whose ``config.json``
            holds one, used instead of extracting.
        extraction: the skeleton-extraction settings, used when training starts without a skeleton.
        encoder_hidden_dims: hidden widths of phi's state MLP (on the alphabet-normalised feature ``z_t``).
        embed_dim: output width of phi's state branch.
        image_channels: conv channels of the small CNN that embeds each camera (when there are cameras).
        image_embed_dim: output width of the CNN, per camera (concatenated to the state embedding).
        use_images: feed the dataset's camera inputs, if any, through the CNN.
        resize_shape: ``(height, width)`` in pixels the pre-processor resizes every camera frame to, in
            training and evaluation; ``None``: the training dataset's image size.
        attention_dim: width of the attention's queries and keys.
        attention_temperature: softmax temperature of the attention logits, > 0 (lower: sharper).
        attention_keys: what an item's key is computed from: ``"state_action"`` (its feature and action),
            ``"state"`` (its feature), or ``"distance"`` (no keys: a learned diagonal metric between ``z_t``
            and the item's feature, i.e. kernel regression over the list).
        attention_commit: at inference, attend only over the items of the behaviour group (demonstrations
            that did the same things in the same order, ``skeleton.episodes.trajectory_behaviour_groups``) that holds
            most of the attention weight, so that a list holding several behaviours at one observation is
            followed as one of them instead of averaged; training is unchanged (pair it with
            ``list_same_behaviour``, which trains on such lists).
        clamp_items: at inference, the clamp's range is over the ``clamp_items`` most attended items (the
            demonstrations' actions nearest ``z_t``), >= 1; ``None``: over the whole list, as in the paper. Then the
            residual can refine the prior but not reverse it: on a steered list that keeps one mode, it cannot
            pull the action back to what the other mode's demonstrations do at the same observation. Training
            is unchanged.
        max_list_len: the most items the controller attends over per edge, >= 1; longer lists are
            subsampled evenly (deterministic).
        entry_lists: ``"own"``: an edge attends over its own items; ``"with_loop"``: an edge into a state
            that stays on the same symbol also attends over that self-loop's items.
        junction_threshold: compositional steering joins demonstrated segments only where the junction's
            observations are within this Euclidean distance in normalised feature space (>= 0; ``inf``: anywhere).
        base_skeleton: the unsteered skeleton of a steered policy (JSON, as ``skeleton``), so that ``unsteer()``
            works on a loaded steered checkpoint; ``None`` on an unsteered policy.
        residual_hidden_dims: hidden widths of the residual MLP on ``[phi(z_t) - phi(c_t), a_prt]``.
        dropout: dropout probability in the encoder and residual MLPs during training, in [0, 1).
        residual_init_scale: std of the residual MLP's last layer at init (near 0: training starts from ``a_prt``).
        use_attention_clamp: ``False`` is the paper's ablation "w/o Attention + Clamp": each list's mean
            action replaces ``a_prt``, and there is no clamp.
        prototype_loss_weight: weight of the auxiliary behaviour-cloning loss on ``a_prt`` (>= 0).
        list_dropout: in training, the probability that a demonstration's items are dropped from a frame's
            list (the clamp range is over the kept items), in [0, 1).
        list_leave_one_out: in training, leave the frame's own demonstration out of its list, as at test time.
        list_same_behaviour: in training, the probability that a frame's list keeps only the items of the
            demonstrations with its own behaviour (``skeleton.behaviour_signature``), in [0, 1].
        loss: the behaviour-cloning distance, ``"mse"`` or ``"l1"``.
        optimizer_lr: AdamW learning rate (peak of the cosine schedule).
        optimizer_weight_decay: AdamW weight decay.
        optimizer_grad_clip_norm: gradient clipping norm.
        scheduler_warmup_steps: linear warm-up steps of the cosine schedule.
        scheduler_decay_steps: cosine decay length in steps; LeRobot shrinks it to ``--steps`` when shorter.
        scheduler_decay_lr: final learning rate of the cosine schedule.

    Inherited: ``device``, ``input_features`` / ``output_features`` (filled from the dataset) and
    ``normalization_mapping``: state, env state and action IDENTITY (the controller normalises with the
    alphabet's mean/std, so symbol assignment and phi share one normalisation, and the clamp uses raw list
    ranges), images MEAN_STD. Restruct acts one step at a time (one action per observation, no chunks).
    Once tracking enters a state without outgoing edges (where demonstrations ended), the edge the rollout
    was on keeps acting.
    """

    skeleton: dict[str, Any] | None = None
    skeleton_path: str | None = None
    extraction: ExtractionConfig = field(default_factory=ExtractionConfig)

    encoder_hidden_dims: list[int] = field(default_factory=lambda: [256, 256])
    embed_dim: int = 128
    image_channels: list[int] = field(default_factory=lambda: [32, 64, 64])
    image_embed_dim: int = 64
    use_images: bool = True
    resize_shape: tuple[int, int] | None = None

    attention_dim: int = 64
    attention_temperature: float = 1.0
    attention_keys: AttentionKeys = "state_action"
    attention_commit: bool = False
    clamp_items: int | None = None
    max_list_len: int = 256
    entry_lists: EntryLists = "own"

    junction_threshold: float = DEFAULT_JUNCTION_THRESHOLD
    base_skeleton: dict[str, Any] | None = None

    residual_hidden_dims: list[int] = field(default_factory=lambda: [256, 256])
    dropout: float = 0.0
    residual_init_scale: float = 1e-3
    use_attention_clamp: bool = True
    prototype_loss_weight: float = 0.5
    list_dropout: float = 0.0
    list_leave_one_out: bool = False
    list_same_behaviour: float = 0.0
    loss: BCLoss = "mse"

    normalization_mapping: dict[str, NormalizationMode] = field(
        default_factory=lambda: {
            "VISUAL": NormalizationMode.MEAN_STD,
            "STATE": NormalizationMode.IDENTITY,
            "ENV": NormalizationMode.IDENTITY,
            "ACTION": NormalizationMode.IDENTITY,
        }
    )

    optimizer_lr: float = 1e-3
    optimizer_weight_decay: float = 1e-4
    optimizer_grad_clip_norm: float = 10.0
    scheduler_warmup_steps: int = 100
    scheduler_decay_steps: int = 5000
    scheduler_decay_lr: float = 1e-5

    # Retired options (RETIRED_OPTIONS): neither constructor arguments nor saved. They are fields only so that
    # an older config.json that still has them decodes: draccus sets them after construction, which
    # __setattr__ checks (the old default is dropped with a warning, any other value refused).
    n_action_steps: int = field(default=1, init=False, repr=False)
    controller_state_keys: list[str] = field(default_factory=list, init=False, repr=False)
    dead_end_edge: str = field(default="previous", init=False, repr=False)

    def __setattr__(self, name: str, value: Any) -> None:
        if name in RETIRED_OPTIONS and self.__dict__.get("_constructed", False):
            check_retired_option(name, value)
            return
        super().__setattr__(name, value)

    def __post_init__(self) -> None:
        super().__post_init__()
        check_literal_fields(self)
        if self.attention_temperature <= 0:
            raise ValueError(f"attention_temperature must be > 0, got {self.attention_temperature}")
        if self.max_list_len < 1:
            raise ValueError(f"max_list_len must be >= 1, got {self.max_list_len}")
        if not 0.0 <= self.list_dropout < 1.0:
            raise ValueError(f"list_dropout must be in [0, 1), got {self.list_dropout}")
        check_clamp_items(self.clamp_items)
        if not 0.0 <= self.list_same_behaviour <= 1.0:
            raise ValueError(f"list_same_behaviour must be in [0, 1], got {self.list_same_behaviour}")
        if self.resize_shape is not None:
            shape = tuple(self.resize_shape)
            if len(shape) != 2 or not all(isinstance(d, int) and not isinstance(d, bool) and d > 0 for d in shape):
                raise ValueError(
                    f"resize_shape must be (height, width), two positive integers, got {self.resize_shape!r}; "
                    "e.g. --policy.resize_shape=[96,96], or leave it unset for the dataset's image size"
                )
            self.resize_shape = (int(shape[0]), int(shape[1]))
        check_junction_threshold(self.junction_threshold)
        if self.base_skeleton is not None and not isinstance(self.base_skeleton, dict):
            raise ValueError(
                f"RestructConfig.base_skeleton must be the JSON object of a Skeleton (Skeleton.to_json()), "
                f"got {type(self.base_skeleton).__name__}"
            )
        if self.skeleton is not None and not isinstance(self.skeleton, dict):
            raise ValueError(
                f"RestructConfig.skeleton must be the JSON object of a Skeleton (Skeleton.to_json()), "
                f"got {type(self.skeleton).__name__}"
            )
        self.__dict__["_constructed"] = True  # from here on, setting a retired option is checked

    def _save_pretrained(self, save_directory: Path) -> None:
        """``config.json`` as LeRobot writes it, without the retired options."""
        data = draccus.encode(self, PreTrainedConfig)
        for name in RETIRED_OPTIONS:
            data.pop(name, None)
        with open(Path(save_directory) / "config.json", "w") as f:
            json.dump(data, f, indent=4)

    @property
    def observation_delta_indices(self) -> None:
        """No observation history: restruct tracks its history in the PMM state."""
        return None

    @property
    def action_delta_indices(self) -> None:
        """One action per step (no chunks)."""
        return None

    @property
    def reward_delta_indices(self) -> None:
        """Rewards are not used."""
        return None

    def get_optimizer_preset(self) -> AdamWConfig:
        """AdamW with the config's learning rate and weight decay."""
        return AdamWConfig(
            lr=self.optimizer_lr,
            weight_decay=self.optimizer_weight_decay,
            grad_clip_norm=self.optimizer_grad_clip_norm,
        )

    def get_scheduler_preset(self) -> CosineDecayWithWarmupSchedulerConfig:
        """Cosine decay with warm-up, per the config."""
        return CosineDecayWithWarmupSchedulerConfig(
            peak_lr=self.optimizer_lr,
            decay_lr=self.scheduler_decay_lr,
            num_warmup_steps=self.scheduler_warmup_steps,
            num_decay_steps=self.scheduler_decay_steps,
        )

    def validate_features(self) -> None:
        """Check the input/output features; raise a clear error on what is missing."""
        inputs = self.input_features or {}
        if not inputs:
            return
        if not self.image_features and self.robot_state_feature is None and self.env_state_feature is None:
            raise ValueError(
                "restruct needs at least one observation input: 'observation.state', "
                "'observation.environment_state' or an image; the dataset provides none of them"
            )


def check_clamp_items(value: Any) -> None:
    """Raise ``ValueError`` unless ``value`` is a valid ``RestructConfig.clamp_items`` (an int >= 1, or ``None``)."""
    if value is not None and (isinstance(value, bool) or not isinstance(value, numbers.Integral) or value < 1):
        raise ValueError(f"clamp_items must be an integer >= 1 or None (the whole list), got {value!r}")


def check_retired_option(name: str, value: Any) -> None:
    """Warn that the retired option ``name`` is dropped; raise ``ValueError`` unless ``value`` is its old default.

    Any other value means the checkpoint was made with a setting this version does not have.
    """
    kept, why, remedy = RETIRED_OPTIONS[name]
    same = list(value) == kept if isinstance(value, Sequence) and not isinstance(value, str) else value == kept
    if not same:
        raise ValueError(
            f"the restruct config sets the retired option {name}={value!r}: {why}, and this version has no {name}. "
            f"Only {name}={kept!r} (its old default) can be dropped; {remedy}"
        )
    logger.warning("restruct config: dropping the retired option %s=%r; %s", name, value, why)


_TEMP_DIR_LOCK = threading.Lock()


@contextmanager
def _private_temp_dir() -> Iterator[None]:
    """Run the body with ``tempfile``'s default folder set to a private one, removed afterwards.

    LeRobot 0.6's ``PreTrainedConfig.from_pretrained`` copies ``config.json`` into a
    ``NamedTemporaryFile(delete=False)`` that it never removes. A restruct ``config.json`` carries the
    skeleton (megabytes), so every load left that much behind in ``/tmp``. The lock keeps two threads'
    loads from sharing (and removing) one folder.
    """
    with _TEMP_DIR_LOCK, tempfile.TemporaryDirectory(prefix="restruct-config-") as private:
        before = tempfile.tempdir
        tempfile.tempdir = private
        try:
            yield
        finally:
            tempfile.tempdir = before


def load_pretrained_config(path: str | Path, **kwargs: Any) -> PreTrainedConfig:
    """``PreTrainedConfig.from_pretrained(path, **kwargs)`` without the temporary file it leaks (any policy type)."""
    with _private_temp_dir():
        return PreTrainedConfig.from_pretrained(path, **kwargs)
