"""LeRobot ``EnvConfig`` types of the task suite (``lerobot-eval --env.type=<task>``).

One dataclass per task, made from its ``TaskSpec`` by :func:`register_env_config`. They share
:class:`RestructEnvConfig`, whose options are:

* ``obs_type``: ``"state"`` (``agent_pos`` + ``environment_state``) or ``"pixels_state"`` (plus a
  camera image ``pixels`` -> ``observation.image``).
* ``episode_length``: step limit of an episode.
* ``observation_height`` / ``observation_width``: size of the camera image.
* ``terminate_on_success``: end an episode at its first successful step (LeRobot's eval counts a
  rollout as successful if any step reports ``is_success``).

The env's action feature is a :class:`TaskActionFeature`, which names the task: it is how a
restruct policy that ``lerobot-eval`` builds learns which task it will run on (see that class).
"""

from __future__ import annotations

from dataclasses import dataclass, field, make_dataclass
from typing import Any, ClassVar

from lerobot.configs import FeatureType, PolicyFeature
from lerobot.envs.configs import EnvConfig
from lerobot.utils.constants import ACTION, OBS_ENV_STATE, OBS_IMAGE, OBS_STATE

OBS_TYPES = ("state", "pixels_state")


@dataclass
class TaskActionFeature(PolicyFeature):
    """The action feature of a suite env, with the name of its task.

    ``make_policy(cfg, env_cfg=...)`` (what ``lerobot-eval`` calls) puts the env's action feature, this very
    object, into the policy config's ``output_features`` before it builds the policy; it is the only thing of the
    env a policy sees there. ``RestructPolicy`` reads ``task`` from it to refuse a checkpoint made for another
    task before the first step (``evaluate.refuse_policy_of_another_task``).
    """

    task: str = ""


@dataclass
class RestructEnvConfig(EnvConfig):
    """Base of the suite's env configs (not registered itself; see the module docstring for fields)."""

    task_name: ClassVar[str] = ""
    state_dim: ClassVar[int] = 0
    env_state_dim: ClassVar[int] = 0
    action_dim: ClassVar[int] = 0

    obs_type: str = "state"
    episode_length: int = 150
    observation_height: int = 96
    observation_width: int = 96
    terminate_on_success: bool = True
    render_mode: str = "rgb_array"
    features: dict[str, PolicyFeature] = field(default_factory=dict)
    features_map: dict[str, str] = field(
        default_factory=lambda: {
            ACTION: ACTION,
            "agent_pos": OBS_STATE,
            "environment_state": OBS_ENV_STATE,
            "pixels": OBS_IMAGE,
        }
    )

    def __post_init__(self) -> None:
        if self.obs_type not in OBS_TYPES:
            raise ValueError(f"{self.task_name}: obs_type must be one of {OBS_TYPES}, got {self.obs_type!r}")
        self.features = {
            ACTION: TaskActionFeature(type=FeatureType.ACTION, shape=(self.action_dim,), task=self.task_name),
            "agent_pos": PolicyFeature(type=FeatureType.STATE, shape=(self.state_dim,)),
            "environment_state": PolicyFeature(type=FeatureType.ENV, shape=(self.env_state_dim,)),
        }
        if self.obs_type == "pixels_state":
            self.features["pixels"] = PolicyFeature(
                type=FeatureType.VISUAL, shape=(self.observation_height, self.observation_width, 3)
            )

    @property
    def gym_kwargs(self) -> dict[str, Any]:
        """Keyword arguments LeRobot passes to ``gym.make`` for this env."""
        return {
            "pixels": self.obs_type == "pixels_state",
            "image_size": (self.observation_height, self.observation_width),
            "episode_length": self.episode_length,
            "terminate_on_success": self.terminate_on_success,
            "render_mode": self.render_mode,
        }


_REGISTERED: dict[str, type] = {}


def register_env_config(spec: Any) -> type:
    """Create and register (once) the ``EnvConfig`` subclass of a ``TaskSpec``; returns the class."""
    if spec.name in _REGISTERED:
        return _REGISTERED[spec.name]
    cls_name = f"{''.join(p.capitalize() for p in spec.name.split('_'))}EnvConfig"
    task_default = spec.gym_id.split("/", 1)[1]
    cls = make_dataclass(
        cls_name,
        [
            ("task", str | None, field(default=task_default)),
            ("fps", int, field(default=spec.fps)),
            ("episode_length", int, field(default=spec.max_episode_steps)),
        ],
        bases=(RestructEnvConfig,),
        namespace={
            "task_name": spec.name,
            "state_dim": spec.state_dim,
            "env_state_dim": spec.env_state_dim,
            "action_dim": spec.action_dim,
            "__doc__": f"LeRobot env config of the ``{spec.name}`` task: {spec.description}.",
        },
    )
    cls.__module__ = __name__
    globals()[cls_name] = cls  # importable by name (draccus / pickling resolve classes through modules)
    EnvConfig.register_subclass(spec.name)(cls)
    _REGISTERED[spec.name] = cls
    return cls
