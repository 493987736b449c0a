"""Pre/post-processors of the ``restruct`` policy (LeRobot convention: ``processor_<type>.py``)."""

from __future__ import annotations

from typing import Any

import torch
from lerobot.processor import PolicyAction, PolicyProcessorPipeline, make_default_pre_post_processors

from .configuration_restruct import RestructConfig


def make_restruct_pre_post_processors(
    config: RestructConfig,
    dataset_stats: dict[str, dict[str, torch.Tensor]] | None = None,
    **kwargs: Any,
) -> tuple[
    PolicyProcessorPipeline[dict[str, Any], dict[str, Any]],
    PolicyProcessorPipeline[PolicyAction, PolicyAction],
]:
    """LeRobot's standard pipelines: rename -> batch dim -> device -> normalise, and unnormalise -> CPU.

    Normalisation follows ``config.normalization_mapping``; by default state, env-state and action
    are IDENTITY, because the model normalises state with its skeleton alphabet's own mean/std (the
    same z-score the symbol assignment uses) and clamps actions to raw list ranges.

    Args:
        config: the policy config.
        dataset_stats: the dataset statistics (used for image normalisation by default).
        **kwargs: accepted for LeRobot's factory (e.g. ``dataset_meta``); unused.
    """
    return make_default_pre_post_processors(config, dataset_stats, normalizer_device=config.device)
