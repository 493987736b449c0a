"""Task suite core (registry, env API, generate / reading the dataset back) and the stack_cube and peg_insert tasks."""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
import pytest
from _task_rollout import assert_rate

from lerobot_restruct.envs import TASKS, get_task, make_env, make_expert
from lerobot_restruct.envs.generate import generate_dataset, mode_schedule
from lerobot_restruct.envs.preferences import satisfies, skill_chain_progress
from lerobot_restruct.envs.stack_cube import HALF
from lerobot_restruct.scripts.generate import main
from lerobot_restruct.skeleton.dataset import load_dataset_episodes

MY_TASKS = ["stack_cube", "peg_insert"]


def run_expert(name: str, mode: str, seed: int, noise: float = 0.1, env=None):
    """One expert episode; returns (success, label trace incl. the reset's labels, steps)."""
    spec = get_task(name)
    env = env or make_env(name)
    obs, info = env.reset(seed=seed)
    expert = make_expert(spec, env, mode, seed, noise)
    trace = [info["labels"]]
    success = False
    steps = 0
    while True:
        obs, _, terminated, truncated, info = env.step(expert.act(obs, info))
        steps += 1
        trace.append(info["labels"])
        success = success or info["is_success"]
        if terminated or truncated:
            return success, trace, steps


# ---------------------------------------------------------------- registry and env API
@pytest.mark.parametrize("name", MY_TASKS)
def test_spec_matches_env_spaces_and_registrations(name: str) -> None:
    from lerobot.envs.configs import EnvConfig

    spec = get_task(name)
    env = gym.make(spec.gym_id, disable_env_checker=True)
    obs, info = env.reset(seed=0)
    assert obs["agent_pos"].shape == (spec.state_dim,) and obs["agent_pos"].dtype == np.float32
    assert obs["environment_state"].shape == (spec.env_state_dim,)
    assert env.action_space.shape == (spec.action_dim,)
    assert isinstance(info["labels"], frozenset) and info["labels"] <= set(spec.labels)
    assert info["is_success"] is False
    obs, reward, terminated, truncated, info = env.step(np.zeros(spec.action_dim, dtype=np.float32))
    assert set(obs) == {"agent_pos", "environment_state"} and not terminated
    assert spec.modes and "phi1" in spec.preferences
    cfg = EnvConfig.get_choice_class(name)()
    assert cfg.gym_id == spec.gym_id and cfg.features["agent_pos"].shape == (spec.state_dim,)
    assert cfg.gym_kwargs["episode_length"] == spec.max_episode_steps


def test_unknown_task_and_bad_action_are_clear_errors() -> None:
    with pytest.raises(KeyError, match="valid tasks: .*stack_cube"):
        get_task("stack_cubes")
    env = make_env("stack_cube", seed=0)
    with pytest.raises(ValueError, match="4 values"):
        env.step(np.zeros(3))
    with pytest.raises(ValueError, match="non-finite"):
        env.step(np.array([0, 0, np.nan, 0]))
    with pytest.raises(ValueError, match="valid modes"):
        make_expert(get_task("stack_cube"), env, "blue_on_red", 0)


@pytest.mark.gl
def test_pixels_observation_and_render() -> None:
    env = make_env("stack_cube", pixels=True, image_size=(48, 64), render_size=(60, 80), seed=0)
    obs, _ = env.reset(seed=1)
    assert obs["pixels"].shape == (48, 64, 3) and obs["pixels"].dtype == np.uint8
    assert obs["pixels"].std() > 5  # a real image, not a blank buffer
    assert env.render().shape == (60, 80, 3)
    env.close()


def test_same_seed_same_episode() -> None:
    a = run_expert("peg_insert", "white_in", seed=11)
    b = run_expert("peg_insert", "white_in", seed=11)
    assert a == b


# ---------------------------------------------------------------- experts, every mode
@pytest.mark.parametrize("name", MY_TASKS)
def test_expert_succeeds_in_every_mode(name: str) -> None:
    spec = get_task(name)
    env = make_env(name)
    for mode in spec.modes:
        seeds = [100 + i for i in range(15)]
        results = [run_expert(name, mode, seed=s, env=env) for s in seeds]
        failed = {s: f"expert failed after {r[2]} steps" for s, r in zip(seeds, results, strict=True) if not r[0]}
        assert_rate(f"{name}/{mode}", failed, len(seeds))
        results = [r for r in results if r[0]]
        assert max(r[2] for r in results) <= 120, "episodes must stay short for CPU training"
        # The demonstrated mode is the one the preference of that mode selects (SRP on ground-truth labels).
        for pref in spec.preferences.values():
            if pref.mode is not None and pref.name in ("phi1", "phi2"):
                sat = [satisfies(pref.formula, r[1]) for r in results]
                assert all(sat) if pref.mode == mode else not any(sat), (name, mode, pref.name)


