"""Natural language -> LTLf over clusters, through a VLM (the paper's two queries, appendix "VLM Prompt Templates").

Query 1 (cluster refinement) shows the VLM the skeleton's clusters (N representative images
of each, or a text summary when the dataset has no images), a few representative
trajectories as (cluster, action) sequences, and the preference; it answers ``NO`` or
``YES`` with a partition of one cluster's N representatives into K >= 2 sub-clusters.
On ``YES`` that cluster is split (``refine_cluster``). With ``refinement_rounds`` > 1 query 1
is asked again on the refined skeleton until the VLM answers NO (the paper's prompt splits at
most one cluster "in this response"; a preference such as can_sorting's swapped mapping needs
several splits). Query 2 (LTL translation) then asks for one formula over the (refined)
cluster alphabet.

This module runs the two queries; the endpoint is any OpenAI-compatible ``/chat/completions``
server (``vlm_client``), the prompts are ``vlm_prompts`` and the strict answer parsers
``vlm_answers``. An invalid answer is sent back with a message saying what was wrong, up to
``max_retries`` more times, then ``TranslatorError`` reports what was asked, what came
back, and how many tries were made.
"""

from __future__ import annotations

import dataclasses
import logging
import re
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TypeVar

from lerobot_restruct.skeleton import Skeleton, SkeletonError, assignment_from_representatives, refine_cluster

from .errors import TranslatorError
from .options import VLMConfig
from .vlm_answers import AnswerError, Refinement, answer_lines, parse_formula_answer, parse_refinement_answer
from .vlm_client import ENV_API_KEY, ENV_BASE_URL, ENV_MODEL, TransportError, chat_completion, env_value
from .vlm_prompts import (
    Representatives,
    load_frame_images,
    pick_representatives,
    refinement_messages,
    translation_messages,
)

logger = logging.getLogger(__name__)

T = TypeVar("T")


@dataclass
class Translation:
    """The translator's result.

    Attributes:
        formula_text: the VLM's one-line formula, as it answered it.
        formula: that formula parsed (logic AST) over ``skeleton``'s alphabet.
        skeleton: the skeleton the formula is over (refined if query 1 said YES).
        refinements: every accepted split, in the order applied (one per YES of query 1).
        tries: requests made for query 1 and query 2.
        transcript: every (query, answer) exchanged, for the report.
    """

    formula_text: str
    formula: Any
    skeleton: Skeleton
    refinements: list[Refinement] = field(default_factory=list)
    tries: dict[str, int] = field(default_factory=dict)
    transcript: list[tuple[str, str]] = field(default_factory=list)

    @property
    def refinement(self) -> Refinement | None:
        """The first accepted split, or ``None`` (the paper's single query 1)."""
        return self.refinements[0] if self.refinements else None


