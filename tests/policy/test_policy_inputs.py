"""Checked policy inputs and saved steering state (issue 17, items 6, 7 and 9, the policy side).

``select_action`` refuses observations it would misread (NaN/inf, numpy, no batch dimension, another
shape), a batch size that changes mid-episode, a skeleton whose normalisation divides by zero, another
policy type's config, a ``skeleton_path`` from another dataset; ``unsteer()`` works on a loaded steered
checkpoint.
"""

from __future__ import annotations

import copy
from pathlib import Path
from types import SimpleNamespace

import pytest
import torch
from policy_helpers import ACTION_DIM, STATE_DIM, make_skeleton, raw_obs
from policy_helpers import state_batch as _obs
from policy_helpers import tiny_policy as _policy

from lerobot_restruct.modeling_restruct import RestructPolicy
from lerobot_restruct.policy_skeleton import check_skeleton_fits_dataset
from lerobot_restruct.skeleton import Skeleton, SkeletonError
from lerobot_restruct.steering import steer_policy
from lerobot_restruct.steering.errors import SteeringError

torch.set_num_threads(1)


@pytest.mark.parametrize("bad", [float("nan"), float("inf"), -float("inf")])
def test_nan_or_inf_observation_is_refused(bad: float) -> None:
    sk = make_skeleton()
    p = _policy(sk)
    obs = _obs(sk, ["a", "a"])
    obs["observation.state"][1, 0] = bad
    with pytest.raises(ValueError, match=r"NaN or infinite values \(batch rows \[1\]\)"):
        p.select_action(obs)
    assert p.current_states is None  # nothing advanced: the next call starts the episode afresh
    assert torch.isfinite(p.select_action(_obs(sk, ["a", "a"]))).all()


def test_wrong_inputs_are_clear_errors() -> None:
    sk = make_skeleton()
    p = _policy(sk)
    x = raw_obs(sk, "a")
    with pytest.raises(TypeError, match="must be a torch tensor.*torch.as_tensor"):
        p.select_action({"observation.state": x[None]})  # numpy
    with pytest.raises(ValueError, match=r"without a batch dimension.*x\[None\]"):
        p.select_action({"observation.state": torch.from_numpy(x)})  # 1-D
    with pytest.raises(ValueError, match=r"has shape \(1, 4\), but this policy was trained on \(3,\)"):
        p.select_action({"observation.state": torch.zeros(1, STATE_DIM + 1)})
    with pytest.raises(TypeError, match="takes a dict of observation tensors"):
        p.select_action(torch.zeros(1, STATE_DIM))  # type: ignore[arg-type]
    with pytest.raises(KeyError, match="needs the observation 'observation.state'"):
        p.select_action({"observation.image": torch.zeros(1, 3, 8, 8)})


def test_batch_size_change_mid_episode_raises_until_reset() -> None:
    sk = make_skeleton()
    p = _policy(sk)
    p.select_action(_obs(sk, ["a", "a"]))
    p.select_action(_obs(sk, ["b", "c"]))
    states = p.current_states
    assert states is not None and states[0] != states[1]
    with pytest.raises(RuntimeError, match=r"batch size changed from 2 to 3.*call policy.reset\(\)"):
        p.select_action(_obs(sk, ["a", "a", "a"]))
    assert p.current_states == states  # the tracker was not reset to q0
    p.reset()
    assert p.select_action(_obs(sk, ["a", "a", "a"])).shape == (3, ACTION_DIM)


def test_alphabet_std_of_zero_fails_validation() -> None:
    data = make_skeleton().to_json()
    data["alphabet"]["std"] = [0.0] * STATE_DIM
    with pytest.raises(SkeletonError, match=r"std must be finite and > 0.*dimensions \[0, 1, 2\]"):
        Skeleton.from_json(data)
    data["alphabet"]["std"] = [1.0, float("nan"), 1.0]
    with pytest.raises(SkeletonError, match=r"dimensions \[1\]"):
        Skeleton.from_json(data)
    cfg = _policy().config
    cfg.skeleton = data
    with pytest.raises(SkeletonError, match="malformed.*std must be finite"):
        RestructPolicy(cfg)


