"""A MetaWorld task demonstrated in two modes, with per-frame task labels: steering in LeRobot's own env.

MetaWorld's scripted policies do a task one way. For steering the demonstrations must show two ways, as
the suite's tasks do. Here the hand first passes a *waypoint* beside the object, on its left (world -x) or
its right (+x), and then MetaWorld's scripted policy finishes the task from there:

* mode ``left`` / ``right``: the waypoint is at x = -``side`` / +``side`` (world frame, outside the object's
  range of x), ``ahead`` metres in front of the hand's start in y, at the hand's height; a proportional
  controller (MetaWorld's own ``move``, gain ``gain``) takes the hand there, then the scripted policy takes
  over. The waypoint is fixed, not placed relative to the object: lerobot-eval gives a policy the camera and
  the hand's state, not the object's pose, so a waypoint that moved with the object would be a perception
  test of the camera (a first version did that: the policy passed at the demonstrations' mean x, 35% SRP);
* labels, computed from MetaWorld's raw observation at every frame and stored as the suite stores them
  (a ``labels`` multi-hot column, not a policy input): ``hand_left_of_object`` (the hand more than
  ``margin`` to the object's -x side), ``hand_right_of_object`` (to its +x side);
* preferences: ``phi1`` "pass left of the object" (``F(hand_left_of_object) & G(!hand_right_of_object)``),
  ``phi2`` the mirror.

``margin`` is larger than the object's own range of x (button-press: -0.1 to 0.1 about the hand's start x
0), so neither label holds at the start of an episode: a label says which way the hand went, not where
the object was put.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .registry import Preference, TaskSpec

MODES = ("left", "right")
LABELS = ("hand_left_of_object", "hand_right_of_object")


def _side_preferences() -> dict[str, Preference]:
    return {
        "phi1": Preference(
            "phi1", "F(hand_left_of_object) & G(!hand_right_of_object)", "pass left of the object", mode="left"
        ),
        "phi2": Preference(
            "phi2", "F(hand_right_of_object) & G(!hand_left_of_object)", "pass right of the object", mode="right"
        ),
    }


@dataclass(frozen=True)
class WaypointModes:
    """How a MetaWorld task is made two-moded: the waypoint's place, the labels' margin, the controller.

    Attributes:
        task: the MetaWorld task (``button-press-v3``).
        side: the waypoint's x (``-side`` left, ``+side`` right, m); more than ``margin`` beyond the object's
            range of x, so the side label holds at the waypoint wherever the object is.
        ahead: the waypoint's distance in y from the hand's start, towards the object (m).
        margin: how far beside the object in x the hand must be for a side label to hold (m).
        tolerance: the waypoint counts as reached within this distance in x and y (m).
        gain: the proportional gain towards the waypoint (MetaWorld's scripted policies use 10-25).
        preferences: the named preferences over :data:`LABELS`.
    """

    task: str
    side: float = 0.25
    ahead: float = 0.2
    margin: float = 0.12
    tolerance: float = 0.02
    gain: float = 10.0
    preferences: dict[str, Preference] = field(default_factory=_side_preferences)

    def labels(self, raw_obs: np.ndarray) -> frozenset[str]:
        """The task labels of one frame, from MetaWorld's raw observation (hand ``[0:3]``, object ``[4:7]``)."""
        dx = float(raw_obs[0] - raw_obs[4])
        if dx < -self.margin:
            return frozenset({"hand_left_of_object"})
        if dx > self.margin:
            return frozenset({"hand_right_of_object"})
        return frozenset()


# The tasks with two demonstrated modes. button-press: the hand starts 0.45-0.5 m in front of the button,
# whose x is drawn from [-0.1, 0.1]; the scripted policy aligns x and z, then pushes in y.
MULTIMODAL_TASKS: dict[str, WaypointModes] = {"button-press-v3": WaypointModes("button-press-v3")}


def check_modes(task: str, modes: list[str]) -> WaypointModes:
    """The task's :class:`WaypointModes`; ``ValueError`` naming what is valid otherwise."""
    spec = MULTIMODAL_TASKS.get(task)
    if spec is None:
        raise ValueError(
            f"MetaWorld task {task!r} has no demonstrated modes; --modes works with {sorted(MULTIMODAL_TASKS)}"
        )
    unknown = [m for m in modes if m not in MODES]
    if unknown or not modes:
        raise ValueError(f"unknown modes {unknown or modes} for {task}; valid modes: {list(MODES)}")
    return spec


class WaypointExpert:
    """One episode's expert: to the waypoint on ``mode``'s side, then MetaWorld's scripted policy.

    Build one per episode (it remembers the hand's start and whether the waypoint was reached).
    """

    def __init__(self, spec: WaypointModes, mode: str, scripted: Callable[[np.ndarray], np.ndarray]) -> None:
        if mode not in MODES:
            raise ValueError(f"unknown mode {mode!r}; valid modes: {list(MODES)}")
        self.spec, self.mode, self.scripted = spec, mode, scripted
        self.waypoint: np.ndarray | None = None
        self.reached = False

    def __call__(self, raw_obs: np.ndarray) -> np.ndarray:
        action = np.asarray(self.scripted(raw_obs), dtype=np.float32)
        if self.reached:
            return action
        hand = raw_obs[0:3]
        if self.waypoint is None:
            sign = -1.0 if self.mode == "left" else 1.0
            self.waypoint = np.array([sign * self.spec.side, hand[1] + self.spec.ahead, hand[2]])
        if np.all(np.abs(self.waypoint[:2] - hand[:2]) < self.spec.tolerance):
            self.reached = True
            return action
        # MetaWorld's ``policies.policy.move``: a proportional step, clipped by the env to [-1, 1].
        action[:3] = np.clip((self.waypoint - hand) * self.spec.gain, -1.0, 1.0)
        return action


EVAL_PREFIX = "metaworld-"  # ``lerobot-restruct eval --task=metaworld-button-press-v3``: LeRobot's task name
MAX_EPISODE_STEPS = 500  # LeRobot's MetaworldEnv: MT1 environments always have max_path_length 500


def _no_suite_expert(*args: Any, **kwargs: Any) -> Any:
    """``TaskSpec.expert_factory`` of a MetaWorld task: its demonstrations are recorded by ``generate``."""
    raise NotImplementedError(
        "MetaWorld demonstrations are recorded through LeRobot's MetaworldEnv: "
        "lerobot-restruct generate --env metaworld --task TASK --modes left right"
    )


def is_metaworld_task(name: str) -> bool:
    """Whether ``name`` names a two-moded MetaWorld task for ``lerobot-restruct eval`` (``metaworld-<task>``)."""
    return name.startswith(EVAL_PREFIX) and name.removeprefix(EVAL_PREFIX) in MULTIMODAL_TASKS


def task_spec(name: str) -> TaskSpec:
    """A :class:`~.registry.TaskSpec` for evaluating on a two-moded MetaWorld task (``metaworld-<task>``).

    It is not registered in the suite (``TASKS``): its env is LeRobot's ``MetaworldEnv``
    (:class:`LabelledMetaworldEnv`), built by ``lerobot-restruct eval``; its demonstrations come from
    ``generate --env metaworld --modes``.
    """
    from .metaworld import ACTION_NAMES, FPS, STATE_NAMES, check_task, lerobot_metaworld

    task = check_task(name.removeprefix(EVAL_PREFIX))
    spec = check_modes(task, list(MODES))
    return TaskSpec(
        name=EVAL_PREFIX + task,
        description=lerobot_metaworld().TASK_DESCRIPTIONS[task],
        labels=list(LABELS),
        modes=list(MODES),
        preferences=dict(spec.preferences),
        fps=FPS,
        max_episode_steps=MAX_EPISODE_STEPS,
        expert_factory=_no_suite_expert,
        state_dim=len(STATE_NAMES),
        env_state_dim=0,
        action_dim=len(ACTION_NAMES),
    )


class LabelledMetaworldEnv:
    """LeRobot's ``MetaworldEnv`` (as lerobot-eval builds it) whose ``info["labels"]`` are the task labels.

    The labels are computed from MetaWorld's raw observation after every reset and step, as ``generate``
    computes the stored ones, so a rollout is judged on the same labels the demonstrations carry.
    ``info["is_success"]`` is MetaWorld's. Observations are ``MetaworldEnv``'s (``pixels``, ``agent_pos``).
    """

    def __init__(self, name: str) -> None:
        from .metaworld import check_task, keep_raw_obs, make_env

        self.task = check_task(name.removeprefix(EVAL_PREFIX))
        self.modes = check_modes(self.task, list(MODES))
        self.env = make_env(self.task)
        self._raw, _ = keep_raw_obs(self.env)  # for this env's whole life

    def _labels(self) -> list[str]:
        assert "obs" in self._raw, "no observation yet: reset the env first"
        return sorted(self.modes.labels(self._raw["obs"]))

    def reset(self, seed: int | None = None) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
        obs, info = self.env.reset(seed=seed)
        return obs, {**info, "labels": self._labels()}

    def step(self, action: np.ndarray) -> tuple[dict[str, np.ndarray], float, bool, bool, dict[str, Any]]:
        obs, reward, terminated, truncated, info = self.env.step(action)
        return obs, reward, terminated, truncated, {**info, "labels": self._labels()}

    def render(self) -> np.ndarray:
        return self.env.render()

    def close(self) -> None:
        self.env.close()
