"""``lerobot-restruct extract``: extract a skeleton (PMM) from a LeRobotDataset and save it as JSON.

    lerobot-restruct extract --dataset.root=DIR [--dataset.repo_id=ID] --output=skeleton.json
        [--picture=skeleton.png] [--seed=0] [--episodes=0,1,2] [--extraction.<group>.<field>=VALUE ...]

Every ``ExtractionConfig`` setting can be set as ``--extraction.<field>`` or ``--extraction.<group>.<field>``
(``--extraction.alphabet.noise_frames=nearest``); the old flat names (``--extraction.noise_frames``) still work.
"""

from __future__ import annotations

import argparse
import json
import sys
import typing
from dataclasses import is_dataclass
from pathlib import Path
from typing import Any, Literal

from lerobot_restruct.cli_checks import parse_bool
from lerobot_restruct.skeleton.extract.config import FLAT_KEYS, ExtractionConfig, settings
from lerobot_restruct.skeleton.pmm import SkeletonError


def _seed(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None
    if value < 0:
        raise argparse.ArgumentTypeError(f"must be >= 0 (numpy and torch take no negative seed), got {value}")
    return value


def _episodes(text: str | None) -> list[int] | None:
    """``--episodes``: comma-separated distinct episode indices >= 0, or ``None`` (all)."""
    if text is None:
        return None
    try:
        eps = [int(x) for x in text.split(",") if x.strip()]
    except ValueError:
        raise ValueError(f"--episodes must be comma-separated episode indices (e.g. 0,1,2), got {text!r}") from None
    if not eps or min(eps) < 0 or len(set(eps)) != len(eps):
        raise ValueError(f"--episodes must name distinct episode indices >= 0 (e.g. 0,1,2), got {text!r}; leave it "
                         "out to use every episode")
    return eps


def _check_dataset(root: str) -> None:
    """``--dataset.root`` must be a LeRobotDataset folder with a readable ``meta/info.json``."""
    path = Path(root).expanduser()
    info = path / "meta" / "info.json"
    if not path.is_dir():
        raise ValueError(f"--dataset.root={root}: no such folder; give a LeRobotDataset folder (make one with "
                         "`lerobot-restruct generate`)")
    if not info.is_file():
        raise ValueError(f"--dataset.root={root} is not a LeRobotDataset (no meta/info.json); give the dataset's "
                         "root folder")
    try:
        json.loads(info.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise ValueError(f"{info} is not valid JSON ({e}); the dataset is damaged (a truncated copy?): copy or "
                         "generate it again") from None


def build_parser() -> argparse.ArgumentParser:
    """The argument parser, with one ``--extraction.<field>`` option per config field."""
    p = argparse.ArgumentParser(
        prog="lerobot-restruct extract",
        description="Extract an ENAP-style skeleton (PMM, alphabet, representative trajectories) from a dataset.",
        epilog=(
            "examples:\n"
            "  lerobot-restruct extract --dataset.root=data/stack_cube --output=skeleton.json --picture=skeleton.png\n"
            "  lerobot-restruct extract --dataset.root=data/stack_cube --output=sk.json --seed=1 \\\n"
            "      --extraction.representatives.fraction=0.2"
        ),
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--dataset.root", dest="root", required=True, help="LeRobotDataset v3 folder")
    p.add_argument("--dataset.repo_id", dest="repo_id", default=None, help="repo id recorded in the skeleton")
    p.add_argument("--output", required=True, help="skeleton JSON file to write")
    p.add_argument("--picture", default=None, help="also draw the PMM with its cluster table (.png/.svg/.pdf)")
    p.add_argument("--seed", type=_seed, default=None, help="seed >= 0 (same as --extraction.seed)")
    p.add_argument("--episodes", default=None, help="comma-separated episode indices (default all)")
    p.add_argument("--no-progress", action="store_true", help="hide progress bars")
    settings = _setting_types(ExtractionConfig)
    aliases = {f"{group}.{name}": old for old, (group, name) in FLAT_KEYS.items()}
    for name, kind in settings.items():
        parse = {bool: parse_bool, int: int, float: float, str: str}[kind]
        flags = [f"--extraction.{name}"] + ([f"--extraction.{aliases[name]}"] if name in aliases else [])
        p.add_argument(*flags, dest=f"x_{name}", type=parse, default=None, help=argparse.SUPPRESS)
    return p


def _setting_types(cls: type, prefix: str = "") -> dict[str, type]:
    """``{dotted name: bool | int | float | str}`` of every leaf setting (``seed``, ``alphabet.noise_frames``)."""
    hints = typing.get_type_hints(cls)
    out: dict[str, type] = {}
    for f in settings(cls):  # not the hidden old flat names: their aliases are added by build_parser
        hint = hints[f.name]
        if is_dataclass(hint):
            out.update(_setting_types(hint, f"{prefix}{f.name}."))  # type: ignore[arg-type]
        else:
            out[f"{prefix}{f.name}"] = str if typing.get_origin(hint) is Literal else hint
    return out


def _nested(dotted: dict[str, Any]) -> dict[str, Any]:
    """``{"alphabet.noise_frames": v}`` as ``{"alphabet": {"noise_frames": v}}``."""
    out: dict[str, Any] = {}
    for key, value in dotted.items():
        *groups, name = key.split(".")
        node = out
        for group in groups:
            node = node.setdefault(group, {})
        node[name] = value
    return out


def main(argv: list[str] | None = None) -> int:
    """Run the command; returns the exit status."""
    args = build_parser().parse_args(argv)
    overrides = {k[2:]: v for k, v in vars(args).items() if k.startswith("x_") and v is not None}
    if args.seed is not None:
        overrides["seed"] = args.seed
    from lerobot_restruct.cli_checks import UsageError, check_new_file

    try:
        config = ExtractionConfig.from_dict(_nested(overrides))
        episodes = _episodes(args.episodes)
        _check_dataset(args.root)
        # Before the extraction (minutes): an existing file is never replaced, and a bad path fails now.
        output = check_new_file(args.output, "--output")
        if args.picture:
            check_new_file(args.picture, "--picture", make_parents=True)
    except (ValueError, UsageError) as e:
        print(f"lerobot-restruct extract: error: {e}", file=sys.stderr)
        return 2
    from lerobot_restruct.skeleton.extract.dataset import extract_from_dataset

    try:
        skeleton = extract_from_dataset(args.root, args.repo_id, config, episodes, progress=not args.no_progress)
    except SkeletonError as e:
        print(f"lerobot-restruct extract: {e}", file=sys.stderr)
        return 1
    except (FileNotFoundError, ValueError, KeyError) as e:  # the dataset lacks what the settings need
        print(f"lerobot-restruct extract: error: {e}", file=sys.stderr)
        return 2
    skeleton.save(output)
    print(skeleton.pmm)
    try:
        from lerobot_restruct.skeleton.draw import cluster_table

        print(cluster_table(skeleton))
    except ImportError:  # the picture module is optional at this layer
        pass
    counts = skeleton.meta.get("counts", {})
    print(
        f"{counts.get('episodes')} episodes, {counts.get('frames')} frames -> {counts.get('clusters')} clusters, "
        f"{len(skeleton.pmm.states)} states, {len(skeleton.pmm.edges)} edges; "
        f"{len(skeleton.trajectories)} representative trajectories; wrote {output}"
    )
    if args.picture:
        from lerobot_restruct.skeleton.draw import GraphvizError, skeleton_picture

        try:
            print(f"picture: {skeleton_picture(skeleton, args.picture)}")
        except GraphvizError as e:
            print(f"lerobot-restruct extract: could not draw the picture: {e}", file=sys.stderr)
            return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
