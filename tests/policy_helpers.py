"""Hand-made skeletons and tiny policies for the tests of several folders (no dataset needed): the policy
tests' two-branch skeleton and observations near its clusters, a skeleton's JSON for before/after checks,
a tiny policy and a saved tiny checkpoint (on any skeleton, or on a stack_cube-shaped one), and a tiny
image policy trained by lerobot-train."""

from __future__ import annotations

import json
import subprocess
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import torch
from command_env import BIN, command_env

from lerobot_restruct.skeleton import PMM, Alphabet, Edge, Skeleton, Trajectory, fill_action_lists

if TYPE_CHECKING:
    from lerobot_restruct.configuration_restruct import RestructConfig
    from lerobot_restruct.modeling_restruct import RestructPolicy

STATE_DIM = 3
ACTION_DIM = 2


def make_skeleton(seed: int = 0) -> Skeleton:
    """q0 --a--> q0 (loop), q0 --b--> q1 --b--> q1, q0 --c--> q2 --c--> q2 (a two-branch task).

    Cluster ``a`` sits at the origin, ``b`` at +x, ``c`` at -x (in normalised feature space).
    Branch b demonstrates actions near (+0.5, 0.2), branch c near (-0.5, -0.2).
    """
    rng = np.random.default_rng(seed)
    centres = {"a": np.zeros(STATE_DIM), "b": np.array([3.0, 0, 0]), "c": np.array([-3.0, 0, 0])}
    feats, syms = [], []
    for s, c in centres.items():
        for _ in range(20):
            feats.append((c + 0.2 * rng.standard_normal(STATE_DIM)).tolist())
            syms.append(s)
    alphabet = Alphabet(
        symbols=["a", "b", "c"],
        centroids={s: c.tolist() for s, c in centres.items()},
        features=feats,
        feature_symbols=syms,
        mean=[0.5, -0.2, 1.0],
        std=[2.0, 1.0, 0.5],
    ).validate()
    pmm = PMM(
        states=["q0", "q1", "q2"],
        alphabet=["a", "b", "c"],
        initial="q0",
        edges=[
            Edge("q0", "a", "q0"),
            Edge("q0", "b", "q1"),
            Edge("q1", "b", "q1"),
            Edge("q0", "c", "q2"),
            Edge("q2", "c", "q2"),
        ],
    )
    trajs = []
    for ep, branch, sign in ((0, "b", 1.0), (1, "c", -1.0), (2, "b", 1.0)):
        q = {"b": "q1", "c": "q2"}[branch]
        symbols = ["a"] * 3 + [branch] * 5
        states = ["q0"] * 4 + [q] * 5
        actions, features = [], []
        for s in symbols:
            base = np.array([0.0, 0.0]) if s == "a" else np.array([0.5 * sign, 0.2 * sign])
            actions.append((base + 0.05 * rng.standard_normal(ACTION_DIM)).tolist())
            features.append((centres[s] + 0.2 * rng.standard_normal(STATE_DIM)).tolist())
        trajs.append(Trajectory(ep, symbols, states, actions, list(range(len(symbols))), features))
    fill_action_lists(pmm, trajs)
    return Skeleton(pmm, alphabet, trajs, feature_keys=["observation.state"]).validate()


def skeleton_json(sk: Skeleton) -> str:
    """The skeleton's JSON with sorted keys: equal strings, equal skeletons (a check that nothing mutated it)."""
    return json.dumps(sk.to_json(), sort_keys=True)


def raw_obs(skeleton: Skeleton, symbol: str, rng: np.random.Generator | None = None) -> np.ndarray:
    """A raw observation whose normalised feature is near ``symbol``'s centroid."""
    a = skeleton.alphabet
    z = np.asarray(a.centroids[symbol]) + (0 if rng is None else 0.05 * rng.standard_normal(a.dim))
    return (z * np.asarray(a.std) + np.asarray(a.mean)).astype(np.float32)


def state_batch(skeleton: Skeleton, symbols: list[str]) -> dict[str, torch.Tensor]:
    """A batch of ``observation.state`` rows, row i near ``symbols[i]``'s centroid (see ``raw_obs``)."""
    return {"observation.state": torch.from_numpy(np.stack([raw_obs(skeleton, s) for s in symbols]))}


def tiny_config(
    skeleton: Skeleton, state_dim: int | None, action_dim: int, env_dim: int = 0,
    image_shape: tuple[int, ...] | None = None,
) -> RestructConfig:
    """A small CPU RestructConfig on ``skeleton``: ``observation.state`` (none when ``state_dim`` is ``None``), plus
    ``observation.environment_state`` when ``env_dim`` is not 0, plus an ``observation.image`` camera of
    ``image_shape`` (C, H, W) with a tiny CNN when given."""
    from lerobot.configs import FeatureType, PolicyFeature

    from lerobot_restruct.configuration_restruct import RestructConfig

    inputs = {} if state_dim is None else {"observation.state": PolicyFeature(FeatureType.STATE, (state_dim,))}
    if env_dim:
        inputs["observation.environment_state"] = PolicyFeature(FeatureType.ENV, (env_dim,))
    cnn = {}
    if image_shape is not None:
        inputs["observation.image"] = PolicyFeature(FeatureType.VISUAL, image_shape)
        cnn = {"image_channels": [4, 8], "image_embed_dim": 8}
    return RestructConfig(
        skeleton=skeleton.to_json(),
        device="cpu",
        input_features=inputs,
        output_features={"action": PolicyFeature(FeatureType.ACTION, (action_dim,))},
        encoder_hidden_dims=[16],
        embed_dim=8,
        residual_hidden_dims=[16],
        attention_dim=8,
        **cnn,
    )


