"""cone_cover: expert success in both orders, hand-set labels, the memory failure (re-picking a placed cone)."""

from __future__ import annotations

import pytest
from _task_rollout import assert_rate, rollout

from lerobot_restruct.envs import get_task, make_env
from lerobot_restruct.envs.cone_cover import BLOCKS, KNOB_HALF, KNOB_Z, SOURCE, achieved_mode
from lerobot_restruct.envs.preferences import satisfies

EPISODES_PER_MODE = 8  # 100 per mode in benchmarks/expert_rates.py


@pytest.mark.parametrize("mode", ["blue_first", "green_first"])
def test_expert_covers_in_its_order(mode: str) -> None:
    spec = get_task("cone_cover")
    own = next(p for p in spec.preferences.values() if p.mode == mode)
    other = next(p for p in spec.preferences.values() if p.mode != mode)
    env = make_env("cone_cover")
    failed: dict[int, str] = {}
    for seed in range(EPISODES_PER_MODE):
        r = rollout("cone_cover", mode, seed, env=env)
        if not r["success"]:
            failed[seed] = f"expert failed after {r['steps']} steps"
            continue
        assert achieved_mode(r["trace"]) == mode, f"seed {seed}"
        assert satisfies(own.formula, r["trace"]) and not satisfies(other.formula, r["trace"]), f"seed {seed}"
        assert not any({"blue_uncovered", "green_uncovered"} & labels for labels in r["trace"]), f"seed {seed}"
    assert_rate(f"cone_cover/{mode}", failed, EPISODES_PER_MODE)


def test_labels_on_hand_set_states_and_the_memory_failure() -> None:
    spec = get_task("cone_cover")
    env = make_env("cone_cover", seed=0)
    env.set_gripper((0.0, 0.3, 0.2), opening=0.09)
    for i, xy in enumerate(SOURCE):
        env.set_free_pose(f"cone{i}_free", (*xy, 0.0))
    env.forward()
    trace = [env.current_labels]
    assert trace[0] == {"cone_at_source"}
    # Cone 0 over the blue block: covered.
    env.set_free_pose("cone0_free", (*BLOCKS["blue"], 0.0))
    env.forward()
    trace.append(env.current_labels)
    assert trace[-1] == {"cone_at_source", "blue_covered"}
    # Off-centre by more than the tolerance is not covering.
    env.set_free_pose("cone1_free", (*(BLOCKS["green"] + [0.0, 0.02]), 0.0))
    env.forward()
    assert "green_covered" not in env.current_labels and "cone_at_source" not in env.current_labels
    # The memory failure: the placed cone is picked up again (held by its knob) and moved to green.
    env.set_free_pose("cone1_free", (*SOURCE[1], 0.0))
    env.set_free_pose("cone0_free", (*BLOCKS["blue"], 0.05))
    env.set_gripper((*BLOCKS["blue"], 0.05 + KNOB_Z), opening=2 * KNOB_HALF[1] - 0.002)
    env.forward()
    trace.append(env.current_labels)
    assert {"holding_cone", "near_blue", "blue_uncovered"} <= trace[-1] and "blue_covered" not in trace[-1]
    env.set_gripper((0.0, 0.3, 0.2), opening=0.09)
    env.set_free_pose("cone0_free", (*BLOCKS["green"], 0.0))
    env.forward()
    trace.append(env.current_labels)
    assert {"green_covered", "blue_uncovered"} <= trace[-1]
    assert not satisfies(spec.preferences["phi1"].formula, trace)  # blue first, but then uncovered
    state = env._environment_state()
    assert state.shape == (8,) and state[6:].tolist() == [0.0, 1.0]
    env.reset(seed=1)
    assert "blue_uncovered" not in env.current_labels  # a new episode forgets
