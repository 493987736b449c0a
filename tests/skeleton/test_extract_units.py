"""Fast unit tests of extraction's parts: config, input checks, HDBSCAN parameters, subsampling, structure helpers."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from lerobot_restruct.skeleton import PMM, Edge, SkeletonError
from lerobot_restruct.skeleton.episodes import EpisodeArrays
from lerobot_restruct.skeleton.extract import ExtractionConfig, extract_skeleton
from lerobot_restruct.skeleton.extract.alphabet_fit import (
    fit_alphabet,
    hdbscan_parameters,
    label_table,
    stratified_subsample,
)
from lerobot_restruct.skeleton.extract.config import FLAT_KEYS, RepresentativesConfig, nest_flat_keys
from lerobot_restruct.skeleton.extract.pipeline import choose_representatives
from lerobot_restruct.skeleton.extract.structure import branching, isomorphic, minimize_structure


def test_config_defaults_are_enaps_and_json_able():
    c = ExtractionConfig()
    a = c.alphabet
    assert (a.min_cluster_size_fraction, a.min_cluster_size_floor, a.min_samples_fraction) == (0.035, 10, 0.25)
    assert (a.cluster_selection_epsilon, c.lstar.cosine_threshold, c.lstar.action_tolerance) == (0.05, 0.6, 0.3)
    assert (c.rnn.embedding_dim, c.rnn.hidden_dim, c.rnn.contrastive_margin, c.rnn.batch_size) == (16, 64, 0.5, 512)
    assert c.representatives.min_episodes >= 10 and a.max_stored_features == 5000
    d = json.loads(json.dumps(c.to_dict()))
    assert ExtractionConfig.from_dict(d) == c


@pytest.mark.parametrize(
    ("field", "value", "match"),
    [
        ("feature_type", "depth", "feature_type"),
        ("representatives.fraction", 0.0, "representatives.fraction"),
        ("rnn.hidden_dim", 0, "rnn.hidden_dim"),
        ("lstar.cosine_threshold", 1.5, "cosine_threshold"),
        ("lstar.action_tolerance", -1.0, "action_tolerance"),
        ("lstar.states", "quotient", "extraction.lstar.states must be one of"),
    ],
)
def test_config_rejects_bad_values(field, value, match):
    group, _, name = field.rpartition(".")
    with pytest.raises(ValueError, match=match):
        ExtractionConfig.from_dict({group: {name: value}} if group else {name: value})
    with pytest.raises(ValueError, match="unknown extraction settings"):
        ExtractionConfig.from_dict({"tau": 0.6})


def test_old_flat_settings_load_into_their_groups():
    """Skeletons, checkpoints and configs written before the groups hold flat keys (``rnn_epochs``)."""
    flat = {"feature_type": "state", "noise_frames": "nearest", "deterministic": True, "rnn_epochs": 3,
            "representative_min": 7, "image_pca_dims": 0, "encoder_input": "relative", "seed": 2}
    c = ExtractionConfig.from_dict(flat)
    assert (c.alphabet.noise_frames, c.lstar.deterministic, c.rnn.epochs) == ("nearest", True, 3)
    assert (c.representatives.min_episodes, c.image.pca_dims, c.encoder.input, c.seed) == (7, 0, "relative", 2)
    assert ExtractionConfig.from_dict(c.to_dict()) == c
    # A checkpoint saved before the groups: its whole flat default set reads back as today's defaults.
    saved = json.loads((Path(__file__).parents[1] / "fixtures" / "restruct_checkpoint_v0" / "config.json").read_text())
    assert set(FLAT_KEYS) <= set(saved["extraction"])
    assert ExtractionConfig.from_dict(saved["extraction"]) == ExtractionConfig()
    # Flat and grouped keys mix (a ready config's groups, then a flat override).
    assert nest_flat_keys({"lstar": {"states": "phase"}, "deterministic": True}) == {
        "lstar": {"states": "phase", "deterministic": True}}
    with pytest.raises(ValueError, match=r"unknown extraction settings \['tau'\] in extraction.lstar"):
        ExtractionConfig.from_dict({"lstar": {"tau": 0.6}})


def test_extract_cli_takes_grouped_and_old_flat_flags():
    from lerobot_restruct.scripts.extract import _nested, build_parser

    argv = ["--dataset.root=d", "--output=o", "--extraction.alphabet.noise_frames=nearest", "--extraction.rnn_epochs=2",
            "--extraction.lstar.deterministic=true"]
    args = vars(build_parser().parse_args(argv))
    overrides = {k[2:]: v for k, v in args.items() if k.startswith("x_") and v is not None}
    c = ExtractionConfig.from_dict(_nested(overrides))
    assert (c.alphabet.noise_frames, c.rnn.epochs, c.lstar.deterministic) == ("nearest", 2, True)


def test_hdbscan_parameters_follow_enap():
    c = ExtractionConfig()
    assert hdbscan_parameters(100, c) == (10, 2)  # floors
    assert hdbscan_parameters(4000, c) == (140, 35)  # 0.035 * 4000, 0.25 * 140


def test_stratified_subsample_keeps_every_symbol():
    labels = np.asarray([0] * 9990 + [1] * 10)
    idx = stratified_subsample(labels, 100)
    assert len(idx) <= 101 and set(labels[idx]) == {0, 1}
    assert np.array_equal(stratified_subsample(labels[:50], 100), np.arange(50))


def test_fit_alphabet_clusters_blobs_and_keeps_noise():
    rng = np.random.default_rng(0)
    blobs = [rng.normal(c, 0.1, size=(200, 2)) for c in ((0, 0), (5, 5), (0, 5))]
    outliers = np.asarray([[20.0, -20.0], [-20.0, 20.0]])
    raw = np.concatenate([*blobs, outliers])
    n = len(raw)
    labels = [frozenset({"left"}) if x[0] < 2 else frozenset() for x in raw]
    fit = fit_alphabet(raw, ExtractionConfig(), np.zeros(n, int), np.arange(n), labels)
    a = fit.alphabet
    assert a.symbols == ["c0", "c1", "c2", "noise"]
    assert [a.symbols[i] for i in fit.symbols[[0, 200, 400, n - 1]]] == ["c0", "c1", "c2", "noise"]
    np.testing.assert_allclose(a.centroids["c1"], fit.z[200:400].mean(0), atol=1e-5)
    table = label_table(a.symbols, fit.symbols, labels, ["left"])
    assert table["c0"]["left"] == 1.0 and table["c1"]["left"] == 0.0
    assert a.assign(a.normalize(np.asarray([5.1, 4.9]))) == "c1"
    assert a.assign(a.normalize(np.asarray([5.1, 4.9])), allowed=["c0", "c2"]) in ("c0", "c2")
    with pytest.raises(SkeletonError, match="min_cluster_size"):
        fit_alphabet(raw[:15], ExtractionConfig(), np.zeros(15, int), np.arange(15))


def test_fit_alphabet_lowers_min_cluster_size_when_everything_is_noise():
    # Three tight blobs smaller than ENAP's min_cluster_size (3.5% of 4,180 frames = 146) in a 6-D
    # continuum: at the default size HDBSCAN calls every frame noise (many randomised demos do
    # this); the fit halves the size until the blobs appear, and reports the size it used.
    rng = np.random.default_rng(0)
    d = 6
    centres = (np.zeros(d), np.full(d, 2.0), np.r_[np.zeros(3), np.full(3, 2.0)])
    raw = np.concatenate([rng.normal(c, 0.05, size=(60, d)) for c in centres] + [rng.uniform(-1, 3, size=(4000, d))])
    n = len(raw)
    fit = fit_alphabet(raw, ExtractionConfig(), np.zeros(n, int), np.arange(n))
    assert fit.min_cluster_size == 73
    assert fit.alphabet.symbols == ["c0", "c1", "c2", "noise"]
    assert [len(set(fit.symbols[i * 60 : (i + 1) * 60].tolist())) for i in range(3)] == [1, 1, 1]
    assert len(set(fit.symbols[:180].tolist())) == 3
    with pytest.raises(SkeletonError, match="only noise, even with min_cluster_size lowered to 10"):
        fit_alphabet(rng.uniform(-1, 3, size=(40, 20)), ExtractionConfig(), np.zeros(40, int), np.arange(40))


def test_episode_checks_name_the_problem():
    ok = EpisodeArrays(0, np.zeros((5, 2)), np.zeros((5, 1)), np.arange(5))
    with pytest.raises(SkeletonError, match="actions of shape"):
        EpisodeArrays(1, np.zeros((5, 2)), np.zeros((4, 1)), np.arange(5)).validate()
    with pytest.raises(SkeletonError, match="NaN"):
        EpisodeArrays(1, np.full((5, 2), np.nan), np.zeros((5, 1)), np.arange(5)).validate()
    with pytest.raises(SkeletonError, match="not unique"):
        extract_skeleton([ok, ok], progress=False)
    with pytest.raises(SkeletonError, match="no episodes"):
        extract_skeleton([], progress=False)
    other = EpisodeArrays(2, np.zeros((5, 3)), np.zeros((5, 1)), np.arange(5))
    with pytest.raises(SkeletonError, match="disagree"):
        extract_skeleton([ok, other], progress=False)


def test_representatives_fraction_and_minimum():
    c = ExtractionConfig(representatives=RepresentativesConfig(fraction=0.1, min_episodes=10))
    assert len(choose_representatives(30, c)) == 10
    assert len(choose_representatives(500, c)) == 50
    assert choose_representatives(5, c) == [0, 1, 2, 3, 4]
    assert choose_representatives(500, c) == choose_representatives(500, c)


def _pmm(edges: list[tuple[str, str, str]]) -> PMM:
    states = sorted({e[0] for e in edges} | {e[2] for e in edges}, key=lambda s: int(s[1:]))
    syms = sorted({e[1] for e in edges})
    fan: dict[tuple[str, str], int] = {}
    for s, a, _ in edges:
        fan[(s, a)] = fan.get((s, a), 0) + 1
    return PMM(states, syms, "q0", [Edge(s, a, t, 1.0 / fan[(s, a)]) for s, a, t in edges]).validate()


def test_minimize_merges_bisimilar_states_only():
    # q1 and q2 are equivalent (both loop on b then d -> q3); q4 is a different ending.
    p = _pmm([("q0", "a", "q1"), ("q0", "c", "q2"), ("q1", "b", "q1"), ("q2", "b", "q2"),
              ("q1", "d", "q3"), ("q2", "d", "q3"), ("q3", "d", "q3"), ("q0", "e", "q4")])
    m = minimize_structure(p)
    assert len(m.states) == 4
    assert branching(m) == {"a": ["q1"], "c": ["q1"], "e": ["q4"]}
    q = _pmm([("q0", "a", "q1"), ("q1", "b", "q1")])
    assert not isomorphic(m, q, {s: s for s in "abcde"})
    assert isomorphic(m, m, {s: s for s in "abcde"})
    assert not isomorphic(m, m, {"a": "c", "c": "a", "b": "b", "d": "d"})  # 'e' is unmapped
    ignored = minimize_structure(p, ignore_symbols=["e"])
    assert "q4" not in ignored.states
