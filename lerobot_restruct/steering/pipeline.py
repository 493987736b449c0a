"""The steer pipeline: preference -> formula over clusters -> DFA -> product + replay -> steered skeleton.

``steer_skeleton`` is pure: it never mutates the skeleton it is given, and raises a
``SteeringError`` (kind in ``errors.py``) before producing anything when a step fails.
``steer_policy`` computes everything first and builds the new policy last
(``policy.with_skeleton``), so on any error the base policy is untouched; the steered
policy shares the base's parameters (bit-identical weights) and keeps the base as
``_base`` for ``unsteer()``.
"""

from __future__ import annotations

import contextlib
import gc
import itertools
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from typing import Any

from lerobot_restruct.logic import (
    DFA,
    And,
    Formula,
    LTLfParseError,
    UnknownPropositionError,
    atoms,
    compile_dfa,
    parse,
    to_string,
)
from lerobot_restruct.skeleton import ReplayResult, Skeleton, SkeletonError, product_without_replay
from lerobot_restruct.skeleton import replay as replay_skeleton
from lerobot_restruct.skeleton.replay import DEFAULT_JUNCTION_THRESHOLD
from lerobot_restruct.skeleton.replay import unconstrained as unconstrained_result

from .errors import PreferenceError, SteeringError
from .grounding import GroundingReport, ground_labels, known_labels
from .options import SteerOptions, steer_options


@dataclass
class SteerResult:
    """Everything steering computed.

    Attributes:
        skeleton: the steered skeleton (product with the DFA, replayed unless ``replay="none"``).
        formula: the preference as a formula over the clusters of ``base_skeleton`` (logic AST).
        formula_text: ``formula`` in the standard syntax.
        dfa: the preference's DFA over ``base_skeleton``'s alphabet.
        replay_result: the skeleton layer's ``ReplayResult`` (accepted/rejected trajectories,
            pruned edges, DFA and product sizes).
        syntax: what the preference was read as: "clusters", "labels" or "natural".
        base_skeleton: the skeleton the product was taken with (the given one, or a refined copy).
        input_skeleton: the skeleton given to ``steer_skeleton`` (before any refinement).
        grounding: the label grounding report (``syntax="labels"``), else ``None``.
        translation: the VLM translator's result (``syntax="natural"``), else ``None``.
        timings: milliseconds spent per stage.
        carried: earlier preferences of the input skeleton that left it unchanged and that this steering
            conjoined with ``preference`` (see ``_pending_preferences``), in the standard syntax.
    """

    skeleton: Skeleton
    formula: Any
    formula_text: str
    dfa: DFA
    replay_result: ReplayResult
    syntax: str
    base_skeleton: Skeleton
    input_skeleton: Skeleton | None = None
    grounding: GroundingReport | None = None
    translation: Any = None
    timings: dict[str, float] = field(default_factory=dict)
    carried: list[str] = field(default_factory=list)

    def summary(self, max_listed: int = 20) -> str:
        """A multi-line human-readable account (what ``lerobot-restruct steer`` prints).

        At most ``max_listed`` rejections and pruned edges are listed one per line (then a count).
        """
        r = self.replay_result
        lines = [f"preference read as: {self.syntax}", f"formula over clusters: {self.formula_text}"]
        if self.carried:
            lines.append("conjoined with the earlier preferences that left the skeleton unchanged: "
                         + "; ".join(self.carried))
        if self.grounding is not None:
            lines += ["label grounding:"] + [f"  {ln}" for ln in self.grounding.lines()]
        if self.translation is not None:
            splits = ", then ".join(f"split {x.symbol} into {len(x.groups)}" for x in self.translation.refinements)
            lines.append("VLM refinement: " + (splits or "none"))
            lines.append(f"VLM formula: {self.translation.formula_text}")
        lines.append(f"DFA: {self.dfa.num_states} states over {len(self.dfa.alphabet)} letters")
        base_pmm, pmm = self.base_skeleton.pmm, r.skeleton.pmm
        lines.append(
            f"product: {r.product_states} states, {r.product_edges} edges "
            f"(base skeleton {len(base_pmm.states)} states / {len(base_pmm.edges)} edges; "
            f"steered after {r.mode} replay {len(pmm.states)} states / {len(pmm.edges)} edges)"
        )
        n = len((self.input_skeleton or self.base_skeleton).trajectories)
        if r.unconstrained:
            lines.append(f"representative trajectories: {len(r.accepted)} accepted, {len(r.rejected)} rejected; "
                         "the preference constrains none of them, so the skeleton is unchanged")
        elif r.mode == "compositional":
            # Segments may come from trajectories rejected as a whole: count the two apart.
            lines.append(f"representative trajectories: {n} in all, {n - len(r.rejected)} satisfy the preference "
                         f"whole, {len(r.rejected)} do not; the plan stitches {r.segments} segments of "
                         f"{len(r.accepted)} of them")
            lines.append("plan parts by demonstration (cluster: episodes its segments come from): "
                         + _parts_by_demonstration(r.skeleton))
        else:
            lines.append(f"representative trajectories: {len(r.accepted)} accepted, {len(r.rejected)} rejected")
        lines += _listed("rejected", r.rejected, max_listed)
        record = r.skeleton.meta.get("steering", [{}])[-1] if r.mode == "compositional" else {}
        junction = record.get("junction")
        if junction:
            threshold = "inf" if junction["threshold"] is None else f"{junction['threshold']:g}"
            lines.append(f"junctions: threshold {threshold}, {junction['joins']} positions reached by a junction; "
                         f"{junction.get('fallback_edges', 0)} edges on no plan with valid junctions keep the plain "
                         "join's steps (the tracker may still read them)")
        carried = record.get("carried_labels") or {}
        if carried.get("partners"):
            pairs = sorted({" <-> ".join(sorted((b, a))) for b, subs in carried["partners"].items() for a in subs})
            lines.append(f"carried labels: {', '.join(pairs)} (a junction keeps the robot's sub-cluster); "
                         f"{carried['copies_used']} of {carried['copies']} carried copies on a plan; "
                         f"{record.get('progress', {}).get('narrowed_edges', 0)} lists narrowed to their "
                         "progressing steps")
        lines.append(f"pruned edges: {len(r.pruned_edges)}")
        lines += _listed("pruned", r.pruned_edges, max_listed)
        lines.append("timings (ms): " + ", ".join(f"{k} {v:.1f}" for k, v in self.timings.items()))
        return "\n".join(lines)


