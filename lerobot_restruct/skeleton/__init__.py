"""The skeleton layer: PMM data model, product with a DFA, replay, extraction. No torch outside extraction."""

from .alphabet import NOISE_SYMBOL, Alphabet, cluster_symbol
from .pmm import PMM, ActionItem, Edge, SkeletonError, Trajectory, fill_action_lists
from .skeleton import Skeleton

__all__ = [
    "NOISE_SYMBOL",
    "PMM",
    "ActionItem",
    "Alphabet",
    "Edge",
    "Skeleton",
    "SkeletonError",
    "Trajectory",
    "cluster_symbol",
    "fill_action_lists",
]
