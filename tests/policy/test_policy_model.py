"""RestructPolicy on a hand-made skeleton: forward, select_action, reset, ablation, clamp, save/load, errors."""

from __future__ import annotations

import json
import logging
import math
import shutil
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
import torch
from lerobot.configs import FeatureType, PolicyFeature
from lerobot.datasets.lerobot_dataset import LeRobotDataset, LeRobotDatasetMetadata
from policy_helpers import ACTION_DIM, STATE_DIM, make_skeleton, raw_obs
from policy_helpers import state_batch as _obs

from lerobot_restruct.configuration_restruct import RestructConfig
from lerobot_restruct.modeling_restruct import RestructPolicy
from lerobot_restruct.policy_skeleton import load_skeleton_from_path
from lerobot_restruct.skeleton import Skeleton, SkeletonError, behaviour_signature
from lerobot_restruct.skeleton.pmm import ActionItem
from lerobot_restruct.skeleton.tracker import PMMTracker

torch.set_num_threads(1)


def _config(skeleton: Skeleton | None = None, **kw) -> RestructConfig:
    return RestructConfig(
        skeleton=None if skeleton is None else skeleton.to_json(),
        device="cpu",
        input_features={"observation.state": PolicyFeature(FeatureType.STATE, (STATE_DIM,))},
        output_features={"action": PolicyFeature(FeatureType.ACTION, (ACTION_DIM,))},
        encoder_hidden_dims=[32],
        embed_dim=16,
        residual_hidden_dims=[32],
        attention_dim=8,
        **kw,
    )


def _policy(skeleton: Skeleton | None = None, seed: int = 0, **kw) -> RestructPolicy:
    torch.manual_seed(seed)
    p = RestructPolicy(_config(skeleton or make_skeleton(), **kw))
    p.eval()
    return p


@pytest.fixture(scope="module")
def toy_dataset(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Skeleton]:
    """A LeRobotDataset whose frames are exactly the skeleton's representative trajectories."""
    sk = make_skeleton()
    root = tmp_path_factory.mktemp("toy") / "ds"
    ds = LeRobotDataset.create(
        "local/toy",
        fps=10,
        root=root,
        use_videos=False,
        features={
            "observation.state": {"dtype": "float32", "shape": (STATE_DIM,), "names": None},
            "action": {"dtype": "float32", "shape": (ACTION_DIM,), "names": None},
        },
    )
    mean, std = np.asarray(sk.alphabet.mean), np.asarray(sk.alphabet.std)
    for tr in sk.trajectories:
        for t in range(len(tr)):
            x = (np.asarray(tr.features[t]) * std + mean).astype(np.float32)
            ds.add_frame({"observation.state": x, "action": np.asarray(tr.actions[t], np.float32), "task": "toy"})
        ds.save_episode()
    ds.finalize()
    return root, sk


def test_select_action_shape_and_state_tracking() -> None:
    sk = make_skeleton()
    p = _policy(sk)
    a = p.select_action(_obs(sk, ["a"]))
    assert a.shape == (1, ACTION_DIM)
    assert p.current_states == ["q0"]
    p.select_action(_obs(sk, ["b"]))
    assert p.current_states == ["q1"]
    # In q1 only symbol b has an edge: an observation near c's centroid still maps to b (restricted 1-NN).
    p.select_action(_obs(sk, ["c"]))
    assert p.current_states == ["q1"]
    p.reset()
    assert p.current_states is None
    p.select_action(_obs(sk, ["c"]))
    assert p.current_states == ["q2"]


def test_batched_envs_keep_independent_states() -> None:
    sk = make_skeleton()
    p = _policy(sk)
    a = p.select_action(_obs(sk, ["a", "b", "c"]))
    assert a.shape == (3, ACTION_DIM)
    assert p.current_states == ["q0", "q1", "q2"]
    p.select_action(_obs(sk, ["b", "b", "b"]))
    assert p.current_states == ["q1", "q1", "q2"]
    # Each env's action equals what a single-env policy in the same state would do.
    single = _policy(sk)
    single.select_action(_obs(sk, ["c"]))
    a1 = single.select_action(_obs(sk, ["b"]))
    batched = _policy(sk)
    batched.select_action(_obs(sk, ["a", "b", "c"]))
    a3 = batched.select_action(_obs(sk, ["b", "b", "b"]))
    torch.testing.assert_close(a3[2:3], a1)
    # A new batch size mid-episode is refused (issue 17: it used to restart every env at q0 silently);
    # after reset() every env starts at q0.
    with pytest.raises(RuntimeError, match="call policy.reset"):
        batched.select_action(_obs(sk, ["a", "a"]))
    batched.reset()
    batched.select_action(_obs(sk, ["a", "a"]))
    assert batched.current_states == ["q0", "q0"]


