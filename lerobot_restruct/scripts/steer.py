"""``lerobot-restruct steer``: steer a trained ReStruct checkpoint and save the steered checkpoint.

The output folder is a complete LeRobot ``pretrained_model`` folder (config.json with the
steered skeleton, the unchanged weights, the processor files copied from the input), so
``lerobot-eval --policy.path=O`` and ``lerobot-restruct eval`` load it like any other. It
is written into a temporary sibling folder and renamed into place at the end, so a
failure leaves nothing half-written.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import shutil
import sys
import typing
from pathlib import Path
from typing import Any

from lerobot_restruct.cli_checks import (
    UsageError,
    check_checkpoint,
    check_new_folder,
    float_in,
    int_at_least,
    temp_sibling,
)
from lerobot_restruct.literals import literal_values
from lerobot_restruct.steering.errors import SteeringError
from lerobot_restruct.steering.options import SteerOptions, VLMConfig

EXAMPLES = """\
examples:
  # LTLf over task labels (grounded to clusters through the checkpoint's label table)
  lerobot-restruct steer --policy.path=outputs/train/stack/checkpoints/last/pretrained_model \\
      --preference="F(red_on_green)" --output_dir=outputs/steered/red_on_green

  # a named preference of a suite task (its formula over the task's labels); --env.type is the same flag
  lerobot-restruct steer --policy.path=P --task=seq_push --preference=phi1 --replay compositional --output_dir=O

  # LTLf over clusters, in the paper's VLM syntax, without replay (the "w/o Replay" ablation)
  lerobot-restruct steer --policy.path=P --preference="G_not_c3" --vocabulary clusters --replay none --output_dir=O

  # natural language, through an OpenAI-compatible VLM endpoint
  lerobot-restruct steer --policy.path=P --preference="stack the red cube first" --vocabulary natural \\
      --vlm.base_url=http://localhost:8000/v1 --vlm.model=qwen2.5-vl --output_dir=O

The VLM endpoint, model and key may also come from RESTRUCT_VLM_BASE_URL (or OPENAI_BASE_URL),
RESTRUCT_VLM_MODEL and RESTRUCT_VLM_API_KEY (or OPENAI_API_KEY).
"""

PROCESSOR_PREFIXES = ("policy_preprocessor", "policy_postprocessor")
DEFAULTS = SteerOptions()
VLM_DEFAULTS = VLMConfig()


class DeprecatedAlias(argparse.Action):
    """An old flag name: stores into the new flag's value and prints a one-line note saying the new name."""

    def __init__(self, option_strings: list[str], dest: str, new_flag: str, **kwargs: Any) -> None:
        super().__init__(option_strings, dest, **kwargs)
        self.new_flag = new_flag

    def __call__(self, parser: argparse.ArgumentParser, namespace: argparse.Namespace, values: Any,
                 option_string: str | None = None) -> None:
        print(f"note: {option_string} is deprecated; it is now {self.new_flag}", file=sys.stderr)
        setattr(namespace, self.dest, values)


def _choices(option: str) -> tuple[str, ...]:
    """The allowed values of a ``Literal``-typed ``SteerOptions`` field, for its flag's ``choices``."""
    return literal_values(typing.get_type_hints(SteerOptions)[option])


