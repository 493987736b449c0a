"""Datasets whose camera is stored as video (LeRobot's default): generate, decode, extract, train."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
from policy_helpers import train_tiny_image_policy

from lerobot_restruct.envs.generate import generate_dataset
from lerobot_restruct.scripts.generate import main
from lerobot_restruct.skeleton import SkeletonError
from lerobot_restruct.skeleton.dataset import load_dataset_episodes
from lerobot_restruct.skeleton.extract.config import ExtractionConfig, ImageConfig, RNNConfig
from lerobot_restruct.skeleton.extract.dataset import extract_from_dataset

FAST = {"rnn": RNNConfig(epochs=2, steps_per_epoch=8), "seed": 0}


@pytest.fixture(scope="module")
def datasets(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """The same 4 stack_cube demonstrations, camera stored as video and as PNG images."""
    base = tmp_path_factory.mktemp("video")
    return {
        kind: Path(
            generate_dataset("stack_cube", 4, base / kind, seed=0, pixels=True, video=kind == "video", progress=False)
        )
        for kind in ("video", "image")
    }


def test_video_needs_pixels(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(ValueError, match="needs pixels=True"):
        generate_dataset("stack_cube", 1, tmp_path / "a", video=True, progress=False)
    assert main(["--task", "stack_cube", "--episodes", "1", "--root", str(tmp_path / "b"), "--video"]) == 2
    assert "--video needs --pixels" in capsys.readouterr().err
    assert not (tmp_path / "a").exists() and not (tmp_path / "b").exists()


@pytest.mark.gl
def test_generate_video_writes_mp4_frames_that_decode_like_the_images(datasets: dict[str, Path]) -> None:
    info = json.loads((datasets["video"] / "meta" / "info.json").read_text())
    assert info["features"]["observation.image"]["dtype"] == "video"
    assert list((datasets["video"] / "videos" / "observation.image").rglob("*.mp4"))
    (video, _, _), (image, _, _) = (load_dataset_episodes(datasets[k], with_images=True) for k in ("video", "image"))
    assert [len(e) for e in video] == [len(e) for e in image]
    for v, i in zip(video, image, strict=True):
        assert v.images is not None and v.images.dtype == np.uint8 and v.images.shape == i.images.shape
        # Lossy video: close to the PNG frames, not equal; a frame off by one step differs far more.
        assert np.abs(v.images.astype(int) - i.images.astype(int)).mean() < 6.0
        shifted = np.abs(v.images[1:].astype(int) - i.images[:-1].astype(int)).mean()
        assert shifted > np.abs(v.images.astype(int) - i.images.astype(int)).mean()


@pytest.mark.gl
def test_image_features_extract_from_a_video_dataset(datasets: dict[str, Path]) -> None:
    cfg = ExtractionConfig(feature_type="image", image=ImageConfig(size=32, epochs=1), **FAST)
    sk = extract_from_dataset(datasets["video"], config=cfg, progress=False)
    assert sk.feature_keys == ["observation.image"]
    assert sk.pmm.edges and sk.alphabet.dim == cfg.image.pca_dims


@pytest.mark.gl
def test_state_extraction_of_a_video_dataset_never_decodes(
    datasets: dict[str, Path], monkeypatch: pytest.MonkeyPatch
) -> None:
    import av
    import lerobot.datasets.video_utils as video_utils

    def refuse(*args: object, **kwargs: object) -> None:
        raise AssertionError("a video was opened for a state-only read")

    for name in ("decode_video_frames", "decode_video_frames_pyav", "decode_video_frames_torchcodec"):
        monkeypatch.setattr(video_utils, name, refuse)
    monkeypatch.setattr(av, "open", refuse)
    sk = extract_from_dataset(datasets["video"], config=ExtractionConfig(**FAST), progress=False)
    assert sk.feature_keys == ["observation.state", "observation.environment_state"]
    assert all(e.images is None for e in load_dataset_episodes(datasets["video"])[0])
    # The patch is live: asking for the frames does reach the decoder.
    with pytest.raises(SkeletonError, match="could not decode 'observation.image' of episode 0"):
        load_dataset_episodes(datasets["video"], with_images=True)


@pytest.mark.gl
def test_a_missing_video_file_is_named(datasets: dict[str, Path], tmp_path: Path) -> None:
    root = tmp_path / "broken"
    shutil.copytree(datasets["video"], root)
    for f in (root / "videos").rglob("*.mp4"):
        f.unlink()
    with pytest.raises(SkeletonError, match="the video of 'observation.image' for episode 0 is missing"):
        load_dataset_episodes(root, with_images=True)


@pytest.mark.gl
@pytest.mark.slow
def test_lerobot_train_trains_the_controller_on_video_frames(datasets: dict[str, Path], tmp_path: Path) -> None:
    out_dir = tmp_path / "train"
    ckpt = train_tiny_image_policy(datasets["video"], out_dir, 3, "--dataset.video_backend=pyav")
    cfg = json.loads((ckpt / "config.json").read_text())
    assert cfg["input_features"]["observation.image"]["shape"] == [3, 96, 96]
    assert cfg["skeleton"]["pmm"]["edges"]

    from lerobot_restruct.modeling_restruct import RestructPolicy

    assert RestructPolicy.from_pretrained(ckpt).controller.image_keys == ["observation.image"]