def _parts_by_demonstration(skeleton: Skeleton) -> str:
    """Each cluster of the stored segments, with the episodes whose segments visit it (alphabet order)."""
    episodes: dict[str, set[int]] = {}
    for tr in skeleton.trajectories:
        for symbol in set(tr.symbols):
            episodes.setdefault(symbol, set()).add(tr.episode)
    known = set(skeleton.alphabet.symbols)
    order = [s for s in skeleton.alphabet.symbols if s in episodes] + sorted(set(episodes) - known)
    return "; ".join(f"{s}: {', '.join(map(str, sorted(episodes[s])))}" for s in order) or "(no segment)"


def _listed(what: str, items: list[Any], limit: int) -> list[str]:
    out = [f"  {what}: {_describe(x)}" for x in items[:limit]]
    if len(items) > limit:
        out.append(f"  ... and {len(items) - limit} more {what}")
    return out


def _describe(item: Any) -> str:
    """An edge or a rejected trajectory, as text, whatever shape the skeleton layer gives it."""
    if hasattr(item, "source") and hasattr(item, "symbol") and hasattr(item, "target"):
        return f"{item.source} --{item.symbol}--> {item.target}"
    if isinstance(item, tuple) and len(item) == 3 and all(isinstance(x, str) for x in item):
        return f"{item[0]} --{item[1]}--> {item[2]}"
    return str(item)


def _parse_preference(
    text: str, vocabulary: str, skeleton: Skeleton, notation: str, labels: list[str] | None = None
) -> tuple[Any, str]:
    """Parse ``text`` and decide whether it is over clusters or task labels (``labels``: known_labels)."""
    clusters = list(skeleton.alphabet.symbols)
    labels = known_labels(skeleton) if labels is None else labels
    if vocabulary == "clusters":
        propositions = clusters
    elif vocabulary == "labels":
        propositions = labels
    else:
        propositions = clusters + [lab for lab in labels if lab not in clusters]
    hint = (
        f"clusters: {', '.join(clusters)}; task labels: {', '.join(labels) or '(none: the skeleton has no labels)'}"
    )
    try:
        formula = parse(text, syntax=notation, alphabet=propositions)
    except UnknownPropositionError as e:
        if vocabulary == "labels" and labels:
            from .errors import GroundingError

            raise GroundingError(
                f"{e}; it is not a task label of this skeleton, so no cluster can ground it ({hint})",
                groundable=labels,
            ) from e
        raise PreferenceError(f"the preference names an unknown proposition: {e} ({hint})") from e
    except LTLfParseError as e:
        raise PreferenceError(
            f"the preference {text!r} is not a valid LTLf formula: {e}. Write it in the standard syntax "
            "(F, G, X, U, !, &, |, ->) or the VLM syntax (F_, G_, not_, _U_, _and_); for a natural-language "
            "preference pass vocabulary='natural' (CLI: --vocabulary natural) with a VLM endpoint"
        ) from e
    names = set(atoms(formula))
    if vocabulary != "auto":
        return formula, vocabulary
    in_clusters, in_labels = names & set(clusters), names & set(labels)
    if names and in_clusters == names and in_labels == names:
        raise PreferenceError(
            f"the propositions {sorted(names)} are both cluster names and task labels; pass vocabulary='clusters' "
            "or vocabulary='labels' to say which"
        )
    if in_clusters == names:
        return formula, "clusters"
    if in_labels == names:
        return formula, "labels"
    raise PreferenceError(
        f"the preference mixes clusters {sorted(in_clusters - in_labels)} and task labels "
        f"{sorted(in_labels - in_clusters)}; write it over one of the two ({hint})"
    )


