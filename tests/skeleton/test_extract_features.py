"""Alphabet features beyond the z-scored raw state: object-relative coordinates and the learned encoder."""

from __future__ import annotations

import json
import os
from typing import Any

import numpy as np
import pytest

from lerobot_restruct.envs.registry import RELATIVE_FEATURE_TASKS, get_task, relative_feature_map
from lerobot_restruct.skeleton import SkeletonError
from lerobot_restruct.skeleton.episodes import EpisodeArrays
from lerobot_restruct.skeleton.extract import ExtractionConfig, extract
from lerobot_restruct.skeleton.extract.config import EncoderConfig, RNNConfig
from lerobot_restruct.skeleton.extract.features import (
    FeatureTerm,
    RelativeFeatureMap,
    check_map_matches,
    diff,
    dot,
    keep,
    nearest,
    read_feature_map,
    write_feature_map,
)
from lerobot_restruct.skeleton.extract.learned_encoder import load_state_featurizer, train_state_encoder

os.environ.setdefault("OMP_NUM_THREADS", "1")


def _features(task: str, state: list[float], env_state: list[float], variant: str = "default") -> dict[str, np.ndarray]:
    fmap = relative_feature_map(task, variant)
    out = fmap.apply(np.asarray([state + env_state]))[0]
    names = fmap.names()
    assert len(out) == fmap.dim == len(names)
    grouped: dict[str, list[float]] = {}
    for n, v in zip(names, out, strict=True):
        grouped.setdefault(n.split("[")[0], []).append(float(v))
    return {k: np.asarray(v) for k, v in grouped.items()}


def test_stack_cube_relative_features_of_a_hand_set_state():
    # agent_pos = [x, y, z, opening, vx, vy, vz]; environment_state = [red xyz, green xyz]
    f = _features("stack_cube", [0.1, 0.2, 0.3, 0.04, 9.0, 9.0, 9.0], [-0.12, 0.0, 0.02, 0.12, 0.01, 0.06])
    np.testing.assert_allclose(f["tcp_to_red"], [-0.22, -0.2, -0.28], atol=1e-6)
    np.testing.assert_allclose(f["tcp_to_green"], [0.02, -0.19, -0.24], atol=1e-6)
    np.testing.assert_allclose(f["red_to_green"], [0.24, 0.01, 0.04], atol=1e-6)
    np.testing.assert_allclose(f["tcp_z"], [0.3], atol=1e-6)
    np.testing.assert_allclose(f["opening"], [0.04], atol=1e-6)
    assert not any("v" == k[0] for k in f)  # velocities are left out


def test_seq_push_targets_and_skill_chain_moving_block():
    f = _features("seq_push", [0.0, 0.1, 0.05, 0.0, 0.0, 0.0, 0.0], [-0.1, 0.05, 1.0, 0.0])
    np.testing.assert_allclose(f["tcp_to_puck"], [-0.1, -0.05], atol=1e-6)
    np.testing.assert_allclose(f["puck_to_a"], [0.22, 0.08], atol=1e-6)  # target A at (0.12, 0.13)
    np.testing.assert_allclose(f["puck_to_b"], [0.22, -0.18], atol=1e-6)  # target B at (0.12, -0.13)
    np.testing.assert_allclose(f["visited"], [1.0, 0.0])
    # skill_chain: the blue block starts at (0.20, -0.05) and has moved 0.03 along +y
    g = _features("skill_chain", [0.1, 0.0, 0.05, 0.03, 0, 0, 0], [1.0, 0.0, 1.0, 0.0, 0.03, 0.0])
    np.testing.assert_allclose(g["tcp_to_blue"], [0.1, -0.02], atol=1e-6)
    np.testing.assert_allclose(g["tcp_to_led"], [-0.25, 0.18], atol=1e-6)


def test_peg_insert_dot_terms_read_the_yaw_and_the_axes():
    # agent_pos = [xyz, sin yaw, cos yaw, opening, vxyz]; env = peg xyz, axis xyz, hole xyz, hole axis xy, len, width
    state = [0.0, 0.0, 0.2, 1.0, 0.0, 0.05, 0.0, 0.0, 0.0]  # yaw = 90 degrees
    env = [0.1, 0.1, 0.02, 0.0, 1.0, 0.0, 0.3, 0.1, 0.09, 0.0, -1.0, 0.08, 0.02]
    f = _features("peg_insert", state, env)
    np.testing.assert_allclose(f["orange_axis_into_hole"], [-1.0], atol=1e-6)  # orange end points away
    np.testing.assert_allclose(f["yaw_along_peg"], [1.0], atol=1e-6)  # (cos, sin) = (0, 1) along the axis
    np.testing.assert_allclose(f["peg_to_hole"], [0.2, 0.0, 0.07], atol=1e-6)


