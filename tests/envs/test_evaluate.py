"""The evaluator's rollout loop: records in job order, and the per-step observer hook."""

from __future__ import annotations

from collections import defaultdict
from types import SimpleNamespace

import numpy as np
import torch

from lerobot_restruct.evaluate import rollout


class _Hold:
    """A policy that never moves: every episode runs to the step limit and fails."""

    def __init__(self, action_dim: int) -> None:
        self.action_dim = action_dim
        self.config = SimpleNamespace(input_features={"observation.state": None})
        self.resets = 0

    def reset(self) -> None:
        self.resets += 1

    def select_action(self, batch: dict) -> torch.Tensor:
        return torch.zeros(batch["observation.state"].shape[0], self.action_dim)


def test_on_step_sees_every_step_of_every_episode() -> None:
    from lerobot_restruct.envs import get_task

    task = get_task("seq_push")
    seen: dict[int, list[np.ndarray]] = defaultdict(list)
    policy = _Hold(action_dim=4)
    records = rollout(policy, lambda b: b, lambda a: a, "seq_push", seeds=[0, 1], episodes_per_seed=3,
                      batch_size=2, progress=False, on_step=lambda i, obs: seen[i].append(obs["environment_state"]))
    assert [(r.seed, r.episode) for r in records] == [(s, e) for s in (0, 1) for e in range(3)]
    assert sorted(seen) == list(range(6))
    for i, r in enumerate(records):
        assert not r.success
        assert len(seen[i]) == r.length == task.max_episode_steps
        assert seen[i][-1].shape == (4,)
        # The labels after the last step (where a task's objects ended up), from the task's own vocabulary.
        assert r.final_labels == sorted(set(r.final_labels)) and set(r.final_labels) <= set(task.labels)
    # different seeds and episodes start from different scenes (the puck's start differs)
    assert len({tuple(np.round(s[0][:2], 4)) for s in seen.values()}) == 6
    assert policy.resets == 3  # one reset per chunk of batch_size envs


class _Noisy(_Hold):
    """A policy that acts at random from torch's global RNG, as Diffusion Policy's sampling does."""

    def select_action(self, batch: dict) -> torch.Tensor:
        return torch.rand(batch["observation.state"].shape[0], self.action_dim) * 2 - 1


def test_a_stochastic_policy_repeats_its_evaluation_and_leaves_the_rng_alone() -> None:
    def arm_path() -> dict[int, np.ndarray]:
        seen: dict[int, list[np.ndarray]] = defaultdict(list)
        rollout(_Noisy(action_dim=4), lambda b: b, lambda a: a, "seq_push", seeds=[0, 1], episodes_per_seed=1,
                batch_size=1, progress=False, on_step=lambda i, obs: seen[i].append(obs["agent_pos"]))
        return {i: np.stack(v) for i, v in seen.items()}

    runs = []
    for _ in range(2):
        torch.manual_seed(123)
        before = torch.rand(1)
        torch.manual_seed(123)
        runs.append(arm_path())
        assert torch.equal(torch.rand(1), before)  # the caller's RNG stream goes on where it was
    assert sorted(runs[0]) == [0, 1]
    for i in runs[0]:
        np.testing.assert_array_equal(runs[0][i], runs[1][i])
    assert not np.allclose(runs[0][0][-1], runs[0][1][-1])  # random actions: the two episodes differ


class _OpenHand(_Hold):
    """Never moves, the gripper commanded open (can_sorting's last action dimension)."""

    def select_action(self, batch: dict) -> torch.Tensor:
        action = torch.zeros(batch["observation.state"].shape[0], self.action_dim)
        action[:, -1] = -1.0
        return action


def test_each_record_keeps_the_labels_after_its_last_step() -> None:
    # can_sorting from a policy that never moves: the gripper stays open and no can reaches a bowl.
    records = rollout(_OpenHand(action_dim=4), lambda b: b, lambda a: a, "can_sorting", seeds=[0], episodes_per_seed=1,
                      batch_size=1, progress=False)
    assert "gripper_open" in records[0].final_labels
    assert not [x for x in records[0].final_labels if "_in_" in x or x.startswith("holding")]
