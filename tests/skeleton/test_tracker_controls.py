"""The tracker reads a label split the alphabet's features cannot see in the controller's own features."""

from __future__ import annotations

import numpy as np

from lerobot_restruct.skeleton import PMM, Alphabet, Edge, Skeleton, Trajectory
from lerobot_restruct.skeleton.tracker import PMMTracker


def _split_skeleton(with_controller: bool = True) -> Skeleton:
    """One shared phase c0 (the same alphabet feature in both demonstrations) split into c0_1 (demo 0, holding
    the red can) and c0_2 (demo 1, holding the blue can); only the controller's features tell them apart."""
    alphabet = Alphabet(
        symbols=["c0_1", "c0_2"],
        centroids={"c0": [0.0, 0.0], "c0_1": [0.0, 0.0], "c0_2": [0.0, 0.0]},
        features=[[0.0, 0.0], [0.0, 0.0]],
        feature_symbols=["c0_1", "c0_2"],
        mean=[0.0, 0.0],
        std=[1.0, 1.0],
        parents={"c0_1": "c0", "c0_2": "c0"},
        feature_frames=[(0, 0), (1, 0)],
    )
    pmm = PMM(
        states=["q0", "red", "blue"],
        alphabet=["c0_1", "c0_2"],
        initial="q0",
        edges=[Edge("q0", "c0_1", "red"), Edge("q0", "c0_2", "blue")],
    )
    trajs = [
        Trajectory(
            0,
            ["c0_1"],
            ["q0", "red"],
            [[1.0]],
            [0],
            features=[[0.0, 0.0]],
            controls=[[1.0, 0.0]] if with_controller else None,
        ),
        Trajectory(
            1,
            ["c0_2"],
            ["q0", "blue"],
            [[-1.0]],
            [0],
            features=[[0.0, 0.0]],
            controls=[[-1.0, 0.0]] if with_controller else None,
        ),
    ]
    meta = {"controller": {"features": "state", "mean": [0.0, 0.0], "std": [1.0, 1.0], "centroids": {"c0": [0.0, 0.0]}}}
    from lerobot_restruct.skeleton.pmm import fill_action_lists

    fill_action_lists(pmm, trajs)
    return Skeleton(
        pmm, alphabet, trajs, feature_keys=["observation.state"], meta=meta if with_controller else {}
    ).validate()


def test_a_split_the_alphabet_cannot_see_is_read_in_the_controllers_features() -> None:
    tracker = PMMTracker(_split_skeleton())
    z = np.zeros(2, np.float32)
    red, blue = tracker.state_index["red"], tracker.state_index["blue"]
    assert tracker.step(tracker.initial, z, np.asarray([0.9, 0.1], np.float32))[1] == red
    assert tracker.step(tracker.initial, z, np.asarray([-0.8, 0.0], np.float32))[1] == blue
    # Without the controller's feature the alphabet's 1-NN decides (a tie: the first stored row), as before.
    assert tracker.step(tracker.initial, z)[1] == red
    assert tracker.step(tracker.initial, z, None)[1] == red


def test_without_controller_features_the_split_stays_the_alphabets() -> None:
    tracker = PMMTracker(_split_skeleton(with_controller=False))
    z = np.zeros(2, np.float32)
    assert tracker.ref_splits[tracker.initial] is None  # nothing to read a split with
    assert tracker.step(tracker.initial, z, np.asarray([-0.8, 0.0], np.float32))[1] == tracker.state_index["red"]
