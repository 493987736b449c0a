"""Builders the skeleton tests share: hand-made trajectories.

A plain module (not conftest.py): the builders are called from other builders, where fixtures do not
reach.
"""

from __future__ import annotations

from lerobot_restruct.skeleton import Trajectory


def trajectory(ep: int, symbols: str, states: list[str], labels: list[list[str]] | None = None,
               features: list[list[float]] | None = None) -> Trajectory:
    """Episode ``ep`` reading ``symbols`` (one letter each) through ``states``; action and frame at step t are
    ``[ep, t]`` and t, so a replayed step names where it came from. The features default to the actions."""
    n = len(symbols)
    if features is None:
        features = [[float(ep), float(t)] for t in range(n)]
    return Trajectory(ep, list(symbols), states, [[float(ep), float(t)] for t in range(n)], list(range(n)), features,
                      labels)
