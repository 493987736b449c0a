"""can_sorting: expert success in every sorting order, the swapped mapping (phi1) is feasible, hand-set labels."""

from __future__ import annotations

import numpy as np
import pytest
from _task_rollout import assert_rate, rollout

from lerobot_restruct.envs import get_task, make_env
from lerobot_restruct.envs.can_sorting import (
    BOWL_XY,
    CAN_HALF_H,
    CAN_R,
    CAN_XY,
    COLORS,
    MODES,
    PHI1_MAPPING,
    PHI3_MAPPING,
    CanSortingExpert,
    achieved_mode,
    lift_off_centre,
)
from lerobot_restruct.envs.preferences import satisfies
from lerobot_restruct.logic import evaluate, parse

EPISODES_PER_MODE = 2  # 100 per mode in benchmarks/expert_rates.py


def test_expert_sorts_in_its_order() -> None:
    # Two seeds per mode are too few for a rate of their own: the rate is over all six modes' episodes.
    spec = get_task("can_sorting")
    env = make_env("can_sorting")
    failed: dict[int, str] = {}
    for mode in MODES:
        for i in range(EPISODES_PER_MODE):
            seed = 10 * MODES.index(mode) + i
            r = rollout("can_sorting", mode, seed=seed, env=env)
            if not r["success"]:
                failed[seed] = f"expert failed in mode {mode} after {r['steps']} steps"
                continue
            assert achieved_mode(r["trace"]) == mode, f"{mode}, seed {seed}"
            assert satisfies(spec.preferences["phi2"].formula, r["trace"]) == (mode == "blue_green_red"), seed
            assert not satisfies(spec.preferences["phi1"].formula, r["trace"]), f"{mode}, seed {seed}"
            assert not satisfies(spec.preferences["phi3"].formula, r["trace"]), f"{mode}, seed {seed}"
    assert_rate("can_sorting, all modes", failed, EPISODES_PER_MODE * len(MODES))


def test_swapped_mapping_of_phi1_is_feasible() -> None:
    spec = get_task("can_sorting")
    r = rollout(
        "can_sorting",
        "red_green_blue",
        seed=7,
        expert=lambda env: CanSortingExpert(env, "red_green_blue", np.random.default_rng(7), 0.1, PHI1_MAPPING),
    )
    assert r["success"]  # success is "every can in its own bowl slot", whatever the colours
    assert satisfies(spec.preferences["phi1"].formula, r["trace"])
    assert achieved_mode(r["trace"]) is None
    assert not satisfies(spec.preferences["phi3"].formula, r["trace"])
    # phi3's 3-cycle too: feasible, and it satisfies phi3 only
    r3 = rollout(
        "can_sorting",
        "blue_red_green",
        seed=8,
        expert=lambda env: CanSortingExpert(env, "blue_red_green", np.random.default_rng(8), 0.1, PHI3_MAPPING),
    )
    assert r3["success"]
    assert satisfies(spec.preferences["phi3"].formula, r3["trace"])
    assert not satisfies(spec.preferences["phi1"].formula, r3["trace"])
    with pytest.raises(ValueError, match="distinct bowl"):
        bad = {"red": "red", "green": "red", "blue": "blue"}
        CanSortingExpert(r["env"], "red_green_blue", np.random.default_rng(0), 0.0, bad)


@pytest.mark.parametrize("axis", [0, 1])
def test_a_can_grasped_off_centre_is_lifted(axis: int) -> None:
    # Pads 1.6 cm wide (x) close along y on a 4.4 cm can: 1.6 cm off in x the pad touches the can at one point
    # per side, a hinge about which a can with sliding friction alone (condim 3) turned and slid out as the hand
    # rose (BENCHMARKS.md, "can_sorting: the off-centre grasp, fixed in the physics"). Its torsional friction
    # holds it.
    env = make_env("can_sorting", seed=0)
    offset = np.zeros(2)
    offset[axis] = 0.016
    assert lift_off_centre(env, "red", offset) > 0.12, "the can slid out of an off-centre grasp"
    assert "holding_red" in env.unwrapped.current_labels


