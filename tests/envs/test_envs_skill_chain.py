"""skill_chain: expert does random subsets / orders, labels on hand-set states, ordered formulas, k/5."""

from __future__ import annotations

import numpy as np
import pytest
from _task_rollout import assert_rate, rollout

from lerobot_restruct.envs import get_task, make_env
from lerobot_restruct.envs.preferences import satisfies, skill_chain_progress
from lerobot_restruct.envs.skill_chain import (
    BAR,
    LED_BUTTON,
    SKILL_LABELS,
    SKILLS,
    SkillChainEnv,
    SkillChainExpert,
    ordered_formula,
    phase_ordered_formula,
)

EPISODES_PER_MODE = 8  # 100 per mode in benchmarks/expert_rates.py


@pytest.mark.parametrize("mode", ["subset", "all"])
def test_expert_does_its_skills_in_its_order(mode: str) -> None:
    env = make_env("skill_chain")
    seen_orders = set()
    failed: dict[int, str] = {}
    for seed in range(EPISODES_PER_MODE):
        r = rollout("skill_chain", mode, seed, env=env)
        want = [SKILL_LABELS[s] for s in r["expert"].skills]
        if r["outcome"] is not True:
            failed[seed] = f"wanted {want}, done {env.done}"
            continue
        assert env.done == want
        assert (2 <= len(want) <= 4) if mode == "subset" else (len(want) == 5)
        assert skill_chain_progress(want, r["trace"]) == len(want)
        assert satisfies(ordered_formula(want), r["trace"])
        assert r["success"] == (mode == "all")  # the env's own success: all five skills
        seen_orders.add(tuple(want))
    assert_rate(f"skill_chain/{mode}", failed, EPISODES_PER_MODE)
    assert len(seen_orders) >= 3  # random subsets / orders, not one fixed plan


def _fixed(skills: list[str]):
    """An expert factory for a fixed skill list."""
    return lambda env: SkillChainExpert(env, "all", np.random.default_rng(3), 0.1, skills=skills)


def test_env_order_is_its_success_and_phi1_is_satisfied() -> None:
    spec = get_task("skill_chain")
    phi1 = spec.preferences["phi1"]
    env = SkillChainEnv(order=phi1.order)
    skills = [s for s in SKILLS if SKILL_LABELS[s] in phi1.order]
    skills.sort(key=lambda s: phi1.order.index(SKILL_LABELS[s]))
    r = rollout("skill_chain", "all", 3, env=env, expert=_fixed(skills))
    assert r["success"] and env.progress() == 5
    assert satisfies(phi1.formula, r["trace"]) and not satisfies(spec.preferences["phi2"].formula, r["trace"])
    assert skill_chain_progress(phi1.order, r["trace"]) == 5
    assert skill_chain_progress(spec.preferences["phi2"].order, r["trace"]) < 5
    # A different order: the env's order-aware success does not fire, progress stops at the first mismatch.
    env2 = SkillChainEnv(order=phi1.order)
    swapped = [skills[1], skills[0], *skills[2:]]
    r2 = rollout("skill_chain", "all", 3, env=env2, expert=_fixed(swapped))
    assert not r2["success"] and env2.progress() == 0 and len(env2.done) == 5


