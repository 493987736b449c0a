"""``lerobot-restruct benchmark``: the argument parser, its checks, and the entry point (the runner is
``lerobot_restruct.benchmark``; ``python -m lerobot_restruct.scripts.benchmark`` is the same command)."""

from __future__ import annotations

import argparse
import os
import shlex
import sys
from collections.abc import Sequence
from dataclasses import replace
from pathlib import Path

from lerobot_restruct.benchmark.common import default_machine, project_root
from lerobot_restruct.benchmark.layout import STAGES, Options
from lerobot_restruct.benchmark.runner import Benchmark
from lerobot_restruct.benchmark.suites import SUITES, rehearsal

EPILOG = """examples:
  lerobot-restruct benchmark --suite small --output_dir=outputs/benchmark/small      # 2 CPU cores, <= 60 min
  lerobot-restruct benchmark --suite small --tasks=stack_cube,peg_insert --output_dir=outputs/bench
  lerobot-restruct benchmark --suite full --device=cuda --jobs=4 --output_dir=outputs/benchmark/full
  lerobot-restruct benchmark --suite full --rehearse --output_dir=/tmp/rehearse   # every stage in minutes, CPU
  lerobot-restruct benchmark --suite micro --output_dir=/tmp/bench --benchmarks_md=none   # smoke test (CI)
  lerobot-restruct benchmark --suite small --output_dir=outputs/benchmark/small --fresh   # start over

Outputs: OUTPUT_DIR/results.json, OUTPUT_DIR/BENCHMARKS_<suite>.md, OUTPUT_DIR/pictures/*.png; for the
small and full suites also the section "## Suite benchmark (lerobot-restruct benchmark --suite <suite>)"
of the project's BENCHMARKS.md and the pictures under docs/images/benchmark/.
"""

