"""can_sorting's phi1 in words, through the VLM translator, reaches the label formula's steered skeleton (issue 20).

phi1 (``F(red_in_blue_bowl & green_in_green_bowl & blue_in_red_bowl)``) names a mapping no demonstration shows.
The label route rewrites the two swapped placements through their definitions and splits clusters by the
primitives (holding a can, over a bowl); the natural-language route reaches the same alphabet only if the VLM
may split more than one cluster, one per answer of query 1 (``VLMConfig.refinement_rounds``), and partitions
each split cluster's members as the labels do: the scripted VLM below is shown every member of a cluster
(``images_per_cluster`` >= its size; with fewer, the members follow their nearest representative, which is
not the label's partition) and answers by the labels the prompt shows on each of them.
"""

from __future__ import annotations

import math
import re
from typing import Any

import pytest
from _scripted_vlm import ScriptedVLM

from lerobot_restruct.envs import get_task
from lerobot_restruct.logic import to_string
from lerobot_restruct.skeleton import Skeleton, refine_cluster
from lerobot_restruct.steering import steer_skeleton
from lerobot_restruct.steering.errors import SteeringError, TranslatorError
from lerobot_restruct.steering.pipeline import SteerResult
from lerobot_restruct.steering.translator import VLMTranslator
from lerobot_restruct.steering.vlm_prompts import pick_representatives

PHI1 = get_task("can_sorting").preferences["phi1"]
# Four demonstrations (generation seed 0): the fewest, of the datasets tried, on which the label route stitches a
# plan for phi1 (on three, e.g. seed 1, the grounded formula is unsatisfiable: no cluster is both "over the blue
# bowl" and "gripper open"). L* stops after 5 rounds: the same skeleton here as the default 50, in a fifth of the time.
DEMONSTRATIONS, GENERATION_SEED = 4, 0
# Compositional replay (what phi1 needs: no demonstration satisfies it whole). The junction check is off: on
# this state alphabet the plan joins "holding the red can" to "over the blue bowl" from different demonstrations
# at junctions farther apart than the default threshold (BENCHMARKS.md, can_sorting issue 20); with the
# default, both routes refuse (checked below).
STEER: dict[str, Any] = {"replay": "compositional", "junction_threshold": math.inf}
ROUNDS = 16  # query 1 rounds allowed: as many as label grounding's max_refinements


@pytest.fixture(scope="module")
def skeleton(tmp_path_factory: pytest.TempPathFactory) -> Skeleton:
    from lerobot_restruct.envs.generate import generate_dataset
    from lerobot_restruct.skeleton.extract import extract_from_dataset
    from lerobot_restruct.skeleton.extract.config import ExtractionConfig, LStarConfig, RNNConfig

    root = generate_dataset("can_sorting", DEMONSTRATIONS, tmp_path_factory.mktemp("can_sorting") / "ds",
                            seed=GENERATION_SEED, progress=False)
    config = ExtractionConfig(feature_type="state", rnn=RNNConfig(epochs=2, steps_per_epoch=4),
                              lstar=LStarConfig(max_rounds=5))
    return extract_from_dataset(root, config=config, progress=False)


def correct_vlm_splits(label_route: SteerResult, images: int) -> list[tuple[str, str, list[int], list[int]]]:
    """What a correct VLM answers to each round of query 1: the label route's splits, in its order.

    Each round shows the representatives of the skeleton refined so far; the answer puts those on which the
    split's label holds (the prompt lists each representative's labels) into sub-cluster 1, the rest into 2.
    Returns (cluster, label, images of sub-cluster 1, images of sub-cluster 2) per round.
    """
    sk = label_route.input_skeleton
    assert sk is not None
    splits = []
    for record in label_route.base_skeleton.meta["refinements"]:
        symbol, label = record["symbol"], record["by"].removeprefix("label:")
        rows = pick_representatives(sk, symbol, images)
        assert len(rows) == sum(s == symbol for s in sk.alphabet.feature_symbols)  # every member is shown
        labels = sk.alphabet.feature_labels
        assert labels is not None
        holds = [i for i, row in enumerate(rows, start=1) if label in labels[row]]
        rest = [i for i, row in enumerate(rows, start=1) if label not in labels[row]]
        splits.append((symbol, label, holds, rest))
        sk = refine_cluster(sk, symbol, label)  # the skeleton the next round is asked about
    return splits


