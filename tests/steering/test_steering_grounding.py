"""Grounding task labels to clusters through the skeleton's label table."""

from __future__ import annotations

import pytest
from _steering_skeleton import RED, make_skeleton
from policy_helpers import skeleton_json as _frozen

from lerobot_restruct.logic import Atom, Eventually, Or, evaluate, parse
from lerobot_restruct.steering.errors import GroundingError, SteeringError
from lerobot_restruct.steering.grounding import ground_labels, known_labels, label_fractions, substitute_atoms


def test_majority_label_becomes_a_disjunction_without_refinement() -> None:
    sk = make_skeleton()
    f, out, report = ground_labels("G(gripper_closed -> F blue_on_green)", sk, max_refinements=0)
    assert out is sk and report.refined == []
    assert report.labels["gripper_closed"].clusters == ["c1", "c2"]
    assert report.labels["blue_on_green"].clusters == ["c3"]  # 60% of c3's frames: a majority
    assert report.labels["blue_on_green"].precision == pytest.approx(0.6)
    assert report.labels["blue_on_green"].recall == 1.0
    assert f == parse("G((c1 | c2) -> F c3)")
    # That grounding accepts the red demos too (c3 holds on them): 2 of 5 verdicts are wrong.
    assert report.checked == 5 and sorted(report.disagreeing) == list(RED)
    assert any("differs from the label formula" in n for n in report.notes)


def test_refinement_makes_the_grounding_faithful_on_the_demos() -> None:
    f, out, report = ground_labels("G(gripper_closed -> F blue_on_green)", make_skeleton())
    assert report.refined == ["c3"] and report.labels["blue_on_green"].clusters == ["c3_1"]
    assert report.disagreeing == [] and f == parse("G((c1 | c2) -> F c3_1)")
    assert "agrees with the label formula on 5/5" in "\n".join(report.lines())


def test_label_on_no_majority_refines_the_cluster() -> None:
    sk = make_skeleton()
    before = _frozen(sk)
    f, out, report = ground_labels("F red_on_green", sk)
    assert _frozen(sk) == before  # the base skeleton is never mutated
    assert report.refined == ["c3"] and report.labels["red_on_green"].refined == ["c3"]
    assert out.alphabet.symbols == ["c0", "c1", "c2", "c3_1", "c3_2"]
    assert f == Eventually(Atom("c3_1"))
    g = report.labels["red_on_green"]
    assert g.clusters == ["c3_1"] and g.precision == 1.0 and g.recall == 1.0
    # The sub-cluster holds exactly the red episodes' c3 frames, in the trajectories too.
    for tr in out.trajectories:
        assert ("c3_1" in tr.symbols) == (tr.episode in RED)


def test_a_later_split_regrounds_earlier_labels() -> None:
    # blue_on_green has a majority on c3, but red_on_green splits c3: blue must then ground to c3_2.
    f, out, report = ground_labels("F blue_on_green & F red_on_green", make_skeleton())
    assert report.labels["blue_on_green"].clusters == ["c3_2"]
    assert report.labels["red_on_green"].clusters == ["c3_1"]
    assert f == parse("F c3_2 & F c3_1")
    assert any("c3" in line and "split" in line for line in report.lines())


def test_threshold_controls_the_majority() -> None:
    _, out, report = ground_labels("F blue_on_green", make_skeleton(), threshold=0.7)
    assert report.refined == ["c3"] and report.labels["blue_on_green"].clusters == ["c3_1"]
    assert label_fractions(out)["c3_1"]["blue_on_green"] == 1.0
    with pytest.raises(ValueError, match="threshold"):
        ground_labels("F blue_on_green", make_skeleton(), threshold=0.0)


def test_a_label_on_no_frame_is_a_grounding_error() -> None:
    sk = make_skeleton()
    before = _frozen(sk)
    assert "yellow_on_green" in known_labels(sk)
    with pytest.raises(GroundingError, match="yellow_on_green") as e:
        ground_labels("F yellow_on_green", sk)
    assert e.value.label == "yellow_on_green"
    assert e.value.groundable == ["blue_on_green", "gripper_closed", "red_on_green"]
    assert "gripper_closed" in str(e.value) and isinstance(e.value, SteeringError)
    # A name the skeleton has never seen, given as an AST, fails the same way.
    with pytest.raises(GroundingError, match="purple"):
        ground_labels(Eventually(Atom("purple")), sk)
    assert _frozen(sk) == before


