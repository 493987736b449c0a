"""The ready training configs of the task suite (``configs/policy/<task>.json``), shipped with the package.

Each file is a full ``lerobot-train --config_path=...`` config. The repository's top-level
``configs`` is a link to this folder, so the README's commands and the installed package read
the same files; the benchmark trains restruct with their ``policy`` settings.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

CONFIG_DIR = Path(__file__).resolve().parent / "policy"

# Keys of a ready config's "policy" block that are not training options of the model itself: the
# caller sets them (device, hub), or they follow the caller's step budget (the LR decay spans it).
_NOT_OPTIONS = frozenset({"type", "device", "push_to_hub", "scheduler_decay_steps"})


def ready_config(task: str) -> dict[str, Any]:
    """The ready training config of ``task`` as a dict (raises ``FileNotFoundError`` naming the choices)."""
    path = CONFIG_DIR / f"{task}.json"
    if not path.is_file():
        known = sorted(p.stem for p in CONFIG_DIR.glob("*.json"))
        raise FileNotFoundError(f"no ready config for task {task!r} in {CONFIG_DIR}; tasks with one: {known}")
    return json.loads(path.read_text())


def _flag_value(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, list):  # nested dicts are walked into dotted flags by policy_flags
        return json.dumps(value, separators=(",", ":"))
    return str(value)


def policy_flags(task: str, exclude: frozenset[str] = frozenset()) -> list[str]:
    """The ready config's model options as ``lerobot-train`` flags (``--policy.list_dropout=0.5``, nested
    ``--policy.extraction.seed=0``), without the caller-set keys and any dotted key in ``exclude``
    (e.g. ``"extraction.representatives.fraction"``)."""
    flags: list[str] = []

    def walk(prefix: str, block: dict[str, Any]) -> None:
        for key, value in block.items():
            name = f"{prefix}{key}"
            if name in _NOT_OPTIONS or name in exclude:
                continue
            if isinstance(value, dict):
                walk(f"{name}.", value)
            else:
                flags.append(f"--policy.{name}={_flag_value(value)}")

    walk("", ready_config(task).get("policy", {}))
    return flags