class VLMTranslator:
    """Runs the paper's two VLM queries against an OpenAI-compatible chat endpoint.

    Args:
        config: the settings (``VLMConfig``: endpoint, model, key, timeout, retries, images per
            cluster, refinement rounds, task text, dataset, temperature); unset endpoint, model and key come from the
            environment (``$RESTRUCT_VLM_BASE_URL`` or ``$OPENAI_BASE_URL``, ``$RESTRUCT_VLM_MODEL``,
            ``$RESTRUCT_VLM_API_KEY`` or ``$OPENAI_API_KEY``; no key is sent if none is set).
        overrides: keyword overrides of ``config``'s fields (``VLMTranslator(base_url=..., model=...)``).
            Without a dataset, or without ``observation.image`` in it, prompts describe clusters in text.
    """

    def __init__(self, config: VLMConfig | None = None, **overrides: Any) -> None:
        config = dataclasses.replace(config or VLMConfig(), **overrides)
        self.base_url = (config.base_url or env_value(ENV_BASE_URL) or "").rstrip("/")
        self.model = config.model or env_value(ENV_MODEL)
        self.api_key = config.api_key or env_value(ENV_API_KEY)
        if not self.base_url:
            raise TranslatorError(
                "no VLM endpoint is configured for natural-language preferences: pass base_url "
                "(CLI: --vlm.base_url) or set RESTRUCT_VLM_BASE_URL (or OPENAI_BASE_URL); or give the "
                "preference as an LTLf formula over clusters or task labels instead",
                query="configuration",
            )
        if not re.match(r"^https?://", self.base_url):
            raise TranslatorError(
                f"VLM base URL {self.base_url!r} must start with http:// or https:// (e.g. http://localhost:8000/v1)",
                query="configuration",
            )
        if not self.model:
            raise TranslatorError(
                "no VLM model name is configured: pass model (CLI: --vlm.model) or set RESTRUCT_VLM_MODEL",
                query="configuration",
            )
        if (config.timeout <= 0 or config.max_retries < 0 or config.images_per_cluster < 1
                or config.refinement_rounds < 1):
            raise ValueError(
                "timeout must be > 0, max_retries >= 0, images_per_cluster >= 1 and refinement_rounds >= 1; got "
                f"timeout={config.timeout}, max_retries={config.max_retries}, "
                f"images_per_cluster={config.images_per_cluster}, refinement_rounds={config.refinement_rounds}"
            )
        self.timeout = float(config.timeout)
        self.max_retries = int(config.max_retries)
        self.images_per_cluster = int(config.images_per_cluster)
        self.refinement_rounds = int(config.refinement_rounds)
        self.task = config.task
        self.dataset_root = config.dataset_root
        self.temperature = float(config.temperature)

    # -- transport --------------------------------------------------------------------
    def chat(self, messages: list[dict[str, Any]]) -> str:
        """One chat-completion request; returns the answer text or raises ``TransportError``."""
        return chat_completion(self.base_url, self.model, self.api_key, messages, self.temperature, self.timeout)

    def _ask(self, query: str, messages: list[dict[str, Any]], validate: Callable[[str], T],
             transcript: list[tuple[str, str]]) -> tuple[T, int]:
        """Ask until ``validate`` accepts an answer, at most ``1 + max_retries`` requests."""
        history = list(messages)
        answers: list[str] = []
        tries = 0
        for _ in range(1 + self.max_retries):
            tries += 1
            try:
                answer = self.chat(history)
            except TransportError as e:
                answers.append(f"(request failed: {e})")
                transcript.append((query, f"(request failed: {e})"))
                if not e.retryable:
                    break
                continue
            transcript.append((query, answer))
            try:
                return validate(answer), tries
            except AnswerError as e:
                answers.append(f"{answer!r} (rejected: {e})")
                logger.info("VLM %s answer rejected (try %d): %s", query, tries, e)
                history = history + [
                    {"role": "assistant", "content": answer},
                    {"role": "user", "content": f"Your answer is invalid: {e}. Answer again, following the "
                     "output format exactly, with no other text."},
                ]
        shown = "\n".join(f"  try {i}: {a[:400]}" for i, a in enumerate(answers, start=1))
        raise TranslatorError(
            f"the VLM at {self.base_url} (model {self.model}) gave no valid answer to the {query} query after "
            f"{tries} tr{'y' if tries == 1 else 'ies'}; what came back:\n{shown}\n"
            "Check the endpoint and model, raise max_retries/timeout, or give the preference as an LTLf formula.",
            query=query,
            tries=tries,
            answers=answers,
        )

    # -- prompts ----------------------------------------------------------------------
    def _representatives(self, skeleton: Skeleton) -> list[Representatives]:
        reps = [
            Representatives(s, pick_representatives(skeleton, s, self.images_per_cluster))
            for s in skeleton.alphabet.symbols
        ]
        reps = [r for r in reps if r.rows]
        root, repo_id = self._dataset(skeleton)
        frames = skeleton.alphabet.feature_frames
        if root and frames is not None and Path(root).exists():
            wanted = [frames[i] for r in reps for i in r.rows]
            try:
                images = load_frame_images(root, wanted, repo_id=repo_id)
            except Exception as e:  # noqa: BLE001 - images are an optional enrichment; fall back to text
                logger.warning("could not load representative images from %s (%s); prompts are text-only", root, e)
                images = None
            if images is not None:
                it = iter(images)
                for r in reps:
                    r.images = [next(it) for _ in r.rows]
        return reps

    def _dataset(self, skeleton: Skeleton) -> tuple[str | None, str | None]:
        """The dataset folder and repo id: as given, else the skeleton's provenance (``meta["dataset"]``)."""
        prov = skeleton.meta.get("dataset")
        prov = prov if isinstance(prov, dict) else {}
        root = self.dataset_root or prov.get("root") or skeleton.meta.get("dataset_root")
        return (None if root is None else str(root)), prov.get("repo_id")

    def _task(self, skeleton: Skeleton) -> str:
        """The task description: as given, else the skeleton's ``meta["task"]``, else the dataset's tasks."""
        if self.task or skeleton.meta.get("task"):
            return str(self.task or skeleton.meta["task"])
        root, repo_id = self._dataset(skeleton)
        if root and Path(root).exists():
            try:
                from lerobot.datasets.lerobot_dataset import LeRobotDatasetMetadata

                tasks = LeRobotDatasetMetadata(repo_id or f"local/{Path(root).name}", root=root).tasks
                return "; ".join(str(t) for t in tasks.index)
            except Exception as e:  # noqa: BLE001 - the description is optional context for the prompt
                logger.warning("could not read the task description from %s (%s)", root, e)
        return "a robot manipulation task learned from demonstrations"

    # -- the two queries ----------------------------------------------------------------
    def translate(self, preference: str, skeleton: Skeleton) -> Translation:
        """Query 1 (refinement: applied on YES, asked again while YES up to ``refinement_rounds``), then query 2.

        Raises:
            TranslatorError: the endpoint failed or kept answering invalidly; nothing was changed.
        """
        if not preference.strip():
            raise TranslatorError("the preference is empty; describe the wanted behaviour in words", query="input")
        transcript: list[tuple[str, str]] = []
        refined = skeleton
        reps = self._representatives(refined)
        refinements: list[Refinement] = []
        tries1 = 0
        while len(refinements) < self.refinement_rounds:
            refinement, tries = self._ask_refinement(refined, preference, reps, transcript)
            tries1 += tries
            if refinement is None:
                break
            refined = self._apply_refinement(refined, refinement, reps, tries1, transcript)
            refinements.append(refinement)
            reps = self._representatives(refined)
        symbols = list(refined.alphabet.symbols)
        formula, tries2 = self._ask(
            "LTL translation",
            translation_messages(refined, preference, reps, self._task(refined)),
            lambda text: (text, parse_formula_answer(text, symbols)),
            transcript,
        )
        text, parsed = formula
        return Translation(
            formula_text=answer_lines(text)[0],
            formula=parsed,
            skeleton=refined,
            refinements=refinements,
            tries={"cluster refinement": tries1, "LTL translation": tries2},
            transcript=transcript,
        )

    def _ask_refinement(
        self, skeleton: Skeleton, preference: str, reps: list[Representatives], transcript: list[tuple[str, str]]
    ) -> tuple[Refinement | None, int]:
        """One round of query 1 on ``skeleton``: the accepted split (``None`` for NO) and the requests made."""
        counts = {r.symbol: len(r.rows) for r in reps}
        return self._ask(
            "cluster refinement",
            refinement_messages(skeleton, preference, reps, self._task(skeleton)),
            lambda text: parse_refinement_answer(text, counts),
            transcript,
        )

    def _apply_refinement(
        self, skeleton: Skeleton, refinement: Refinement, reps: list[Representatives], tries: int,
        transcript: list[tuple[str, str]],
    ) -> Skeleton:
        """``skeleton`` with the VLM's split applied, or ``TranslatorError`` saying why it cannot be."""
        rep = next(r for r in reps if r.symbol == refinement.symbol)
        group_of = {i: k for k, g in enumerate(refinement.groups, start=1) for i in g}
        rep_groups = [group_of[i] for i in range(1, len(rep.rows) + 1)]
        try:
            # The VLM labelled N representatives; their nearest-representative groups split all members.
            assignment = assignment_from_representatives(skeleton.alphabet, refinement.symbol, rep.rows, rep_groups)
            return refine_cluster(skeleton, refinement.symbol, assignment, num_subclusters=len(refinement.groups))
        except SkeletonError as e:
            raise TranslatorError(
                f"the VLM's split of cluster {refinement.symbol} into {len(refinement.groups)} sub-clusters "
                f"(images {refinement.groups}) cannot be applied: {e}",
                query="cluster refinement",
                tries=tries,
                answers=[a for q, a in transcript if q == "cluster refinement"],
            ) from e