# ---------------------------------------------------------------- labels on hand-set states
def test_stack_cube_labels_and_success_on_hand_set_states() -> None:
    env = make_env("stack_cube", seed=0)
    # Red held between the fingers, in the air.
    env.set_gripper((0.0, -0.12, 0.08), opening=2 * HALF - 0.002)
    env.set_free_pose("red_free", (0.0, -0.12, 0.08))
    env.forward()
    assert {"holding_red", "red_lifted"} <= env.current_labels
    assert not {"holding_green", "red_on_green", "gripper_open"} & env.current_labels
    # Red on green, released: success.
    env.set_gripper((0.0, 0.0, 0.2), opening=0.09)
    env.set_free_pose("green_free", (0.0, 0.12, HALF))
    env.set_free_pose("red_free", (0.005, 0.12, 3 * HALF))
    env.forward()
    assert "red_on_green" in env.current_labels and "green_on_red" not in env.current_labels
    assert env._compute_success()
    # Same stack but still gripped: not released, no success.
    env.set_gripper((0.005, 0.12, 3 * HALF), opening=2 * HALF - 0.002)
    env.forward()
    assert "holding_red" in env.current_labels and not env._compute_success()
    # Off by more than half a width: not stacked.
    env.set_gripper((0.0, 0.0, 0.2), opening=0.09)
    env.set_free_pose("red_free", (0.025, 0.12, 3 * HALF))
    env.forward()
    assert "red_on_green" not in env.current_labels and not env._compute_success()
    # Green on red.
    env.set_free_pose("red_free", (0.0, -0.12, HALF))
    env.set_free_pose("green_free", (0.0, -0.12, 3 * HALF))
    env.forward()
    assert "green_on_red" in env.current_labels and env._compute_success()


def _place_peg(env, end: str, depth: float, lateral: float = 0.0) -> None:
    """Put the peg along the hole axis with ``end``'s tip ``depth`` past the front face, gripped."""
    sign = 1.0 if end == "orange" else -1.0
    orange_dir = sign * env.hole_axis
    tip = env.hole_center + env.hole_axis * depth + env.hole_lateral * lateral
    centre = tip - env.hole_axis * env.half_len
    yaw = math.atan2(orange_dir[1], orange_dir[0])
    env.set_free_pose("peg_free", centre, (math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)))
    env.set_gripper(centre, yaw=yaw, opening=2 * env.half_w - 0.002)
    env.forward()


def test_peg_insert_labels_and_success_on_hand_set_states() -> None:
    env = make_env("peg_insert", seed=3)
    _place_peg(env, "orange", 0.04)
    assert {"holding_peg", "orange_facing_hole", "orange_end_in_hole", "peg_at_hole"} <= env.current_labels
    assert "white_end_in_hole" not in env.current_labels and env._compute_success()
    _place_peg(env, "white", 0.04)
    assert {"white_facing_hole", "white_end_in_hole"} <= env.current_labels and env._compute_success()
    _place_peg(env, "white", 0.02)  # not deep enough
    assert "white_end_in_hole" not in env.current_labels and not env._compute_success()
    _place_peg(env, "orange", 0.04, lateral=env.hole_half + 0.01)  # beside the hole (inside the wall)
    assert "orange_end_in_hole" not in env.current_labels and not env._compute_success()
    # On the table after reset: nothing about the hole holds.
    env.reset(seed=3)
    assert not {"holding_peg", "peg_lifted", "orange_end_in_hole", "white_end_in_hole"} & env.current_labels
    assert "gripper_open" in env.current_labels


def test_peg_insert_randomizes_within_the_papers_ranges() -> None:
    env = make_env("peg_insert")
    sizes = []
    for s in range(8):
        env.reset(seed=s)
        sizes.append((env.half_len, env.half_w))
        assert 0.075 <= env.half_len <= 0.10 and 0.015 <= env.half_w <= 0.025
        assert math.isclose(env.hole_half, env.half_w + 0.02)
    assert len(set(sizes)) == 8


# ---------------------------------------------------------------- preference checkers
def test_skill_chain_progress_counts_the_ordered_prefix() -> None:
    tr = [set(), {"a"}, {"a", "b"}, {"a", "b", "c"}]
    assert skill_chain_progress(["a", "b", "c"], tr) == 3
    assert skill_chain_progress(["a", "c", "b"], tr) == 1  # b was done before c
    assert skill_chain_progress(["b", "a"], tr) == 0
    assert skill_chain_progress(["a", "b", "d"], tr) == 2
    with pytest.raises(ValueError, match="repeats"):
        skill_chain_progress(["a", "a"], tr)


def test_satisfies_judges_label_traces() -> None:
    f = get_task("stack_cube").preferences["phi1"].formula
    assert satisfies(f, [set(), {"holding_red"}, {"red_on_green"}])
    assert not satisfies(f, [set(), {"holding_green"}, {"green_on_red"}])
    assert not satisfies(f, [set(), {"red_on_green"}, {"green_on_red"}])


