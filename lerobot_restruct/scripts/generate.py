"""``lerobot-restruct generate``: write scripted demonstrations of a task as a LeRobotDataset v3.

The dataset writer is ``lerobot_restruct.envs.generate`` (its docstring lists the dataset's features);
with ``--env metaworld`` it is ``lerobot_restruct.envs.metaworld`` (MetaWorld's scripted policies, recorded
through LeRobot's ``MetaworldEnv``). This module is the command's flags and checks.
"""

from __future__ import annotations

import argparse
import sys
import time

from lerobot_restruct.cli_checks import UsageError, check_new_folder, float_in, int_at_least
from lerobot_restruct.envs import metaworld as metaworld_gen
from lerobot_restruct.envs import metaworld_compat, metaworld_modes
from lerobot_restruct.envs.generate import DEFAULT_NOISE, generate_dataset
from lerobot_restruct.envs.registry import TASKS

ENVS = ("suite", "metaworld")


def _parse_modes(items: list[str] | None) -> list[str] | dict[str, float] | None:
    """``--modes``: ``None`` (every mode), a list of names, or names with weights (``NAME=W``)."""
    if not items:
        return None
    if any("=" in it for it in items):
        out: dict[str, float] = {}
        for it in items:
            name, sep, w = it.partition("=")
            try:
                out[name] = float(w) if sep else 1.0
            except ValueError as e:
                raise SystemExit(f"--modes: bad weight in {it!r}; use NAME or NAME=WEIGHT") from e
        return out
    return items


