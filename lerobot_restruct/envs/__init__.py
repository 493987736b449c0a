"""The MuJoCo task suite: tabletop tasks with several demonstrated modes, their experts and preferences.

Importing this package registers every task: its ``TaskSpec`` in :data:`TASKS`, its gym id
``gym_<task>/<TaskName>-v0`` and its LeRobot ``EnvConfig`` type ``<task>`` (so
``lerobot-eval --env.type=stack_cube`` works). Nothing is rendered at import.
"""

from __future__ import annotations

import importlib

from .registry import TASKS, Preference, TaskSpec, get_task, gym_id_for, make_env, make_expert, register_task

# Task modules, in the order of the issue. Each registers itself on import. A module that is not
# written yet is skipped (the suite is built by two engineers in parallel); any other import error
# is a real bug and propagates.
TASK_MODULES = [
    "stack_cube",
    "peg_insert",
    "seq_push",
    "skill_chain",
    "avoid_strip",
    "can_sorting",
    "cone_cover",
]

for _name in TASK_MODULES:
    try:
        importlib.import_module(f"{__name__}.{_name}")
    except ModuleNotFoundError as _e:
        if _e.name != f"{__name__}.{_name}":
            raise

__all__ = [
    "TASKS",
    "TASK_MODULES",
    "Preference",
    "TaskSpec",
    "get_task",
    "gym_id_for",
    "make_env",
    "make_expert",
    "register_task",
]
