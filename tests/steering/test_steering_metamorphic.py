"""Metamorphic tests of steering over every task's skeleton (issue 17).

For each task of the suite, a small skeleton is extracted from four scripted-expert demonstrations (both
modes, a tiny history RNN: seconds per task) and a small policy is built on it. The relations, which hold
whatever the skeleton looks like:

* a preference every representative trajectory satisfies (a tautology over labels, ``true``, ``F`` of a
  label every demonstration reaches) leaves the steered policy's actions identical to the base policy's
  on recorded rollouts (DESIGN.md: steering changes behaviour only where the preference constrains it);
* steering twice with the same preference equals steering once (skeleton and actions);
* steering with phi, then with psi, is accepted exactly where steering with ``(phi) & (psi)`` is.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch
from lerobot.configs import FeatureType, PolicyFeature

from lerobot_restruct.configuration_restruct import RestructConfig
from lerobot_restruct.envs import TASKS, get_task, make_env, make_expert
from lerobot_restruct.modeling_restruct import RestructPolicy
from lerobot_restruct.skeleton import Skeleton
from lerobot_restruct.skeleton.episodes import EpisodeArrays
from lerobot_restruct.skeleton.extract import ExtractionConfig
from lerobot_restruct.skeleton.extract.pipeline import extract
from lerobot_restruct.steering import steer_skeleton
from lerobot_restruct.steering.errors import SteeringError

torch.set_num_threads(1)
KEYS = ["observation.state", "observation.environment_state"]
N_DEMOS = 4


def _demos(name: str) -> list[EpisodeArrays]:
    """Scripted-expert demonstrations of ``name``, alternating its modes (what dataset generation records)."""
    spec = get_task(name)
    env = make_env(name)
    modes = list(spec.modes)
    out = []
    for k in range(N_DEMOS):
        obs, info = env.reset(seed=k)
        expert = make_expert(spec, env, modes[k % len(modes)], k, 0.1)
        judge = getattr(expert, "demo_outcome", None)
        rows, actions, labels = [], [], []
        for _ in range(env._max_episode_steps):
            a = np.asarray(expert.act(obs, info), np.float32)
            rows.append(np.concatenate([obs["agent_pos"], obs["environment_state"]]).astype(np.float32))
            actions.append(a)
            labels.append(frozenset(info["labels"]))
            obs, _, terminated, truncated, info = env.step(a)
            if (judge is not None and judge(info) is not None) or terminated or truncated:
                break
        out.append(EpisodeArrays(k, np.asarray(rows), np.asarray(actions), np.arange(len(rows)), labels, None))
    env.close()
    return out


class Task:
    """One task's skeleton, a base policy on it, and its demonstrations as recorded rollouts."""

    def __init__(self, name: str) -> None:
        self.name = name
        self.spec = get_task(name)
        self.demos = _demos(name)
        cfg = ExtractionConfig.from_dict({"seed": 0, "rnn": {"epochs": 1, "steps_per_epoch": 4},
                                          "lstar": {"max_rounds": 3}, "representatives": {"min_episodes": N_DEMOS}})
        self.skeleton: Skeleton = extract(self.demos, cfg, KEYS, list(self.spec.labels), progress=False).skeleton
        state_dim = len(self.demos[0].observations[0]) - self.spec.env_state_dim
        torch.manual_seed(0)
        config = RestructConfig(
            skeleton=self.skeleton.to_json(),
            device="cpu",
            input_features={
                "observation.state": PolicyFeature(FeatureType.STATE, (state_dim,)),
                "observation.environment_state": PolicyFeature(FeatureType.ENV, (self.spec.env_state_dim,)),
            },
            output_features={"action": PolicyFeature(FeatureType.ACTION, (self.spec.action_dim,))},
            encoder_hidden_dims=[16], embed_dim=8, residual_hidden_dims=[16], attention_dim=8,
        )
        self.policy = RestructPolicy(config)
        self.policy.eval()
        self.state_dim = state_dim

    def actions(self, policy: RestructPolicy) -> torch.Tensor:
        """The policy's actions ``[T, B, A]`` on the demonstrations' observations (all demos side by side)."""
        policy.reset()
        n = min(len(ep.observations) for ep in self.demos)
        obs = np.stack([ep.observations[:n] for ep in self.demos], axis=1)  # [T, B, D]
        out = []
        for t in range(n):
            x = torch.from_numpy(obs[t])
            out.append(policy.select_action({"observation.state": x[:, : self.state_dim],
                                             "observation.environment_state": x[:, self.state_dim:]}))
        policy.reset()
        return torch.stack(out)

    def _seen(self) -> tuple[list[str], list[str]]:
        """The labels that hold on some step of every representative trajectory, and of some."""
        seen = [set().union(*map(set, tr.labels or [])) for tr in self.skeleton.trajectories]
        return (sorted(set.intersection(*seen)) if seen else []), (sorted(set.union(*seen)) if seen else [])

    def constraining(self) -> list[str]:
        """The task's named preferences, and preferences some representative trajectories violate."""
        everywhere, somewhere = self._seen()
        partly = [lab for lab in somewhere if lab not in everywhere]
        out = [p.formula for p in self.spec.preferences.values()]
        out += [f"F({lab})" for lab in partly[:2]] + [f"G(!{lab})" for lab in partly[:1]]
        return out

    def satisfied_by_all(self) -> list[str]:
        """Preferences every representative trajectory satisfies on its ground-truth labels."""
        everywhere, somewhere = self._seen()
        out = ["true"]
        if somewhere:
            out.append(f"{somewhere[0]} | !{somewhere[0]}")  # the tautology
        if everywhere:
            out.append(f"F({everywhere[0]})")
        return out


