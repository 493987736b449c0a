"""The steer pipeline on a hand-made skeleton, and steer_policy on a real RestructPolicy (atomicity included)."""

from __future__ import annotations

import gc
import json
import math

import numpy as np
import pytest
import torch
from _scripted_vlm import ScriptedVLM
from _steering_skeleton import RED, make_skeleton
from policy_helpers import skeleton_json as _frozen
from policy_helpers import tiny_policy

from lerobot_restruct.modeling_restruct import RestructPolicy
from lerobot_restruct.skeleton import Skeleton, refine_cluster
from lerobot_restruct.steering import SteerOptions, VLMConfig, steer_policy, steer_skeleton
from lerobot_restruct.steering.errors import GroundingError, PreferenceError, SteeringError, TranslatorError
from lerobot_restruct.steering.translator import VLMTranslator
from lerobot_restruct.steering.vlm_prompts import pick_representatives

torch.set_num_threads(1)


def _episodes_in_actions(sk: Skeleton) -> set[int]:
    return {item.episode for _, item in sk.pmm.iter_action_items()}


@pytest.fixture(autouse=True)
def _no_vlm_env(monkeypatch: pytest.MonkeyPatch) -> None:
    for name in ("RESTRUCT_VLM_BASE_URL", "OPENAI_BASE_URL", "RESTRUCT_VLM_MODEL"):
        monkeypatch.delenv(name, raising=False)


# -- steer_skeleton ------------------------------------------------------------------------
def test_label_preference_keeps_only_satisfying_demos() -> None:
    sk = make_skeleton()
    before = _frozen(sk)
    r = steer_skeleton(sk, "F(red_on_green)")
    assert _frozen(sk) == before
    assert r.syntax == "labels" and r.formula_text == "F c3_1"
    assert sorted(r.replay_result.accepted) == list(RED) and len(r.replay_result.rejected) == 3
    assert _episodes_in_actions(r.skeleton) == set(RED)  # re-grounded action lists
    assert r.replay_result.pruned_edges  # the blue branch of the product is gone
    assert set(r.dfa.alphabet) >= set(r.skeleton.pmm.alphabet)
    record = r.skeleton.meta["steering"][-1]
    assert record["preference"] == "F(red_on_green)" and record["syntax"] == "labels"
    assert {"parse", "ground", "dfa", "product+replay", "total"} <= set(r.timings)
    text = r.summary()
    for needle in ("DFA: 2 states", "product:", "2 accepted, 3 rejected", "pruned edges:", "red_on_green -> c3_1"):
        assert needle in text


@pytest.mark.parametrize("preference", ["red_on_green | !red_on_green", "F(gripper_closed)", "G(!yellow_on_green)",
                                        "true"])
def test_a_preference_every_demo_satisfies_changes_nothing(preference: str) -> None:
    # Issue 17, item 1: the tautology over labels used to split c3 (red_on_green holds on 40% of it)
    # and steer the policy with the split skeleton; every demonstration satisfies it, so nothing may change.
    sk = make_skeleton()
    before = sk.to_json()
    r = steer_skeleton(sk, preference)
    assert r.replay_result.unconstrained and r.replay_result.pruned_edges == []
    out = r.skeleton.to_json()
    for part in ("pmm", "alphabet", "trajectories", "label_table", "feature_keys"):
        assert out[part] == before[part], part
    assert r.skeleton.meta["steering"][-1]["unconstrained"] is True
    assert "the preference constrains none of them, so the skeleton is unchanged" in r.summary()
    if r.grounding is not None and r.grounding.refined:
        assert any("not used" in n for n in r.grounding.notes)


def test_compositional_summary_counts_each_trajectory_once() -> None:
    # Issue 17, item 2: the summary said "N accepted, M rejected" with N counting the trajectories that gave
    # a segment, M those rejected whole: both counted the same trajectories.
    r = steer_skeleton(make_skeleton(), "F(red_on_green)", replay="compositional")
    text = r.summary()
    assert "representative trajectories: 5 in all, 2 satisfy the preference whole, 3 do not" in text


