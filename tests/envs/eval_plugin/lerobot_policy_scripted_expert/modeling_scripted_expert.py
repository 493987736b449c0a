"""The ``scripted_expert`` policy: one scripted expert per batch element, fed from observations.

The experts of the task suite read the simulator through their env object. Here each batch element
gets a private "mirror" env whose state is set from the observation at every step (gripper pose and
opening from ``observation.state``, object positions from ``observation.environment_state``), so the
policy sees exactly what any other LeRobot policy sees. Only tasks whose observation determines what
the expert reads can be mirrored; ``stack_cube`` is one.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch
from lerobot.policies.pretrained import PreTrainedPolicy
from lerobot.utils.constants import OBS_ENV_STATE, OBS_STATE
from torch import Tensor

from .configuration_scripted_expert import ScriptedExpertConfig


def _mirror_stack_cube(env: Any, state: np.ndarray, env_state: np.ndarray) -> None:
    env.set_gripper(state[:3], yaw=0.0, opening=float(state[3]))
    env.set_free_pose("red_free", env_state[0:3])
    env.set_free_pose("green_free", env_state[3:6])
    env.forward()


MIRRORS = {"stack_cube": _mirror_stack_cube}


class ScriptedExpertPolicy(PreTrainedPolicy):
    """A task's scripted expert as a LeRobot policy (no learned weights)."""

    config_class = ScriptedExpertConfig
    name = "scripted_expert"

    def __init__(self, config: ScriptedExpertConfig, **kwargs: Any) -> None:
        super().__init__(config)
        from lerobot_restruct.envs import get_task, make_env

        if config.task not in MIRRORS:
            raise ValueError(f"scripted_expert: no observation mirror for task {config.task!r}; have {sorted(MIRRORS)}")
        self.spec = get_task(config.task)
        self.mode = config.mode or self.spec.modes[0]
        self._make_env = lambda: make_env(config.task)
        self._envs: list[Any] = []
        self._experts: list[Any] = []
        # PreTrainedPolicy expects a module with parameters somewhere (device moves, optimizers).
        self._dummy = torch.nn.Parameter(torch.zeros(1), requires_grad=False)

    def get_optim_params(self) -> Any:
        return self.parameters()

    def reset(self) -> None:
        self._experts = []

    def forward(self, batch: dict[str, Tensor]) -> tuple[Tensor, dict | None]:
        raise NotImplementedError("scripted_expert has nothing to train")

    def predict_action_chunk(self, batch: dict[str, Tensor], **kwargs: Any) -> Tensor:
        return self.select_action(batch).unsqueeze(1)

    @torch.no_grad()
    def select_action(self, batch: dict[str, Tensor], **kwargs: Any) -> Tensor:
        state = batch[OBS_STATE].detach().cpu().numpy().astype(np.float64)
        env_state = batch[OBS_ENV_STATE].detach().cpu().numpy().astype(np.float64)
        n = state.shape[0]
        while len(self._envs) < n:
            env = self._make_env()
            env.reset(seed=0)
            self._envs.append(env)
        if len(self._experts) != n:
            self._experts = [
                self.spec.expert_factory(self._envs[i], self.mode, np.random.default_rng(i), 0.0) for i in range(n)
            ]
        actions = []
        for i in range(n):
            MIRRORS[self.spec.name](self._envs[i], state[i], env_state[i])
            actions.append(self._experts[i].act())
        return torch.as_tensor(np.stack(actions), dtype=torch.float32, device=batch[OBS_STATE].device)
