"""avoid_strip: success needs the hand open (released), so every demonstration ends with its release.

With success read from finger contact alone, a one-step loss of pad contact as the closed gripper set the object
on the table ended the episode before the release: 2, 5 and 4 of 100 demonstrations at generation seeds 23, 5
and 11 never opened the gripper. At seed 23 the only representative of the near pass with the strip at +y was
one of them, so the steered phi2 plan held no opening action there and 75 of 150 rollouts held the object at
the goal until the step limit (BENCHMARKS.md, "avoid_strip (issue 19)").
"""

from __future__ import annotations

from lerobot_restruct.envs import get_task, make_env, make_expert
from lerobot_restruct.envs.avoid_strip import GOAL, HALF
from lerobot_restruct.envs.generate import DEFAULT_NOISE

SEEDS = 40  # per mode


def test_closed_hand_off_the_object_at_the_goal_is_not_success() -> None:
    env = make_env("avoid_strip", seed=0)
    env.set_free_pose("pot_free", (GOAL[0], GOAL[1], HALF))
    # The pads closed to the object's width, just above it: no contact, but nothing was let go.
    env.set_gripper((GOAL[0], GOAL[1], 2 * HALF + 0.03), opening=2 * HALF - 0.001)
    env.forward()
    assert not env.finger_touching(env._pot_geoms)
    assert "object_at_goal" not in env.current_labels and not env._compute_success()
    env.set_gripper((GOAL[0], GOAL[1], 2 * HALF + 0.03), opening=env.max_opening)
    env.forward()
    assert env.current_labels == {"object_at_goal"} and env._compute_success()


def test_every_demonstration_opens_the_gripper_before_success() -> None:
    spec, env = get_task("avoid_strip"), make_env("avoid_strip")
    for mode in ("near", "far"):
        for seed in range(SEEDS):
            obs, info = env.reset(seed=seed)
            expert = make_expert(spec, env, mode, seed, DEFAULT_NOISE)
            opened = False
            for _ in range(env._max_episode_steps):
                action = expert.act(obs, info)
                opened |= expert.phase >= 7 and action[-1] < 0  # phase 7: release
                obs, _, terminated, truncated, info = env.step(action)
                if info["is_success"] or terminated or truncated:
                    break
            assert info["is_success"], f"{mode} seed {seed}"
            assert opened, f"{mode} seed {seed}: success before the gripper opened"
