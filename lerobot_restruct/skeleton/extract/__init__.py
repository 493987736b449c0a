"""ENAP-style skeleton extraction from demonstrations (``lerobot-restruct extract``).

``extract_skeleton(episodes, config)`` learns the alphabet (HDBSCAN), the history RNN and the
L*-style PMM, and returns a ``Skeleton``; ``extract_from_dataset(root)`` reads a LeRobotDataset v3
first. torch is used only for the history RNN and the image encoder.
"""

from __future__ import annotations

from .config import (
    AlphabetConfig,
    EncoderConfig,
    ExtractionConfig,
    ImageConfig,
    LStarConfig,
    RepresentativesConfig,
    RNNConfig,
)
from .pipeline import ExtractionResult, extract, extract_skeleton


def __getattr__(name: str):  # lazy: reading datasets pulls pandas/pyarrow
    if name == "extract_from_dataset":
        from .dataset import extract_from_dataset

        return extract_from_dataset
    raise AttributeError(name)


__all__ = [
    "AlphabetConfig",
    "EncoderConfig",
    "ExtractionConfig",
    "ImageConfig",
    "LStarConfig",
    "RNNConfig",
    "RepresentativesConfig",
    "ExtractionResult",
    "extract",
    "extract_from_dataset",
    "extract_skeleton",
]
