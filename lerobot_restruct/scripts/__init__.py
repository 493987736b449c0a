"""The ``lerobot-restruct`` commands, one module each (as LeRobot's ``lerobot/scripts/lerobot_*.py``).

``lerobot_restruct.py`` is the dispatcher (the console entry point); every other module is one subcommand's
flags, input checks and ``main(argv) -> int``. The top layer: a command may import any layer below, and no
library module imports a command.
"""