def test_refinement_needs_stored_labels() -> None:
    sk = make_skeleton()
    sk.alphabet.feature_labels = None
    for tr in sk.trajectories:
        tr.labels = None
    with pytest.raises(GroundingError, match="no per-frame labels"):
        ground_labels("F red_on_green", sk)
    # A majority label still grounds from the label table alone.
    f, _, report = ground_labels("F gripper_closed", sk)
    assert f == parse("F (c1 | c2)") and report.labels["gripper_closed"].precision is None


def test_cooccurring_labels_grounded_apart_are_noted() -> None:
    sk = make_skeleton()
    # gripper_closed also holds on the first c3 frame of episode 0: too rare to ground to any part of c3.
    i = next(i for i, ((ep, _), sym) in enumerate(zip(sk.alphabet.feature_frames, sk.alphabet.feature_symbols,
                                                       strict=True)) if ep == 0 and sym == "c3")
    sk.alphabet.feature_labels[i].append("gripper_closed")
    _, _, report = ground_labels("F (gripper_closed & red_on_green)", sk, max_refinements=0)
    assert report.labels["gripper_closed"].clusters == ["c1", "c2"]
    assert report.labels["red_on_green"].clusters == ["c3_1"]
    assert any("can never hold" in n for n in report.notes)
    # Faithfulness refinement splits the co-occurrence off: episode 0 satisfies the formula on its labels.
    f, out, report = ground_labels("F (gripper_closed & red_on_green)", sk)
    assert report.labels["gripper_closed"].clusters == ["c1", "c2", "c3_1_1"] and report.disagreeing == []
    assert [tr.episode for tr in out.trajectories if "c3_1_1" in tr.symbols] == [0]
    # Where the co-occurrence is a majority of the sub-cluster, the label grounds there too: no note.
    sk = make_skeleton()
    for i, ((ep, _), sym) in enumerate(zip(sk.alphabet.feature_frames, sk.alphabet.feature_symbols, strict=True)):
        if ep == 0 and sym == "c3":
            sk.alphabet.feature_labels[i].append("gripper_closed")
    _, _, report = ground_labels("F (gripper_closed & red_on_green)", sk, max_refinements=0)
    assert report.labels["gripper_closed"].clusters == ["c1", "c2", "c3_1"]
    assert not any("can never hold" in n for n in report.notes)


def test_exact_grounding_preserves_satisfaction_on_every_trajectory() -> None:
    """Where precision and recall are 1, the cluster formula agrees with the label formula on each demo."""
    sk = make_skeleton()
    for text in ("F red_on_green", "G(gripper_closed -> F red_on_green)", "!red_on_green U gripper_closed",
                 "F (red_on_green & X red_on_green)"):
        label_f = parse(text)
        f, out, report = ground_labels(label_f, sk)
        assert all(g.precision == 1.0 and g.recall == 1.0 for g in report.labels.values())
        for tr in out.trajectories:
            labels = [set(x) for x in tr.labels]
            clusters = [{s} for s in tr.symbols]
            assert evaluate(label_f, labels) == evaluate(f, clusters), (text, tr.episode)


def test_substitute_atoms_walks_the_whole_tree() -> None:
    f = parse("G(a -> X(b U !a))")
    g = substitute_atoms(f, {"a": Or(Atom("c1"), Atom("c2"))})
    assert g == parse("G((c1 | c2) -> X(b U !(c1 | c2)))")
    assert substitute_atoms(f, {}) is f


def test_a_never_observed_label_that_is_only_forbidden_grounds_to_false() -> None:
    f, out, report = ground_labels("F red_on_green & G !yellow_on_green", make_skeleton())
    assert f == parse("F c3_1 & G !false")
    assert report.labels["yellow_on_green"].clusters == [] and report.disagreeing == []
    assert any("yellow_on_green" in n and "false" in n for n in report.notes)
    # Required (or both forbidden and required, as under <->), it cannot be grounded.
    for text in ("F yellow_on_green", "G(yellow_on_green <-> red_on_green)", "!yellow_on_green -> F red_on_green"):
        with pytest.raises(GroundingError, match="yellow_on_green"):
            ground_labels(text, make_skeleton())