def test_can_sorting_factored_map_says_where_the_nearest_can_is_never_which():
    # agent_pos = [x, y, z, opening, vx, vy, vz]; environment_state = red, green, blue can xyz
    state = [0.0, 0.0, 0.1, 0.09, 0.0, 0.0, 0.0]
    red, green, blue = [-0.12, -0.15, 0.04], [0.02, 0.01, 0.04], [-0.12, 0.15, 0.04]
    f = _features("can_sorting", state, red + green + blue, "factored")
    np.testing.assert_allclose(f["tcp_to_nearest_can"], [0.02, 0.01, -0.06], atol=1e-6)  # the green can
    np.testing.assert_allclose(f["tcp"], [0.0, 0.0, 0.1], atol=1e-6)
    np.testing.assert_allclose(f["opening"], [0.09], atol=1e-6)
    # the same scene with the red and green cans' colours swapped gives the same features
    g = _features("can_sorting", state, green + red + blue, "factored")
    np.testing.assert_allclose(np.concatenate(list(g.values())), np.concatenate(list(f.values())), atol=1e-6)
    # the default map names each can, so there the swap changes the features
    d, e = (_features("can_sorting", state, env) for env in (red + green + blue, green + red + blue))
    assert not np.allclose(d["tcp_to_red_can"], e["tcp_to_red_can"])
    with pytest.raises(ValueError, match="its maps: \\['default', 'factored', 'goal'\\]"):
        relative_feature_map("can_sorting", "per_can")
    with pytest.raises(ValueError, match="its maps: \\['default'\\]"):
        relative_feature_map("stack_cube", "factored")


def test_can_sorting_goal_map_says_where_every_bowl_is_from_the_gripper():
    # Carrying any can to the blue bowl reads the same tcp_to_blue_bowl on the way: the map names the bowls by
    # where they are, not by the can that belongs there.
    state = [0.1, -0.1, 0.12, 0.03, 0.0, 0.0, 0.0]
    red, green, blue = [0.1, -0.1, 0.08], [0.02, 0.01, 0.04], [-0.12, 0.15, 0.04]
    f = _features("can_sorting", state, red + green + blue, "goal")
    np.testing.assert_allclose(f["tcp_to_blue_bowl"], [0.05, -0.05], atol=1e-6)  # bowl - gripper
    np.testing.assert_allclose(f["tcp_to_red_bowl"], [0.05, 0.1], atol=1e-6)
    np.testing.assert_allclose(f["tcp_to_red_can"], [0.0, 0.0, -0.04], atol=1e-6)
    held_blue = _features("can_sorting", state, [-0.12, -0.15, 0.04] + green + [0.1, -0.1, 0.08], "goal")
    np.testing.assert_allclose(held_blue["tcp_to_blue_bowl"], f["tcp_to_blue_bowl"], atol=1e-6)


def test_nearest_term_in_torch_matches_numpy():
    import torch

    from lerobot_restruct.skeleton.extract.transform import FeatureTransform

    fmap = RelativeFeatureMap(("observation.state",), (8,), (
        nearest("to_nearest", [0, 1], [[2, 3], [4, 5], [6, 7]]), diff("to_last", [0, 1], [6, 7]), keep("k", [2]),
        dot("d", [0, 1], [4, 5]), diff("to_fixed", [3], offset=[0.5]),
    )).validate()
    x = np.random.default_rng(0).normal(size=(64, 8)).astype(np.float32)
    want = fmap.apply(x)
    got = FeatureTransform(fmap, None)(torch.from_numpy(x)).numpy()
    np.testing.assert_allclose(got, want, atol=1e-6)
    objs = x[:, 2:8].reshape(64, 3, 2) - x[:, None, 0:2]
    np.testing.assert_allclose(want[:, :2], objs[np.arange(64), np.linalg.norm(objs, axis=2).argmin(1)], atol=1e-6)


def test_every_suite_task_declares_a_map_that_matches_its_dataset_layout():
    for task in RELATIVE_FEATURE_TASKS:
        spec = get_task(task)
        fmap = relative_feature_map(task)
        assert fmap.dims == (spec.state_dim, spec.env_state_dim)
        assert fmap.dim >= 5
        assert RelativeFeatureMap.from_dict(json.loads(json.dumps(fmap.to_dict()))) == fmap


