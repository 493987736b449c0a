"""The errors of steering: one ``SteeringError`` for the whole project, and its kinds.

Every failure of ``steer()`` is a ``SteeringError`` whose message says what was wrong and
what to do; a caller that only wants "did steering fail" catches that one class. The
kinds below let a caller tell a bad formula from an ungroundable label from a VLM that
could not be reached. ``SteeringError`` itself is defined by the skeleton layer (the
product and replay raise it, e.g. when no representative trajectory satisfies the
preference), so that there is exactly one such class project-wide.
"""

from __future__ import annotations

from collections.abc import Sequence

from lerobot_restruct.skeleton.errors import SteeringError


class PreferenceError(SteeringError):
    """The preference is not a usable formula: it does not parse, or names an unknown proposition.

    The logic layer's own exception (``LTLfParseError``, ``UnknownPropositionError``) is kept
    as ``__cause__`` and its message is part of this one.
    """


class GroundingError(SteeringError):
    """A task label cannot be grounded to clusters (no frame of any cluster carries it).

    Attributes:
        label: the label that failed.
        groundable: the labels that can be grounded in this skeleton.
    """

    def __init__(self, message: str, label: str | None = None, groundable: Sequence[str] = ()) -> None:
        super().__init__(message)
        self.label = label
        self.groundable = list(groundable)


class TranslatorError(SteeringError):
    """The VLM translator failed: endpoint not configured or unreachable, or no valid answer in time.

    Attributes:
        query: which query failed ("cluster refinement", "LTL translation", ...).
        tries: how many requests were made.
        answers: the last answer (or transport error) of each try, in order.
    """

    def __init__(self, message: str, query: str = "", tries: int = 0, answers: Sequence[str] = ()) -> None:
        super().__init__(message)
        self.query = query
        self.tries = tries
        self.answers = list(answers)


__all__ = ["GroundingError", "PreferenceError", "SteeringError", "TranslatorError"]