def test_tracker_matches_alphabet_assign() -> None:
    sk = make_skeleton()
    tracker = PMMTracker(sk)
    rng = np.random.default_rng(1)
    for _ in range(200):
        z = rng.normal(0, 3, STATE_DIM).astype(np.float32)
        for q, s in enumerate(tracker.states):
            edge, nxt = tracker.step(q, z)
            sym = sk.alphabet.assign(z, allowed=sk.pmm.symbols_from(s))
            e = sk.pmm.edges[edge]
            assert (e.source, e.symbol, e.target) == (s, sym, sk.pmm.successor(s, sym))
            assert tracker.states[nxt] == e.target


def test_actions_stay_within_the_active_list_range() -> None:
    sk = make_skeleton()
    p = _policy(sk, residual_init_scale=5.0)  # a huge residual would leave the range without the clamp
    rng = np.random.default_rng(0)
    ranges = {e.key: np.asarray([it.action for it in e.actions]) for e in sk.pmm.edges}
    for branch in "bc":
        p.reset()
        for sym in ["a", "a", branch, branch]:
            x = raw_obs(sk, sym, rng)
            q = p.current_states[0] if p.current_states else "q0"
            a = p.select_action({"observation.state": torch.from_numpy(x)[None]})[0].numpy()
            edge = next(e for e in sk.pmm.edges if e.source == q and e.target == p.current_states[0])
            acts = ranges[edge.key]
            assert np.all(a >= acts.min(0) - 1e-6) and np.all(a <= acts.max(0) + 1e-6)


def test_ablation_uses_list_mean_without_clamp() -> None:
    sk = make_skeleton()
    p = _policy(sk, use_attention_clamp=False, residual_init_scale=0.0)
    assert not hasattr(p, "query")
    a = p.select_action(_obs(sk, ["b"]))[0].numpy()
    edge = next(e for e in sk.pmm.edges if e.key == ("q0", "b", "q1"))
    np.testing.assert_allclose(a, np.mean([it.action for it in edge.actions], 0), atol=1e-6)
    # Without the clamp a large residual leaves the list's range.
    big = _policy(sk, use_attention_clamp=False, residual_init_scale=5.0)
    a = big.select_action(_obs(sk, ["b"]))[0].numpy()
    acts = np.asarray([it.action for it in edge.actions])
    assert np.any(a < acts.min(0)) or np.any(a > acts.max(0))


def test_forward_loss_and_training_edges(toy_dataset: tuple[Path, Skeleton]) -> None:
    root, sk = toy_dataset
    meta = LeRobotDatasetMetadata("local/toy", root=root)
    cfg = _config(sk)
    p = RestructPolicy(cfg, dataset_stats=meta.stats, dataset_meta=meta)
    # Each frame's active edge is the one its representative trajectory traverses.
    expected = []
    for tr in sk.trajectories:
        for t in range(len(tr)):
            key = (tr.states[t], tr.symbols[t], tr.states[t + 1])
            expected.append([e.key for e in sk.pmm.edges].index(key))
    assert p.controller.frame_edge.tolist() == expected
    ds = LeRobotDataset("local/toy", root=root)
    batch = torch.utils.data.default_collate([ds[i] for i in range(len(ds))])
    p.train()
    loss, info = p.forward(batch)
    assert loss.ndim == 0 and torch.isfinite(loss)
    assert set(info) >= {"loss", "mse", "mse_prt"} and all(isinstance(v, float) for v in info.values())
    loss.backward()
    assert all(prm.grad is not None for prm in p.parameters())
    # A few optimiser steps reduce the loss: the controller learns.
    opt = torch.optim.Adam(p.parameters(), lr=3e-3)
    first = None
    for _ in range(60):
        opt.zero_grad()
        loss, info = p.forward(batch)
        first = first if first is not None else info["mse"]
        loss.backward()
        opt.step()
    assert info["mse"] < first