@pytest.mark.parametrize(
    ("terms", "match"),
    [
        ([diff("a", [0, 1], [2])], "same length"),
        ([keep("a", [7])], "outside the raw vector"),
        ([keep("a", [-1])], "outside the raw vector"),
        ([keep("a", [0]), keep("a", [1])], "used twice"),
        ([dot("a", [0], [9])], "outside"),
        ([FeatureTerm("a", "nearest", (0, 1), (2, 3, 0))], "objects of len"),
        ([FeatureTerm("a", "nearest", (0, 1))], "objects of len"),
        ([], "no terms"),
    ],
)
def test_malformed_maps_are_refused_with_the_reason(terms, match):
    with pytest.raises(SkeletonError, match=match):
        RelativeFeatureMap(("observation.state",), (4,), tuple(terms)).validate()


def test_feature_map_file_round_trip_and_clear_errors(tmp_path):
    with pytest.raises(SkeletonError, match="restruct_features.json"):
        read_feature_map(tmp_path)
    (tmp_path / "meta").mkdir()
    fmap = RelativeFeatureMap(("observation.state",), (3,), (diff("d", [0], offset=[1.0]), keep("k", [2])))
    write_feature_map(tmp_path, fmap)
    assert read_feature_map(tmp_path) == fmap
    np.testing.assert_allclose(fmap.apply(np.array([[0.25, 5.0, 7.0]])), [[0.75, 7.0]])
    with pytest.raises(SkeletonError, match="rows of 3 values"):
        fmap.apply(np.zeros((2, 4)))
    with pytest.raises(SkeletonError, match="regenerate the map"):
        check_map_matches(fmap, ["observation.state"], [4])
    (tmp_path / "meta" / "restruct_features.json").write_text("{not json")
    with pytest.raises(SkeletonError, match="not valid JSON"):
        read_feature_map(tmp_path)
    with pytest.raises(SkeletonError, match="missing"):
        RelativeFeatureMap.from_dict({"keys": ["x"]})


@pytest.mark.parametrize(
    ("field", "value", "match"),
    [
        ("feature_type", "relativ", "feature_type"),
        ("encoder.input", "image", "encoder.input"),
        ("encoder.far_fraction", 1.0, "encoder.far_fraction"),
        ("encoder.steps", 0, "encoder.steps"),
        ("encoder.temperature", 0.0, "encoder.temperature"),
        ("encoder.action_weight", -1.0, "encoder.action_weight"),
    ],
)
def test_config_rejects_bad_encoder_and_feature_settings(field, value, match):
    group, _, name = field.rpartition(".")
    with pytest.raises(ValueError, match=match):
        ExtractionConfig.from_dict({group: {name: value}} if group else {name: value})


def test_config_rejects_state_keys_with_a_feature_map_and_zero_encoder_weights():
    with pytest.raises(ValueError, match="state_keys must be empty"):
        ExtractionConfig(feature_type="relative", state_keys="observation.state").validate()
    with pytest.raises(ValueError, match="state_keys must be empty"):
        ExtractionConfig(feature_type="learned", encoder=EncoderConfig(input="relative"),
                         state_keys="observation.state").validate()
    ExtractionConfig(feature_type="learned", state_keys="observation.state").validate()  # reads no map: fine
    with pytest.raises(ValueError, match="at least one"):
        ExtractionConfig(encoder=EncoderConfig(contrastive_weight=0, progress_weight=0, action_weight=0)).validate()


def _phase_episodes(n: int, seed: int) -> tuple[list[np.ndarray], list[np.ndarray], list[np.ndarray]]:
    """Three phases (move +x, move +y, move -x) from a random scene origin per episode.

    The observation is ``[scene origin xy, gripper xy]``: the origin is constant within an episode and
    varies a lot between episodes, so in the raw features one phase of two scenes lies far apart.
    """
    rng = np.random.default_rng(seed)
    xs, acts, phases = [], [], []
    steps = np.array([[1.0, 0.0], [0.0, 1.0], [-1.0, 0.0]])
    for _ in range(n):
        origin = rng.uniform(-3.0, 3.0, 2)
        lengths = rng.integers(12, 20, 3)
        ph = np.repeat(np.arange(3), lengths)
        a = steps[ph] + rng.normal(0, 0.05, (len(ph), 2))
        pos = origin + np.cumsum(0.05 * a, axis=0)
        xs.append(np.concatenate([np.repeat(origin[None], len(ph), 0), pos], axis=1))
        acts.append(a.astype(np.float32))
        phases.append(ph)
    return xs, acts, phases


