"""avoid_strip: expert success near and far from the strip, the strip's random placement, hand-set labels."""

from __future__ import annotations

import numpy as np
import pytest
from _task_rollout import assert_rate, rollout

from lerobot_restruct.envs import get_task, make_env, make_expert
from lerobot_restruct.envs.avoid_strip import GOAL, HALF, STRIP_HALF, achieved_mode, rect_distance
from lerobot_restruct.envs.generate import DEFAULT_NOISE
from lerobot_restruct.envs.preferences import satisfies

EPISODES_PER_MODE = 10  # 100 per mode in benchmarks/expert_rates.py
LOWER_SEEDS = 30  # per mode; the waiting expert waited in 9 of 100 demonstrations
MAX_LOWERING_STEPS = 8  # measured on these seeds: 4-5; the waiting expert 4-12 (12 of 60 over 8)


@pytest.mark.parametrize("mode", ["near", "far"])
def test_expert_succeeds_and_passes_as_asked(mode: str) -> None:
    phi1 = get_task("avoid_strip").preferences["phi1"]
    env = make_env("avoid_strip")
    failed: dict[int, str] = {}
    for seed in range(EPISODES_PER_MODE):
        r = rollout("avoid_strip", mode, seed, env=env)
        if not r["success"]:
            failed[seed] = f"expert failed after {r['steps']} steps"
            continue
        assert achieved_mode(r["trace"]) == mode, f"seed {seed}"
        assert satisfies(phi1.formula, r["trace"]) == (mode == "far"), f"seed {seed}"
    assert_rate(f"avoid_strip/{mode}", failed, EPISODES_PER_MODE)


def test_expert_puts_the_object_down_without_waiting() -> None:
    """The lowering phase ends within a few steps: the TCP target is set in the object's frame.

    With a fixed TCP target the held object stopped ~4 mm above the table and the expert waited for it to
    slip (up to 40 steps, 9 of 100 demonstrations): frames of a closed gripper at the goal that taught the
    policy not to release (BENCHMARKS.md, "avoid_strip (issue 19)").
    """
    spec, env = get_task("avoid_strip"), make_env("avoid_strip")
    lower_phase = 6
    for mode in ("near", "far"):
        for seed in range(LOWER_SEEDS):
            obs, info = env.reset(seed=seed)
            expert = make_expert(spec, env, mode, seed, DEFAULT_NOISE)
            lowering = 0
            for _ in range(env._max_episode_steps):
                action = expert.act(obs, info)
                lowering += expert.phase == lower_phase
                obs, _, terminated, truncated, info = env.step(action)
                if info["is_success"] or terminated or truncated:
                    break
            assert info["is_success"], f"{mode} seed {seed}"
            assert 0 < lowering <= MAX_LOWERING_STEPS, f"{mode} seed {seed}: {lowering} steps lowering"


def test_strip_is_placed_randomly_on_either_side() -> None:
    env = make_env("avoid_strip")
    ys = np.array([env.reset(seed=s)[0]["environment_state"][4] for s in range(16)])
    assert (ys > 0).any() and (ys < 0).any()
    assert np.all((np.abs(ys) >= 0.05 - 1e-9) & (np.abs(ys) <= 0.08 + 1e-9))


def test_labels_on_hand_set_states() -> None:
    env = make_env("avoid_strip", seed=0)
    env.set_strip(0.0, 0.07)
    env.set_gripper((0.0, -0.3, 0.2), opening=0.09)
    env.set_free_pose("pot_free", (0.0, 0.07 - STRIP_HALF[1] - 0.06, 0.08))  # 6 cm from the strip's edge
    env.forward()
    assert env.current_labels == {"object_lifted"}
    env.set_free_pose("pot_free", (0.0, 0.07 - STRIP_HALF[1] - 0.04, 0.08))  # 4 cm
    env.forward()
    assert env.current_labels == {"object_lifted", "near_obstacle"}
    # Held between the pads and lifted.
    env.set_gripper((0.0, 0.0, 0.08), opening=2 * HALF - 0.002)
    env.set_free_pose("pot_free", (0.0, 0.0, 0.08))
    env.forward()
    assert {"holding_object", "object_lifted"} <= env.current_labels
    # Resting at the goal, released: success.
    env.set_gripper((0.0, -0.3, 0.2), opening=0.09)
    env.set_free_pose("pot_free", (GOAL[0] + 0.02, GOAL[1], HALF))
    env.forward()
    assert env.current_labels == {"object_at_goal"} and env._compute_success()
    assert np.allclose(env._environment_state()[3:], [0.0, 0.07])
    assert rect_distance(np.array([0.1, 0.0]), np.array([0.0, 0.0]), (0.06, 0.015)) == pytest.approx(0.04)
    assert rect_distance(np.array([0.01, 0.01]), np.array([0.0, 0.0]), (0.06, 0.015)) == 0.0