@pytest.mark.parametrize("leave_one_out", [True, False])
def test_list_dropout_and_leave_one_out(toy_dataset: tuple[Path, Skeleton], leave_one_out: bool) -> None:
    root, sk = toy_dataset
    meta = LeRobotDatasetMetadata("local/toy", root=root)
    cfg = _config(sk, list_dropout=0.6, list_leave_one_out=leave_one_out)
    p = RestructPolicy(cfg, dataset_stats=meta.stats, dataset_meta=meta)
    ds = LeRobotDataset("local/toy", root=root)
    assert p.controller.frame_episode.tolist() == [int(ds[i]["episode_index"]) for i in range(len(ds))]
    idx = torch.arange(len(ds))
    edge = p.controller.frame_edge[idx]
    p.eval()
    assert p.controller.list_dropout(edge, idx) is None  # inference and steering always see whole lists
    p.train()
    torch.manual_seed(0)
    keeps = [p.controller.list_dropout(edge, idx) for _ in range(20)]
    mask, eps, own_ep = p.controller.list_mask[edge], p.controller.list_episode[edge], p.controller.frame_episode[idx]
    own = (eps == own_ep[:, None]) & mask
    for keep in keeps:
        assert not (keep & ~mask).any()  # never a padding item
        assert keep.any(1).all()  # never an empty list
        if leave_one_out:
            # The own demo is left out, except in a row that dropout emptied, which falls back to its whole list.
            fallback = (keep == mask).all(1)
            assert not (keep & own)[~fallback].any()
            assert fallback.sum() < len(fallback)
        else:
            assert ((keep & own) == own).all()  # the own demo is always kept
    assert torch.stack([(mask & ~k & ~own).sum() for k in keeps]).float().mean() > 0  # others get dropped
    # The clamp range is over the kept items only: within the full list's range.
    z = p.controller.features({"observation.state": torch.stack([ds[i]["observation.state"] for i in range(len(ds))])})
    _, _, _, lo, hi = p.controller(z, None, edge, keeps[0])
    assert (lo >= p.controller.list_min[edge] - 1e-6).all() and (hi <= p.controller.list_max[edge] + 1e-6).all()
    with pytest.raises(ValueError, match="list_dropout"):
        _config(sk, list_dropout=1.0)


def test_behaviour_signature_orders_first_occurrences() -> None:
    steps = [frozenset({"open"}), frozenset({"open", "near"}), frozenset(), frozenset({"b", "a"}), frozenset({"near"})]
    assert behaviour_signature(steps) == ("open", "near", "a", "b")  # ties at one step by name
    assert behaviour_signature([]) == ()


def test_list_same_behaviour_keeps_only_the_own_behaviour(toy_dataset: tuple[Path, Skeleton]) -> None:
    root, sk = toy_dataset
    meta = LeRobotDatasetMetadata("local/toy", root=root)
    # The toy dataset has no labels: behaviours come from the skeleton's symbols, episodes 0 and 2 take
    # branch b and episode 1 branch c, so they make two groups.
    p = RestructPolicy(_config(sk, list_same_behaviour=1.0), dataset_stats=meta.stats, dataset_meta=meta)
    groups = p.controller.episode_group.tolist()
    assert groups[0] == groups[2] != groups[1]
    idx = torch.arange(p.controller.frame_edge.numel())
    edge = p.controller.frame_edge[idx]
    p.train()
    keep = p.controller.list_dropout(edge, idx)
    mask, eps, own_ep = p.controller.list_mask[edge], p.controller.list_episode[edge], p.controller.frame_episode[idx]
    item_group = p.controller.episode_group[eps.clamp(min=0)]
    own_group = p.controller.episode_group[own_ep][:, None]
    assert not (keep & (item_group != own_group)).any()  # no item of another behaviour
    assert (keep == (mask & (item_group == own_group))).all()  # and every item of the own behaviour
    # The shared first edge (all three episodes) is where it matters: its list is cut there.
    shared = mask.sum(1) > keep.sum(1)
    assert shared.any()
    p.eval()
    assert p.controller.list_dropout(edge, idx) is None
    with pytest.raises(ValueError, match="list_same_behaviour"):
        _config(sk, list_same_behaviour=1.5)