def _same_vs_different_phase(e: np.ndarray, phases: np.ndarray, rng: np.random.Generator) -> tuple[float, float]:
    i, j = rng.integers(0, len(e), 4000), rng.integers(0, len(e), 4000)
    d = np.linalg.norm(e[i] - e[j], axis=1)
    same = phases[i] == phases[j]
    return float(d[same].mean()), float(d[~same].mean())


def test_learned_encoder_puts_one_phase_of_different_scenes_together():
    xs, acts, phases = _phase_episodes(30, seed=1)
    config = ExtractionConfig(encoder=EncoderConfig(steps=300), seed=0)
    result = train_state_encoder(xs, acts, config, progress=False)
    ph = np.concatenate(phases)
    rng = np.random.default_rng(0)
    raw = np.concatenate(xs)
    raw_z = (raw - raw.mean(0)) / raw.std(0)
    raw_same, raw_diff = _same_vs_different_phase(raw_z, ph, rng)
    assert raw_same > 0.8 * raw_diff  # the raw features do not separate the phases (the test can fail)
    same, different = _same_vs_different_phase(result.features, ph, rng)
    assert same < 0.5 * different
    # The stored state rebuilds the same featurizer.
    again = load_state_featurizer(result.state)(raw)
    np.testing.assert_allclose(again, result.features, atol=1e-5)


def test_learned_encoder_is_deterministic_with_the_seed():
    xs, acts, _ = _phase_episodes(6, seed=2)
    cfg = ExtractionConfig(encoder=EncoderConfig(steps=40), seed=3)
    a = train_state_encoder(xs, acts, cfg, progress=False).features
    b = train_state_encoder(xs, acts, cfg, progress=False).features
    other_seed = ExtractionConfig(encoder=EncoderConfig(steps=40), seed=4)
    c = train_state_encoder(xs, acts, other_seed, progress=False).features
    np.testing.assert_array_equal(a, b)
    assert not np.allclose(a, c)
    with pytest.raises(SkeletonError, match="at least 2 frames"):
        train_state_encoder([xs[0][:1]], [acts[0][:1]], cfg, progress=False)


def _episodes(xs: list[np.ndarray], acts: list[np.ndarray]) -> list[EpisodeArrays]:
    return [
        EpisodeArrays(episode_index=i, observations=x.astype(np.float32), actions=a, frame_index=np.arange(len(x)))
        for i, (x, a) in enumerate(zip(xs, acts, strict=True))
    ]


def _fast(feature_type: str, encoder_input: str = "state") -> ExtractionConfig:
    """A short extraction (2 x 4 RNN steps, 30 encoder steps) of ``feature_type``."""
    return ExtractionConfig(feature_type=feature_type, rnn=RNNConfig(epochs=2, steps_per_epoch=4),
                            encoder=EncoderConfig(input=encoder_input, steps=30))


# gripper relative to the scene origin: the phases' positions no longer depend on the scene
ORIGIN_MAP = RelativeFeatureMap(("observation.state",), (4,), (diff("gripper_from_origin", [0, 1], [2, 3]),))


@pytest.fixture(scope="module")
def extracted() -> tuple[list[EpisodeArrays], dict[str, Any]]:
    xs, acts, _ = _phase_episodes(12, seed=3)
    eps = _episodes(xs, acts)
    out = {
        "relative": extract(eps, _fast("relative"), ["observation.state"],
                            progress=False, feature_map=ORIGIN_MAP),
        "learned": extract(eps, _fast("learned", "relative"),
                           ["observation.state"], progress=False, feature_map=ORIGIN_MAP),
    }
    return eps, out


def test_extract_with_relative_and_learned_features_records_how_to_recompute_them(extracted):
    eps, out = extracted
    rel, learned = out["relative"], out["learned"]
    assert rel.skeleton.alphabet.dim == 2
    assert RelativeFeatureMap.from_dict(rel.skeleton.meta["feature_map"]) == ORIGIN_MAP
    assert learned.skeleton.alphabet.dim == ExtractionConfig().encoder.dim
    assert learned.skeleton.meta["state_encoder"]["in_dim"] == 2
    with pytest.raises(SkeletonError, match="needs a relative-feature map"):
        extract(eps, _fast("relative"), progress=False)
    bad = RelativeFeatureMap(("observation.state",), (5,), (keep("k", [4]),))
    with pytest.raises(SkeletonError, match="reads 5 values"):
        extract(eps, _fast("relative"), progress=False, feature_map=bad)