def build_parser() -> argparse.ArgumentParser:
    """The argument parser (LeRobot-style dotted flags: ``--policy.path=P``)."""
    p = argparse.ArgumentParser(
        prog="lerobot-restruct steer",
        description="Steer a trained ReStruct policy with a preference (LTLf over clusters or task labels, "
        "or natural language through a VLM) and save the steered checkpoint, with pictures of the base "
        "skeleton, the DFA and the steered skeleton.",
        epilog=EXAMPLES,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--policy.path", dest="policy_path", required=True, help="checkpoint folder (pretrained_model)")
    p.add_argument("--preference", required=True, help="the preference (formula or natural language)")
    p.add_argument("--output_dir", required=True, help="new folder for the steered checkpoint (must not exist "
                   "or be empty)")
    vocabulary, notation = _choices("vocabulary"), _choices("notation")
    p.add_argument("--vocabulary", default=DEFAULTS.vocabulary, choices=vocabulary,
                   help="what the preference's propositions are (auto: clusters or task labels, from the formula)")
    p.add_argument("--syntax", dest="vocabulary", action=DeprecatedAlias, new_flag="--vocabulary", choices=vocabulary,
                   help="deprecated name of --vocabulary")
    p.add_argument("--notation", default=DEFAULTS.notation, choices=notation,
                   help="surface syntax of a formula (standard: F G X U ! & |; vlm: F_ G_ not_ _U_ _and_)")
    p.add_argument("--ltl_syntax", dest="notation", action=DeprecatedAlias, new_flag="--notation", choices=notation,
                   help="deprecated name of --notation")
    p.add_argument("--replay", default=DEFAULTS.replay, choices=_choices("replay"),
                   help="replay mode; 'auto': strict when a demonstration satisfies the preference whole, else "
                   "compositional (the summary says which ran); 'none' keeps the base action lists (the paper's "
                   "w/o Replay ablation)")
    p.add_argument("--join", default=DEFAULTS.join, choices=_choices("join"),
                   help="compositional replay: join segments at shared skeleton states, at shared observation "
                   "phases, or auto (states if that stitches a plan, else phases)")
    p.add_argument("--backend", default=DEFAULTS.backend, choices=_choices("backend"),
                   help="DFA compiler (builtin: the one-hot progression compiler; auto: Spot when installed)")
    p.add_argument("--threshold", type=float_in(0.0, 1.0, low_open=True), default=DEFAULTS.threshold,
                   help="label grounding majority threshold in (0, 1]")
    p.add_argument("--junction_threshold", type=float_in(0.0, low_open=True), default=None,
                   help="compositional replay: two demonstrated segments join only where their normalised features are "
                        "within this distance (and the gripper state matches); default: the checkpoint's "
                        "junction_threshold; inf joins by skeleton state alone")
    p.add_argument("--max_refinements", type=int_at_least(0), default=DEFAULTS.max_refinements,
                   help="label grounding: at most this many extra cluster splits to agree with the labels on the demos")
    p.add_argument("--vlm.base_url", dest="vlm_base_url", default=None, help="OpenAI-compatible endpoint")
    p.add_argument("--vlm.model", dest="vlm_model", default=None, help="VLM model name")
    p.add_argument("--vlm.api_key", dest="vlm_api_key", default=None, help="VLM API key")
    p.add_argument("--vlm.timeout", dest="vlm_timeout", type=float_in(0.0, low_open=True),
                   default=VLM_DEFAULTS.timeout, help="seconds per request")
    p.add_argument("--vlm.max_retries", dest="vlm_max_retries", type=int_at_least(0),
                   default=VLM_DEFAULTS.max_retries, help="retries after an invalid answer or failed request")
    p.add_argument("--vlm.images_per_cluster", dest="vlm_images", type=int_at_least(1),
                   default=VLM_DEFAULTS.images_per_cluster, help="representative images per cluster")
    p.add_argument("--vlm.refinement_rounds", dest="vlm_rounds", type=int_at_least(1),
                   default=VLM_DEFAULTS.refinement_rounds,
                   help="ask the refinement question again on the refined skeleton, up to this many times, until the "
                   "VLM answers NO (1: the paper's single question; a preference over several never-shown labels, "
                   "such as can_sorting phi1, needs several splits)")
    p.add_argument("--vlm.dataset_root", dest="vlm_dataset_root", default=None,
                   help="dataset folder to load representative images from (default: the skeleton's provenance)")
    p.add_argument("--task", "--env.type", dest="env_type", default=None,
                   help="a suite task (stack_cube, peg_insert, ...), as in `lerobot-restruct eval --task`: lets "
                   "--preference name one of its preferences (phi1, phi2, ...), read as its formula over the task's "
                   "labels; its description is the VLM's task text unless --task_description is given")
    p.add_argument("--task_description", default=None,
                   help="task text for the VLM prompts (default: the --task's description, else the skeleton's)")
    p.add_argument("--no_pictures", action="store_true", help="do not write the PNG pictures")
    return p


def _check_output_dir(out: Path) -> None:
    check_new_folder(out, "--output_dir")  # not there or empty, and its folder writable


def _check_restruct(src: Path) -> None:
    """Only a restruct checkpoint has a skeleton to steer (an ACT or Diffusion one is refused by name)."""
    if not (src / "config.json").is_file():
        return  # a hub id: the loader says what it finds
    kind = json.loads((src / "config.json").read_text()).get("type")
    if kind != "restruct":
        raise UsageError(f"--policy.path={src} is a {kind!r} checkpoint, which has no skeleton to steer; steer a "
                         "restruct checkpoint (lerobot-train --policy.type=restruct)")


def copy_processor_files(src: Path, dst: Path) -> list[str]:
    """Copy the processor pipelines (``policy_preprocessor*.json`` and their ``.safetensors``) from ``src``."""
    copied = []
    for f in sorted(src.iterdir()):
        if f.is_file() and f.name.startswith(PROCESSOR_PREFIXES) and not (dst / f.name).exists():
            shutil.copy2(f, dst / f.name)
            copied.append(f.name)
    return copied


def write_pictures(result: Any, out: Path) -> list[str]:
    """``base_skeleton.png``, ``dfa.png``, ``steered_skeleton.png`` into ``out`` (and ``refined_skeleton.png``).

    Without Graphviz the DOT sources are written instead (with a warning): the checkpoint
    itself does not depend on the pictures.
    """
    from lerobot_restruct.skeleton import GraphvizError, dfa_picture, pmm_to_dot, skeleton_picture

    title = result.formula_text
    original = result.input_skeleton or result.base_skeleton
    jobs = [
        ("base_skeleton.png", lambda p: skeleton_picture(original, p, title="base skeleton")),
        ("dfa.png", lambda p: dfa_picture(result.dfa, p)),
        ("steered_skeleton.png", lambda p: skeleton_picture(result.skeleton, p, title=f"steered: {title}")),
    ]
    if result.base_skeleton is not original:  # a cluster was split: show the refined base too
        jobs.insert(1, ("refined_skeleton.png", lambda p: skeleton_picture(result.base_skeleton, p,
                                                                           title="base skeleton, refined")))
    written: list[str] = []
    try:
        for name, draw in jobs:
            draw(out / name)
            written.append(name)
    except GraphvizError as e:
        print(f"warning: pictures not drawn ({e}); writing the DOT sources instead", file=sys.stderr)
        for name in written:
            (out / name).unlink(missing_ok=True)
        written = []
        for name, sk in (("base_skeleton", original), ("steered_skeleton", result.skeleton)):
            (out / f"{name}.dot").write_text(pmm_to_dot(sk.pmm, sk.alphabet, sk.label_table))
            written.append(f"{name}.dot")
        (out / "dfa.dot").write_text(result.dfa.to_dot())
        written.append("dfa.dot")
    return written


def steer_options_from_args(args: argparse.Namespace) -> SteerOptions:
    """The command's flags as ``SteerOptions``; the VLM settings only where natural language may be read."""
    vlm = None
    if args.vocabulary == "natural" or (args.vocabulary == "auto" and args.vlm_base_url):
        vlm = VLMConfig(
            base_url=args.vlm_base_url, model=args.vlm_model, api_key=args.vlm_api_key, timeout=args.vlm_timeout,
            max_retries=args.vlm_max_retries, images_per_cluster=args.vlm_images, refinement_rounds=args.vlm_rounds,
            task=args.task_description or _task_text(args.env_type), dataset_root=args.vlm_dataset_root,
        )
    return SteerOptions(
        vocabulary=args.vocabulary, notation=args.notation, replay=args.replay, join=args.join, backend=args.backend,
        threshold=args.threshold, max_refinements=args.max_refinements, junction_threshold=args.junction_threshold,
        vlm=vlm,
    )


def _task_text(env_type: str | None) -> str | None:
    if env_type is None:
        return None
    from lerobot_restruct.envs import get_task

    return get_task(env_type).description


def resolve_named_preference(args: argparse.Namespace) -> None:
    """With ``--task`` (``--env.type``), replace a named preference (``phi1``) by its formula over the task's labels.

    A ``phiN`` that is not one of the task's named preferences is refused with the list of those that are.
    """
    if not args.preference.strip():
        raise UsageError("--preference is empty; give a formula (F(red_on_green)), a named preference with --task "
                         "(phi1), or a sentence with --vocabulary natural")
    if args.env_type is None:
        if re.fullmatch(r"phi\d+", args.preference):
            raise UsageError(f"--preference={args.preference} looks like a named preference, but no --task says "
                             f"whose; add --task=TASK (e.g. --task=stack_cube)")
        return
    from lerobot_restruct.envs import get_task

    try:
        task = get_task(args.env_type)
    except (KeyError, ValueError) as e:
        why = e.args[0] if isinstance(e, KeyError) and e.args else e
        raise SteeringError(f"--task={args.env_type!r} is not a task of the suite: {why}. --task names the suite task "
                            "(as in lerobot-restruct eval); the VLM's task text is --task_description") from None
    prefs = getattr(task, "preferences", {}) or {}
    if args.preference not in prefs and re.fullmatch(r"phi\d+", args.preference) \
            and args.preference not in task.labels:
        named = "; ".join(f"{k}: {v.formula}" for k, v in sorted(prefs.items())) or "(none)"
        raise UsageError(f"--preference={args.preference} is not a named preference of {task.name}; its named "
                         f"preferences are {named}")
    if args.preference in prefs:
        args.preference = prefs[args.preference].formula
        if args.vocabulary == "auto":
            args.vocabulary = "labels"
        print(f"preference read as {args.env_type}'s named preference: {args.preference}")


def run(args: argparse.Namespace) -> int:
    """Steer and save; raises ``SteeringError`` (or ``OSError``) on failure, having written nothing."""
    check_checkpoint(args.policy_path)
    _check_restruct(Path(args.policy_path))
    out = Path(args.output_dir)
    _check_output_dir(out)
    resolve_named_preference(args)
    src = Path(args.policy_path)
    options = steer_options_from_args(args)
    from lerobot_restruct.modeling_restruct import RestructPolicy
    from lerobot_restruct.steering.pipeline import steer_policy_with_result

    policy = RestructPolicy.from_pretrained(str(src))
    steered, result = steer_policy_with_result(policy, args.preference, options)
    print(result.summary())
    tmp = temp_sibling(out)  # .NAME.tmp-PID: a later run removes it if this one is killed
    try:
        steered.save_pretrained(str(tmp))
        copied = copy_processor_files(src, tmp) if src.is_dir() else []
        if not src.is_dir():
            print(f"warning: {src} is not a local folder; processor files were not copied", file=sys.stderr)
        record = {
            "preference": args.preference,
            "syntax": result.syntax,
            "formula": result.formula_text,
            "replay": args.replay,
            "join": args.join,
            "dfa": result.dfa.to_json(),
            "grounding": None if result.grounding is None else result.grounding.to_json(),
            "vlm_formula": None if result.translation is None else result.translation.formula_text,
            "timings_ms": result.timings,
            "base_policy": str(src),
        }
        (tmp / "steering.json").write_text(json.dumps(record, indent=2))
        pictures = [] if args.no_pictures else write_pictures(result, tmp)
        if out.exists():
            out.rmdir()  # checked empty above
        os.replace(tmp, out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    print(f"processor files copied: {', '.join(copied) or '(none found)'}")
    if pictures:
        print(f"pictures: {', '.join(str(out / p) for p in pictures)}")
    print(f"steered checkpoint saved to {out}")
    return 0


def main(argv: list[str] | None = None) -> int:
    """Entry point of ``lerobot-restruct steer``; returns the exit status (0 ok, 1 steering failed, 2 usage)."""
    args = build_parser().parse_args(argv)
    try:
        return run(args)
    except UsageError as e:
        print(f"lerobot-restruct steer: error: {e}", file=sys.stderr)
        return 2
    except SteeringError as e:
        print(f"lerobot-restruct steer: error: {e}", file=sys.stderr)
        return 1
    except (OSError, ValueError) as e:
        print(f"lerobot-restruct steer: error: {type(e).__name__}: {e}", file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())
