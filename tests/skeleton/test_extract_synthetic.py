"""Skeleton extraction on demonstrations of a known Mealy machine (with noisy features)."""

from __future__ import annotations

import json
import os

import numpy as np
import pytest

from lerobot_restruct.skeleton import Skeleton, phase_quotient
from lerobot_restruct.skeleton.extract import ExtractionConfig, extract, extract_skeleton
from lerobot_restruct.skeleton.extract.config import LStarConfig, RNNConfig
from lerobot_restruct.skeleton.extract.structure import branching, isomorphic, minimize_structure
from restruct_dev.synthetic import generate_episodes, two_branch_machine

os.environ.setdefault("OMP_NUM_THREADS", "1")
SEEDS = (0, 3)


def _symbol_map(skeleton: Skeleton) -> dict[str, str]:
    """Extracted cluster -> generating symbol, by the ground-truth label that holds on its frames."""
    out = {}
    for sym, row in skeleton.label_table.items():
        label, frac = max(row.items(), key=lambda kv: kv[1])
        if frac > 0.9:
            out[sym] = label.split(":", 1)[1]
    return out


@pytest.fixture(scope="module", params=SEEDS)
def result(request):
    seed = request.param
    machine = two_branch_machine()
    episodes = generate_episodes(machine, 30, seed=seed)
    return machine, episodes, extract(episodes, ExtractionConfig(seed=seed), progress=False)


def test_recovers_generating_structure(result):
    machine, _, res = result
    sk = res.skeleton
    mapping = _symbol_map(sk)
    assert sorted(mapping.values()) == ["a", "b", "c", "d"], sk.label_table
    extracted = minimize_structure(sk.pmm)
    truth = minimize_structure(machine.to_pmm())
    assert len(truth.states) == 8
    assert len(extracted.states) == len(truth.states), str(extracted)
    assert isomorphic(extracted, truth, mapping), f"extracted:\n{extracted}\ntruth:\n{truth}"
    # The same branching from the start: two symbols leave q0, to two different states.
    br = {mapping[s]: t for s, t in branching(sk.pmm).items()}
    assert sorted(br) == ["b", "c"] and br["b"] != br["c"]


def test_skeleton_is_consistent(result):
    _, episodes, res = result
    sk = res.skeleton
    Skeleton.from_json(json.dumps(sk.to_json()))  # validates the whole bundle after a JSON round trip
    assert len(sk.trajectories) == 10  # 30 episodes: max(10, 0.1 * 30)
    n_steps = sum(len(t) for t in sk.trajectories)
    assert sk.pmm.num_actions() == n_steps  # every representative step filled exactly one edge's list
    by_ep = {ep.episode_index: ep for ep in episodes}
    for traj in sk.trajectories:
        assert traj.states[0] == sk.pmm.initial and len(traj.states) == len(traj.symbols) + 1
        ep = by_ep[traj.episode]
        np.testing.assert_allclose(traj.actions, ep.actions, atol=1e-6)
        z = sk.alphabet.normalize(ep.observations)
        np.testing.assert_allclose(traj.features, z, atol=1e-5)
        assert traj.labels == [sorted(lab) for lab in ep.labels]
    for e in sk.pmm.edges:
        for item in e.actions:
            assert item.feature is not None and len(item.feature) == sk.alphabet.dim
    alpha = sk.alphabet
    assert alpha.feature_labels is not None and alpha.feature_frames is not None
    assert len(alpha.feature_labels) == len(alpha.features) == len(alpha.feature_frames)
    # Stored features carry the symbol of their frame and 1-NN on them gives it back.
    assert alpha.assign_many(np.asarray(alpha.features[:50])) == alpha.feature_symbols[:50]
    # Every frame of every episode was used for delta: replay counts over all 30 episodes.
    assert sk.meta["counts"]["episodes"] == 30 and sk.meta["counts"]["lstar_converged"]


def test_assign_respects_allowed_symbols(result):
    _, _, res = result
    alpha = res.skeleton.alphabet
    z = np.asarray(alpha.centroids[alpha.symbols[0]])
    assert alpha.assign(z) == alpha.symbols[0]
    other = alpha.symbols[1]
    assert alpha.assign(z, allowed=[other]) == other


def test_deterministic_for_a_seed():
    machine = two_branch_machine()
    episodes = generate_episodes(machine, 20, seed=5)
    cfg = ExtractionConfig(seed=1, rnn=RNNConfig(epochs=2))
    a = extract_skeleton(episodes, cfg, progress=False).to_json()
    b = extract_skeleton(episodes, cfg, progress=False).to_json()
    assert json.dumps(a, sort_keys=True) == json.dumps(b, sort_keys=True)


def test_output_aware_states_matter():
    """Without telling states apart by their actions, the look-alike d-phases merge and the
    structure is lost: the recovery above is not automatic."""
    machine = two_branch_machine()
    episodes = generate_episodes(machine, 30, seed=0)
    cfg = ExtractionConfig(seed=0, lstar=LStarConfig(action_consistent_states=False), rnn=RNNConfig(epochs=4))
    sk = extract_skeleton(episodes, cfg, progress=False)
    assert len(minimize_structure(sk.pmm).states) < 8


def test_dataset_recorded_mode_after_mode_still_branches():
    """The PMM is built from episodes spread over the dataset, so sorting the demos by mode
    (all b-first demos, then all c-first ones) still shows the L* loop both branches."""
    machine = two_branch_machine()
    episodes = generate_episodes(machine, 30, seed=2)
    first_exit = [next(lab for lab in ep.labels if lab != frozenset({"sym:a"})) for ep in episodes]
    order = sorted(range(30), key=lambda i: sorted(first_exit[i]))
    cfg = ExtractionConfig(seed=0, rnn=RNNConfig(epochs=4))
    sk = extract_skeleton([episodes[i] for i in order], cfg, progress=False)
    mapping = _symbol_map(sk)
    br = {mapping[s]: t for s, t in branching(sk.pmm).items()}
    assert sorted(br) == ["b", "c"] and br["b"] != br["c"], str(sk.pmm)


def test_phase_states_are_the_phase_quotient_of_the_history_skeleton(result):
    _, episodes, res = result
    seed = res.skeleton.meta["seed"]
    phase = extract_skeleton(episodes, ExtractionConfig(seed=seed, lstar=LStarConfig(states="phase")), progress=False)
    expected = phase_quotient(res.skeleton)
    got, want = phase.to_json(), expected.to_json()
    want_config = want["meta"].pop("config")
    assert got["meta"].pop("config") == {**want_config, "lstar": {**want_config["lstar"], "states": "phase"}}
    assert got == want  # the same skeleton apart from the recorded setting
    # One state per observation phase (plus the start), never more than the history skeleton has.
    assert set(phase.pmm.states) <= {"start", *(f"in_{s}" for s in phase.alphabet.symbols)}
    assert phase.meta["phase_quotient"]["base_states"] == len(res.skeleton.pmm.states)
    assert phase.meta["config"]["lstar"]["states"] == "phase"
