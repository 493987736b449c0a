"""Configuration of the ``restruct`` policy type (LeRobot convention: ``configuration_<type>.py``)."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from lerobot.configs import NormalizationMode, PreTrainedConfig
from lerobot.optim import AdamWConfig


@PreTrainedConfig.register_subclass("restruct")
@dataclass
class RestructConfig(PreTrainedConfig):
    """ReStruct: a PMM skeleton with per-edge action lists, and an attention controller over them.

    Args:
        skeleton: the task structure as plain JSON data (``Skeleton.to_json()``): PMM,
            alphabet, representative trajectories, label table. ``None`` until it is
            extracted from the training dataset or loaded from ``skeleton_path``.
        skeleton_path: a skeleton JSON file, or a checkpoint folder whose ``config.json``
            holds one, to use instead of extracting from the dataset.
        normalization_mapping: how each feature type is normalised by the processors.
        optimizer_lr: AdamW learning rate.
        optimizer_weight_decay: AdamW weight decay.
    """

    skeleton: dict[str, Any] | None = None
    skeleton_path: str | None = None

    normalization_mapping: dict[str, NormalizationMode] = field(
        default_factory=lambda: {
            "VISUAL": NormalizationMode.MEAN_STD,
            "STATE": NormalizationMode.MEAN_STD,
            "ENV": NormalizationMode.MEAN_STD,
            "ACTION": NormalizationMode.IDENTITY,
        }
    )

    optimizer_lr: float = 3e-4
    optimizer_weight_decay: float = 1e-4

    @property
    def observation_delta_indices(self) -> None:
        return None

    @property
    def action_delta_indices(self) -> None:
        return None

    @property
    def reward_delta_indices(self) -> None:
        return None

    def get_optimizer_preset(self) -> AdamWConfig:
        return AdamWConfig(lr=self.optimizer_lr, weight_decay=self.optimizer_weight_decay)

    def get_scheduler_preset(self) -> None:
        return None

    def validate_features(self) -> None:
        if not self.input_features:
            return
        if not self.image_features and self.robot_state_feature is None and self.env_state_feature is None:
            raise ValueError(
                "restruct needs at least one observation input: 'observation.state', "
                "'observation.environment_state' or an image; the dataset provides none of them"
            )