def _pending_preferences(skeleton: Skeleton) -> list[dict[str, Any]]:
    """The steering records of ``skeleton`` that left it unchanged since the last steering that changed it.

    A preference every representative trajectory satisfies returns the skeleton unchanged (so the actions stay the
    base policy's), which means the skeleton does not encode it. A later steering's product then no longer carries
    it: compositional replay could stitch plans that break it, and joined trajectories can too. So a later
    steering conjoins the pending preferences with its own: steering by phi, then by psi, is steering by
    ``phi & psi``, whether or not phi changed the skeleton.
    """
    history = skeleton.meta.get("steering")
    records = [r for r in history if isinstance(r, dict)] if isinstance(history, list) else []
    # The trailing run of unconstrained records: a steering that changed the skeleton encodes all before it.
    pending = list(itertools.takewhile(lambda r: r.get("unconstrained"), reversed(records)))
    return pending[::-1]


def _carry_error(record: dict[str, Any], resolved: str) -> SteeringError:
    return SteeringError(
        f"this skeleton was steered by {record.get('preference')!r} (read as {record.get('syntax')}), which every "
        "representative trajectory satisfies, so the skeleton does not encode it and a later steering must conjoin it; "
        f"it cannot be conjoined with a preference read as {resolved}. Steer the base policy (policy.unsteer()) by "
        "the conjunction of both preferences, written over one vocabulary"
    )


def _conjoin_pending(
    formula: Formula, resolved: str, pending: list[dict[str, Any]], skeleton: Skeleton, labels: list[str]
) -> tuple[Formula, list[str]]:
    """``formula`` conjoined with the pending preferences (same vocabulary), and their texts."""
    carried = []
    for record in pending:
        text = record.get("formula")
        if not isinstance(text, str):
            raise _carry_error(record, resolved)
        try:
            earlier, _ = _parse_preference(text, resolved, skeleton, "standard", labels)
        except SteeringError as e:  # PreferenceError, GroundingError: a name of the other vocabulary
            raise _carry_error(record, resolved) from e
        if record.get("syntax") != resolved and atoms(earlier):  # "true" is the same in every vocabulary
            raise _carry_error(record, resolved)
        formula = And(earlier, formula)
        carried.append(text)
    return formula, carried


@contextlib.contextmanager
def _gc_paused() -> Iterator[None]:
    """Pause the cyclic garbage collector (restoring its state after).

    Steering builds many small lists (a refined alphabet copies every stored feature row);
    in a process that has loaded torch and LeRobot those allocations trigger full collections
    over millions of objects, which cost 150-400 ms each and dominated steering latency.
    Steering creates no reference cycles worth collecting mid-call, so pausing is safe.
    """
    enabled = gc.isenabled()
    gc.disable()
    try:
        yield
    finally:
        if enabled:
            gc.enable()


def steer_skeleton(
    skeleton: Skeleton,
    preference: str | Formula,
    options: SteerOptions | None = None,
    *,
    translator: Any = None,
    **overrides: Any,
) -> SteerResult:
    """Steer ``skeleton`` by ``preference``; the given skeleton is never modified.

    Args:
        skeleton: the base skeleton.
        preference: LTLf over clusters or task labels (either surface syntax, or a logic AST),
            or natural language (``vocabulary="natural"``).
        options: the steering settings (``SteerOptions``; its fields say what each does). With
            ``vocabulary="auto"`` a preference is read as clusters or labels from its atoms, and as
            natural language only when a translator (or ``options.vlm``) is given and the text does
            not parse as a formula. The default DFA compiler is the built-in one-hot one: on the
            suite's grounded formulas it was about 10x faster than Spot with the same DFAs.
        translator: a ``VLMTranslator`` for natural language (default: one built from ``options.vlm``
            and the environment variables, see ``VLMTranslator``).
        overrides: keyword overrides of ``options``' fields (``replay="compositional"``, ...); an
            unknown name raises ``TypeError``.

    Raises:
        PreferenceError, GroundingError, TranslatorError, SteeringError: see ``errors.py``; a
        compositional preference no plan with valid junctions satisfies raises ``SteeringError``.
        ValueError: an option has a value outside its range.
    """
    options = steer_options(options, **overrides)
    with _gc_paused():
        return _steer_skeleton(skeleton, preference, options, translator)