def test_next_free_formulas_ignore_stuttering() -> None:
    # Grounding evaluates next-free formulas on traces with repeated letters collapsed; that is only
    # sound because LTLf without X/WX is stutter-insensitive, checked here against the reference.
    import random

    from lerobot_restruct.logic import next_free
    from lerobot_restruct.steering.grounding import _collapse_repeats
    from restruct_dev.sampling import random_formula

    rng = random.Random(1)
    props = ["a", "b", "c"]
    checked = 0
    for _ in range(600):
        f = random_formula(rng, props, max_depth=5)
        if not next_free(f):
            continue
        for n in (1, 3, 8):
            base = [{p for p in props if rng.random() < 0.4} for _ in range(n)]
            stuttered = [x for x in base for _ in range(rng.randint(1, 4))]
            assert _collapse_repeats(stuttered) == _collapse_repeats(base)
            assert evaluate(f, stuttered) == evaluate(f, _collapse_repeats(stuttered)), (f, stuttered)
            checked += 1
    assert checked > 300
    assert not next_free(parse("F(a & X b)", alphabet=props)) and next_free(parse("a U G b", alphabet=props))


def test_counts_after_a_split_are_derived_exactly() -> None:
    from lerobot_restruct.skeleton import refine_cluster
    from lerobot_restruct.steering.grounding import _Counts, stored_label_counts

    sk = make_skeleton()
    cnt = _Counts()
    child = refine_cluster(sk, "c3", "red_on_green")
    cnt.refined(sk, child, "c3")
    assert cnt(child) == stored_label_counts(child)
    assert set(cnt(child)[0]) == set(child.alphabet.symbols) and "c3" not in cnt(child)[0]


def test_a_label_on_no_frame_with_a_definition_is_rewritten_through_it() -> None:
    # yellow_on_green holds on no frame; defined over labels that do, it grounds through them (recursively:
    # the definition names another label on no frame, defined in turn), and the report says so.
    sk = make_skeleton()
    definitions = {"yellow_on_green": "F(gripper_closed & X shown_later)", "shown_later": "red_on_green"}
    sk.meta["label_definitions"] = {"yellow_on_green": definitions["yellow_on_green"]}
    with pytest.raises(GroundingError, match="shown_later"):  # names a label the skeleton does not know
        ground_labels("F yellow_on_green", sk)
    sk.meta["label_definitions"] = {"yellow_on_green": "F(gripper_closed & X red_on_green)"}
    f, _, report = ground_labels("F yellow_on_green", sk)  # from the skeleton's meta: no task name needed
    assert report.rewritten == {"yellow_on_green": "F(gripper_closed & (X red_on_green))"}
    assert set(report.labels) == {"gripper_closed", "red_on_green"}
    assert "yellow_on_green" in report.lines()[0] and "rewritten through its definition" in report.lines()[0]
    assert report.to_json()["rewritten"] == report.rewritten
    g, _, by_arg = ground_labels("F yellow_on_green", make_skeleton(), definitions={
        "yellow_on_green": "F(gripper_closed & X red_on_green)"})
    assert g == f and by_arg.rewritten == report.rewritten
    # A label that holds on some frame is grounded by majority, not rewritten.
    _, _, kept = ground_labels("F red_on_green", sk, definitions={"red_on_green": "gripper_closed"})
    assert kept.rewritten == {} and set(kept.labels) == {"red_on_green"}


def test_a_definition_over_labels_on_no_frame_keeps_the_clear_error() -> None:
    sk = make_skeleton()
    sk.meta["label_definitions"] = {"red_on_green": "yellow_on_green", "yellow_on_green": "F red_on_green"}
    with pytest.raises(GroundingError, match="circular"):
        ground_labels("F yellow_on_green & F red_on_green", sk, definitions={"yellow_on_green": "F yellow_on_green"})
    with pytest.raises(GroundingError, match="task label 'yellow_on_green' holds on no frame of any cluster"):
        ground_labels("F yellow_on_green", sk, definitions={"blue_on_green": "yellow_on_green"})
    # The definition names another known label on no frame that has no definition: the error names that one.
    sk = make_skeleton()
    for row in sk.label_table.values():
        row["purple_on_green"] = 0.0
    with pytest.raises(GroundingError, match="task label 'purple_on_green' holds on no frame of any cluster"):
        ground_labels("F yellow_on_green", sk, definitions={"yellow_on_green": "F(gripper_closed & purple_on_green)"})


def test_steer_output_says_which_labels_were_rewritten() -> None:
    from lerobot_restruct.steering import steer_skeleton

    sk = make_skeleton()
    sk.meta["label_definitions"] = {"yellow_on_green": "F(gripper_closed & X red_on_green)"}
    result = steer_skeleton(sk, "F yellow_on_green", vocabulary="labels")
    assert result.grounding is not None and "yellow_on_green" in result.grounding.rewritten
    assert ("yellow_on_green holds on no demonstrated frame: rewritten through its definition to "
            "F(gripper_closed & (X red_on_green))") in result.summary()
