"""Skeleton extraction on stack_cube demonstrations of both modes (red first / green first), read
from a real LeRobotDataset v3 written by ``envs.generate``."""

from __future__ import annotations

import json
import os

import pytest

from lerobot_restruct.scripts.extract import main
from lerobot_restruct.skeleton import Skeleton, SkeletonError
from lerobot_restruct.skeleton.dataset import load_dataset_episodes
from lerobot_restruct.skeleton.extract import ExtractionConfig, extract_from_dataset
from lerobot_restruct.skeleton.extract.structure import branching

os.environ.setdefault("OMP_NUM_THREADS", "1")
N_DEMOS = 24


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    from lerobot_restruct.envs.generate import generate_dataset

    root = tmp_path_factory.mktemp("stack_cube") / "ds"
    return generate_dataset("stack_cube", N_DEMOS, root, seed=0, progress=False)


@pytest.fixture(scope="module")
def skeleton(dataset):
    return extract_from_dataset(dataset, "local/stack_cube", ExtractionConfig(seed=0), progress=False)


def _branch_symbols(sk: Skeleton, start: str) -> set[str]:
    """Symbols on edges reachable from ``start`` without going back through q0."""
    seen, stack, symbols = {start}, [start], set()
    while stack:
        q = stack.pop()
        for e in sk.pmm.edges_from(q):
            symbols.add(e.symbol)
            if e.target not in seen and e.target != sk.pmm.initial:
                seen.add(e.target)
                stack.append(e.target)
    return symbols


def _colour(sk: Skeleton, symbols: set[str]) -> str:
    """Which cube the branch holds, from the label table of its clusters (weighted by stored frames)."""
    sizes = {s: sk.alphabet.feature_symbols.count(s) for s in symbols}
    red = sum(sizes[s] * sk.label_table[s]["holding_red"] for s in symbols)
    green = sum(sizes[s] * sk.label_table[s]["holding_green"] for s in symbols)
    return "red" if red > 2 * green else "green" if green > 2 * red else "mixed"


def test_reads_the_dataset(dataset):
    eps, keys, names = load_dataset_episodes(dataset)
    assert len(eps) == N_DEMOS
    assert keys == ["observation.state", "observation.environment_state"]
    assert "holding_red" in names and "holding_green" in names
    assert all(ep.labels is not None and len(ep.labels) == len(ep) for ep in eps)
    sub, _, _ = load_dataset_episodes(dataset, episodes=[3, 1])
    assert [ep.episode_index for ep in sub] == [1, 3]
    with pytest.raises(SkeletonError, match="in the dataset"):
        load_dataset_episodes(dataset, episodes=[999])


def test_branches_into_red_first_and_green_first(skeleton):
    sk = skeleton
    br = branching(sk.pmm)
    colours = {}
    for sym, targets in br.items():
        for t in targets:
            colours[(sym, t)] = _colour(sk, _branch_symbols(sk, t))
    assert sorted(set(colours.values()) - {"mixed"}) == ["green", "red"], (colours, str(sk.pmm))
    # Each representative trajectory leaves q0 into the branch of the cube it actually picked first.
    by_target = {t: c for (_, t), c in colours.items()}
    for traj in sk.trajectories:
        first = next(q for q in traj.states if q != sk.pmm.initial)
        picked = next(
            lab.split("_")[1] for labels in traj.labels for lab in labels if lab in ("holding_red", "holding_green")
        )
        assert by_target[first] == picked, (traj.episode, first, picked)


def test_skeleton_json_and_meta(skeleton, tmp_path):
    sk = skeleton
    path = sk.save(tmp_path / "sk.json")
    back = Skeleton.load(path)
    assert json.dumps(back.to_json(), sort_keys=True) == json.dumps(sk.to_json(), sort_keys=True)
    assert sk.feature_keys == ["observation.state", "observation.environment_state"]
    assert sk.meta["dataset"]["repo_id"] == "local/stack_cube"
    assert sk.meta["config"]["seed"] == 0 and sk.meta["counts"]["episodes"] == N_DEMOS
    assert set(sk.label_table) == set(sk.alphabet.symbols)


def test_cli_writes_a_skeleton(dataset, tmp_path, capsys):
    out = tmp_path / "cli.json"
    rc = main(
        [f"--dataset.root={dataset}", f"--output={out}", "--seed=2", "--no-progress",
         "--extraction.rnn.epochs=1", "--episodes=0,1,2,3,4,5,6,7,8,9,10,11"]
    )
    assert rc == 0
    sk = Skeleton.load(out)
    assert sk.meta["seed"] == 2 and sk.meta["counts"]["episodes"] == 12
    assert "cluster" in capsys.readouterr().out
    assert main([f"--dataset.root={tmp_path / 'nope'}", f"--output={tmp_path / 'new.json'}"]) == 2
    assert main([f"--dataset.root={dataset}", f"--output={tmp_path / 'new.json'}",
                 "--extraction.feature_type=depth"]) == 2
    assert main([f"--dataset.root={dataset}", f"--output={out}"]) == 2  # never replaces a file
    assert "already exists" in capsys.readouterr().err and Skeleton.load(out).meta["seed"] == 2
