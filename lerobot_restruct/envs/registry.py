"""The task suite's registry: ``TaskSpec`` per task, gym ids, and LeRobot ``EnvConfig`` types.

A task module defines its env class and expert and calls :func:`register_task` once at import; that
registers the gym id ``gym_<task>/<TaskName>-v0`` (LeRobot's ``gym_{type}/{task}`` convention, so
``lerobot-eval --env.type=<task>`` finds it) and an ``EnvConfig`` subclass under the task name.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import gymnasium as gym
import numpy as np


@dataclass(frozen=True)
class Preference:
    """A named user preference of a task.

    Attributes:
        name: short key, e.g. ``"phi1"``.
        formula: LTLf over the task's labels in the project's standard syntax.
        text: the natural-language form, e.g. ``"put the red cube on top"``.
        mode: the demonstrated mode the preference selects, or ``None`` if it selects none / several.
    """

    name: str
    formula: str
    text: str
    mode: str | None = None


@dataclass(frozen=True)
class TaskSpec:
    """Everything downstream code needs to know about a task.

    Attributes:
        name: task name, also the LeRobot ``--env.type``.
        description: the task string stored in datasets and given to language policies.
        labels: all atomic propositions (task labels) the env reports in ``info["labels"]``.
        modes: the demonstrated modes (ways to do the task) of the scripted expert.
        preferences: named preferences (at least ``phi1``).
        fps: control rate in Hz.
        max_episode_steps: default episode length limit.
        expert_factory: ``(env, mode, rng, noise) -> expert`` with ``expert.act(obs, info) -> action``;
            build a new expert after each ``env.reset``. ``env`` may be wrapped (``.unwrapped`` is used).
        state_dim: length of ``agent_pos`` / ``observation.state``.
        env_state_dim: length of ``environment_state`` / ``observation.environment_state``.
        action_dim: length of the action.
        env_class: the gymnasium env class.
        gym_id: the registered gym id.
    """

    name: str
    description: str
    labels: list[str]
    modes: list[str]
    preferences: dict[str, Preference]
    fps: int
    max_episode_steps: int
    expert_factory: Callable[..., Any]
    state_dim: int
    env_state_dim: int
    action_dim: int
    env_class: type[gym.Env] | None = None
    gym_id: str = ""
    extra: dict[str, Any] = field(default_factory=dict)

    def mode_index(self, mode: str) -> int:
        """Index of ``mode`` in :attr:`modes` (the value stored as ``expert_mode`` in datasets)."""
        if mode not in self.modes:
            raise ValueError(f"task {self.name!r} has no mode {mode!r}; valid modes: {self.modes}")
        return self.modes.index(mode)


TASKS: dict[str, TaskSpec] = {}


def camel(name: str) -> str:
    """``stack_cube`` -> ``StackCube``."""
    return "".join(part.capitalize() for part in name.split("_"))


def gym_id_for(name: str) -> str:
    """The gym id of a task: ``gym_<task>/<TaskName>-v0``."""
    return f"gym_{name}/{camel(name)}-v0"


def register_task(
    env_class: type,
    expert_factory: Callable[..., Any],
    preferences: list[Preference],
    extra: dict[str, Any] | None = None,
) -> TaskSpec:
    """Register a task: its ``TaskSpec``, its gym id, and its LeRobot ``EnvConfig`` type.

    ``env_class`` must be a :class:`~lerobot_restruct.envs.base.TabletopEnv` subclass (or any env class with
    the same class attributes: ``task_name``, ``description``, ``labels``, ``modes``, ``fps``,
    ``default_max_episode_steps``, ``env_state_dim``, ``use_yaw``). Registering a name twice replaces
    the spec (re-imports during development) but keeps the first gym registration.
    """
    name = env_class.task_name
    if not name:
        raise ValueError(f"{env_class.__name__} has no task_name; set the class attribute before registering")
    prefs = {p.name: p for p in preferences}
    if len(prefs) != len(preferences):
        raise ValueError(f"task {name!r}: preference names must be unique, got {[p.name for p in preferences]}")
    for p in preferences:
        if p.mode is not None and p.mode not in env_class.modes:
            raise ValueError(f"task {name!r}: preference {p.name} selects unknown mode {p.mode!r}")
    use_yaw = bool(getattr(env_class, "use_yaw", False))
    spec = TaskSpec(
        name=name,
        description=env_class.description,
        labels=list(env_class.labels),
        modes=list(env_class.modes),
        preferences=prefs,
        fps=int(env_class.fps),
        max_episode_steps=int(env_class.default_max_episode_steps),
        expert_factory=expert_factory,
        state_dim=3 + (2 if use_yaw else 0) + 1 + 3,
        env_state_dim=int(env_class.env_state_dim),
        action_dim=3 + (1 if use_yaw else 0) + 1,
        env_class=env_class,
        gym_id=gym_id_for(name),
        extra=dict(extra or {}),
    )
    TASKS[name] = spec
    if spec.gym_id not in gym.registry:
        # No TimeLimit wrapper: the env truncates itself at ``episode_length`` (LeRobot reads
        # ``_max_episode_steps`` from the env), so the limit lives in one place.
        gym.register(id=spec.gym_id, entry_point=f"{env_class.__module__}:{env_class.__name__}")
    from .configs import register_env_config  # local: keeps the LeRobot import out of task modules' top

    register_env_config(spec)
    return spec


def get_task(name: str) -> TaskSpec:
    """The spec of a registered task; an unknown name raises ``KeyError`` listing the valid ones."""
    if name not in TASKS:
        raise KeyError(f"unknown task {name!r}; valid tasks: {sorted(TASKS)}")
    return TASKS[name]


def make_env(name: str, pixels: bool = False, seed: int | None = None, **kw: Any) -> gym.Env:
    """Build a task's env (unwrapped class, no gym wrappers).

    Args:
        name: task name (see :data:`TASKS`).
        pixels: also return an RGB ``pixels`` observation.
        seed: if given, the env is reset once with this seed, so the RNG stream is fixed.
        **kw: passed to the env class (``image_size``, ``render_size``, ``episode_length``,
            ``terminate_on_success``, and task options).
    """
    spec = get_task(name)
    if "max_episode_steps" in kw:  # accept gym's spelling too
        kw["episode_length"] = kw.pop("max_episode_steps")
    env = spec.env_class(pixels=pixels, **kw)
    if seed is not None:
        env.reset(seed=int(seed))
    return env


def make_expert(spec: TaskSpec, env: gym.Env, mode: str, rng: np.random.Generator | int, noise: float = 0.0) -> Any:
    """Build a task's scripted expert for the current episode of ``env`` (call after ``env.reset``)."""
    if mode not in spec.modes:
        raise ValueError(f"task {spec.name!r} has no mode {mode!r}; valid modes: {spec.modes}")
    if not isinstance(rng, np.random.Generator):
        rng = np.random.default_rng(rng)
    return spec.expert_factory(env.unwrapped, mode, rng, noise)