def test_another_policy_types_config_is_a_clear_error() -> None:
    from lerobot.policies.act.configuration_act import ACTConfig

    act = ACTConfig(device="cpu")
    with pytest.raises(SkeletonError, match="'act' policy, not a restruct policy"):
        RestructPolicy(act)  # type: ignore[arg-type]
    with pytest.raises(SteeringError, match="'act' policy cannot be steered"):
        steer_policy(SimpleNamespace(config=act), "F a")


def test_unsteer_works_on_a_loaded_steered_checkpoint(tmp_path: Path) -> None:
    sk = make_skeleton()
    base = _policy(sk)
    steered = base.steer("F b", vocabulary="clusters")
    assert steered.config.base_skeleton == base.config.skeleton and base.config.base_skeleton is None
    twice = steered.steer("G !c", vocabulary="clusters")
    assert twice.config.base_skeleton == base.config.skeleton  # the root base, not the intermediate one
    steered.save_pretrained(tmp_path / "steered")
    loaded = RestructPolicy.from_pretrained(tmp_path / "steered")
    loaded.eval()
    restored = loaded.unsteer()
    assert restored is not loaded and restored.config.base_skeleton is None
    assert restored.config.skeleton == base.config.skeleton
    assert restored.unsteer() is restored and loaded.unsteer() is restored
    for a, b in zip(restored.state_dict().values(), base.state_dict().values(), strict=True):
        assert torch.equal(a, b)
    base.reset()
    for symbols in (["a", "a"], ["b", "c"], ["b", "c"]):
        obs = _obs(sk, symbols)
        assert torch.equal(restored.select_action(copy.deepcopy(obs)), base.select_action(obs))


def _meta(**features: dict) -> SimpleNamespace:
    return SimpleNamespace(features=features)


def test_skeleton_path_from_another_dataset_is_refused(tmp_path: Path) -> None:
    sk = make_skeleton()
    sk.meta["label_names"] = ["at_a", "at_b"]
    state = {"dtype": "float32", "shape": (STATE_DIM,)}
    check_skeleton_fits_dataset(sk, _meta(**{"observation.state": state, "labels": {"names": ["at_b", "at_a"]}}))
    with pytest.raises(SkeletonError, match=r"features of 3 dims, but the training dataset's \[.*\] have 5"):
        check_skeleton_fits_dataset(sk, _meta(**{"observation.state": {"shape": (5,)}}))
    with pytest.raises(SkeletonError, match="labels are \\['red_on_green'\\]: it belongs to another task"):
        check_skeleton_fits_dataset(sk, _meta(**{"observation.state": state, "labels": {"names": ["red_on_green"]}}))
    with pytest.raises(SkeletonError, match="does not have"):
        check_skeleton_fits_dataset(sk, _meta(**{"observation.environment_state": state}))
    # Through the config, as lerobot-train builds the policy: refused before any training.
    path = sk.save(tmp_path / "sk.json")
    cfg = copy.deepcopy(_policy().config)
    cfg.skeleton, cfg.skeleton_path = None, str(path)
    with pytest.raises(SkeletonError, match="skeleton_path .*sk.json.*another task"):
        RestructPolicy(cfg, dataset_meta=SimpleNamespace(
            features={"observation.state": state, "labels": {"names": ["red_on_green"]}}, root=None))


@pytest.mark.parametrize("breakage", ["feature_dims", "mean_text"])
def test_broken_skeleton_in_a_checkpoint_is_a_skeleton_error(tmp_path: Path, breakage: str) -> None:
    # What eval / lerobot-eval load goes through from_pretrained: these used to escape as IndexError / ValueError.
    import json

    _policy().save_pretrained(tmp_path / "ckpt")
    path = tmp_path / "ckpt" / "config.json"
    data = json.loads(path.read_text())
    alphabet = data["skeleton"]["alphabet"]
    if breakage == "feature_dims":
        alphabet["features"] = [[0.0] for _ in alphabet["features"]]
    else:
        alphabet["mean"] = ["x"] + alphabet["mean"][1:]
    path.write_text(json.dumps(data))
    with pytest.raises(SkeletonError, match="skeleton in the policy config .* is malformed.*Re-extract it"):
        RestructPolicy.from_pretrained(tmp_path / "ckpt")
