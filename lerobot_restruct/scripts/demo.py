"""``lerobot-restruct demo`` (``make demo``): the main job, end to end, on the built-in default.

Generates stack_cube demonstrations, trains restruct, steers it both ways ("put the red cube on top",
"put the green cube on top") and evaluates SR and SRP; the stages are ``lerobot_restruct.benchmark.demo``.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from lerobot_restruct.benchmark.common import write_json
from lerobot_restruct.benchmark.demo import DEMO_STAGES, Demo, demo_suite, summary
from lerobot_restruct.benchmark.layout import Options

EPILOG = """examples:
  lerobot-restruct demo                      # the full demo (2-core CPU, about 1.5 minutes on a quiet machine)
  lerobot-restruct demo --tiny               # a smoke run on tiny settings (CI)
  lerobot-restruct demo --fresh              # start over, ignoring earlier outputs
  lerobot-restruct demo --output_dir=/tmp/restruct_demo
"""


def main(argv: list[str] | None = None) -> int:
    """The command-line entry point; returns the exit status."""
    p = argparse.ArgumentParser(
        prog="lerobot-restruct demo",
        description=(__doc__ or "").split("\n\n")[0].replace("``", ""),
        epilog=EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--output_dir", default="outputs/demo", help="where everything is written (default outputs/demo)")
    p.add_argument("--tiny", action="store_true", help="tiny settings for a smoke run (CI)")
    p.add_argument("--fresh", action="store_true", help="start over instead of reusing earlier outputs")
    args = p.parse_args(argv)
    import torch

    t0 = time.perf_counter()
    # One training run: the lerobot-train executable (no fork server to start and shut down), with this
    # process's torch threads (all cores unless OMP_NUM_THREADS says otherwise).
    opts = Options(suite=demo_suite(args.tiny), output_dir=Path(args.output_dir), fresh=args.fresh,
                   threads=torch.get_num_threads(), launcher="exec", stages=DEMO_STAGES, verbose=True,
                   command="lerobot-restruct demo")
    demo = Demo(opts)
    rc = demo.run()
    write_json(demo.out / "results.json", demo.rows())
    print(summary(demo, time.perf_counter() - t0))
    return rc


if __name__ == "__main__":
    sys.exit(main())