def test_compositional_refuses_a_plan_no_robot_can_execute() -> None:
    # Issue 17, item 2: red on green and then blue on green stitches the end of a red demo (red cube on the
    # pad, y = +1) onto a blue demo's placing (y = -1) at the shared state q3: no rollout can do that.
    sk = make_skeleton()
    before = _frozen(sk)
    with pytest.raises(SteeringError, match="junction_threshold=1.5 of each other") as info:
        steer_skeleton(sk, "F(red_on_green) & F(blue_on_green)", replay="compositional")
    assert "F(red_on_green) & F(blue_on_green)" in str(info.value)
    assert _frozen(sk) == before
    # Without the distance check (inf) the old, unphysical stitching comes back: the check is what refuses it.
    r = steer_skeleton(sk, "F(red_on_green) & F(blue_on_green)", replay="compositional", junction_threshold=math.inf)
    assert r.replay_result.segments > 0 and r.skeleton.meta["steering"][-1]["junction"]["threshold"] is None
    # Where the physical states match, segments still join: red demos 0 and 1 share the approach (y = 0).
    ok = steer_skeleton(sk, "F(red_on_green)", replay="compositional")
    junction = ok.skeleton.meta["steering"][-1]["junction"]
    assert junction["threshold"] == 1.5
    assert f"junctions: threshold 1.5, {junction['joins']} positions reached by a junction; " \
        f"{junction['fallback_edges']} edges" in ok.summary()
    assert "junctions: threshold inf" in r.summary()
    with pytest.raises(ValueError, match="junction_threshold must be a positive number"):
        steer_skeleton(sk, "F(red_on_green)", replay="compositional", junction_threshold=0)


def test_cluster_formula_in_both_syntaxes() -> None:
    sk = refine_cluster(make_skeleton(), "c3", "red_on_green")
    a = steer_skeleton(sk, "G(c2 -> F c3_1)")
    b = steer_skeleton(sk, "G(c2_to_F_c3_1)")
    assert a.syntax == b.syntax == "clusters"
    assert a.formula == b.formula and a.dfa == b.dfa
    assert a.skeleton.to_json()["pmm"] == b.skeleton.to_json()["pmm"]
    assert sorted(a.replay_result.accepted) == list(RED)
    c = steer_skeleton(sk, "G(c2 -> F c3_1)", vocabulary="clusters", backend="builtin", notation="standard")
    assert c.dfa == a.dfa


def test_without_replay_keeps_the_base_action_lists() -> None:
    sk = make_skeleton()
    r = steer_skeleton(sk, "F red_on_green", replay="none")
    assert r.replay_result.mode == "without_replay" and r.replay_result.pruned_edges == []
    assert _episodes_in_actions(r.skeleton) == {0, 1, 2, 3, 4}  # the violating demos' actions stay
    strict = steer_skeleton(sk, "F red_on_green")
    assert len(r.skeleton.pmm.edges) > len(strict.skeleton.pmm.edges)


def test_compositional_replay() -> None:
    r = steer_skeleton(make_skeleton(), "F red_on_green", replay="compositional")
    assert r.replay_result.mode == "compositional"
    assert _episodes_in_actions(r.skeleton) <= {0, 1, 2, 3, 4}
    assert any(s.startswith("q3") for s in r.skeleton.pmm.accepting or [])


def test_auto_replay_is_strict_where_a_demonstration_satisfies_the_preference_else_compositional() -> None:
    sk = make_skeleton()
    strict = steer_skeleton(sk, "F red_on_green")
    auto = steer_skeleton(sk, "F red_on_green", replay="auto")
    assert auto.replay_result.mode == "strict" and auto.skeleton.to_json()["pmm"] == strict.skeleton.to_json()["pmm"]
    # No demonstration stacks both cubes: strict refuses, auto stitches parts (here without the junction check).
    both = "F(red_on_green) & F(blue_on_green)"
    with pytest.raises(SteeringError, match="no representative trajectory satisfies"):
        steer_skeleton(sk, both, junction_threshold=math.inf)
    stitched = steer_skeleton(sk, both, replay="auto", junction_threshold=math.inf)
    assert stitched.replay_result.mode == "compositional" and stitched.replay_result.segments > 0
    assert "compositional replay" in stitched.summary()
    # Where compositional refuses too, auto's error is compositional's (it says why no plan joins).
    with pytest.raises(SteeringError, match="junction_threshold=1.5 of each other"):
        steer_skeleton(sk, both, replay="auto")