@pytest.mark.parametrize("keys", ["state", "state_action", "distance"])
def test_attention_keys(keys: str) -> None:
    sk = make_skeleton()
    p = _policy(sk, attention_keys=keys)
    z = p.controller.features(_obs(sk, ["a", "b", "c"]))
    edge = torch.tensor([0, 1, 3])
    gen = torch.Generator().manual_seed(0)
    r1, r2 = (torch.randn(p.controller.list_actions.shape, generator=gen) for _ in range(2))

    def a_prt(actions: torch.Tensor) -> torch.Tensor:
        p.controller.list_actions.copy_(actions)
        return p.controller(z, None, edge)[2]

    # Keyed on the state only, the attention weights do not depend on the actions, so a_prt is linear
    # in them; with the actions in the keys it is not.
    linear = torch.allclose(a_prt(r1 + r2), a_prt(r1) + a_prt(r2), atol=1e-5)
    assert linear if keys != "state_action" else not linear
    if keys == "distance":  # a kernel regression: with a sharp metric, a_prt is the nearest item's action
        with torch.no_grad():
            p.controller.metric_raw.fill_(200.0)
        j = int(p.controller.list_mask[1].nonzero()[-1])
        a = p.controller(p.controller.list_features[1, j][None], None, torch.tensor([1]))[2][0]
        assert torch.allclose(a, p.controller.list_actions[1, j], atol=1e-4)
    with pytest.raises(ValueError, match="attention_keys"):
        _config(sk, attention_keys="action")


@pytest.mark.parametrize("rows", [2, 64])  # fewer rows than edges (gather first) and more (project all)
def test_distance_logits_are_the_weighted_squared_distance(rows: int) -> None:
    sk = make_skeleton()
    p = _policy(sk, attention_keys="distance")
    gen = torch.Generator().manual_seed(1)
    with torch.no_grad():
        p.controller.metric_raw.copy_(torch.randn(p.controller.metric_raw.shape, generator=gen))
    z = torch.randn(rows, p.feature_dim, generator=gen)
    edge = torch.randint(0, p.controller.num_edges, (rows,), generator=gen)
    assert (rows < p.controller.num_edges) == (rows == 2)
    diff = p.controller.list_features[edge] - z[:, None, :]
    weights = torch.nn.functional.softplus(p.controller.metric_raw)
    want = -(diff * diff * weights).sum(-1) / p.config.attention_temperature
    got = p.controller.attention_logits(z, torch.zeros(rows, 1), edge, p.controller.list_actions[edge])
    assert torch.allclose(got, want, atol=1e-4)


def test_entry_lists_with_loop() -> None:
    sk = make_skeleton()
    own, with_loop = (_policy(sk, entry_lists=mode) for mode in ("own", "with_loop"))
    edges = [e.key for e in sk.pmm.edges]
    entry, loop = edges.index(("q0", "b", "q1")), edges.index(("q1", "b", "q1"))
    n_entry, n_loop = (int(own.controller.list_mask[i].sum()) for i in (entry, loop))
    # The entry edge q0 -b-> q1 also holds the items of the self-loop q1 -b-> q1 it enters.
    assert int(with_loop.controller.list_mask[entry].sum()) == n_entry + n_loop
    assert int(with_loop.controller.list_mask[loop].sum()) == n_loop  # a self-loop keeps its own list
    with pytest.raises(ValueError, match="entry_lists"):
        _config(sk, entry_lists="both")


def _dead_end_skeleton() -> Skeleton:
    """make_skeleton's task with branch c ending in q2: q0 --c--> q2 and nothing out of q2."""
    from lerobot_restruct.skeleton import PMM, Edge, Trajectory, fill_action_lists

    sk = make_skeleton()
    trajs = []
    for tr in sk.trajectories:
        if "c" in tr.symbols:  # keep the c branch up to its first c step: the demo ends in q2
            n = tr.symbols.index("c") + 1
            tr = Trajectory(tr.episode, tr.symbols[:n], tr.states[: n + 1], tr.actions[:n], tr.frames[:n],
                            tr.features[:n])
        trajs.append(tr)
    pmm = PMM(["q0", "q1", "q2"], ["a", "b", "c"], "q0",
              [Edge("q0", "a", "q0"), Edge("q0", "b", "q1"), Edge("q1", "b", "q1"), Edge("q0", "c", "q2")])
    fill_action_lists(pmm, trajs)
    return Skeleton(pmm, sk.alphabet, trajs, feature_keys=list(sk.feature_keys)).validate()


