"""Label definitions travel from the task spec through the dataset into the skeleton, and steering uses them."""

from __future__ import annotations

import pytest

from lerobot_restruct.envs import get_task
from lerobot_restruct.skeleton.dataset import read_label_definitions
from lerobot_restruct.skeleton.extract.config import ExtractionConfig, RNNConfig
from lerobot_restruct.steering.errors import GroundingError
from lerobot_restruct.steering.grounding import ground_labels


def test_generated_can_sorting_dataset_carries_its_definitions_into_the_skeleton(tmp_path) -> None:
    from lerobot_restruct.envs.generate import generate_dataset
    from lerobot_restruct.skeleton.extract import extract_from_dataset

    spec = get_task("can_sorting")
    root = generate_dataset("can_sorting", 3, tmp_path / "ds", seed=1, progress=False)
    assert read_label_definitions(root) == spec.label_definitions
    assert read_label_definitions(tmp_path) == {}  # a folder that declares none
    # generate also writes the task's other relative-feature maps, by name (extraction.feature_map)
    from lerobot_restruct.envs.registry import relative_feature_map
    from lerobot_restruct.skeleton.extract.features import feature_map_names, read_feature_map

    assert feature_map_names(root) == ["default", "factored", "goal"]
    for name in ("factored", "goal"):
        assert read_feature_map(root, name) == relative_feature_map("can_sorting", name)
    config = ExtractionConfig(feature_type="state", rnn=RNNConfig(epochs=2, steps_per_epoch=4))
    sk = extract_from_dataset(root, config=config, progress=False)
    assert sk.meta["label_definitions"] == spec.label_definitions
    # No demonstration puts the red can into the blue bowl: without the definitions, the clear error; with
    # them (read from the skeleton, no task name), the label is grounded through the primitives.
    phi1 = spec.preferences["phi1"].formula
    with pytest.raises(GroundingError, match="'blue_in_red_bowl' holds on no frame"):
        ground_labels(phi1, sk, definitions={})
    _, _, report = ground_labels(phi1, sk)
    assert sorted(report.rewritten) == ["blue_in_red_bowl", "red_in_blue_bowl"]
    assert report.rewritten["red_in_blue_bowl"] == to_standard(spec.label_definitions["red_in_blue_bowl"])
    assert {"holding_red", "holding_blue", "gripper_open", "above_blue_bowl", "above_red_bowl"} <= set(report.labels)


def to_standard(text: str) -> str:
    """The formula text as the logic package prints it."""
    from lerobot_restruct.logic import parse, to_string

    return to_string(parse(text))