ERRORS = [
    ("F (c3 &", {}, PreferenceError, "not a valid LTLf formula"),
    ("F c9", {}, PreferenceError, "unknown proposition"),
    ("F c3 & F red_on_green", {}, PreferenceError, "mixes clusters"),
    ("F yellow_on_green", {}, GroundingError, "no cluster can ground"),
    ("F purple", {"vocabulary": "labels"}, GroundingError, "not a task label"),
    ("G !c3", {}, SteeringError, "no representative trajectory satisfies"),
    ("stack the red cube first", {"vocabulary": "natural"}, TranslatorError, "no VLM endpoint"),
    ("   ", {}, PreferenceError, "non-empty"),
]


@pytest.mark.parametrize(("preference", "kw", "exc", "match"), ERRORS)
def test_errors_are_clear_and_change_nothing(preference: str, kw: dict, exc: type, match: str) -> None:
    sk = make_skeleton()
    before = _frozen(sk)
    with pytest.raises(exc, match=match) as e:
        steer_skeleton(sk, preference, **kw)
    assert isinstance(e.value, SteeringError)
    assert _frozen(sk) == before
    assert gc.isenabled(), "steering pauses the garbage collector and must restore it on errors"


def test_steering_restores_the_garbage_collector_state() -> None:
    sk = make_skeleton()
    assert gc.isenabled()
    steer_skeleton(sk, "F c3")
    assert gc.isenabled()
    gc.disable()
    try:
        steer_skeleton(sk, "F c3")
        assert not gc.isenabled(), "a collector the caller disabled stays disabled"
    finally:
        gc.enable()


def test_bad_arguments() -> None:
    with pytest.raises(ValueError, match="replay must be one of"):
        steer_skeleton(make_skeleton(), "F c3", replay="loose")
    with pytest.raises(ValueError, match="vocabulary must be one of"):
        steer_skeleton(make_skeleton(), "F c3", vocabulary="ltl")


def test_natural_language_through_the_vlm() -> None:
    sk = make_skeleton()
    rows = pick_representatives(sk, "c3", 4)
    red = [str(i) for i, r in enumerate(rows, start=1) if sk.alphabet.features[r][1] > 0]
    blue = [str(i) for i, r in enumerate(rows, start=1) if sk.alphabet.features[r][1] <= 0]
    split = (
        "YES\nCluster: c3\nNumber of sub-clusters: 2\n"
        f"- c3-1: images {', '.join(red)}, criterion: red cube on green\n"
        f"- c3-2: images {', '.join(blue)}, criterion: blue cube on green"
    )
    with ScriptedVLM([split, "F_c3_1"]) as vlm:
        vlm_t = VLMTranslator(base_url=vlm.url, model="m", timeout=5)
        r = steer_skeleton(sk, "put the red cube on the green pad", vocabulary="natural", translator=vlm_t)
    assert r.syntax == "natural" and r.translation.refinement.symbol == "c3"
    assert sorted(r.replay_result.accepted) == list(RED)
    assert "VLM formula: F_c3_1" in r.summary()


# -- steer_policy on a real RestructPolicy -----------------------------------------------------
def _policy(sk: Skeleton) -> RestructPolicy:
    return tiny_policy(sk, state_dim=2, action_dim=2)


def _snapshot(p: RestructPolicy) -> tuple[dict[str, torch.Tensor], str]:
    sd = {k: v.detach().clone() for k, v in p.state_dict().items()}
    return sd, json.dumps(p.config.skeleton, sort_keys=True)


def _unchanged(p: RestructPolicy, snap: tuple[dict[str, torch.Tensor], str]) -> bool:
    sd, cfg = snap
    now = p.state_dict()
    return (
        sd.keys() == now.keys()
        and all(torch.equal(sd[k], now[k]) for k in sd)
        and json.dumps(p.config.skeleton, sort_keys=True) == cfg
    )


