"""Camera frames keep the training size from training to evaluation: ``resize_shape`` and the saved pre-processor."""

from __future__ import annotations

import subprocess
from pathlib import Path

import numpy as np
import pytest
import torch
from command_env import BIN, command_env
from lerobot.configs import FeatureType, PolicyFeature
from lerobot.processor import PolicyProcessorPipeline
from policy_helpers import train_tiny_image_policy

from lerobot_restruct.configuration_restruct import RestructConfig
from lerobot_restruct.processor_restruct import image_input_size, make_restruct_pre_post_processors


def _config(image_hw: tuple[int, int] | None = (96, 96), **kw) -> RestructConfig:
    cfg = RestructConfig(device="cpu", **kw)
    cfg.input_features = {"observation.state": PolicyFeature(FeatureType.STATE, (7,))}
    if image_hw is not None:
        cfg.input_features["observation.image"] = PolicyFeature(FeatureType.VISUAL, (3, *image_hw))
    cfg.output_features = {"action": PolicyFeature(FeatureType.ACTION, (4,))}
    return cfg


def _stats() -> dict[str, dict[str, torch.Tensor]]:
    return {"observation.image": {"mean": torch.full((3, 1, 1), 0.5), "std": torch.full((3, 1, 1), 0.25)}}


def _obs(h: int, w: int) -> dict[str, torch.Tensor]:
    return {"observation.state": torch.zeros(7), "observation.image": torch.rand(3, h, w)}


@pytest.mark.parametrize("bad", [(0, 96), (96,), (96, 96, 3), (-1, 4), (9.5, 4)])
def test_bad_resize_shape_is_refused_with_the_fix(bad: tuple) -> None:
    with pytest.raises(ValueError, match="resize_shape must be .height, width., two positive integers"):
        RestructConfig(resize_shape=bad)


def test_the_preprocessor_resizes_any_frame_to_the_dataset_size() -> None:
    pre, _ = make_restruct_pre_post_processors(_config((96, 96)), _stats())
    for h, w in [(480, 480), (120, 160), (96, 96), (50, 70)]:
        out = pre(_obs(h, w))
        assert out["observation.image"].shape == (1, 3, 96, 96), (h, w)
        assert torch.isfinite(out["observation.image"]).all()


def test_resize_shape_wins_over_the_dataset_size() -> None:
    cfg = _config((96, 96), resize_shape=(64, 80))
    assert image_input_size(cfg) == (64, 80)
    pre, _ = make_restruct_pre_post_processors(cfg, _stats())
    assert pre(_obs(480, 480))["observation.image"].shape == (1, 3, 64, 80)


def test_resized_frame_is_normalised_after_the_resize() -> None:
    """A constant frame stays constant through the resize, then is z-scored with the dataset's stats."""
    pre, _ = make_restruct_pre_post_processors(_config((96, 96)), _stats())
    obs = {"observation.state": torch.zeros(7), "observation.image": torch.full((3, 480, 480), 0.75)}
    img = pre(obs)["observation.image"]
    assert torch.allclose(img, torch.full_like(img, (0.75 - 0.5) / 0.25), atol=1e-5)


def test_no_camera_no_resize_step() -> None:
    pre, _ = make_restruct_pre_post_processors(_config(None))
    assert "image_crop_resize_processor" not in [s["registry_name"] for s in pre.get_config()["steps"]]
    pre, _ = make_restruct_pre_post_processors(_config((96, 96), use_images=False), _stats())
    assert "image_crop_resize_processor" not in [s["registry_name"] for s in pre.get_config()["steps"]]


