"""A restruct policy on a skeleton of image features (extraction.feature_type=image): the policy recomputes the
features from the camera tensor exactly as extraction did, trains, saves, loads and acts at another resolution."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch
from lerobot.datasets.lerobot_dataset import LeRobotDataset, LeRobotDatasetMetadata
from lerobot.policies.factory import make_pre_post_processors
from lerobot.processor import PolicyProcessorPipeline
from policy_helpers import tiny_config
from safetensors import safe_open

import lerobot_restruct.policy_skeleton as policy_skeleton
from lerobot_restruct.configuration_restruct import RestructConfig
from lerobot_restruct.modeling_restruct import RestructPolicy
from lerobot_restruct.policy_skeleton import frame_active_edges
from lerobot_restruct.skeleton import Skeleton, SkeletonError
from lerobot_restruct.skeleton.dataset import read_frames
from lerobot_restruct.skeleton.extract.config import ExtractionConfig, ImageConfig, RNNConfig
from lerobot_restruct.skeleton.extract.dataset import extract_from_dataset
from lerobot_restruct.skeleton.tracker import PMMTracker
from restruct_dev.synthetic import generate_episodes, two_branch_machine

torch.set_num_threads(1)

SIDE = 32  # the dataset's frames: SIDE x SIDE; the encoder reads ENCODER_SIDE (so the transform area-resizes)
ENCODER_SIDE = 16
STATE_DIM = 4
ACTION_DIM = 2
COLOURS = {"a": (255, 0, 0), "b": (0, 255, 0), "c": (0, 0, 255), "d": (255, 255, 0)}
PLACES = {"a": (2, 2), "b": (2, 18), "c": (18, 2), "d": (18, 18)}
FAST = {"rnn": RNNConfig(epochs=2, steps_per_epoch=8), "seed": 0}


def _write_dataset(root: Path, video: bool = False) -> Path:
    """6 two-branch demonstrations whose camera shows each frame's symbol as a coloured square."""
    ds = LeRobotDataset.create(
        "local/img",
        fps=10,
        root=root,
        use_videos=video,
        features={
            "observation.state": {"dtype": "float32", "shape": (STATE_DIM,), "names": None},
            "observation.image": {"dtype": "video" if video else "image", "shape": (SIDE, SIDE, 3),
                                  "names": ["height", "width", "channels"]},
            "action": {"dtype": "float32", "shape": (ACTION_DIM,), "names": None},
        },
    )
    rng = np.random.default_rng(0)
    for ep in generate_episodes(two_branch_machine(ACTION_DIM), 6, seed=1, dwell=(4, 6), feature_dim=STATE_DIM):
        for t, lab in enumerate(ep.labels):
            symbol = next(iter(lab)).split(":")[1]
            image = rng.integers(0, 40, size=(SIDE, SIDE, 3)).astype(np.uint8)
            r, c = PLACES[symbol]
            image[r : r + 12, c : c + 12] = COLOURS[symbol]
            ds.add_frame({"observation.state": ep.observations[t].astype(np.float32), "observation.image": image,
                          "action": ep.actions[t].astype(np.float32), "task": "two branches"})
        ds.save_episode()
    ds.finalize()
    return root