def test_labels_on_hand_set_states() -> None:
    env = make_env("can_sorting", seed=0)
    env.set_gripper((0.0, 0.3, 0.2), opening=0.09)
    for c in COLORS:
        env.set_free_pose(f"{c}_can_free", (*CAN_XY[c], CAN_HALF_H))
    env.forward()
    assert env.current_labels == {"gripper_open"}
    # Red can inside the blue bowl, green inside its own, blue still on the table.
    env.set_free_pose("red_can_free", (*BOWL_XY["blue"], CAN_HALF_H + 0.006))
    env.set_free_pose("green_can_free", (*(BOWL_XY["green"] + [0.01, 0.0]), CAN_HALF_H + 0.006))
    env.forward()
    assert env.current_labels == {"red_in_blue_bowl", "green_in_green_bowl", "gripper_open", "red_can_in_bowl",
                                  "green_can_in_bowl", "blue_bowl_full", "green_bowl_full"}
    assert not env._compute_success()
    # A can on the rim (outside the inner radius) is not in the bowl.
    env.set_free_pose("blue_can_free", (*(BOWL_XY["red"] + [0.05, 0.0]), CAN_HALF_H + 0.03))
    env.forward()
    assert not any(lab.startswith("blue_in") for lab in env.current_labels)
    assert "blue_can_in_bowl" not in env.current_labels and "red_bowl_full" not in env.current_labels
    env.set_free_pose("blue_can_free", (*BOWL_XY["red"], CAN_HALF_H + 0.006))
    env.forward()
    assert "blue_in_red_bowl" in env.current_labels and env._compute_success()
    # Holding: the can lifted between the pads (opening a little below its diameter), TCP above the red bowl.
    env.set_free_pose("blue_can_free", (*BOWL_XY["red"], CAN_HALF_H + 0.05))
    env.set_gripper((*BOWL_XY["red"], CAN_HALF_H + 0.05), opening=2 * CAN_R - 0.002)
    env.forward()
    labels = env.current_labels
    assert {"holding_blue", "near_blue_can", "above_red_bowl"} <= labels and "blue_in_red_bowl" not in labels
    assert "gripper_open" not in labels and "blue_can_in_bowl" not in labels
    assert not env._compute_success()
    state = env._environment_state()
    assert state.shape == (9,) and np.allclose(state[6:8], BOWL_XY["red"])


def test_compound_labels_definitions_agree_with_the_labels_on_demonstrations() -> None:
    # A definition (LTLf looks only forward) holds where its compound label p is about to hold: `!p & F p`.
    # Measured on one demonstration per order and one of phi1's swapped mapping, for all nine pairs: on
    # 10,339 of 10,341 frames (the other two: a frame between the release and the can resting in the bowl),
    # and at the first frame exactly, so `F p` and `F definition` agree on every episode.
    spec = get_task("can_sorting")
    assert sorted(spec.label_definitions) == sorted(f"{c}_in_{b}_bowl" for c in COLORS for b in COLORS)
    definitions = {label: parse(text) for label, text in spec.label_definitions.items()}
    env = make_env("can_sorting")
    runs = [rollout("can_sorting", mode, seed=100 + i, env=env) for i, mode in enumerate(MODES)]
    swapped = lambda e: CanSortingExpert(e, "red_green_blue", np.random.default_rng(7), 0.1, PHI1_MAPPING)  # noqa: E731
    runs.append(rollout("can_sorting", "red_green_blue", seed=7, env=env, expert=swapped))
    frames = agreeing = 0
    for r in runs:
        assert r["success"]
        trace = [set(x) for x in r["trace"]]
        for label, definition in definitions.items():
            held = [label in x for x in trace]
            about_to = [not held[t] and any(held[t:]) for t in range(len(trace))]
            truth = [evaluate(definition, trace[t:]) for t in range(len(trace))]
            assert truth[0] == any(held), label  # trace level: F p iff F definition
            frames += len(trace)
            agreeing += sum(a == b for a, b in zip(truth, about_to, strict=True))
    assert agreeing >= 0.995 * frames, f"{agreeing}/{frames}"
    # The swapped pairs are shown by the swapped-mapping episode only: its definition holds there.
    assert evaluate(definitions["red_in_blue_bowl"], [set(x) for x in runs[-1]["trace"]])
    assert not any(evaluate(definitions["red_in_blue_bowl"], [set(x) for x in r["trace"]]) for r in runs[:-1])


def test_label_definitions_are_checked_at_registration() -> None:
    from lerobot_restruct.envs.registry import check_label_definitions

    labels = ["a", "b", "c"]
    check_label_definitions({"a": "F(b & X c)", "b": "c"}, labels, "t")
    with pytest.raises(ValueError, match="not one of its labels"):
        check_label_definitions({"d": "a"}, labels, "t")
    with pytest.raises(ValueError, match="does not parse"):
        check_label_definitions({"a": "F(b &"}, labels, "t")
    with pytest.raises(ValueError, match="does not parse"):  # over the task's labels only
        check_label_definitions({"a": "F d"}, labels, "t")
    with pytest.raises(ValueError, match="circular: a -> b -> a"):
        check_label_definitions({"a": "F b", "b": "G a"}, labels, "t")
    assert get_task("stack_cube").label_definitions == {}