def test_a_dead_end_keeps_the_previous_edge() -> None:
    sk = _dead_end_skeleton()
    edges = [e.key for e in sk.pmm.edges]
    loop, into = edges.index(("q0", "a", "q0")), edges.index(("q0", "c", "q2"))
    p = _policy(sk)
    assert p.tracker.is_dead_end(p.tracker.state_index["q2"]) and not p.tracker.is_dead_end(p.tracker.initial)
    p.select_action(_obs(sk, ["a"]))
    assert p._last_edges == [loop]
    p.select_action(_obs(sk, ["c"]))  # enters the dead end q2 (where demos ended) while the rollout runs on
    assert p.current_states == ["q2"]
    assert p._last_edges == [loop]
    p.select_action(_obs(sk, ["a"]))  # no edge out of q2: the held edge stays
    assert p.current_states == ["q2"] and p._last_edges == [loop]
    # The first step of an episode has no previous edge: it takes the entering one.
    p.reset()
    p.select_action(_obs(sk, ["c"]))
    assert p.current_states == ["q2"] and p._last_edges == [into]


def test_save_load_round_trip_identical_actions(tmp_path: Path) -> None:
    sk = make_skeleton()
    p = _policy(sk)
    p.save_pretrained(tmp_path / "ckpt")
    assert (tmp_path / "ckpt" / "model.safetensors").is_file()
    saved = json.loads((tmp_path / "ckpt" / "config.json").read_text())
    assert saved["type"] == "restruct" and saved["skeleton"]["pmm"]["states"] == ["q0", "q1", "q2"]
    q = RestructPolicy.from_pretrained(tmp_path / "ckpt")
    for name, t in p.state_dict().items():
        assert torch.equal(t, q.state_dict()[name]), name
    seq = [["a", "b", "c"], ["b", "b", "c"], ["b", "a", "c"]]
    for syms in seq:
        torch.testing.assert_close(p.select_action(_obs(sk, syms)), q.select_action(_obs(sk, syms)), rtol=0, atol=0)
    assert q.current_states == p.current_states