# ---------------------------------------------------------------- datasets
def test_mode_schedule_exact_mix() -> None:
    spec = get_task("stack_cube")
    rng = np.random.default_rng(0)
    s = mode_schedule(spec, 10, None, rng)
    assert sorted(s) == sorted(["red_on_green"] * 5 + ["green_on_red"] * 5)
    s = mode_schedule(spec, 4, {"red_on_green": 3, "green_on_red": 1}, rng)
    assert s.count("red_on_green") == 3
    with pytest.raises(ValueError, match="valid modes"):
        mode_schedule(spec, 4, ["red_on_blue"], rng)


@pytest.mark.gl
def test_dataset_round_trip_through_lerobot_dataset(tmp_path) -> None:
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    spec = get_task("stack_cube")
    root = generate_dataset("stack_cube", 4, tmp_path / "ds", seed=5, pixels=True, image_size=(32, 32), progress=False)
    ds = LeRobotDataset("local/stack_cube", root=root)
    assert ds.num_episodes == 4
    assert ds.meta.features["labels"]["names"] == spec.labels
    assert not any(k.startswith("observation.") and "label" in k for k in ds.meta.features)
    item = ds[3]
    assert item["observation.state"].shape == (spec.state_dim,)
    assert item["observation.environment_state"].shape == (spec.env_state_dim,)
    assert item["observation.image"].shape == (3, 32, 32)
    assert item["task"] == spec.description
    eps, _, _ = load_dataset_episodes(root, with_images=True)
    assert [e.episode_index for e in eps] == [0, 1, 2, 3] and sum(len(e) for e in eps) == ds.num_frames
    assert sorted(e.mode for e in eps) == [0, 0, 1, 1]
    np.testing.assert_allclose(eps[0].feature("observation.state")[3], ds[3]["observation.state"].numpy(), atol=1e-6)
    assert eps[0].images.shape == (len(eps[0]), 32, 32, 3)
    # Stored labels are the env's: replay episode 0's actions from its seed-free start (the scene is fixed).
    env = make_env("stack_cube")
    _, info = env.reset(seed=0)
    assert eps[0].labels[0] == info["labels"]
    # Each demo ends in success: its last frames show the stack, its first frames the open gripper.
    for e in eps:
        mode = spec.modes[e.mode]
        assert mode in e.labels[-1] and "gripper_open" in e.labels[0]
        assert e.observations.shape == (len(e), spec.state_dim + spec.env_state_dim)


def test_generate_is_deterministic_and_refuses_a_non_empty_root(tmp_path, capsys) -> None:
    a = generate_dataset("peg_insert", 2, tmp_path / "a", seed=9, progress=False)
    b = generate_dataset("peg_insert", 2, tmp_path / "b", seed=9, progress=False)
    (ea, _, _), (eb, _, _) = load_dataset_episodes(a), load_dataset_episodes(b)
    for x, y in zip(ea, eb, strict=True):
        np.testing.assert_array_equal(x.actions, y.actions)
        np.testing.assert_array_equal(x.observations, y.observations)
        assert x.labels == y.labels
    assert main(["--task", "peg_insert", "--episodes", "1", "--root", str(a)]) == 2
    assert "exists and is not empty" in capsys.readouterr().err
    assert main(["--task", "nope", "--episodes", "1", "--root", str(tmp_path / "c")]) == 2
    assert not (tmp_path / "c").exists()
    # No temporary folder is left behind.
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a", "b"]


def test_all_registered_tasks_have_consistent_specs() -> None:
    for name, spec in TASKS.items():
        assert spec.name == name and spec.gym_id in gym.registry
        assert len(spec.modes) >= 2 and "phi1" in spec.preferences
        assert set(spec.labels) and len(set(spec.labels)) == len(spec.labels)


def test_env_config_pixels_features_and_bad_obs_type() -> None:
    from lerobot.envs.configs import EnvConfig
    from lerobot.envs.utils import env_to_policy_features

    cls = EnvConfig.get_choice_class("peg_insert")
    feats = env_to_policy_features(cls(obs_type="pixels_state", observation_height=32, observation_width=40))
    assert feats["observation.image"].shape == (3, 32, 40)
    assert feats["observation.state"].shape == (9,) and feats["action"].shape == (5,)
    with pytest.raises(ValueError, match="obs_type must be one of"):
        cls(obs_type="rgb")


def test_episode_length_truncates() -> None:
    env = make_env("stack_cube", max_episode_steps=3)
    env.reset(seed=0)
    flags = [env.step(np.zeros(4, dtype=np.float32))[3] for _ in range(3)]
    assert flags == [False, False, True]


def test_rate_assertion_tolerates_one_marginal_seed_not_two() -> None:
    from _task_rollout import allowed_failures

    assert [allowed_failures(n) for n in (2, 8, 15, 20, 100)] == [1, 1, 1, 1, 5]
    assert_rate("x", {3: "failed"}, 20)  # 19/20: a rate, not "every seed"
    with pytest.raises(AssertionError, match=r"18/20 seeds succeeded, at most 1 may fail \(seed 3: a; seed 7: b\)"):
        assert_rate("x", {7: "b", 3: "a"}, 20)
    with pytest.raises(ValueError, match="at least one seed"):
        allowed_failures(0)
