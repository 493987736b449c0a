"""Errors of the skeleton algorithms that the steering layer re-exports."""

from __future__ import annotations

from typing import Any


class SteeringError(ValueError):
    """Steering cannot produce a skeleton: no demonstration (or stitching of them) satisfies the preference.

    Attributes:
        rejections: the ``Rejection`` records of the replay, so callers can show where
            each trajectory was rejected (step, product state, symbol, reason).
    """

    def __init__(self, message: str, rejections: list[Any] | None = None) -> None:
        super().__init__(message)
        self.rejections = list(rejections or [])
