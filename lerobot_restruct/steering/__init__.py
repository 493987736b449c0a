"""Steering: preference -> formula over clusters (labels or a VLM) -> DFA -> product + replay -> steered policy.

Public API (imported lazily, so ``import lerobot_restruct.steering.errors`` stays light)::

    steer_policy(policy, preference, options=SteerOptions(...), **overrides) -> RestructPolicy
    steer_skeleton(skeleton, preference, options=SteerOptions(...), translator=None, **overrides) -> SteerResult
    SteerOptions(vocabulary, notation, replay, join, backend, threshold, ..., vlm=VLMConfig(...))
    ground_labels(formula, skeleton, threshold=0.5) -> (formula, skeleton, GroundingReport)
    VLMTranslator(VLMConfig(base_url, model, api_key, timeout, max_retries, images_per_cluster, ...))
    SteeringError, PreferenceError, GroundingError, TranslatorError
"""

from __future__ import annotations

import importlib
from typing import Any

_EXPORTS = {
    "steer_policy": "pipeline",
    "steer_policy_with_result": "pipeline",
    "steer_skeleton": "pipeline",
    "SteerResult": "pipeline",
    "SteerOptions": "options",
    "VLMConfig": "options",
    "ground_labels": "grounding",
    "GroundingReport": "grounding",
    "LabelGrounding": "grounding",
    "VLMTranslator": "translator",
    "Translation": "translator",
    "Refinement": "vlm_answers",
    "SteeringError": "errors",
    "PreferenceError": "errors",
    "GroundingError": "errors",
    "TranslatorError": "errors",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str) -> Any:
    if name in _EXPORTS:
        return getattr(importlib.import_module(f".{_EXPORTS[name]}", __name__), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