def test_labels_on_hand_set_states() -> None:
    env = make_env("skill_chain", seed=0)
    env.set_gripper((0.0, 0.0, 0.15), opening=0.0)
    env.forward()
    assert env.current_labels == frozenset()
    env.set_joint_q("red_block", np.deg2rad(50))
    env.set_joint_q("blue_block", 0.05)
    env.set_joint_q("slider", 0.06)
    env.forward()
    assert env.current_labels == frozenset()  # below every threshold
    env.set_joint_q("red_block", np.deg2rad(70))
    env.set_joint_q("blue_block", 0.08)
    env.set_joint_q("slider", 0.09)
    env.forward()
    assert env.current_labels == {"block_rotated", "block_left", "slider_right"}
    # A button pressed once latches its light: led_on persists after the button springs back.
    env.set_joint_q("led_button", -0.012)
    env.forward()
    env.set_joint_q("led_button", 0.0)
    env.forward()
    assert "led_on" in env.current_labels and "bulb_on" not in env.current_labels
    assert env._environment_state()[:2].tolist() == [1.0, 0.0]
    assert env.done == ["block_rotated", "block_left", "slider_right", "led_on"]
    # Phase labels: the TCP low near an object; not when high above it.
    env.set_gripper((LED_BUTTON[0], LED_BUTTON[1], 0.05), opening=0.0)
    env.forward()
    assert "at_led_button" in env.current_labels and "at_red_block" not in env.current_labels
    env.set_gripper((BAR[0] + 0.02, BAR[1], 0.03), opening=0.0)
    env.forward()
    assert "at_red_block" in env.current_labels
    env.set_gripper((BAR[0], BAR[1], 0.12), opening=0.0)
    env.forward()
    assert not {"at_red_block", "at_led_button"} & env.current_labels
    # The blue block's phase label follows the block along its rail.
    env.set_gripper((0.2, 0.03, 0.03), opening=0.0)
    env.forward()
    assert "at_blue_block" in env.current_labels
    env.reset(seed=1)
    assert env.current_labels == frozenset() and env.done == []


def test_ordered_formula() -> None:
    order = ["turn_on_bulb", "move_slider", "turn_on_led"]
    f = ordered_formula(order)
    assert f == "(!slider_right U bulb_on) & (!led_on U slider_right) & F(led_on)"
    assert ordered_formula(["bulb_on", "slider_right", "led_on"]) == f  # labels work too

    def trace(seq: list[str]) -> list[frozenset[str]]:  # persistent labels, one new per two steps
        out, cur = [frozenset()], set()
        for lab in seq:
            cur.add(lab)
            out += [frozenset(cur)] * 2
        return out

    assert satisfies(f, trace(["bulb_on", "slider_right", "led_on"]))
    assert satisfies(f, trace(["bulb_on", "block_left", "slider_right", "led_on"]))  # other skills between
    assert not satisfies(f, trace(["slider_right", "bulb_on", "led_on"]))
    assert not satisfies(f, trace(["bulb_on", "slider_right"]))
    for bad, msg in (([], "empty"), (["led_on", "turn_on_led"], "repeats"), (["fly"], "valid skills")):
        with pytest.raises(ValueError, match=msg):
            ordered_formula(bad)
    with pytest.raises(ValueError, match="repeats"):
        SkillChainEnv(order=["turn_on_led", "led_on"])


def test_preferences_are_two_full_orders() -> None:
    spec = get_task("skill_chain")
    for name in ("phi1", "phi2"):
        p = spec.preferences[name]
        # The formula is over the skills' phase labels (groundable to clusters), the order over the skill labels.
        assert sorted(p.order) == sorted(SKILL_LABELS.values()) and p.formula == phase_ordered_formula(p.order)
        assert p.text.count("then") == 4
    assert spec.preferences["phi1"].order != spec.preferences["phi2"].order


def test_generate_stores_subset_demos(tmp_path) -> None:
    from lerobot_restruct.envs.generate import generate_dataset
    from lerobot_restruct.skeleton.dataset import load_dataset_episodes

    spec = get_task("skill_chain")
    root = generate_dataset("skill_chain", 2, tmp_path / "ds", seed=0, modes=["subset"], progress=False)
    eps, _, _ = load_dataset_episodes(root)
    assert len(eps) == 2
    for ep in eps:
        final = ep.labels[-1]
        done = final & set(SKILL_LABELS.values())
        # Each stored demo ends with a skill just done; the last frame is the state before the final step.
        assert 1 <= len(done) <= 4
        assert ep.expert_mode is not None and set(ep.expert_mode.tolist()) == {spec.mode_index("subset")}
