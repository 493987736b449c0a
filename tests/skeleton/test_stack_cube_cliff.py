"""The stack_cube cliff (issue 19): what broke the skeleton on some datasets, and the two extraction fixes.

On 60 demonstrations at generation seed 11 the extracted PMM had 18 states: HDBSCAN's noise frames,
kept as a symbol, cut each phase's run of one cluster, and after each noise frame the L* loop opened
a new state, so one phase became several chains; the hidden state also split ``(q0, c1)`` into two
targets. The policy's tracker has no RNN and always takes the most probable target, so it could not
follow 7 of the 10 representative demonstrations to their last state, and a rollout stayed in the
grasp state lifting the cube forever (base SR 0%). ``noise_frames="nearest"`` and ``deterministic``
fix both; the property the tests check is the one the rollout needs: the tracker, fed a
demonstration's own features, walks the demonstration's own state path.
"""

from __future__ import annotations

import os

import numpy as np
import pytest

from lerobot_restruct.skeleton import NOISE_SYMBOL, Skeleton
from lerobot_restruct.skeleton.extract import ExtractionConfig
from lerobot_restruct.skeleton.extract.alphabet_fit import fit_alphabet
from lerobot_restruct.skeleton.extract.config import AlphabetConfig, LStarConfig
from lerobot_restruct.skeleton.extract.lstar import determinize, extract_machine
from lerobot_restruct.skeleton.tracker import PMMTracker

os.environ.setdefault("OMP_NUM_THREADS", "1")


def _blobs_with_noise() -> np.ndarray:
    rng = np.random.default_rng(0)
    blobs = [rng.normal(c, 0.1, size=(200, 2)) for c in ((0, 0), (5, 5), (0, 5))]
    # Isolated frames, nearest to the first, second and third blob: HDBSCAN calls them noise.
    outliers = np.asarray([[-8.0, -8.0], [13.0, 13.0], [-8.0, 9.0]])
    return np.concatenate([*blobs, outliers])


def test_noise_frames_nearest_gives_each_noise_frame_its_nearest_cluster():
    raw = _blobs_with_noise()
    n = len(raw)
    keep = fit_alphabet(raw, ExtractionConfig(), np.zeros(n, int), np.arange(n))
    assert NOISE_SYMBOL in keep.alphabet.symbols  # ENAP's default: noise is a symbol
    assert [keep.alphabet.symbols[i] for i in keep.symbols[-3:]] == [NOISE_SYMBOL] * 3

    fit = fit_alphabet(raw, ExtractionConfig(alphabet=AlphabetConfig(noise_frames="nearest")), np.zeros(n, int),
                       np.arange(n))
    a = fit.alphabet
    assert a.symbols == ["c0", "c1", "c2"]
    assert NOISE_SYMBOL not in a.feature_symbols
    assert [a.symbols[i] for i in fit.symbols[-3:]] == ["c0", "c1", "c2"]
    # The clustered frames keep their clusters; the relabelled frames get what the 1-NN gives at inference.
    assert np.array_equal(fit.symbols[:600], keep.symbols[:600])
    for row in (n - 3, n - 2, n - 1):
        assert a.assign(fit.z[row]) == a.symbols[fit.symbols[row]]


def test_noise_frames_is_checked():
    with pytest.raises(ValueError, match="noise_frames must be one of"):
        AlphabetConfig(noise_frames="drop")


def test_determinize_merges_the_targets_of_a_symbol_and_folds_on():
    edges = {(0, 0): {0}, (0, 1): {1, 2}, (1, 2): {3}, (2, 2): {4}, (0, 5): {6}, (4, 3): {5}}
    members = {b: {b} for b in range(7)}
    out, merged = determinize(edges, members)
    assert out == {(0, 0): {0}, (0, 1): {1}, (1, 2): {3}, (0, 5): {6}, (3, 3): {5}}
    assert merged[1] == {1, 2} and merged[3] == {3, 4} and merged[0] == {0}
    assert all(len(t) == 1 for t in out.values())
    # Already deterministic: unchanged (the modes of a task split by symbol, never merged).
    det = {(0, 1): {1}, (0, 2): {2}, (1, 1): {1}}
    assert determinize(det, {0: {0}, 1: {1}, 2: {2}})[0] == det


