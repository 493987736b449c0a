"""Image features: a conv autoencoder trained on the demos' own frames; its weights travel in the skeleton."""

from __future__ import annotations

import json

import numpy as np

from lerobot_restruct.skeleton import Skeleton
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