def _steer_skeleton(
    skeleton: Skeleton, preference: str | Formula, options: SteerOptions, translator: Any
) -> SteerResult:
    vocabulary, notation = options.vocabulary, options.notation  # "auto" may resolve to "natural" below
    if isinstance(preference, Formula):  # an AST is printed and read back like any formula text
        preference = to_string(preference)
    if not isinstance(preference, str) or not preference.strip():
        raise PreferenceError(f"the preference must be a non-empty string or a formula, got {preference!r}")
    timings: dict[str, float] = {}
    t0 = time.perf_counter()
    grounding = None
    translation = None
    base = skeleton
    if vocabulary == "auto" and (translator is not None or options.vlm is not None):
        # A VLM was offered: text that is no formula is read as natural language.
        try:
            _parse_preference(preference, vocabulary, skeleton, notation)
        except PreferenceError as e:
            if isinstance(e.__cause__, LTLfParseError):
                vocabulary = "natural"
    pending = _pending_preferences(skeleton)
    carried: list[str] = []
    parsed_text: str | None = None  # the preference over labels or clusters (standard syntax), before grounding
    if vocabulary == "natural":
        if pending:  # the pending texts are over labels or clusters, the translation's formula over clusters
            raise _carry_error(pending[0], "natural")
        if translator is None:
            from .translator import VLMTranslator

            # From ``options.vlm`` and the environment; raises TranslatorError if no endpoint is configured.
            translator = VLMTranslator(options.vlm)
        translation = translator.translate(preference, skeleton)
        formula, base, resolved = translation.formula, translation.skeleton, "natural"
        timings["translate"] = 1e3 * (time.perf_counter() - t0)
    else:
        labels = known_labels(skeleton)
        formula, resolved = _parse_preference(preference, vocabulary, skeleton, notation, labels)
        parsed_text = to_string(formula)
        if pending:
            formula, carried = _conjoin_pending(formula, resolved, pending, skeleton, labels)
        timings["parse"] = 1e3 * (time.perf_counter() - t0)
        if resolved == "labels":
            t1 = time.perf_counter()
            formula, base, grounding = ground_labels(
                formula, skeleton, threshold=options.threshold, max_refinements=options.max_refinements,
                labels_known=labels,
            )
            timings["ground"] = 1e3 * (time.perf_counter() - t1)
    t1 = time.perf_counter()
    # Every symbol of the alphabet (a formula may name a cluster without a PMM edge) and of the PMM.
    letters = list(base.alphabet.symbols) + [s for s in base.pmm.alphabet if s not in set(base.alphabet.symbols)]
    try:
        dfa = compile_dfa(formula, letters, backend=options.backend)
    except (LTLfParseError, UnknownPropositionError) as e:
        raise PreferenceError(f"the formula {to_string(formula)!r} cannot be compiled over {letters}: {e}") from e
    timings["dfa"] = 1e3 * (time.perf_counter() - t1)
    t1 = time.perf_counter()
    try:
        if options.replay == "none":
            result = product_without_replay(base, dfa)
        else:
            junction = DEFAULT_JUNCTION_THRESHOLD if options.junction_threshold is None else options.junction_threshold
            modes = ["strict", "compositional"] if options.replay == "auto" else [options.replay]
            for i, mode in enumerate(modes):
                try:
                    result = replay_skeleton(base, dfa, mode=mode, join=options.join, junction_threshold=junction)
                    break
                except SteeringError:
                    if i == len(modes) - 1:  # "auto": strict kept no demonstration; compositional's error says why
                        raise
    except SkeletonError as e:
        # A skeleton the product cannot read (e.g. a symbol missing from the DFA's alphabet).
        raise SteeringError(f"the skeleton cannot be steered by {to_string(formula)!r}: {e}") from e
    except SteeringError as e:
        if resolved == "clusters":
            raise
        # The replay's message shows the formula over clusters; say which preference it came from.
        raise SteeringError(
            f"steering by {preference!r} (read as {resolved}) failed: {e}", getattr(e, "rejections", None)
        ) from e
    if result.unconstrained and base is not skeleton:
        # Every demonstration satisfies the preference: the refinement made to ground it changes what the
        # tracker reads and the lists the controller attends over, so the policy keeps its own skeleton.
        result = unconstrained_result(skeleton, dfa, result.mode, result.accepted, result.rejected,
                                      result.product_states, result.product_edges)
        note = ("every representative trajectory satisfies the preference, so the clusters split to ground it "
                "are not used: the steered skeleton is the base skeleton unchanged")
        if grounding is not None:
            grounding.notes.append(note)
        base = skeleton
    timings["product+replay"] = 1e3 * (time.perf_counter() - t1)
    steered = result.skeleton
    if steered is base or steered is skeleton:
        raise SteeringError("internal error: the skeleton layer returned the base skeleton object itself")
    # Provenance: the skeleton layer appended a record of this steering to the (fresh, deep-copied)
    # meta of the steered skeleton; add what only this layer knows.
    history = steered.meta.get("steering")
    if isinstance(history, list) and history and isinstance(history[-1], dict):
        history[-1].update(preference=preference, syntax=resolved, formula=parsed_text,
                           formula_over_clusters=to_string(formula), carried=carried)
    timings["total"] = 1e3 * (time.perf_counter() - t0)
    return SteerResult(skeleton=steered, formula=formula, formula_text=to_string(formula), dfa=dfa,
                       replay_result=result, syntax=resolved, base_skeleton=base, input_skeleton=skeleton,
                       grounding=grounding, translation=translation, timings=timings, carried=carried)


