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
        label_definitions: compound task labels defined as LTLf formula text over other labels (the env
            class's ``label_definitions``, checked at registration). Steering grounds a label that holds on
            no demonstrated frame through its definition (``steering.grounding``); ``generate`` stores them
            in the dataset, extraction in ``skeleton.meta["label_definitions"]``.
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
    label_definitions: dict[str, str] = field(default_factory=dict)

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
    definitions = dict(getattr(env_class, "label_definitions", None) or {})
    check_label_definitions(definitions, list(env_class.labels), name)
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
        label_definitions=definitions,
    )
    TASKS[name] = spec
    if spec.gym_id not in gym.registry:
        # No TimeLimit wrapper: the env truncates itself at ``episode_length`` (LeRobot reads
        # ``_max_episode_steps`` from the env), so the limit lives in one place.
        gym.register(id=spec.gym_id, entry_point=f"{env_class.__module__}:{env_class.__name__}")
    from .configs import register_env_config  # local: keeps the LeRobot import out of task modules' top

    register_env_config(spec)
    return spec


def check_label_definitions(definitions: dict[str, str], labels: list[str], task: str) -> None:
    """Each defined label is a task label, each definition parses over the task's labels, none is circular."""
    from ..logic import LTLfParseError, UnknownPropositionError, atoms, parse  # local: not needed to list tasks

    uses: dict[str, frozenset[str]] = {}
    for label, text in definitions.items():
        if label not in labels:
            raise ValueError(f"task {task!r}: label_definitions defines {label!r}, which is not one of its labels")
        try:
            uses[label] = atoms(parse(text, syntax="standard", alphabet=labels))
        except (LTLfParseError, UnknownPropositionError) as e:  # say which definition it was
            raise ValueError(f"task {task!r}: the definition of {label!r} ({text!r}) does not parse: {e}") from e

    def visit(label: str, path: tuple[str, ...]) -> None:
        if label in path:
            raise ValueError(f"task {task!r}: label_definitions are circular: {' -> '.join((*path, label))}")
        for used in uses.get(label, ()):
            visit(used, (*path, label))

    for label in uses:
        visit(label, ())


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


# --- object-relative features (extraction.feature_type="relative") ----------------------------------
# Each task declares its relative-feature map: gripper to each object, object to each target, plus the
# raw values a phase needs (gripper height and opening, "done" flags). Indices are into the concatenation
# observation.state + observation.environment_state (layouts: base.py's agent_pos, each env's docstring).


