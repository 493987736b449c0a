"""``lerobot-restruct``: the project's own commands, next to ``lerobot-train`` and ``lerobot-eval``.

Each subcommand is a module of this folder (``scripts/<command>.py``, as LeRobot's ``lerobot/scripts/``)
exposing ``main(argv) -> int``, its flags and checks; the work itself is library code in its layer. This file
only dispatches, importing the module lazily so ``--help`` stays fast.
"""

from __future__ import annotations

import difflib
import importlib
import sys

COMMANDS: dict[str, tuple[str, str]] = {
    "demo": ("lerobot_restruct.scripts.demo", "run the main job end to end on the built-in default"),
    "generate": ("lerobot_restruct.scripts.generate", "write a LeRobotDataset of scripted demonstrations"),
    "extract": ("lerobot_restruct.scripts.extract", "extract a skeleton (PMM) from a dataset"),
    "steer": ("lerobot_restruct.scripts.steer", "steer a trained policy with a preference"),
    "eval": ("lerobot_restruct.scripts.eval", "evaluate SR and SRP of a policy on a task"),
    "benchmark": ("lerobot_restruct.scripts.benchmark", "compare restruct with LeRobot baselines"),
}

USAGE = (
    "usage: lerobot-restruct COMMAND [options]   (lerobot-restruct COMMAND --help for each)\n\ncommands:\n"
    + "\n".join(f"  {name:<10} {desc}" for name, (_, desc) in COMMANDS.items())
)


def main(argv: list[str] | None = None) -> int:
    """The command-line entry point; returns the exit status."""
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] in ("-h", "--help"):
        print(USAGE)
        return 0
    name, rest = argv[0], argv[1:]
    if name not in COMMANDS:
        close = difflib.get_close_matches(name, COMMANDS, n=1)
        hint = f"did you mean {close[0]!r}? " if close else ""
        print(f"lerobot-restruct: unknown command {name!r}; {hint}the commands are {', '.join(COMMANDS)} "
              "(lerobot-restruct --help says what each does)", file=sys.stderr)
        return 2
    module = importlib.import_module(COMMANDS[name][0])
    try:
        return int(module.main(rest) or 0)
    except KeyboardInterrupt:  # Ctrl-C: the commands' temporary outputs are removed on the way out
        print(f"lerobot-restruct {name}: interrupted; no output was kept", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