def main(argv: list[str] | None = None) -> int:
    """CLI: ``lerobot-restruct generate --task T --episodes N --root DIR [--seed S] [--pixels] [--modes ...]``."""
    p = argparse.ArgumentParser(
        prog="lerobot-restruct generate",
        description=__doc__.split("\n\n")[0],
        epilog=(
            "examples:\n"
            "  lerobot-restruct generate --task stack_cube --episodes 100 --root data/stack_cube --seed 0\n"
            "  lerobot-restruct generate --task peg_insert --episodes 50 --root data/peg_white --modes white_in\n"
            "  lerobot-restruct generate --task stack_cube --episodes 100 --root data/stack_mix \\\n"
            "      --modes red_on_green=0.8 green_on_red=0.2\n"
            "  lerobot-restruct generate --task cone_cover --episodes 50 --root data/cone_px --pixels\n"
            "  lerobot-restruct generate --task stack_cube --episodes 50 --root data/stack_vid --pixels --video\n"
            "  lerobot-restruct generate --env metaworld --task button-press-v3 --episodes 20 --root data/mw_button\n"
            "  lerobot-restruct generate --env metaworld --task button-press-v3 --episodes 40 --root data/mw_sides \\\n"
            "      --modes left right"
        ),
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument(
        "--env",
        choices=ENVS,
        default="suite",
        help="suite: this package's tasks (default); metaworld: LeRobot's MetaworldEnv with MetaWorld's scripted "
        "policies (always stores observation.image; needs the metaworld extra)",
    )
    p.add_argument(
        "--task", required=True, help=f"one of {sorted(TASKS)}; with --env metaworld a MetaWorld task (button-press-v3)"
    )
    p.add_argument("--episodes", type=int_at_least(1), required=True, help="number of successful demonstrations")
    p.add_argument("--root", required=True, help="dataset folder to create (must not exist or be empty)")
    p.add_argument("--seed", type=int_at_least(0), default=0)
    p.add_argument("--pixels", action="store_true", help="also store camera images (observation.image)")
    p.add_argument("--image-size", type=int_at_least(8), nargs=2, default=(96, 96), metavar=("H", "W"))
    p.add_argument(
        "--video", action="store_true", help="store the camera as MP4 video (LeRobot's default); needs --pixels"
    )
    p.add_argument(
        "--modes",
        nargs="+",
        default=None,
        help="modes to demonstrate, equally often (NAME ...), or a weighted mix (NAME=W ...); with --env metaworld "
        "the two-moded tasks' left / right (the hand passes beside the object first; stores labels)",
    )
    p.add_argument(
        "--noise",
        type=float_in(0.0),
        default=None,
        help=f"expert action noise (std; default {DEFAULT_NOISE}, 0 with --env metaworld)",
    )
    p.add_argument("--repo-id", default=None, help="dataset repo id (default local/<task>, or local/metaworld_<task>)")
    args = p.parse_args(argv)
    if args.env == "metaworld":
        return _generate_metaworld(p, args)
    if args.task not in TASKS:
        print(f"lerobot-restruct generate: unknown task {args.task!r}; valid tasks: {sorted(TASKS)}", file=sys.stderr)
        return 2
    try:
        check_new_folder(args.root, "--root")
    except UsageError as e:
        print(f"lerobot-restruct generate: error: {e}", file=sys.stderr)
        return 2
    t0 = time.perf_counter()
    try:
        root = generate_dataset(
            args.task,
            args.episodes,
            args.root,
            seed=args.seed,
            pixels=args.pixels,
            modes=_parse_modes(args.modes),
            noise=DEFAULT_NOISE if args.noise is None else args.noise,
            repo_id=args.repo_id,
            image_size=tuple(args.image_size),
            video=args.video,
        )
    except (FileExistsError, ValueError, KeyError) as e:
        print(f"lerobot-restruct generate: {e}", file=sys.stderr)
        return 2
    except OSError as e:  # a full disk or a folder that became unwritable: nothing was kept
        print(f"lerobot-restruct generate: error: {e}; nothing was written", file=sys.stderr)
        return 1
    print(f"wrote {args.episodes} {args.task} demonstrations to {root} in {time.perf_counter() - t0:.1f} s")
    return 0


def _generate_metaworld(parser: argparse.ArgumentParser, args: argparse.Namespace) -> int:
    """``--env metaworld``: record MetaWorld's scripted policy through LeRobot's ``MetaworldEnv``."""
    # --pixels is implied (MetaworldEnv always has a camera); --video has no MetaWorld meaning here.
    if args.video:
        parser.error("--video is not supported with --env metaworld (the camera is stored in parquet)")
    modes = _parse_modes(args.modes)
    if isinstance(modes, dict):
        parser.error("--modes with weights is not supported with --env metaworld; give mode names (left right)")
    try:
        task = metaworld_gen.check_task(args.task)
        if modes is not None:
            metaworld_modes.check_modes(task, modes)
        check_new_folder(args.root, "--root")
    except ModuleNotFoundError as e:
        print(f"lerobot-restruct generate: {e}", file=sys.stderr)
        return 2
    except (ValueError, UsageError) as e:
        print(f"lerobot-restruct generate: error: {e}", file=sys.stderr)
        return 2
    t0 = time.perf_counter()
    try:
        root = metaworld_gen.generate_dataset(
            task,
            args.episodes,
            args.root,
            seed=args.seed,
            image_size=tuple(args.image_size),
            noise=0.0 if args.noise is None else args.noise,
            repo_id=args.repo_id,
            modes=modes,
        )
    except (FileExistsError, ValueError, RuntimeError) as e:
        print(f"lerobot-restruct generate: {e}", file=sys.stderr)
        return 2
    except OSError as e:
        print(f"lerobot-restruct generate: error: {e}; nothing was written", file=sys.stderr)
        return 1
    print(f"wrote {args.episodes} metaworld {task} demonstrations to {root} in {time.perf_counter() - t0:.1f} s")
    if not metaworld_compat.shadows_enabled():
        print(
            f"rendered without shadows ({metaworld_compat.SHADOWS_ENV}=off): evaluate with the same setting, "
            f"e.g. {metaworld_compat.SHADOWS_ENV}=off lerobot-eval --env.type=metaworld ..."
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
