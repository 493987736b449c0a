"""Image features: a conv autoencoder trained on the demos' own frames; its weights travel in the skeleton."""

from __future__ import annotations

import json

import numpy as np
import pytest

from lerobot_restruct.skeleton import Skeleton, SkeletonError
from lerobot_restruct.skeleton.episodes import EpisodeArrays
from lerobot_restruct.skeleton.extract import ExtractionConfig, extract
from lerobot_restruct.skeleton.extract.config import ImageConfig, RNNConfig
from lerobot_restruct.skeleton.extract.image_encoder import load_image_featurizer
from restruct_dev.synthetic import generate_episodes, two_branch_machine

COLOURS = {"a": (255, 0, 0), "b": (0, 255, 0), "c": (0, 0, 255), "d": (255, 255, 0)}


def _with_images(episodes: list[EpisodeArrays], seed: int = 0) -> list[EpisodeArrays]:
    """Render each frame as a 32x32 picture: a square whose colour and place show the frame's symbol."""
    rng = np.random.default_rng(seed)
    places = {"a": (2, 2), "b": (2, 18), "c": (18, 2), "d": (18, 18)}
    out = []
    for ep in episodes:
        imgs = rng.integers(0, 40, size=(len(ep), 32, 32, 3)).astype(np.uint8)
        for t, lab in enumerate(ep.labels):
            s = next(iter(lab)).split(":")[1]
            r, c = places[s]
            imgs[t, r : r + 12, c : c + 12] = COLOURS[s]
        out.append(EpisodeArrays(ep.episode_index, ep.observations, ep.actions, ep.frame_index, ep.labels, imgs))
    return out


def test_image_features_cluster_by_phase_and_are_reproducible():
    episodes = _with_images(generate_episodes(two_branch_machine(), 16, seed=1))
    cfg = ExtractionConfig(feature_type="image", image=ImageConfig(size=32, epochs=3), rnn=RNNConfig(epochs=2), seed=0)
    res = extract(episodes, cfg, progress=False)
    sk = Skeleton.from_json(json.dumps(res.skeleton.to_json()))
    assert sk.feature_keys == ["observation.image"]
    assert sk.alphabet.dim == cfg.image.pca_dims
    # Each ground-truth symbol's frames fall into clusters that hold (almost) only that symbol.
    pure = {s: max(row.values()) for s, row in sk.label_table.items() if s != "noise"}
    assert len(pure) >= 4 and min(pure.values()) > 0.9, sk.label_table
    # The stored encoder gives back the very features the skeleton was built on.
    featurize = load_image_featurizer(sk.meta["image_encoder"])
    traj = sk.trajectories[0]
    ep = next(e for e in episodes if e.episode_index == traj.episode)
    np.testing.assert_allclose(sk.alphabet.normalize(featurize(ep.images)), traj.features, atol=1e-4)
    assert res.image_encoder_state is sk.meta["image_encoder"] or res.image_encoder_state == sk.meta["image_encoder"]


def _named(episodes: list[EpisodeArrays], state_dim: int) -> list[EpisodeArrays]:
    """The episodes with their observations named: the first ``state_dim`` columns observation.state, the rest
    observation.environment_state (as a dataset with both gives them)."""
    out = []
    for ep in episodes:
        env_dim = ep.observations.shape[1] - state_dim
        out.append(EpisodeArrays(ep.episode_index, ep.observations, ep.actions, ep.frame_index, ep.labels, ep.images,
                                 feature_keys=("observation.state", "observation.environment_state"),
                                 feature_dims=(state_dim, env_dim)))
    return out


def test_with_state_joins_the_robot_state_and_not_the_environment_state():
    episodes = _named(_with_images(generate_episodes(two_branch_machine(), 8, seed=1, feature_dim=5)), state_dim=2)
    image = ImageConfig(size=32, epochs=2, pca_dims=4)
    plain = extract(episodes, ExtractionConfig(feature_type="image", image=image, rnn=RNNConfig(epochs=1), seed=0),
                    progress=False).skeleton
    joined_cfg = ExtractionConfig(feature_type="image", image=ImageConfig(size=32, epochs=2, pca_dims=4,
                                                                          with_state=True),
                                  rnn=RNNConfig(epochs=1), seed=0)
    joined = extract(episodes, joined_cfg, progress=False).skeleton
    assert joined.feature_keys == ["observation.image", "observation.state"]
    assert joined.alphabet.dim == 4 + 2
    assert joined.meta["image_encoder"]["joined_state"] == {"key": "observation.state", "dim": 2}
    # The image part is the camera-only skeleton's encoder, unchanged; the joined part is the raw robot state.
    weights = "weights_safetensors_b64"
    assert joined.meta["image_encoder"][weights] == plain.meta["image_encoder"][weights]
    featurize = load_image_featurizer(joined.meta["image_encoder"])
    for traj in joined.trajectories:
        ep = next(e for e in episodes if e.episode_index == traj.episode)
        raw = np.concatenate([featurize(ep.images), ep.feature("observation.state")], axis=1)
        np.testing.assert_allclose(joined.alphabet.normalize(raw), traj.features, atol=1e-4)


def test_with_state_needs_named_robot_state_and_image_features():
    episodes = _with_images(generate_episodes(two_branch_machine(), 4, seed=1))  # observations without names
    cfg = ExtractionConfig(feature_type="image", image=ImageConfig(size=32, epochs=1, with_state=True),
                           rnn=RNNConfig(epochs=1), seed=0)
    with pytest.raises(SkeletonError, match=r"joins 'observation.state', but episodes \[0, 1, 2, 3\] do not hold it"):
        extract(episodes, cfg, progress=False)
    with pytest.raises(ValueError, match=r"with_state joins observation.state to image features.*feature_type=image"):
        ExtractionConfig(image=ImageConfig(with_state=True)).validate()