@pytest.fixture(scope="module")
def image_dataset(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The camera stored as PNG in the parquet files."""
    return _write_dataset(tmp_path_factory.mktemp("img") / "ds")


def _image_extraction(with_state: bool = False) -> ExtractionConfig:
    image = ImageConfig(size=ENCODER_SIDE, epochs=3, pca_dims=6, with_state=with_state)
    return ExtractionConfig(feature_type="image", image=image, **FAST)


@pytest.fixture(scope="module")
def image_skeleton(image_dataset: Path) -> Skeleton:
    return extract_from_dataset(image_dataset, config=_image_extraction(), progress=False)


@pytest.fixture(scope="module")
def image_state_skeleton(image_dataset: Path) -> Skeleton:
    """The camera's features joined with observation.state (extraction.image.with_state)."""
    return extract_from_dataset(image_dataset, config=_image_extraction(with_state=True), progress=False)


def _config(
    skeleton: Skeleton, image_shape: tuple[int, ...] | None = (3, SIDE, SIDE), state_dim: int | None = STATE_DIM
) -> RestructConfig:
    return tiny_config(skeleton, state_dim, ACTION_DIM, image_shape=image_shape)


def _trained_policy(root: Path, skeleton: Skeleton) -> tuple[RestructPolicy, PolicyProcessorPipeline]:
    meta = LeRobotDatasetMetadata("local/img", root=root)
    torch.manual_seed(0)
    cfg = _config(skeleton)
    policy = RestructPolicy(cfg, dataset_stats=meta.stats, dataset_meta=meta)
    pre, _ = make_pre_post_processors(cfg, dataset_stats=meta.stats)
    return policy, pre


def _all_frames(root: Path, pre: PolicyProcessorPipeline) -> tuple[dict[str, torch.Tensor], dict[str, torch.Tensor]]:
    """Every frame of the dataset as the dataset gives it, and as the pre-processor gives it to the policy."""
    ds = LeRobotDataset("local/img", root=root)
    batch = next(iter(torch.utils.data.DataLoader(ds, batch_size=len(ds), shuffle=False)))
    return batch, pre(dict(batch))


def test_an_image_skeleton_policy_trains(image_dataset: Path, image_skeleton: Skeleton) -> None:
    policy, pre = _trained_policy(image_dataset, image_skeleton)
    transform = policy.controller.feature_transform
    assert transform is not None and transform.reads_images
    # Every dataset frame has its active edge, read from its camera frame through the stored encoder.
    assert (policy.controller.frame_edge >= 0).all()
    # The encoder is the skeleton's, frozen: neither in the optimiser's parameters nor in the state dict.
    encoder = transform.encoder
    enc_params = {id(p) for p in encoder.parameters()}
    assert enc_params and not enc_params & {id(p) for p in policy.get_optim_params()}
    assert not [k for k in policy.state_dict() if "conv" in k and "feature_transform" in k]
    before = {k: v.clone() for k, v in encoder.state_dict().items()}
    weights = {k: v.clone() for k, v in policy.state_dict().items() if "feature_transform" not in k}
    policy.train()
    opt = torch.optim.Adam(policy.get_optim_params(), lr=1e-2)
    ds = LeRobotDataset("local/img", root=image_dataset)
    loader = torch.utils.data.DataLoader(ds, batch_size=8, shuffle=True, generator=torch.Generator().manual_seed(0))
    losses = []
    for _, batch in zip(range(4), loader, strict=False):
        loss, info = policy(pre(batch))
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(float(loss.detach()))
        assert np.isfinite(info["mse"])
    assert all(np.isfinite(losses))
    assert any(not torch.equal(v, policy.state_dict()[k]) for k, v in weights.items())
    for k, v in encoder.state_dict().items():
        torch.testing.assert_close(v, before[k], rtol=0, atol=0)


def _assert_matches_extraction(policy: RestructPolicy, sk: Skeleton, raw: dict, z: np.ndarray) -> None:
    """The policy's features ``z`` of the dataset frames ``raw`` equal each stored trajectory's (to 1e-4), and
    training's active edges (the frames through the stored encoder) are the tracker's replay of those features."""
    row = {(int(e), int(f)): i for i, (e, f) in enumerate(zip(raw["episode_index"], raw["frame_index"], strict=True))}
    index = raw["index"].numpy()
    tracker = PMMTracker(sk)
    assert sk.trajectories
    for traj in sk.trajectories:
        rows = [row[(traj.episode, f)] for f in traj.frames]
        np.testing.assert_allclose(z[rows], np.asarray(traj.features), atol=1e-4)
        np.testing.assert_array_equal(policy.controller.frame_edge[index[rows]].numpy(),
                                      tracker.track(np.asarray(traj.features, np.float32)))


def test_policy_features_reproduce_the_extracted_ones(image_dataset: Path, image_skeleton: Skeleton) -> None:
    policy, pre = _trained_policy(image_dataset, image_skeleton)
    policy.eval()
    raw, batch = _all_frames(image_dataset, pre)
    with torch.no_grad():
        z = policy.controller.features(batch).numpy()
    _assert_matches_extraction(policy, image_skeleton, raw, z)


def test_policy_features_joined_with_the_state_reproduce_the_extracted_ones(
    image_dataset: Path, image_skeleton: Skeleton, image_state_skeleton: Skeleton
) -> None:
    sk = image_state_skeleton
    assert sk.feature_keys == ["observation.image", "observation.state"]  # in the order they are concatenated
    assert sk.alphabet.dim == 6 + STATE_DIM
    policy, pre = _trained_policy(image_dataset, sk)
    policy.eval()
    assert policy.controller.feature_transform.out_dim == 6 + STATE_DIM
    raw, batch = _all_frames(image_dataset, pre)
    with torch.no_grad():
        z = policy.controller.features(batch).numpy()
    # The joined columns are the robot state itself, z-scored by the alphabet (the pre-processor leaves it raw).
    mean, std = np.asarray(sk.alphabet.mean[6:], np.float32), np.asarray(sk.alphabet.std[6:], np.float32)
    np.testing.assert_allclose(z[:, 6:], (raw["observation.state"].numpy() - mean) / std, rtol=1e-5, atol=1e-5)
    _assert_matches_extraction(policy, sk, raw, z)
    # with_state=false is the camera alone (the image features are the same encoder's: same seed, same frames).
    assert image_skeleton.feature_keys == ["observation.image"] and image_skeleton.alphabet.dim == 6
    assert "joined_state" not in image_skeleton.meta["image_encoder"]


def test_a_state_joined_skeleton_without_the_state_input_is_refused(image_state_skeleton: Skeleton) -> None:
    with pytest.raises(SkeletonError, match=r"join the camera's with 'observation.state'.*no 'observation.state' "
                                            r"input.*with_state=false"):
        RestructPolicy(_config(image_state_skeleton, state_dim=None))
    with pytest.raises(SkeletonError, match=r"joins 'observation.state' of 4 dims.*shape \(3,\)"):
        RestructPolicy(_config(image_state_skeleton, state_dim=3))


def test_training_edges_of_a_video_dataset_decode_its_frames_as_extraction(tmp_path: Path) -> None:
    root = _write_dataset(tmp_path / "video", video=True)
    sk = extract_from_dataset(root, config=_image_extraction(), progress=False)
    edges = frame_active_edges(sk, PMMTracker(sk), root)
    tracker = PMMTracker(sk)
    frames = read_frames(root, [])
    index = {(int(e), int(f)): int(i) for i, e, f in zip(frames.index, frames.episode_index, frames.frame_index,
                                                         strict=True)}
    for traj in sk.trajectories:
        rows = [index[(traj.episode, f)] for f in traj.frames]
        np.testing.assert_array_equal(edges[rows], tracker.track(np.asarray(traj.features, np.float32)))


def test_round_trip_and_select_action_at_another_resolution(
    image_dataset: Path, image_skeleton: Skeleton, tmp_path: Path
) -> None:
    policy, pre = _trained_policy(image_dataset, image_skeleton)
    policy.eval()
    policy.save_pretrained(tmp_path)
    pre.save_pretrained(tmp_path)
    with safe_open(str(tmp_path / "model.safetensors"), "pt") as f:
        saved = list(f.keys())
    assert "controller.feature_transform.pixel_scale" in saved  # the pre-processor's stats travel with the weights
    assert not [k for k in saved if k.startswith("controller.feature_transform.") and "pixel" not in k]
    loaded = RestructPolicy.from_pretrained(tmp_path)
    loaded.eval()
    loaded_pre = PolicyProcessorPipeline.from_pretrained(tmp_path, config_filename="policy_preprocessor.json")
    _, batch = _all_frames(image_dataset, pre)
    with torch.no_grad():
        torch.testing.assert_close(loaded.controller.features(batch), policy.controller.features(batch))
    # A 48x40 camera frame (an env rendering at another size): the saved pre-processor resizes it to 32x32.
    ds = LeRobotDataset("local/img", root=image_dataset)
    item = ds[5]
    big = torch.nn.functional.interpolate(item["observation.image"][None], size=(48, 40), mode="bilinear")[0]
    obs = {"observation.state": item["observation.state"], "observation.image": big.clamp(0, 1)}
    for p, processor in ((policy, pre), (loaded, loaded_pre)):
        p.reset()
        action = p.select_action(processor(dict(obs)))
        assert action.shape == (1, ACTION_DIM) and torch.isfinite(action).all()
        assert p.current_states is not None
    torch.testing.assert_close(loaded.select_action(loaded_pre(dict(obs))), policy.select_action(pre(dict(obs))))


def test_a_config_without_the_camera_is_refused(image_skeleton: Skeleton) -> None:
    with pytest.raises(SkeletonError, match=r"camera 'observation.image'.*no such camera input.*--pixels"):
        RestructPolicy(_config(image_skeleton, image_shape=None))


def test_a_camera_of_another_channel_count_is_refused(image_skeleton: Skeleton) -> None:
    with pytest.raises(SkeletonError, match=r"has 1 channels.*RGB frames \(3 channels\)"):
        RestructPolicy(_config(image_skeleton, image_shape=(1, SIDE, SIDE)))


def test_a_policy_without_image_stats_says_where_they_come_from(image_skeleton: Skeleton) -> None:
    policy = RestructPolicy(_config(image_skeleton))  # MEAN_STD images, no dataset stats, no checkpoint
    policy.eval()
    obs = {"observation.state": torch.zeros(1, STATE_DIM), "observation.image": torch.zeros(1, 3, SIDE, SIDE)}
    with pytest.raises(SkeletonError, match=r"image statistics.*from_pretrained"):
        policy.select_action(obs)


def test_state_skeletons_never_decode_the_camera(image_dataset: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    sk = extract_from_dataset(image_dataset, config=ExtractionConfig(**FAST), progress=False)

    def refuse(*args: object, **kwargs: object) -> None:
        raise AssertionError("a camera frame was decoded for a state skeleton")

    monkeypatch.setattr(policy_skeleton, "read_camera_frames", refuse)
    edges = frame_active_edges(sk, PMMTracker(sk), image_dataset)
    assert (edges >= 0).all()