def _small_policy(sk: Any) -> Any:
    """A small restruct policy (eval mode) on ``sk``, over the synthetic episodes' 4-dim state and 2-dim action."""
    from lerobot.configs import FeatureType, PolicyFeature

    from lerobot_restruct.configuration_restruct import RestructConfig
    from lerobot_restruct.modeling_restruct import RestructPolicy

    config = RestructConfig(
        skeleton=sk.to_json(), device="cpu",
        input_features={"observation.state": PolicyFeature(FeatureType.STATE, (4,))},
        output_features={"action": PolicyFeature(FeatureType.ACTION, (2,))},
        encoder_hidden_dims=[16], embed_dim=8, residual_hidden_dims=[16], attention_dim=8,
    )
    return RestructPolicy(config).eval()


@pytest.mark.parametrize("kind", ["relative", "learned"])
def test_policy_recomputes_the_skeletons_features_from_raw_observations(extracted, kind):
    import torch

    eps, out = extracted
    result = out[kind]
    sk = result.skeleton
    policy = _small_policy(sk)
    x = eps[0].observations[:10]
    z = policy.controller.features({"observation.state": torch.from_numpy(x)}).detach().numpy()
    np.testing.assert_allclose(z, result.fit.z[:10], atol=1e-4)  # what extraction clustered
    # the encoder's weights live in the skeleton only, not in the checkpoint's state dict
    assert not any(k.startswith("feature_transform") for k in policy.state_dict())


def test_generated_dataset_carries_its_map_and_extracts_relative_features(tmp_path):
    from lerobot_restruct.envs.generate import generate_dataset
    from lerobot_restruct.skeleton.extract import extract_from_dataset
    from lerobot_restruct.skeleton.extract.features import feature_map_path

    root = generate_dataset("stack_cube", 4, tmp_path / "ds", seed=1, progress=False)
    assert read_feature_map(root) == relative_feature_map("stack_cube")
    sk = extract_from_dataset(root, config=_fast("relative"), progress=False)
    assert sk.alphabet.dim == relative_feature_map("stack_cube").dim
    assert sk.feature_keys == ["observation.state", "observation.environment_state"]
    feature_map_path(root).unlink()  # a dataset from before the map: a clear error, not a crash
    with pytest.raises(SkeletonError, match="write_relative_feature_map"):
        extract_from_dataset(root, config=_fast("relative"), progress=False)


# --- the controller's own features (extraction.controller_features) -------------------------------------------
# The alphabet reads the gripper relative to the scene origin (one phase in every scene); the controller reads
# that and, next to it, where the gripper is in the room (CONTROL_MAP), or the raw state.
CONTROL_MAP = RelativeFeatureMap(("observation.state",), (4,), (keep("gripper", [2, 3]), keep("origin", [0, 1])))


def _with_controller(features: str) -> ExtractionConfig:
    cfg = _fast("relative")
    cfg.controller_features = features
    return cfg


@pytest.fixture(scope="module")
def controlled() -> tuple[list[EpisodeArrays], dict[str, Any]]:
    xs, acts, _ = _phase_episodes(12, seed=3)
    eps = _episodes(xs, acts)
    out = {
        f: extract(eps, _with_controller(f), ["observation.state"], progress=False, feature_map=ORIGIN_MAP,
                   controller_map=CONTROL_MAP)
        for f in ("state", "alphabet+relative")
    }
    return eps, out


@pytest.mark.parametrize(("features", "width"), [("state", 4), ("alphabet+relative", 2 + 4)])
def test_items_and_trajectories_carry_the_controllers_features(controlled, features, width):
    eps, out = controlled
    result = out[features]
    sk = result.skeleton
    assert sk.alphabet.dim == 2  # the alphabet is the origin-relative map's, unchanged
    assert sk.controller_dim == width
    ctrl = sk.meta["controller"]
    assert ctrl["features"] == features
    assert set(ctrl["centroids"]) == set(sk.alphabet.symbols)
    raw = np.concatenate([ep.observations for ep in eps]).astype(np.float64)
    if features == "state":
        expected = raw
    else:
        expected = np.concatenate([ORIGIN_MAP.apply(raw), CONTROL_MAP.apply(raw)], axis=1)
    z = (expected - np.asarray(ctrl["mean"])) / np.asarray(ctrl["std"])
    by_frame = {(int(ep.episode_index), int(f)): i for i, (ep, f) in
                enumerate((ep, f) for ep in eps for f in ep.frame_index)}
    for traj in sk.trajectories:
        assert traj.controls is not None and len(traj.controls) == len(traj)
        rows = [by_frame[(traj.episode, f)] for f in traj.frames]
        np.testing.assert_allclose(traj.controls, z[rows], atol=1e-5)
        assert len(traj.features[0]) == 2  # the alphabet's own rows stay (junctions, refinement read them)
    items = [it for _, it in sk.pmm.iter_action_items()]
    assert items and all(len(it.feature) == width for it in items)
    again = type(sk).from_json(json.loads(json.dumps(sk.to_json())))
    assert again.trajectories[0].controls == sk.trajectories[0].controls
    assert again.controller_dim == width


