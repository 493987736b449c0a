"""seq_push: env API, expert success in both orders, labels on hand-set states, preferences."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from _task_rollout import assert_rate, rollout

from lerobot_restruct.envs import get_task, make_env, make_expert
from lerobot_restruct.envs.preferences import satisfies
from lerobot_restruct.envs.seq_push import PUCK_HALF_H, PUCK_R, TARGET_A, TARGET_B, TARGET_TOL, achieved_mode

EPISODES_PER_MODE = 20  # 100 per mode in benchmarks/expert_rates.py


def test_registered_env_api() -> None:
    from lerobot.envs.configs import EnvConfig

    spec = get_task("seq_push")
    env = gym.make(spec.gym_id, disable_env_checker=True)
    obs, info = env.reset(seed=0)
    assert obs["agent_pos"].shape == (spec.state_dim,) and obs["environment_state"].shape == (4,)
    assert obs["environment_state"][2:].tolist() == [0.0, 0.0]
    assert info["labels"] <= set(spec.labels) and info["is_success"] is False
    assert EnvConfig.get_choice_class("seq_push")().gym_id == spec.gym_id
    with pytest.raises(ValueError, match="valid modes"):
        make_expert(spec, env, "a_then_a", 0)


def test_start_is_randomised_within_the_respawn_box() -> None:
    env = make_env("seq_push")
    starts = np.array([env.reset(seed=s)[0]["environment_state"][:2] for s in range(8)])
    assert np.all(np.abs(starts - [-0.1, 0.0]) <= [0.038 + 1e-3, 0.1 + 1e-3])
    assert starts.std(axis=0).min() > 0.01  # really random, not a fixed start


@pytest.mark.parametrize("mode", ["a_then_b", "b_then_a"])
def test_expert_succeeds_in_its_order(mode: str) -> None:
    spec = get_task("seq_push")
    own = next(p for p in spec.preferences.values() if p.mode == mode)
    other = next(p for p in spec.preferences.values() if p.mode not in (mode, None))
    env = make_env("seq_push")
    failed: dict[int, str] = {}
    for seed in range(EPISODES_PER_MODE):
        r = rollout("seq_push", mode, seed, env=env)
        if not r["success"]:
            failed[seed] = f"expert failed ({r['steps']} steps)"
            continue
        # A successful demonstration is always one of its own mode (what the datasets rely on).
        assert achieved_mode(env) == mode, f"seed {seed}"
        assert satisfies(own.formula, r["trace"]) and not satisfies(other.formula, r["trace"]), f"seed {seed}"
        assert r["steps"] <= 150, f"seed {seed}: {r['steps']} steps"
    assert_rate(f"seq_push/{mode}", failed, EPISODES_PER_MODE)


def test_labels_on_hand_set_states() -> None:
    env = make_env("seq_push", seed=0)
    env.set_gripper((0.0, 0.0, 0.15), opening=0.0)
    env.set_free_pose("puck_free", (-0.1, 0.0, PUCK_HALF_H))
    env.forward()
    assert env.current_labels == frozenset()
    # Puck on target B (just inside the tolerance): at_target_b, and B is remembered as visited.
    env.set_free_pose("puck_free", (TARGET_B[0] + 0.9 * TARGET_TOL, TARGET_B[1], PUCK_HALF_H))
    env.forward()
    assert env.current_labels == {"at_target_b", "visited_b"}
    assert not env._compute_success()
    # Just outside the tolerance is not "at" the target; the visit stays remembered.
    env.set_free_pose("puck_free", (TARGET_B[0] + 1.1 * TARGET_TOL, TARGET_B[1], PUCK_HALF_H))
    env.forward()
    assert env.current_labels == {"visited_b"}
    env.set_free_pose("puck_free", (TARGET_A[0], TARGET_A[1], PUCK_HALF_H))
    env.forward()
    assert env.current_labels == {"at_target_a", "visited_a", "visited_b"}
    assert env._compute_success() and achieved_mode(env) == "b_then_a"
    assert env._environment_state()[2:].tolist() == [1.0, 1.0]
    # The pusher low next to the puck touches it; high above it does not.
    env.set_gripper((TARGET_A[0] - PUCK_R - 0.01, TARGET_A[1], 0.01), opening=0.0)
    env.forward()
    assert "touching_puck" in env.current_labels
    env.set_gripper((TARGET_A[0], TARGET_A[1], 0.12), opening=0.0)
    env.forward()
    assert "touching_puck" not in env.current_labels
    # A new episode forgets the visits.
    env.reset(seed=1)
    assert not {"visited_a", "visited_b"} & env.current_labels