def _split_by_hidden_state() -> tuple[list[np.ndarray], list[np.ndarray], list[np.ndarray]]:
    """Two demonstrations with the same symbols whose hidden states after symbol 1 are orthogonal."""
    e = np.eye(5)
    symbols = [np.asarray([0, 0, 1, 1, 2, 2])] * 2
    actions = [np.zeros((6, 2), np.float32)] * 2
    hidden = [np.stack([e[0], e[0], e[0], e[i], e[i], e[j], e[j]]) for i, j in ((1, 3), (2, 4))]
    return symbols, actions, hidden


def test_extract_machine_deterministic_leaves_one_target_per_state_and_symbol():
    symbols, actions, hidden = _split_by_hidden_state()
    base = ExtractionConfig(lstar=LStarConfig(pmm_episodes=0, center_hidden=False))
    split = extract_machine(symbols, actions, hidden, base, progress=False)
    targets: dict[tuple[int, int], set[int]] = {}
    for q, s, nq in split.counts:
        targets.setdefault((q, s), set()).add(nq)
    assert len(targets[(0, 1)]) == 2  # the hidden state split one phase in two

    det = extract_machine(symbols, actions, hidden,
                          ExtractionConfig(lstar=LStarConfig(pmm_episodes=0, center_hidden=False, deterministic=True)),
                          progress=False)
    assert det.n_states == 3
    assert sorted(det.counts) == [(0, 0, 0), (0, 1, 1), (1, 1, 1), (1, 2, 2), (2, 2, 2)]
    assert [p.tolist() for p in det.paths] == [[0, 0, 0, 1, 1, 2, 2]] * 2


def tracker_follows(sk: Skeleton) -> tuple[int, int]:
    """How many representative demonstrations the tracker walks to their last state, of how many."""
    tracker = PMMTracker(sk)
    ends = 0
    for tr in sk.trajectories:
        edges = tracker.track(np.asarray(tr.features, dtype=np.float32))
        ends += sk.pmm.edges[int(edges[-1])].target == tr.states[-1]
    return ends, len(sk.trajectories)


@pytest.fixture(scope="module")
def cliff_dataset(tmp_path_factory):
    from lerobot_restruct.envs.generate import generate_dataset

    # The failing dataset (60 demonstrations, generation seed 11; base SR 0% before the fix).
    root = tmp_path_factory.mktemp("stack_cube_cliff") / "ds"
    return generate_dataset("stack_cube", 60, root, seed=11, progress=False)


@pytest.mark.slow
def test_the_tracker_follows_every_demonstration_on_the_cliff_dataset(cliff_dataset):
    import json
    from importlib import resources

    from lerobot_restruct.skeleton.extract import extract_from_dataset

    before = extract_from_dataset(cliff_dataset, config=ExtractionConfig(seed=0), progress=False)
    ends, n = tracker_follows(before)
    assert ends < n  # the cliff: some demonstrated paths the tracker cannot walk

    ready = json.loads(resources.files("lerobot_restruct.configs.policy").joinpath("stack_cube.json").read_text())
    config = ExtractionConfig.from_dict(ready["policy"]["extraction"])
    after = extract_from_dataset(cliff_dataset, config=config, progress=False)
    assert tracker_follows(after) == (n, n)
    assert NOISE_SYMBOL not in after.alphabet.symbols
    # One state per phase: the two modes branch at q0 and each phase of a branch is one self-looping state.
    assert len(after.pmm.states) == len(after.alphabet.symbols)
    for tr in after.trajectories:
        runs = [s for i, s in enumerate(tr.states) if i == 0 or s != tr.states[i - 1]]
        assert len(runs) == len(set(runs))