# ACT and Diffusion at LeRobot's default sizes do not train in a CPU budget (ACT: 52M parameters and


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of ``lerobot-restruct benchmark``."""
    p = argparse.ArgumentParser(
        prog="lerobot-restruct benchmark",
        description="Benchmark ReStruct against LeRobot's ACT and Diffusion Policy (trained with lerobot-train on "
        "the same demonstrations), with the paper's tables, ablations, timings and pictures.",
        epilog=EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--suite", default="small", choices=sorted(SUITES), help="micro (CI), small (2 CPU cores, <= 60 "
                   "min, the default of BENCHMARKS.md) or full (GPU, images)")
    p.add_argument("--tasks", default=None, help="comma-separated subset of the suite's tasks")
    p.add_argument("--rehearse", action="store_true", help="run every stage and setting of the suite at the micro "
                   "suite's sizes (minutes on a CPU), to check that a long run gets through; writes no "
                   "BENCHMARKS.md section unless --benchmarks_md names a file")
    p.add_argument("--output_dir", required=True, help="where everything is written (reused on a rerun)")
    p.add_argument("--fresh", action="store_true", help="redo every stage instead of reusing finished outputs")
    p.add_argument("--jobs", type=int, default=None, help="trainings run side by side (default: 2 on CPU, 1 on GPU)")
    p.add_argument("--device", default="cpu", help="torch device for training and evaluation (cpu, cuda)")
    p.add_argument("--threads", type=int, default=1, help="torch threads per process (default 1)")
    p.add_argument("--launcher", default="fork", choices=["fork", "exec"],
                   help="fork: lerobot-train's main() in processes forked from a pre-imported server (default); "
                   "exec: the lerobot-train executable")
    p.add_argument("--stages", default=",".join(STAGES), help=f"comma-separated stages to run (default all: "
                   f"{','.join(STAGES)}); skipped ones are read from output_dir")
    p.add_argument("--redo", default="", help="comma-separated stages that ignore earlier outputs and run again "
                   "(e.g. steer,eval after the steering code changed); --fresh redoes every stage")
    p.add_argument("--machine", default=None, help="machine description for the report (default: '<n>-core CPU dev "
                   "box' [+ GPU name])")
    p.add_argument("--benchmarks_md", default="auto", help="markdown file whose suite section is replaced; auto: "
                   "the project's BENCHMARKS.md for small/full, none for micro; 'none' to skip")
    p.add_argument("--images_dir", default="auto", help="where the report's pictures are copied; auto: "
                   "docs/images/benchmark (small) or docs/images/benchmark/full, none for micro; 'none' to skip")
    return p


def options_from_args(args: argparse.Namespace, argv: Sequence[str]) -> Options:
    """Validate the parsed arguments into ``Options``; raises ``ValueError`` saying what is wrong."""
    from lerobot_restruct.envs import TASKS

    suite = SUITES[args.suite]
    if args.rehearse:
        if suite.name == "micro":
            raise ValueError("--rehearse shrinks a suite to the micro suite's sizes; the micro suite already has them")
        suite = rehearsal(suite)
    if args.tasks:
        tasks = tuple(t.strip() for t in args.tasks.split(",") if t.strip())
        unknown = [t for t in tasks if t not in TASKS]
        if unknown:
            raise ValueError(f"--tasks: unknown task(s) {unknown}; valid tasks: {sorted(TASKS)}")
        suite = replace(suite, tasks=tasks)
    stages = tuple(x.strip() for x in args.stages.split(",") if x.strip())
    bad = [x for x in stages if x not in STAGES]
    if bad or not stages:
        raise ValueError(f"--stages: unknown stage(s) {bad or '(none given)'}; valid stages: {', '.join(STAGES)}")
    redo = tuple(x.strip() for x in args.redo.split(",") if x.strip())
    bad = [x for x in redo if x not in STAGES]
    if bad:
        raise ValueError(f"--redo: unknown stage(s) {bad}; valid stages: {', '.join(STAGES)}")
    if args.threads < 1:
        raise ValueError(f"--threads must be >= 1, got {args.threads}")
    jobs = args.jobs if args.jobs is not None else (1 if args.device.startswith("cuda") else 2)
    if jobs < 1:
        raise ValueError(f"--jobs must be >= 1, got {jobs}")
    root = project_root() or Path.cwd()

    def where(value: str, default: Path | None) -> Path | None:
        if value == "none":
            return None
        if value == "auto":
            return default if suite.name in SUITES and suite.name != "micro" else None
        return Path(value)

    images_default = root / "docs" / "images" / "benchmark" / ("" if suite.name == "small" else suite.name)
    return Options(
        suite=suite,
        output_dir=Path(args.output_dir),
        fresh=args.fresh,
        jobs=jobs,
        device=args.device,
        threads=args.threads,
        launcher=args.launcher,
        machine=args.machine or default_machine(args.device),
        command="lerobot-restruct benchmark " + shlex.join(argv),
        benchmarks_md=where(args.benchmarks_md, root / "BENCHMARKS.md"),
        images_dir=where(args.images_dir, images_default),
        stages=stages,
        redo=redo,
    )


def main(argv: list[str] | None = None) -> int:
    """Entry point of ``lerobot-restruct benchmark``; 0 when every stage succeeded, 1 on failures, 2 on usage."""
    argv = list(sys.argv[1:] if argv is None else argv)
    args = build_parser().parse_args(argv)
    try:
        opts = options_from_args(args, argv)
    except ValueError as e:
        print(f"lerobot-restruct benchmark: error: {e}", file=sys.stderr)
        return 2
    os.environ.setdefault("HF_HUB_OFFLINE", "1")
    os.environ["OMP_NUM_THREADS"] = str(opts.threads)
    os.environ.setdefault("MUJOCO_GL", "egl")
    import torch

    torch.set_num_threads(opts.threads)
    return Benchmark(opts).run()


if __name__ == "__main__":
    sys.exit(main())
