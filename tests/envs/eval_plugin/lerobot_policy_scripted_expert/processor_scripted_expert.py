"""Processors of the ``scripted_expert`` policy: LeRobot's defaults (identity normalisation here)."""

from __future__ import annotations

from typing import Any

from lerobot.processor import make_default_pre_post_processors

from .configuration_scripted_expert import ScriptedExpertConfig


def make_scripted_expert_pre_post_processors(config: ScriptedExpertConfig, dataset_stats: Any = None) -> Any:
    """Default pre/post processors (batching, device); all features use identity normalisation."""
    return make_default_pre_post_processors(config, dataset_stats, normalizer_device=config.device)