def base_skeleton_of(policy: Any) -> Skeleton:
    """The skeleton a policy runs on (its ``skeleton`` attribute, else parsed from ``config.skeleton``).

    Steering never mutates it, so the policy's own object is used without a copy.
    """
    sk = getattr(policy, "skeleton", None)
    if isinstance(sk, Skeleton):
        return sk
    config = getattr(policy, "config", None)
    kind = getattr(config, "type", None)
    if config is not None and kind not in (None, "restruct"):
        raise SteeringError(
            f"a {kind!r} policy cannot be steered: it has no skeleton (ReStruct steers restruct policies, whose "
            "checkpoint carries the task structure); train one with lerobot-train --policy.type=restruct"
        )
    data = getattr(config, "skeleton", None)
    if data is None:
        raise SteeringError(
            "the policy has no skeleton (config.skeleton is empty); train it or load a checkpoint first"
        )
    return Skeleton.from_json(data)


def steer_policy_with_result(
    policy: Any, preference: str | Formula, options: SteerOptions | None = None, *, translator: Any = None,
    **overrides: Any,
) -> tuple[Any, SteerResult]:
    """``steer_policy`` that also returns the ``SteerResult`` (for the CLI and reports)."""
    options = steer_options(options, **overrides)
    config_threshold = getattr(getattr(policy, "config", None), "junction_threshold", None)
    if options.junction_threshold is None and config_threshold is not None:
        options = options.replace(junction_threshold=config_threshold)  # the policy's, unless the caller sets one
    with _gc_paused():  # with_skeleton serialises the skeleton: as allocation-heavy as steering
        result = _steer_skeleton(base_skeleton_of(policy), preference, options, translator)
        # Everything is computed; only now build the new policy (atomicity: nothing above touched the base).
        # with_skeleton deep-copies the config and the parameters and records the base for unsteer().
        try:
            steered = policy.with_skeleton(result.skeleton)
        except SkeletonError as e:
            raise SteeringError(f"the steered skeleton does not fit the policy: {e}") from e
    if steered is policy or steered.config is policy.config or steered.config.skeleton is policy.config.skeleton:
        raise SteeringError("internal error: with_skeleton must return a new policy with its own config")
    steered._steer_result = result  # read as the policy's steer_result property
    return steered, result


def steer_policy(
    policy: Any, preference: str | Formula, options: SteerOptions | None = None, *, translator: Any = None,
    **overrides: Any,
) -> Any:
    """A steered copy of ``policy``: bit-identical weights, the steered skeleton.

    ``options`` and keyword ``overrides`` are those of ``steer_skeleton``. The base policy is unchanged,
    on success and on every error; ``steered.unsteer()`` returns the original policy and
    ``steered.steer_result`` what steering computed.
    """
    return steer_policy_with_result(policy, preference, options, translator=translator, **overrides)[0]