def test_cameras_of_different_sizes_need_resize_shape() -> None:
    cfg = _config((96, 96))
    cfg.input_features["observation.images.wrist"] = PolicyFeature(FeatureType.VISUAL, (3, 64, 64))
    with pytest.raises(ValueError, match="different image sizes.*resize_shape"):
        make_restruct_pre_post_processors(cfg, _stats())
    cfg.resize_shape = (48, 48)
    pre, _ = make_restruct_pre_post_processors(cfg, _stats())
    obs = {**_obs(480, 480), "observation.images.wrist": torch.rand(3, 200, 100)}
    out = pre(obs)
    assert out["observation.image"].shape == out["observation.images.wrist"].shape == (1, 3, 48, 48)


def test_the_saved_preprocessor_keeps_the_resize(tmp_path: Path) -> None:
    pre, _ = make_restruct_pre_post_processors(_config((96, 96)), _stats())
    pre.save_pretrained(tmp_path)
    loaded = PolicyProcessorPipeline.from_pretrained(tmp_path, config_filename="policy_preprocessor.json")
    steps = loaded.get_config()["steps"]
    resize = [s for s in steps if s["registry_name"] == "image_crop_resize_processor"]
    assert resize and list(resize[0]["config"]["resize_size"]) == [96, 96]
    names = [s["registry_name"] for s in steps]
    assert names.index("image_crop_resize_processor") < names.index("normalizer_processor")
    assert loaded(_obs(480, 480))["observation.image"].shape == (1, 3, 96, 96)


@pytest.mark.gl
@pytest.mark.slow
def test_a_checkpoint_trained_on_96px_acts_in_an_env_rendering_120x160(tmp_path: Path) -> None:
    """lerobot-train on 96x96 frames, then the saved pre-processor + policy in an env of another resolution."""
    from lerobot.envs.utils import preprocess_observation

    from lerobot_restruct.envs.generate import generate_dataset
    from lerobot_restruct.envs.registry import make_env
    from lerobot_restruct.modeling_restruct import RestructPolicy

    root = Path(generate_dataset("stack_cube", 6, tmp_path / "px", seed=0, pixels=True, progress=False))
    out_dir = tmp_path / "train"
    ckpt = train_tiny_image_policy(root, out_dir, 4)

    policy = RestructPolicy.from_pretrained(ckpt)
    assert policy.controller.image_keys == ["observation.image"]
    pre = PolicyProcessorPipeline.from_pretrained(ckpt, config_filename="policy_preprocessor.json")
    env = make_env("stack_cube", pixels=True, image_size=(120, 160))
    try:
        obs, _ = env.reset(seed=3)
        assert obs["pixels"].shape == (120, 160, 3)
        policy.reset()
        for _ in range(5):
            batch = pre(preprocess_observation({k: np.asarray(v) for k, v in obs.items()}))
            assert batch["observation.image"].shape == (1, 3, 96, 96)
            with torch.no_grad():
                action = policy.select_action(batch)
            assert action.shape == (1, 4) and torch.isfinite(action).all()
            obs, *_ = env.step(action[0].numpy())
    finally:
        env.close()

    # lerobot-eval loads the same checkpoint, unedited, in the env at 120x160.
    eval_dir = tmp_path / "eval"
    cmd = [
        str(BIN / "lerobot-eval"),
        f"--policy.path={ckpt}",
        "--env.type=stack_cube",
        "--env.obs_type=pixels_state",
        "--env.observation_height=120",
        "--env.observation_width=160",
        "--env.episode_length=8",
        "--eval.n_episodes=1",
        "--eval.batch_size=1",
        f"--output_dir={eval_dir}",
    ]
    run = subprocess.run(cmd, capture_output=True, text=True, timeout=600, env=command_env())
    assert run.returncode == 0, run.stderr[-4000:]
    assert (eval_dir / "eval_info.json").is_file()


def test_resize_shape_round_trips_through_config_json(tmp_path: Path) -> None:
    _config((96, 96), resize_shape=(64, 80))._save_pretrained(tmp_path)
    loaded = RestructConfig.from_pretrained(tmp_path)
    assert loaded.resize_shape == (64, 80)
    assert image_input_size(loaded) == (64, 80)