def yes_answer(symbol: str, label: str, holds: list[int], rest: list[int]) -> str:
    """Query 1's YES answer in the paper's format."""
    return (f"YES\nCluster: {symbol}\nNumber of sub-clusters: 2\n"
            f"Assignment (indices in [1, N]; each index appears in exactly one sub-cluster):\n"
            f"- {symbol}-1: images {', '.join(map(str, holds))}, criterion: {label.replace('_', ' ')}\n"
            f"- {symbol}-2: images {', '.join(map(str, rest))}, criterion: not {label.replace('_', ' ')}")


def shown_with_label(prompt: str, symbol: str, label: str) -> list[int]:
    """The representatives of ``symbol`` that the prompt lists with ``label`` among their labels."""
    pattern = re.compile(rf"^\s*{re.escape(symbol)} image (\d+)\b.*$", re.MULTILINE)
    return [int(m.group(1)) for m in pattern.finditer(prompt) if f"'{label}'" in m.group(0)]


def without_meta(sk: Skeleton) -> dict[str, Any]:
    """The skeleton's JSON form without ``meta`` (whose records say which route made it)."""
    data = sk.to_json()
    data.pop("meta")
    return data


def plan_parts_line(result: SteerResult) -> str:
    return next(ln for ln in result.summary().splitlines() if ln.startswith("plan parts by demonstration"))


