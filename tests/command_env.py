"""How the tests run the installed commands (lerobot-train, lerobot-eval, lerobot-restruct, accelerate) in a
subprocess, for the test folders that do (policy, envs, commands)."""

from __future__ import annotations

import os
import sys
from pathlib import Path

BIN = Path(sys.executable).parent  # the virtual environment's console scripts


def command_env(**extra: str) -> dict[str, str]:
    """This process's environment, offline (no Hub), on one CPU thread, rendering headless (EGL unless
    ``MUJOCO_GL`` names another backend); ``extra`` adds or replaces variables."""
    headless = os.environ.get("MUJOCO_GL", "egl")
    return {**os.environ, "HF_HUB_OFFLINE": "1", "OMP_NUM_THREADS": "1", "MUJOCO_GL": headless, **extra}