@pytest.fixture(scope="module", params=list(TASKS))
def task(request: pytest.FixtureRequest) -> Task:
    return Task(request.param)


def _same(a: Skeleton, b: Skeleton) -> bool:
    ja, jb = a.to_json(), b.to_json()
    return all(ja[k] == jb[k] for k in ("pmm", "alphabet", "trajectories", "label_table", "feature_keys"))


def test_a_preference_every_demo_satisfies_leaves_the_actions_identical(task: Task) -> None:
    base = task.actions(task.policy)
    for preference in task.satisfied_by_all():
        for replay in ("strict", "compositional"):
            steered = task.policy.steer(preference, replay=replay)
            assert _same(steered.skeleton, task.skeleton), (task.name, preference, replay)
            assert torch.equal(task.actions(steered), base), (task.name, preference, replay)


def test_steering_twice_with_the_same_preference_equals_steering_once(task: Task) -> None:
    steered_any = False
    for preference in task.constraining():
        try:
            once = task.policy.steer(preference, vocabulary="labels")
        except SteeringError:
            continue  # no demonstration satisfies it (or its labels never hold): nothing to steer twice
        steered_any = True
        twice = once.steer(preference, vocabulary="labels")
        assert _same(twice.skeleton, once.skeleton), (task.name, preference)
        assert torch.equal(task.actions(twice), task.actions(once)), (task.name, preference)
        assert twice.unsteer() is task.policy
    assert steered_any, f"{task.name}: no preference could be steered"


def _accepts(skeleton: Skeleton, *preferences: str) -> bool:
    """Whether steering ``skeleton`` by the preferences one after the other succeeds (skeleton level: fast)."""
    try:
        for preference in preferences:
            skeleton = steer_skeleton(skeleton, preference, vocabulary="labels").skeleton
    except SteeringError:
        return False
    return True


def test_phi_then_psi_is_accepted_exactly_where_phi_and_psi_is(task: Task) -> None:
    prefs = task.constraining() + task.satisfied_by_all()[1:]
    for i, phi in enumerate(prefs):
        for psi in prefs[i:]:
            both = _accepts(task.skeleton, f"({phi}) & ({psi})")
            assert _accepts(task.skeleton, phi, psi) == both, (task.name, phi, psi, both)
            assert _accepts(task.skeleton, psi, phi) == both, (task.name, psi, phi, both)


def test_a_preference_that_left_the_skeleton_unchanged_is_carried_into_the_next_steering(task: Task) -> None:
    # Steering by phi leaves the skeleton unchanged when every demonstration satisfies it, so the skeleton does not
    # encode phi; a later (compositional) steering by psi must not stitch plans that break it: it steers by
    # phi & psi, exactly as steering the base skeleton by the conjunction does.
    checked = 0
    for phi in task.satisfied_by_all()[1:]:
        once = steer_skeleton(task.skeleton, phi, vocabulary="labels")
        assert once.replay_result.unconstrained, (task.name, phi)
        for psi in task.constraining():
            for replay in ("strict", "compositional"):
                try:
                    both = steer_skeleton(task.skeleton, f"({phi}) & ({psi})", vocabulary="labels", replay=replay)
                except SteeringError:
                    with pytest.raises(SteeringError):
                        steer_skeleton(once.skeleton, psi, vocabulary="labels", replay=replay)
                    continue
                chained = steer_skeleton(once.skeleton, psi, vocabulary="labels", replay=replay)
                assert chained.carried, (task.name, phi, psi, replay)
                assert _same(chained.skeleton, both.skeleton), (task.name, phi, psi, replay)
                checked += 1
    assert checked, f"{task.name}: no pair steered"


def test_carrying_a_preference_across_vocabularies_is_refused_with_the_fix() -> None:
    # "true" carries into any vocabulary; a label formula cannot be conjoined with a formula over clusters.
    t = Task("stack_cube")
    everywhere, somewhere = t._seen()
    label = somewhere[0]
    once = steer_skeleton(t.skeleton, f"{label} | !{label}", vocabulary="labels")
    assert once.replay_result.unconstrained
    cluster = t.skeleton.alphabet.symbols[0]
    with pytest.raises(SteeringError, match=r"written over one vocabulary"):
        steer_skeleton(once.skeleton, f"F({cluster})", vocabulary="clusters")
    after_true = steer_skeleton(steer_skeleton(t.skeleton, "true").skeleton, f"F({cluster})", vocabulary="clusters")
    assert after_true.carried == ["true"]