def test_phi1_in_words_reaches_the_label_formulas_steered_skeleton(skeleton: Skeleton) -> None:
    # 1. The label formula: rewritten through the definitions, grounded with splits, stitched.
    label_route = steer_skeleton(skeleton, PHI1.formula, vocabulary="labels", **STEER)
    assert label_route.grounding is not None
    assert sorted(label_route.grounding.rewritten) == ["blue_in_red_bowl", "red_in_blue_bowl"]
    assert label_route.replay_result.mode == "compositional" and label_route.replay_result.segments > 0
    # No demonstration satisfies phi1 whole: the plan is made of parts.
    assert len(label_route.replay_result.rejected) == len(skeleton.trajectories)
    images = len(skeleton.alphabet.features)
    splits = correct_vlm_splits(label_route, images)
    assert len(splits) >= 2  # more than the paper's one split per translation
    formula_answer = to_string(label_route.formula, "vlm")  # the grounded formula, in the prompt's notation

    # 2. The sentence, through the translator against the scripted server.
    script = [yes_answer(*split) for split in splits] + ["NO", formula_answer]
    with ScriptedVLM(script) as vlm:
        translator = VLMTranslator(base_url=vlm.url, model="scripted", timeout=30, max_retries=0,
                                   images_per_cluster=images, refinement_rounds=ROUNDS)
        words_route = steer_skeleton(skeleton, PHI1.text, vocabulary="natural", translator=translator, **STEER)
    assert words_route.syntax == "natural"
    translation = words_route.translation
    assert [r.symbol for r in translation.refinements] == [s[0] for s in splits]
    assert translation.tries == {"cluster refinement": len(splits) + 1, "LTL translation": 1}

    # What the VLM was asked: the sentence, every cluster's members described with their labels, the
    # labels the script split by on exactly the images it put in sub-cluster 1; query 2 on the refined alphabet.
    prompts = [vlm.last_user_text(i) for i in range(len(vlm.requests))]
    assert len(prompts) == len(script)
    assert all(PHI1.text in p for p in prompts)
    assert all(f"[CLUSTER: {s}]" in prompts[0] for s in skeleton.alphabet.symbols)
    for prompt, (symbol, label, holds, _) in zip(prompts, splits, strict=False):
        assert shown_with_label(prompt, symbol, label) == holds
    assert ", ".join(label_route.base_skeleton.alphabet.symbols) in prompts[-1]

    # 3. The same steered skeleton: alphabet (every member in the same sub-cluster), formula, DFA, and the
    # steered PMM, action-list items, stored segments and label table, bit for bit.
    assert words_route.base_skeleton.alphabet.feature_symbols == label_route.base_skeleton.alphabet.feature_symbols
    assert words_route.formula_text == label_route.formula_text
    assert words_route.dfa.num_states == label_route.dfa.num_states
    assert without_meta(words_route.skeleton) == without_meta(label_route.skeleton)
    assert words_route.replay_result.accepted == label_route.replay_result.accepted
    assert [str(r) for r in words_route.replay_result.rejected] == [str(r) for r in label_route.replay_result.rejected]

    # The steer output names the VLM's splits and formula, and the demonstrations each plan part comes from.
    summary = words_route.summary()
    assert f"VLM formula: {formula_answer}" in summary
    assert "VLM refinement: " + ", then ".join(f"split {s[0]} into 2" for s in splits) in summary
    parts = plan_parts_line(words_route)
    assert parts == plan_parts_line(label_route)
    held_red = label_route.grounding.labels["holding_red"].clusters
    over_blue = label_route.grounding.labels["above_blue_bowl"].clusters
    for cluster in held_red + over_blue:
        episodes = sorted({tr.episode for tr in words_route.skeleton.trajectories if cluster in tr.symbols})
        assert episodes and f"{cluster}: {', '.join(map(str, episodes))}" in parts

    # With the default junction check both routes refuse, for the same reason.
    with pytest.raises(SteeringError, match="no stitching of demonstrated segments") as by_labels:
        steer_skeleton(skeleton, PHI1.formula, vocabulary="labels", replay="compositional")
    with ScriptedVLM(script) as vlm, pytest.raises(SteeringError, match="no stitching") as by_words:
        translator = VLMTranslator(base_url=vlm.url, model="scripted", timeout=30, max_retries=0,
                                   images_per_cluster=images, refinement_rounds=ROUNDS)
        steer_skeleton(skeleton, PHI1.text, vocabulary="natural", translator=translator, replay="compositional")
    assert str(by_words.value).split("failed: ", 1)[1] == str(by_labels.value).split("failed: ", 1)[1]


def test_one_refinement_round_cannot_express_phi1(skeleton: Skeleton) -> None:
    """The paper's single query 1 splits one cluster: the grounded formula then names clusters that are not there."""
    label_route = steer_skeleton(skeleton, PHI1.formula, vocabulary="labels", **STEER)
    images = len(skeleton.alphabet.features)
    first = correct_vlm_splits(label_route, images)[0]
    with ScriptedVLM([yes_answer(*first), to_string(label_route.formula, "vlm")]) as vlm:
        translator = VLMTranslator(base_url=vlm.url, model="scripted", timeout=30, max_retries=0,
                                   images_per_cluster=images)  # refinement_rounds=1
        with pytest.raises(TranslatorError, match="no valid answer to the LTL translation query") as refused:
            steer_skeleton(skeleton, PHI1.text, vocabulary="natural", translator=translator, **STEER)
    assert len(vlm.requests) == 2  # one round of query 1, then query 2
    # The grounded formula names the second split's sub-clusters, which one round never made.
    second = correct_vlm_splits(label_route, images)[1][0]
    assert f"{second}_1" in label_route.formula_text and len(refused.value.answers) == 1
    assert "rejected" in refused.value.answers[0]


def test_refinement_rounds_is_checked() -> None:
    with pytest.raises(ValueError, match="refinement_rounds >= 1; got .*refinement_rounds=0"):
        VLMTranslator(base_url="http://127.0.0.1:1/v1", model="m", refinement_rounds=0)