def test_from_pretrained_hub_id_through_the_hub_cache(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """A hub id resolves through huggingface_hub's cache layout (offline), as LeRobot's code path does."""
    sk = make_skeleton()
    p = _policy(sk)
    p.save_pretrained(tmp_path / "ckpt")
    cache = tmp_path / "hub"
    commit = "0" * 40
    repo = cache / "models--someone--restruct-toy"
    (repo / "refs").mkdir(parents=True)
    (repo / "refs" / "main").write_text(commit)
    shutil.copytree(tmp_path / "ckpt", repo / "snapshots" / commit)
    monkeypatch.setattr("huggingface_hub.constants.HF_HUB_OFFLINE", True)
    q = RestructPolicy.from_pretrained("someone/restruct-toy", cache_dir=cache)
    torch.testing.assert_close(p.select_action(_obs(sk, ["b"])), q.select_action(_obs(sk, ["b"])), rtol=0, atol=0)


def test_with_skeleton_keeps_parameters_bit_identical() -> None:
    sk = make_skeleton()
    p = _policy(sk)
    other = sk.copy()
    other.pmm.edges = [e for e in other.pmm.edges if e.symbol != "c"]  # e.g. a steered skeleton: branch c pruned
    other.pmm.invalidate()
    other.trajectories = [t for t in other.trajectories if "c" not in t.symbols]
    q = p.with_skeleton(other)
    assert q is not p and q.skeleton.pmm.edges != p.skeleton.pmm.edges
    sd_p, sd_q = p.state_dict(), q.state_dict()
    assert sd_p.keys() == sd_q.keys()
    for k in sd_p:
        assert torch.equal(sd_p[k], sd_q[k]) and sd_p[k].data_ptr() != sd_q[k].data_ptr(), k
    assert q.controller.num_edges == 3 and p.controller.num_edges == 5
    q.select_action(_obs(sk, ["c"]))
    assert q.current_states == ["q0"]  # c is no longer allowed from q0
    assert q.unsteer() is p and p.unsteer() is p
    assert q.config.skeleton != p.config.skeleton


def test_missing_skeleton_without_dataset_is_a_clear_error() -> None:
    with pytest.raises(SkeletonError, match="no skeleton"):
        RestructPolicy(_config(None))


def test_malformed_skeleton_in_checkpoint_is_a_clear_error(tmp_path: Path) -> None:
    p = _policy(make_skeleton())
    p.save_pretrained(tmp_path / "ckpt")
    cfg_file = tmp_path / "ckpt" / "config.json"
    data = json.loads(cfg_file.read_text())
    data["skeleton"]["pmm"]["edges"][0]["target"] = "nowhere"
    cfg_file.write_text(json.dumps(data))
    with pytest.raises(SkeletonError, match="malformed.*dangling target"):
        RestructPolicy.from_pretrained(tmp_path / "ckpt")
    del data["skeleton"]["pmm"]
    cfg_file.write_text(json.dumps(data))
    with pytest.raises(SkeletonError, match="missing the field 'pmm'"):
        RestructPolicy.from_pretrained(tmp_path / "ckpt")
    data["skeleton"] = None
    cfg_file.write_text(json.dumps(data))
    with pytest.raises(SkeletonError, match="no skeleton"):
        RestructPolicy.from_pretrained(tmp_path / "ckpt")


def test_skeleton_path_file_and_checkpoint_folder(tmp_path: Path) -> None:
    sk = make_skeleton()
    sk.save(tmp_path / "sk.json")
    p = RestructPolicy(_config(None, skeleton_path=str(tmp_path / "sk.json")))
    assert p.config.skeleton == sk.to_json()
    p.save_pretrained(tmp_path / "ckpt")
    assert load_skeleton_from_path(tmp_path / "ckpt").to_json() == sk.to_json()
    with pytest.raises(SkeletonError, match="does not exist"):
        load_skeleton_from_path(tmp_path / "nope.json")


def test_feature_dim_mismatch_is_a_clear_error() -> None:
    sk = make_skeleton()
    cfg = _config(sk)
    cfg.input_features = {"observation.state": PolicyFeature(FeatureType.STATE, (STATE_DIM + 1,))}
    with pytest.raises(SkeletonError, match="dims"):
        RestructPolicy(cfg)


def test_lerobot_generic_policy_checks() -> None:
    """What LeRobot checks of its own policies: factory lookup, processors, config round trip, n_action_steps."""
    from lerobot.policies.factory import get_policy_class, make_pre_post_processors

    sk = make_skeleton()
    assert get_policy_class("restruct") is RestructPolicy
    cfg = _config(sk)
    pre, post = make_pre_post_processors(cfg, dataset_stats=None)
    p = _policy(sk)
    obs = {"observation.state": torch.from_numpy(raw_obs(sk, "b"))}  # unbatched: the processor adds B
    a = post(p.select_action(pre(obs)))
    assert a.shape == (1, ACTION_DIM)
    chunk = _policy(sk).predict_action_chunk(_obs(sk, ["b"]))
    assert chunk.shape == (1, 1, ACTION_DIM)
    assert math.isclose(cfg.get_optimizer_preset().lr, cfg.optimizer_lr)


OLD_CHECKPOINT = Path(__file__).parents[1] / "fixtures" / "restruct_checkpoint_v0"


def test_a_checkpoint_saved_before_the_controller_split_acts_the_same(caplog: pytest.LogCaptureFixture) -> None:
    """The fixture was saved by the code before RestructController: weights without the ``controller.`` prefix,
    and a config.json with the retired ``n_action_steps``, ``controller_state_keys`` and ``dead_end_edge`` (at
    their defaults)."""
    with caplog.at_level(logging.WARNING, logger="lerobot_restruct.configuration_restruct"):
        p = RestructPolicy.from_pretrained(OLD_CHECKPOINT)
    assert all(name in caplog.text for name in ("n_action_steps", "controller_state_keys", "dead_end_edge"))
    assert all(k.startswith("controller.") for k in p.state_dict())
    obs = np.loadtxt(OLD_CHECKPOINT / "observations.txt", dtype=np.float32)
    expected = np.loadtxt(OLD_CHECKPOINT / "expected_actions.txt", dtype=np.float32)
    p.reset()
    got = np.stack([p.select_action({"observation.state": torch.from_numpy(o)[None]})[0].numpy() for o in obs])
    np.testing.assert_allclose(got, expected, rtol=0, atol=1e-6)


@pytest.mark.parametrize(
    ("name", "value", "remedy"),
    [
        ("n_action_steps", 2, "retrain the policy without it"),
        ("controller_state_keys", ["observation.environment_state"], "retrain the policy without it"),
        ("dead_end_edge", "entering", "set it to 'previous' in config.json"),
    ],
)
def test_a_retired_option_at_another_value_is_refused(tmp_path: Path, name: str, value: object, remedy: str) -> None:
    from lerobot.configs.policies import PreTrainedConfig

    data = json.loads((OLD_CHECKPOINT / "config.json").read_text())
    data[name] = value
    (tmp_path / "config.json").write_text(json.dumps(data))
    with pytest.raises(ValueError, match=f"retired option {name}=.*{remedy}"):
        PreTrainedConfig.from_pretrained(tmp_path)
    with pytest.raises(TypeError, match=name):
        RestructConfig(**{name: value})


TASKS = ["stack_cube", "peg_insert", "seq_push", "skill_chain", "avoid_strip", "can_sorting", "cone_cover"]


@pytest.mark.parametrize("task", TASKS)
def test_ready_configs_parse_as_lerobot_train_configs(task: str) -> None:
    """configs/policy/<task>.json is what `lerobot-train --config_path=...` parses."""
    import draccus
    from lerobot.configs.train import TrainPipelineConfig

    import lerobot_restruct  # noqa: F401  (registers the env types)

    path = Path(__file__).parents[2] / "configs" / "policy" / f"{task}.json"
    with draccus.config_type("json"):
        cfg = draccus.parse(TrainPipelineConfig, str(path), args=[])
    assert isinstance(cfg.policy, RestructConfig) and cfg.env.type == task
    assert cfg.dataset.repo_id == f"local/{task}" and cfg.policy.skeleton is None


def test_camera_ready_config_is_the_measured_recipe() -> None:
    """configs/policy/stack_cube_camera.json: the flags of the camera-only grid (BENCHMARKS.md)."""
    import draccus
    from lerobot.configs.train import TrainPipelineConfig

    import lerobot_restruct  # noqa: F401  (registers the env types)

    path = Path(__file__).parents[2] / "configs" / "policy" / "stack_cube_camera.json"
    with draccus.config_type("json"):
        cfg = draccus.parse(TrainPipelineConfig, str(path), args=[])
    p = cfg.policy
    assert isinstance(p, RestructConfig) and cfg.env.type == "stack_cube" and p.skeleton is None
    assert (p.extraction.feature_type, p.extraction.image.with_state) == ("image", True)
    assert (p.list_same_behaviour, p.attention_commit, cfg.steps) == (0.5, True, 1500)


def test_image_inputs_go_through_the_cnn() -> None:
    sk = make_skeleton()
    cfg = _config(sk, image_channels=[4, 8], image_embed_dim=8, residual_init_scale=0.5)
    cfg.input_features["observation.image"] = PolicyFeature(FeatureType.VISUAL, (3, 24, 24))
    torch.manual_seed(0)
    p = RestructPolicy(cfg).eval()
    assert p.controller.image_keys == ["observation.image"] and hasattr(p.controller, "image_encoder")
    obs = _obs(sk, ["b", "c"])
    img = torch.rand(2, 3, 24, 24)
    a1 = p.select_action({**obs, "observation.image": img})
    p.reset()
    a2 = p.select_action({**obs, "observation.image": torch.rand(2, 3, 24, 24)})
    assert a1.shape == (2, ACTION_DIM) and not torch.equal(a1, a2)


def _start_loop_acting(action_of: Callable[[int, int, ActionItem], list[float]]) -> tuple[Skeleton, int]:
    """``make_skeleton()`` whose start self-loop's item ``j`` of ``n`` acts ``action_of(j, n, item)``; and its id."""
    sk = make_skeleton()
    e = next(i for i, edge in enumerate(sk.pmm.edges) if edge.key == ("q0", "a", "q0"))
    loop = sk.pmm.edges[e]
    n = len(loop.actions)
    loop.actions = [ActionItem(action_of(j, n, it), it.episode, it.frame, it.feature)
                    for j, it in enumerate(loop.actions)]
    return sk, e


def _rows_on(edge_id: int, seed: int, rows: int = 6) -> tuple[torch.Tensor, torch.Tensor]:
    """``rows`` random normalised features near the origin, all on edge ``edge_id``."""
    torch.manual_seed(seed)
    return 0.3 * torch.randn(rows, STATE_DIM), torch.full((rows,), edge_id)


def test_attention_commit_follows_one_behaviour_instead_of_averaging() -> None:
    # The shared start edge holds both branches' items; give them opposite actions (a fixed scene's first
    # frames look alike in both stacking orders, BENCHMARKS.md "Camera-only stack_cube, the fix").
    sk, e = _start_loop_acting(lambda j, n, it: [-1.0, -1.0] if it.episode == 1 else [1.0, 1.0])
    plain, commit = _policy(sk), _policy(sk, attention_commit=True)
    c = commit.controller
    n = int(c.list_mask[e].sum())
    eps, groups = c.list_episode[e, :n], c.list_group[e, :n]
    assert set(eps.tolist()) == {0, 1, 2}
    group_of = {ep: groups[eps == ep].unique().tolist() for ep in (0, 1, 2)}
    assert group_of[0] == group_of[2] != group_of[1]
    z, edge = _rows_on(e, seed=1)
    with torch.no_grad():
        _, _, mixed, _, _ = plain.controller.forward(z, None, edge)
        _, _, one, lo, hi = c.forward(z, None, edge)
        keep = c.committed_items(c.attention_logits(z, c.state_encoder(z), edge, c.list_actions[edge]),
                                 c.list_mask[edge], edge)
    assert ((mixed.abs() < 0.999).all())  # without commitment: both behaviours averaged
    assert torch.allclose(one.abs(), torch.ones_like(one), atol=1e-5)  # with it: one behaviour's action
    assert torch.equal(lo, hi)  # the clamp range is the kept group's (here a single action)
    for row in range(6):
        kept = c.list_group[e][keep[row]]
        assert kept.unique().numel() == 1  # one group, and all of its items
        assert int(keep[row].sum()) == int((c.list_group[e][c.list_mask[e]] == kept[0]).sum())
    commit.train()  # training attends over whole lists, as before
    with torch.no_grad():
        _, _, trained, _, _ = c.forward(z, None, edge)
    assert torch.allclose(trained, mixed)


def test_clamp_items_bounds_the_action_by_the_most_attended_items() -> None:
    # Items whose actions rise along the list: the nearest items' range is narrow, the whole list's is not.
    sk, e = _start_loop_acting(lambda j, n, it: [2.0 * j / (n - 1) - 1.0] * ACTION_DIM)
    # A large residual, so that the clamp is what bounds the action.
    whole, local = _policy(sk, residual_init_scale=3.0), _policy(sk, residual_init_scale=3.0, clamp_items=2)
    c = local.controller
    z, edge = _rows_on(e, seed=2)
    with torch.no_grad():
        a_w, raw_w, _, lo_w, hi_w = whole.controller.forward(z, None, edge)
        a, raw, _, lo, hi = c.forward(z, None, edge)
        logits = c.attention_logits(z, c.state_encoder(z), edge, c.list_actions[edge])
    assert torch.allclose(raw, raw_w)  # same weights: only the range differs
    assert torch.equal(lo_w, c.list_min[edge]) and torch.equal(hi_w, c.list_max[edge])
    acts = c.list_actions[edge]
    for row in range(6):
        top = logits[row].masked_fill(~c.list_mask[e], float("-inf")).topk(2).indices
        assert torch.equal(lo[row], acts[row, top].amin(0)) and torch.equal(hi[row], acts[row, top].amax(0))
    assert ((a >= lo) & (a <= hi)).all()
    assert ((hi - lo) < (hi_w - lo_w)).all()  # narrower than the whole list's range
    assert not torch.allclose(a, a_w)
    local.train()  # training clamps to the whole list, as before
    with torch.no_grad():
        _, _, _, lo_t, hi_t = c.forward(z, None, edge)
    assert torch.equal(lo_t, lo_w) and torch.equal(hi_t, hi_w)
    with_all = _policy(sk, clamp_items=10**6)  # more items than the list: the whole list
    with torch.no_grad():
        _, _, _, lo_1, hi_1 = with_all.controller.forward(z, None, edge)
    assert torch.equal(lo_1, lo_w) and torch.equal(hi_1, hi_w)
    for bad in (0, -3, True):
        with pytest.raises(ValueError, match="clamp_items must be an integer >= 1"):
            _config(sk, clamp_items=bad)


def test_trajectory_behaviour_groups_by_labels_else_symbols() -> None:
    from lerobot_restruct.skeleton.episodes import trajectory_behaviour_groups

    sk = make_skeleton()
    assert trajectory_behaviour_groups(sk.trajectories) == {0: 0, 1: 1, 2: 0}  # branch b, c, b
    for tr, first in zip(sk.trajectories, ("red", "red", "green"), strict=True):
        tr.labels = [[first]] * 4 + [["red", "green"]] * (len(tr) - 4)
    assert trajectory_behaviour_groups(sk.trajectories) == {0: 0, 1: 0, 2: 1}  # the labels' order wins