def _relative_terms(task: str, spec: TaskSpec, variant: str) -> list[Any]:
    import sys

    from ..skeleton.extract.features import diff, dot, keep, nearest  # lazy: the extraction package pulls torch

    mod = sys.modules[spec.env_class.__module__]
    tcp, e = [0, 1, 2], spec.state_dim  # environment_state starts after the robot state
    opening = [spec.state_dim - 4]  # agent_pos = [xyz, (sin, cos yaw), opening, vxyz]
    common = [keep("tcp_z", [2]), keep("opening", opening)]

    def xyz(k: int) -> list[int]:
        return [e + k, e + k + 1, e + k + 2]

    def xy(k: int) -> list[int]:
        return [e + k, e + k + 1]

    if task == "stack_cube":
        return [diff("tcp_to_red", tcp, xyz(0)), diff("tcp_to_green", tcp, xyz(3)),
                diff("red_to_green", xyz(0), xyz(3)), *common]
    if task == "peg_insert":
        # peg centre 0:3, orange axis 3:6, hole entry 6:9, hole axis 9:11; which end faces the hole is the
        # mode, so the axis' dot product with the hole axis is kept; yaw (cos, sin) against the peg axis too.
        return [diff("tcp_to_peg", tcp, xyz(0)), diff("peg_to_hole", xyz(0), xyz(6)),
                dot("orange_axis_into_hole", xy(3), xy(9)), dot("yaw_along_peg", [4, 3], xy(3)),
                keep("orange_axis_z", [e + 5]), *common]
    if task == "seq_push":
        return [diff("tcp_to_puck", [0, 1], xy(0)), diff("puck_to_a", xy(0), offset=mod.TARGET_A.tolist()),
                diff("puck_to_b", xy(0), offset=mod.TARGET_B.tolist()), keep("visited", [e + 2, e + 3]),
                keep("tcp_z", [2])]
    if task == "skill_chain":
        # The blue block moves along +y by its shift (index 4); the slider's handle moves along -y, which a
        # diff term cannot add, so its vector is to the handle's start. Persistent bits are left out, as
        # the state alphabet's ready config does (they fragment HDBSCAN's density).
        return [diff("tcp_to_led", [0, 1], offset=mod.LED_BUTTON.tolist()),
                diff("tcp_to_bulb", [0, 1], offset=mod.BULB_BUTTON.tolist()),
                diff("tcp_to_bar", [0, 1], offset=mod.BAR.tolist()),
                diff("tcp_to_blue", [0, 1], [-1, e + 4], offset=mod.BLUE.tolist()),
                diff("tcp_to_slider", [0, 1], offset=mod.SLIDER.tolist()), *common]
    if task == "avoid_strip":
        return [diff("tcp_to_object", tcp, xyz(0)), diff("object_to_goal", xy(0), offset=mod.GOAL.tolist()),
                diff("object_to_strip", xy(0), xy(3)), *common]
    if task == "can_sorting":
        cans = {c: 3 * i for i, c in enumerate(mod.COLORS)}  # environment_state = red, green, blue can xyz
        if variant == "factored":
            # Where the gripper is (the bowls are fixed, so it says which bowl it goes to) and where the nearest
            # can is from it, never which can: one carry is one symbol whichever can is held (issue 20). The
            # default map's per-can terms make the clusters say which cans are already placed. Measured in
            # BENCHMARKS.md, "can_sorting: a factored alphabet": the steered skeleton composes, the closed loop
            # does not (the controller, which reads only these features, cannot tell which can it holds).
            return [keep("tcp", tcp), nearest("tcp_to_nearest_can", tcp, [xyz(k) for k in cans.values()]),
                    keep("opening", opening)]
        if variant == "goal":
            # For the controller of a mapping no demonstration shows: where the gripper (so the held can) is from
            # every bowl, not each can from its own bowl, so that carrying the red can to the blue bowl looks like
            # the demonstrated carries to the blue bowl on the way there (BENCHMARKS.md, "can_sorting: carried
            # labels"); where each can is from the gripper, for the approach.
            return [*(diff(f"tcp_to_{c}_can", tcp, xyz(k)) for c, k in cans.items()),
                    *(diff(f"tcp_to_{b}_bowl", [0, 1], offset=mod.BOWL_XY[b].tolist()) for b in mod.COLORS),
                    *common]
        return [*(diff(f"tcp_to_{c}_can", tcp, xyz(k)) for c, k in cans.items()),
                *(diff(f"{c}_can_to_{c}_bowl", xy(k), offset=mod.BOWL_XY[c].tolist()) for c, k in cans.items()),
                *common]
    if task == "cone_cover":
        return [diff("tcp_to_cone1", tcp, xyz(0)), diff("tcp_to_cone2", tcp, xyz(3)),
                *(diff(f"cone{i + 1}_to_{b}", xy(3 * i), offset=p.tolist())
                  for i in range(2) for b, p in mod.BLOCKS.items()),
                keep("covered", [e + 6, e + 7]), *common]
    raise KeyError(f"task {task!r} declares no relative-feature map; tasks with one: {sorted(RELATIVE_FEATURE_TASKS)}")


RELATIVE_FEATURE_TASKS = ("stack_cube", "peg_insert", "seq_push", "skill_chain", "avoid_strip", "can_sorting",
                          "cone_cover")


# Maps other than a task's default, by task (``relative_feature_map(task, variant)``).
RELATIVE_FEATURE_VARIANTS: dict[str, tuple[str, ...]] = {"can_sorting": ("factored", "goal")}


def relative_feature_map(task: str, variant: str = "default") -> Any:
    """The task's ``RelativeFeatureMap`` (``lerobot_restruct.skeleton.extract.features``), validated.

    ``variant`` names another map the task declares (``RELATIVE_FEATURE_VARIANTS``; ``write_relative_feature_map``
    stores it in a dataset, ``generate`` writes the default).
    """
    from ..skeleton.extract.features import RelativeFeatureMap

    if variant != "default" and variant not in RELATIVE_FEATURE_VARIANTS.get(task, ()):
        raise ValueError(
            f"task {task!r} declares no relative-feature map {variant!r}; its maps: "
            f"{['default', *RELATIVE_FEATURE_VARIANTS.get(task, ())]}"
        )
    spec = get_task(task)
    terms = _relative_terms(task, spec, variant)
    keys = ("observation.state", "observation.environment_state")
    return RelativeFeatureMap(keys, (spec.state_dim, spec.env_state_dim), tuple(terms)).validate()


def write_relative_feature_map(root: str, task: str, variant: str = "default", name: str = "default") -> Any:
    """Store the task's relative-feature map (or its ``variant``) in the dataset at ``root`` as the dataset's map
    ``name`` (``extraction.feature_map`` / ``controller_feature_map`` read it by that name); returns the file.

    For datasets generated before the map existed, or to make another map the default one.
    """
    from ..skeleton.extract.features import write_feature_map

    return write_feature_map(root, relative_feature_map(task, variant), name)
