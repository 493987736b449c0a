"""``lerobot-restruct eval``: SR and SRP of a LeRobot policy checkpoint on a task of the suite.

The evaluation itself is ``lerobot_restruct.evaluate``; this module is the command's flags and checks.
"""

from __future__ import annotations

import argparse
import json
import sys

from lerobot_restruct.cli_checks import (
    UsageError,
    check_device,
    check_new_file,
    int_at_least,
    int_or_none_at_least,
    parse_bool,
    parse_seeds,
    write_text_atomic,
)
from lerobot_restruct.evaluate import EvalError, evaluate

EPILOG = """examples:
  lerobot-restruct eval --policy.path=outputs/train/stack/checkpoints/last/pretrained_model \\
      --task=stack_cube --episodes=50 --seeds=0,1,2 --output=base.json
  lerobot-restruct eval --policy.path=outputs/steered/red_on_top --task=stack_cube \\
      --preference=phi1 --episodes=50 --seeds=0,1,2 --output=phi1.json
  lerobot-restruct eval --policy.path=P --task=stack_cube --preference="F(red_on_green)"
"""


def build_parser() -> argparse.ArgumentParser:
    """The command's argument parser (with examples in its help)."""
    p = argparse.ArgumentParser(
        prog="lerobot-restruct eval",
        description="Evaluate SR and SRP of a LeRobot policy checkpoint on a task of the suite.",
        epilog=EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--policy.path", dest="policy_path", required=True, help="checkpoint folder or hub id")
    p.add_argument("--task", "--env.type", dest="task", required=True,
                   help="the suite task to run, e.g. stack_cube (--env.type is the same flag, as in lerobot-eval)")
    p.add_argument("--preference", default=None, help="a named preference (phi1), or an LTLf formula over labels")
    p.add_argument("--episodes", type=int_at_least(1), default=50, help="episodes per seed (default 50)")
    p.add_argument("--seeds", default="0,1,2",
                   help="comma-separated distinct seeds >= 0 (default 0,1,2); they fix the scenes and the policy's "
                   "sampling noise")
    p.add_argument("--batch_size", type=int_at_least(1), default=8, help="environments run side by side")
    p.add_argument("--device", default="cpu")
    p.add_argument("--output", default=None, help="write the result as JSON here (a new file)")
    p.add_argument("--strip", default=None, help="draw the first episode as a strip of frames (PNG) here (a new file)")
    p.add_argument("--policy.attention_commit", dest="attention_commit", default=None, type=parse_bool,
                   help="restruct only: true/false sets the inference-time attention_commit on the loaded checkpoint "
                   "(attend over one behaviour group's items; default: the checkpoint's setting)")
    p.add_argument("--policy.clamp_items", dest="clamp_items", default=argparse.SUPPRESS,
                   type=int_or_none_at_least(1),
                   help="restruct only: N (>= 1) clamps each action to the range of the N most attended items, none "
                   "to the whole list's (the inference-time clamp_items; default: the checkpoint's setting)")
    return p


def main(argv: list[str] | None = None) -> int:
    """The command-line entry point; returns the exit status (0 ok, 2 a bad request: nothing run or written)."""
    args = build_parser().parse_args(argv)
    try:
        # Every check before the evaluation: a result must not be lost to a bad --output at the end.
        seeds = parse_seeds(args.seeds)
        check_device(args.device)
        out = check_new_file(args.output, "--output", make_parents=True) if args.output is not None else None
        if args.strip is not None:
            check_new_file(args.strip, "--strip", make_parents=True)
        result = evaluate(args.policy_path, args.task, args.preference, args.episodes, seeds, args.batch_size,
                          args.device, strip_path=args.strip, attention_commit=args.attention_commit,
                          clamp_items=getattr(args, "clamp_items", "checkpoint"))
    except (EvalError, UsageError) as e:
        print(f"lerobot-restruct eval: error: {e}", file=sys.stderr)
        return 2
    print(result.summary())
    if out is not None:
        out.parent.mkdir(parents=True, exist_ok=True)
        write_text_atomic(out, json.dumps(result.to_json(), indent=2))
        print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
