"""One options type for steering: ``policy.steer(preference, options=SteerOptions(...))`` and the steer command.

``SteerOptions`` holds every setting of the steer pipeline; ``VLMConfig`` (its ``vlm`` field) holds the
natural-language translator's. Both check their ``Literal``-typed fields on construction, so a bad value fails
before anything is computed, with the same message from Python and from the command line.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any, Literal

from lerobot_restruct.literals import check_literal_fields
from lerobot_restruct.logic.compile import Backend
from lerobot_restruct.logic.parser import ParseSyntax
from lerobot_restruct.skeleton.replay import JoinMode, ReplayMode, check_junction_threshold

# What the preference's propositions are: cluster names, task labels, or natural language (read by a VLM).
Vocabulary = Literal["auto", "clusters", "labels", "natural"]
# The skeleton layer's replay modes, plus "auto": strict replay when a demonstration satisfies the preference whole,
# else compositional (a plan of demonstrated parts); and "none": product only, base action lists kept (the
# "w/o Replay" ablation).
SteerReplay = Literal[ReplayMode, "auto", "none"]
# Keywords renamed when the options got their type; ``steer(syntax=...)`` says what to write instead.
RENAMED_OPTIONS = {"syntax": "vocabulary", "ltl_syntax": "notation"}


@dataclass
class VLMConfig:
    """The VLM translator's settings (an OpenAI-compatible chat endpoint); unset ones come from the environment."""

    base_url: str | None = None  # e.g. http://localhost:8000/v1; default $RESTRUCT_VLM_BASE_URL, $OPENAI_BASE_URL
    model: str | None = None  # the model name sent with each request; default $RESTRUCT_VLM_MODEL
    api_key: str | None = None  # sent as a Bearer token; default $RESTRUCT_VLM_API_KEY, $OPENAI_API_KEY
    timeout: float = 60.0  # seconds one request may take in all (connect, headers, body), > 0
    max_retries: int = 2  # further requests after an invalid answer or a failed request, >= 0
    images_per_cluster: int = 4  # representatives shown per cluster, >= 1
    # Query 1 is asked up to this many times, each on the skeleton the previous YES refined, until the VLM answers
    # NO (it splits at most one cluster per answer); 1: the paper's single query, >= 1.
    refinement_rounds: int = 1
    task: str | None = None  # task text of the prompts; default the skeleton's meta["task"]
    dataset_root: str | None = None  # dataset to take representative images from; default the skeleton's provenance
    temperature: float = 0.0  # sampling temperature sent to the endpoint


@dataclass
class SteerOptions:
    """Every setting of one steering; the defaults are the paper's steering with the built-in DFA compiler."""

    vocabulary: Vocabulary = "auto"  # auto: clusters or task labels, from the formula's atoms
    notation: ParseSyntax = "auto"  # a formula's surface syntax: standard (F G X U ! & |) or vlm (F_ G_ not_ _U_)
    replay: SteerReplay = "strict"
    join: JoinMode = "auto"  # compositional replay: join at shared skeleton states, observation phases, or auto
    backend: Backend = "builtin"  # DFA compiler; auto: Spot when installed
    threshold: float = 0.5  # label grounding: a label grounds to clusters holding it on this fraction of frames, (0, 1]
    max_refinements: int = 16  # label grounding: extra cluster splits to agree with the labels on the demos, >= 0
    # Compositional replay: segments join only where the junction's normalised features are this close (and the
    # gripper state matches); None: the policy config's junction_threshold, else the skeleton layer's default.
    junction_threshold: float | None = None
    vlm: VLMConfig | None = None  # the translator's settings; given, text that is no formula is read as natural

    def __post_init__(self) -> None:
        if isinstance(self.vlm, dict):  # steer(vlm={"base_url": ...}): the settings as a plain mapping
            self.vlm = VLMConfig(**self.vlm)
        check_literal_fields(self)
        if self.junction_threshold is not None:
            check_junction_threshold(self.junction_threshold)

    def replace(self, **overrides: Any) -> SteerOptions:
        """A copy with ``overrides`` (field names); an unknown name raises ``TypeError`` listing the fields."""
        fields = [f.name for f in dataclasses.fields(self)]
        unknown = [name for name in overrides if name not in fields]
        if unknown:
            renamed = "".join(f"; {old!r} is now {RENAMED_OPTIONS[old]!r}" for old in unknown if old in RENAMED_OPTIONS)
            raise TypeError(f"unknown steering option{'s' if len(unknown) > 1 else ''} {', '.join(map(repr, unknown))}"
                            f"{renamed}; the options (SteerOptions fields) are {', '.join(fields)}")
        return dataclasses.replace(self, **overrides)


def steer_options(options: SteerOptions | None = None, **overrides: Any) -> SteerOptions:
    """``options`` (default ``SteerOptions()``) with keyword ``overrides`` of its fields."""
    if options is not None and not isinstance(options, SteerOptions):
        raise TypeError(f"options must be a SteerOptions, got {type(options).__name__}")
    options = options or SteerOptions()
    return options.replace(**overrides) if overrides else options