def test_a_skeleton_whose_controller_features_disagree_is_refused(controlled):
    _, out = controlled
    sk = out["state"].skeleton
    broken = type(sk).from_json(sk.to_json())
    del broken.meta["controller"]["centroids"][sk.alphabet.symbols[0]]
    with pytest.raises(SkeletonError, match="no centroid for the clusters"):
        broken.validate()
    short = type(sk).from_json(sk.to_json())
    short.trajectories[0].controls = [row[:2] for row in short.trajectories[0].controls]
    with pytest.raises(SkeletonError, match="rows of another width"):
        short.validate()


def test_controller_features_settings_are_checked():
    with pytest.raises(ValueError, match="controller_features"):
        ExtractionConfig(controller_features="camera")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="feature_type='image'"):
        ExtractionConfig(feature_type="image", controller_features="state").validate()
    with pytest.raises(ValueError, match="names a relative-feature map"):
        ExtractionConfig(feature_map="../x").validate()
    xs, acts, _ = _phase_episodes(4, seed=3)
    with pytest.raises(SkeletonError, match="controller_map="):
        extract(_episodes(xs, acts), _with_controller("relative"), progress=False, feature_map=ORIGIN_MAP)


def test_named_feature_maps_of_a_dataset(tmp_path):
    from lerobot_restruct.skeleton.extract.features import feature_map_names, feature_map_path

    (tmp_path / "meta").mkdir()
    write_feature_map(tmp_path, ORIGIN_MAP)
    path = write_feature_map(tmp_path, CONTROL_MAP, "control")
    assert path == feature_map_path(tmp_path, "control") == tmp_path / "meta" / "restruct_features.control.json"
    assert feature_map_names(tmp_path) == ["default", "control"]
    assert read_feature_map(tmp_path) == ORIGIN_MAP and read_feature_map(tmp_path, "control") == CONTROL_MAP
    with pytest.raises(SkeletonError, match=r"no relative-feature map 'factored'.*\['default', 'control'\]"):
        read_feature_map(tmp_path, "factored")


@pytest.mark.parametrize("features", ["state", "alphabet+relative"])
def test_policy_tracks_on_the_alphabet_and_controls_on_its_own_features(controlled, features):
    import torch

    eps, out = controlled
    result = out[features]
    sk = result.skeleton
    policy = _small_policy(sk)
    traj = sk.trajectories[0]
    k = next(i for i, e in enumerate(eps) if e.episode_index == traj.episode)
    start = sum(len(e) for e in eps[:k])  # the episode's first row in extraction's per-frame arrays
    batch = {"observation.state": torch.from_numpy(eps[k].observations[:10])}
    z = policy.controller.features(batch).numpy()
    np.testing.assert_allclose(z, result.fit.z[start : start + 10], atol=1e-4)  # the tracker reads the alphabet's
    zc = policy.controller.control_features(batch, torch.from_numpy(z)).numpy()
    np.testing.assert_allclose(zc, traj.controls[:10], atol=1e-4)  # the controller its own
    assert policy.controller.list_features.shape[-1] == sk.controller_dim
    assert policy.controller.state_encoder[0].in_features == sk.controller_dim
    action = policy.select_action(batch)
    assert action.shape == (10, 2) and bool(torch.isfinite(action).all())
    # Steering keeps the controller's rows in the steered lists and the weights bit-identical.
    steered = policy.steer(f"F({sk.alphabet.symbols[-1]})", vocabulary="clusters")
    assert steered.controller.list_features.shape[-1] == sk.controller_dim
    for k, v in policy.state_dict().items():
        torch.testing.assert_close(steered.state_dict()[k], v, rtol=0, atol=0)