def tiny_policy(skeleton: Skeleton | None = None, state_dim: int = STATE_DIM,
                action_dim: int = ACTION_DIM) -> RestructPolicy:
    """A small RestructPolicy in eval mode on ``skeleton`` (default ``make_skeleton()``), seeded with 0."""
    from lerobot_restruct.modeling_restruct import RestructPolicy

    torch.manual_seed(0)
    p = RestructPolicy(tiny_config(skeleton or make_skeleton(), state_dim, action_dim))
    p.eval()
    return p


def save_tiny_checkpoint(out: Path, skeleton: Skeleton, state_dim: int, action_dim: int, env_dim: int = 0) -> Path:
    """A pretrained_model folder as lerobot-train writes it: config and weights of ``tiny_config``'s policy (seeded
    with 0, untrained), and processors that normalise with mean 0 and std 1."""
    from lerobot.policies.factory import make_pre_post_processors

    from lerobot_restruct.modeling_restruct import RestructPolicy

    torch.manual_seed(0)
    cfg = tiny_config(skeleton, state_dim, action_dim, env_dim)
    RestructPolicy(cfg).save_pretrained(out)
    dims = {"observation.state": state_dim} | ({"observation.environment_state": env_dim} if env_dim else {})
    dims["action"] = action_dim
    stats = {key: {"mean": torch.zeros(dim), "std": torch.ones(dim)} for key, dim in dims.items()}
    pre, post = make_pre_post_processors(cfg, dataset_stats=stats)
    pre.save_pretrained(out)
    post.save_pretrained(out)
    return out


def train_tiny_image_policy(root: Path, out_dir: Path, steps: int, *extra: str) -> Path:
    """``lerobot-train`` a tiny restruct with images on ``root`` for ``steps`` steps; the checkpoint folder."""
    cmd = [
        str(BIN / "lerobot-train"),
        "--policy.type=restruct",
        "--dataset.repo_id=local/stack_cube",
        f"--dataset.root={root}",
        *extra,
        "--policy.push_to_hub=false",
        "--policy.device=cpu",
        "--policy.image_channels=[4,8]",
        "--policy.image_embed_dim=8",
        "--policy.extraction.rnn.epochs=2",
        "--policy.extraction.rnn.steps_per_epoch=8",
        f"--steps={steps}",
        "--batch_size=8",
        "--num_workers=0",
        f"--save_freq={steps}",
        f"--output_dir={out_dir}",
    ]
    run = subprocess.run(cmd, capture_output=True, text=True, timeout=600, env=command_env())
    assert run.returncode == 0, run.stderr[-4000:]
    return out_dir / "checkpoints" / "last" / "pretrained_model"


# -- a stack_cube-shaped checkpoint (the command-line fault tests and lerobot-eval's refusal test) ----------------
LABELS = ("near_red", "red_on_green", "green_on_red")  # stack_cube's labels


def stack_cube_skeleton(state_dim: int = 7, env_dim: int = 6, action_dim: int = 4) -> Skeleton:
    """A two-branch skeleton over [state, env state] with stack_cube's labels (a: near_red, b/c: stacked)."""
    dim = state_dim + env_dim
    rng = np.random.default_rng(0)
    centres = {"a": np.zeros(dim), "b": np.r_[3.0, np.zeros(dim - 1)], "c": np.r_[-3.0, np.zeros(dim - 1)]}
    labels = {"a": [LABELS[0]], "b": [LABELS[1]], "c": [LABELS[2]]}
    feats, syms, labs = [], [], []
    for s, c in centres.items():
        for _ in range(5):
            feats.append((c + 0.2 * rng.standard_normal(dim)).tolist())
            syms.append(s)
            labs.append(labels[s])
    alphabet = Alphabet(["a", "b", "c"], {s: c.tolist() for s, c in centres.items()}, feats, syms, [0.0] * dim,
                        [1.0] * dim, feature_labels=labs)
    pmm = PMM(["q0", "q1", "q2"], ["a", "b", "c"], "q0",
              [Edge("q0", "a", "q0"), Edge("q0", "b", "q1"), Edge("q1", "b", "q1"), Edge("q0", "c", "q2"),
               Edge("q2", "c", "q2")])
    trajectories = []
    for ep, branch, sign in ((0, "b", 1.0), (1, "c", -1.0)):
        symbols = ["a"] * 3 + [branch] * 4
        states = ["q0"] * 4 + [{"b": "q1", "c": "q2"}[branch]] * 4
        actions = [[0.0] * action_dim if s == "a" else [0.5 * sign] + [0.0] * (action_dim - 1) for s in symbols]
        trajectories.append(Trajectory(ep, symbols, states, actions, list(range(len(symbols))),
                                       [centres[s].tolist() for s in symbols], [labels[s] for s in symbols]))
    fill_action_lists(pmm, trajectories)
    table = {s: {label: float(label in labels[s]) for label in LABELS} for s in ("a", "b", "c")}
    return Skeleton(pmm, alphabet, trajectories, table, ["observation.state", "observation.environment_state"],
                    {"task": "stack the red cube on the green one"}).validate()


def save_checkpoint(out: Path, state_dim: int = 7, env_dim: int = 6, action_dim: int = 4) -> Path:
    """``save_tiny_checkpoint`` on ``stack_cube_skeleton``: shaped like a checkpoint trained on stack_cube."""
    skeleton = stack_cube_skeleton(state_dim, env_dim, action_dim)
    return save_tiny_checkpoint(out, skeleton, state_dim, action_dim, env_dim)