def test_steer_policy_same_weights_new_skeleton_and_unsteer() -> None:
    p = _policy(make_skeleton())
    snap = _snapshot(p)
    q = p.steer("F(red_on_green)")
    assert q is not p and _unchanged(p, snap)
    params_p = dict(p.named_parameters())
    for k, v in q.named_parameters():
        assert torch.equal(v, params_p[k]), k  # the controller is bit-identical
    assert q.config.skeleton == q.skeleton.to_json() and q.config.skeleton != p.config.skeleton
    assert q.skeleton.alphabet.symbols == ["c0", "c1", "c2", "c3_1", "c3_2"]
    assert _episodes_in_actions(q.skeleton) == set(RED)
    assert q.unsteer() is p and p.unsteer() is p
    assert p.steer_result is None and q.steer_result.formula_text == "F c3_1"  # what steering computed
    # Not registered as a submodule: the steered policy's state has only its own tensors.
    assert q.state_dict().keys() == p.state_dict().keys()
    obs = {"observation.state": torch.tensor(np.array([[0.0, 0.0]], dtype=np.float32))}
    assert q.select_action(obs).shape == (1, 2)
    # Steering a steered policy composes; unsteer still returns the original.
    r = q.steer("G(c2 -> F c3_1)")
    assert r.unsteer() is p and _unchanged(p, snap)


def test_steer_options_and_keyword_overrides() -> None:
    p = _policy(make_skeleton())
    q = p.steer("F c3", SteerOptions(vocabulary="clusters", replay="none"))
    assert q.steer_result.syntax == "clusters" and q.steer_result.replay_result.pruned_edges == []
    r = p.steer("F c3", SteerOptions(vocabulary="clusters", replay="none"), replay="strict")  # a keyword wins
    assert r.steer_result.replay_result.mode == "strict"
    with pytest.raises(TypeError, match="'syntax' is now 'vocabulary'; the options .* are vocabulary, notation"):
        p.steer("F c3", syntax="clusters")
    with pytest.raises(TypeError, match="unknown steering option 'mode'"):
        steer_skeleton(make_skeleton(), "F c3", mode="strict")
    with pytest.raises(TypeError, match="options must be a SteerOptions"):
        steer_skeleton(make_skeleton(), "F c3", {"replay": "none"})
    with pytest.raises(ValueError, match="junction_threshold must be a positive number"):
        SteerOptions(junction_threshold=-1.0)
    assert SteerOptions(vlm={"base_url": "http://h/v1"}).vlm == VLMConfig(base_url="http://h/v1")


@pytest.mark.parametrize(("preference", "kw", "exc", "match"), ERRORS)
def test_steer_policy_errors_leave_the_policy_unchanged(preference: str, kw: dict, exc: type, match: str) -> None:
    p = _policy(make_skeleton())
    snap = _snapshot(p)
    skeleton_before = _frozen(p.skeleton)
    with pytest.raises(exc, match=match):
        steer_policy(p, preference, **kw)
    assert _unchanged(p, snap) and _frozen(p.skeleton) == skeleton_before
    assert p.unsteer() is p


def test_auto_reads_text_as_natural_language_only_when_a_vlm_is_offered() -> None:
    sk = make_skeleton()
    with pytest.raises(PreferenceError, match="vocabulary='natural'"):
        steer_skeleton(sk, "finish the task")
    with ScriptedVLM(["NO", "F_c3"]) as vlm:
        r = steer_skeleton(sk, "finish the task", vlm={"base_url": vlm.url, "model": "m", "timeout": 5})
        assert r.syntax == "natural" and r.formula_text == "F c3"
        # A formula is still a formula when a VLM is offered: no request is made.
        n = len(vlm.requests)
        assert steer_skeleton(sk, "F c3", vlm={"base_url": vlm.url, "model": "m"}).syntax == "clusters"
        assert len(vlm.requests) == n


def test_unsatisfiable_label_preference_names_the_preference() -> None:
    with pytest.raises(SteeringError, match="steering by 'G !red_on_green & G !blue_on_green'") as e:
        steer_skeleton(make_skeleton(), "G !red_on_green & G !blue_on_green")
    assert len(e.value.rejections) == 5  # every representative trajectory, with where it was rejected


def test_a_formula_ast_is_accepted() -> None:
    from lerobot_restruct.logic import Atom, Eventually

    r = steer_skeleton(make_skeleton(), Eventually(Atom("red_on_green")))
    assert r.syntax == "labels" and sorted(r.replay_result.accepted) == list(RED)
