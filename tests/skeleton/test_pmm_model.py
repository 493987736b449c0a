"""The PMM data model: JSON round trip and validation errors."""

import pytest

from lerobot_restruct.logic import DFA, DFAError
from lerobot_restruct.skeleton import PMM, ActionItem, Alphabet, Edge, Skeleton, SkeletonError, Trajectory


def _pmm() -> PMM:
    return PMM(
        states=["q0", "q1"],
        alphabet=["c0", "c1"],
        initial="q0",
        edges=[
            Edge("q0", "c0", "q0", 0.5, [ActionItem([0.1, 0.2], 0, 0, [1.0, 0.0])]),
            Edge("q0", "c0", "q1", 0.5),
            Edge("q1", "c1", "q1", 1.0, [ActionItem([0.3, 0.4], 0, 1)]),
        ],
    )


def _skeleton() -> Skeleton:
    alpha = Alphabet(
        symbols=["c0", "c1"],
        centroids={"c0": [0.0, 0.0], "c1": [1.0, 1.0]},
        features=[[0.0, 0.1], [1.0, 0.9]],
        feature_symbols=["c0", "c1"],
        mean=[0.0, 0.0],
        std=[1.0, 1.0],
        feature_labels=[[], ["holding_red"]],
        feature_frames=[(0, 0), (0, 1)],
    )
    traj = Trajectory(0, ["c0", "c1"], ["q0", "q1", "q1"], [[0.1, 0.2], [0.3, 0.4]], [0, 1], labels=[[], ["x"]])
    return Skeleton(_pmm(), alpha, [traj], {"c1": {"holding_red": 1.0}}, ["observation.state"], {"seed": 0})


def test_skeleton_json_round_trip_is_lossless() -> None:
    sk = _skeleton().validate()
    again = Skeleton.from_json(sk.to_json())
    assert again.to_json() == sk.to_json()
    assert again.alphabet.assign([0.95, 0.95]) == "c1"
    assert again.alphabet.assign([0.95, 0.95], allowed=["c0"]) == "c0"


@pytest.mark.parametrize(
    ("mutate", "message"),
    [
        (lambda p: p.edges.append(Edge("q0", "c1", "q9")), "dangling target state 'q9'"),
        (lambda p: p.edges.append(Edge("q1", "c7", "q0")), "unknown symbol 'c7'"),
        (lambda p: setattr(p.edges[1], "probability", 0.2), "sum to 0.700000, not 1"),
        (lambda p: setattr(p, "initial", "qx"), "initial state 'qx'"),
    ],
)
def test_validation_names_the_problem(mutate, message) -> None:
    pmm = _pmm()
    mutate(pmm)
    with pytest.raises(SkeletonError, match=message):
        PMM.from_json(pmm.to_json())


def test_unsupported_schema_version_is_rejected() -> None:
    data = _pmm().to_json()
    data["schema_version"] = 99
    with pytest.raises(SkeletonError, match="schema_version 99"):
        PMM.from_json(data)


def test_dfa_minimize_and_json() -> None:
    # Two equivalent accepting states over {a, b}: "eventually a".
    dfa = DFA(("a", "b"), ((1, 0), (2, 2), (1, 1)), frozenset({1, 2}))
    small = dfa.minimize()
    assert small.num_states == 2
    assert small.accepts(["b", "a", "b"]) and not small.accepts(["b", "b"])
    assert DFA.from_json(small.to_json()) == small
    with pytest.raises(DFAError, match="not in the DFA's alphabet"):
        small.step(0, "z")
