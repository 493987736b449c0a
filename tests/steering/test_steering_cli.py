"""``lerobot-restruct steer`` end to end on a saved checkpoint (real processors, real pictures)."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest
import torch
from _steering_skeleton import RED, make_skeleton
from lerobot.configs import PreTrainedConfig
from lerobot.processor import PolicyProcessorPipeline
from policy_helpers import save_tiny_checkpoint

from lerobot_restruct.modeling_restruct import RestructPolicy
from lerobot_restruct.scripts.steer import build_parser, main, resolve_named_preference

torch.set_num_threads(1)


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A pretrained_model folder as lerobot-train writes it: config, weights, processor pipelines."""
    out = tmp_path_factory.mktemp("ckpt") / "pretrained_model"
    return save_tiny_checkpoint(out, make_skeleton(), state_dim=2, action_dim=2)


def test_steer_writes_a_loadable_checkpoint(checkpoint: Path, tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    out = tmp_path / "steered"
    rc = main([f"--policy.path={checkpoint}", "--preference=F(red_on_green)", f"--output_dir={out}"])
    text = capsys.readouterr().out
    assert rc == 0, text
    for needle in ("DFA: 2 states", "product: 5 states", "2 accepted, 3 rejected", "rejected: episode 2",
                   "pruned edges: 4", "pruned: q", "red_on_green -> c3_1"):
        assert needle in text
    for name in ("config.json", "model.safetensors", "policy_preprocessor.json", "policy_postprocessor.json",
                 "steering.json", "base_skeleton.png", "refined_skeleton.png", "dfa.png", "steered_skeleton.png"):
        assert (out / name).is_file(), name
    assert (out / "base_skeleton.png").read_bytes()[:4] == b"\x89PNG"
    # LeRobot's own loaders read it like any other checkpoint (what lerobot-eval does).
    cfg = PreTrainedConfig.from_pretrained(out)
    assert cfg.type == "restruct"
    PolicyProcessorPipeline.from_pretrained(out, config_filename="policy_preprocessor.json")
    base, steered = RestructPolicy.from_pretrained(checkpoint), RestructPolicy.from_pretrained(out)
    for k, v in base.state_dict().items():
        assert torch.equal(v, steered.state_dict()[k]), k
    assert {i.episode for _, i in steered.skeleton.pmm.iter_action_items()} == set(RED)
    record = json.loads((out / "steering.json").read_text())
    assert record["formula"] == "F c3_1" and record["syntax"] == "labels"
    assert not list(tmp_path.glob(".steered.tmp-*"))


def test_without_replay_and_cluster_syntax(checkpoint: Path, tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    out = tmp_path / "o"
    out.mkdir()  # an existing empty folder is fine
    # --syntax is the old name of --vocabulary: still accepted, with a one-line note
    rc = main([f"--policy.path={checkpoint}", "--preference=G_not_c0_or_F_c3", "--syntax", "clusters",
               "--replay", "none", f"--output_dir={out}", "--no_pictures"])
    captured = capsys.readouterr()
    assert rc == 0 and "pruned edges: 0" in captured.out
    assert "note: --syntax is deprecated; it is now --vocabulary" in captured.err
    assert (out / "config.json").is_file() and not (out / "dfa.png").exists()


@pytest.mark.parametrize(
    ("preference", "extra", "message"),
    [
        ("F (c3 &", [], "not a valid LTLf formula"),
        ("F yellow_on_green", [], "no cluster can ground"),
        ("G !c3", [], "no representative trajectory satisfies"),
        ("put red first", ["--vocabulary", "natural", "--vlm.base_url=http://127.0.0.1:9/v1", "--vlm.model=m",
                           "--vlm.max_retries=0", "--vlm.timeout=2"], "cannot reach"),
    ],
)
def test_errors_write_nothing(checkpoint: Path, tmp_path: Path, capsys: pytest.CaptureFixture,
                              preference: str, extra: list[str], message: str) -> None:
    before = sorted(p.name for p in checkpoint.iterdir())
    out = tmp_path / "steered"
    rc = main([f"--policy.path={checkpoint}", f"--preference={preference}", f"--output_dir={out}", *extra])
    assert rc == 1 and message in capsys.readouterr().err
    assert not out.exists() and list(tmp_path.iterdir()) == []
    assert sorted(p.name for p in checkpoint.iterdir()) == before


def test_refuses_a_non_empty_output_dir(checkpoint: Path, tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    out = tmp_path / "taken"
    out.mkdir()
    (out / "keep.txt").write_text("mine")
    rc = main([f"--policy.path={checkpoint}", "--preference=F c3", f"--output_dir={out}"])
    assert rc == 2 and "not empty" in capsys.readouterr().err
    assert [p.name for p in out.iterdir()] == ["keep.txt"]


def test_missing_checkpoint_and_help(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    rc = main([f"--policy.path={tmp_path / 'nope'}", "--preference=F c3", f"--output_dir={tmp_path / 'o'}"])
    assert rc == 2 and "no such folder" in capsys.readouterr().err
    with pytest.raises(SystemExit) as e:
        main(["--help"])
    assert e.value.code == 0 and "examples:" in capsys.readouterr().out
    shutil.rmtree(tmp_path / "o", ignore_errors=True)


def test_top_level_dispatch(capsys: pytest.CaptureFixture) -> None:
    from lerobot_restruct.scripts.lerobot_restruct import main as top

    with pytest.raises(SystemExit) as e:
        top(["steer", "--help"])
    assert e.value.code == 0 and "--policy.path" in capsys.readouterr().out


def test_a_failure_while_saving_leaves_nothing(checkpoint: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                               capsys: pytest.CaptureFixture) -> None:
    import lerobot_restruct.scripts.steer as cli

    def broken(result, out):  # e.g. a full disk while the pictures are written
        (out / "base_skeleton.png").write_bytes(b"partial")
        raise OSError("No space left on device")

    monkeypatch.setattr(cli, "write_pictures", broken)
    out = tmp_path / "steered"
    rc = main([f"--policy.path={checkpoint}", "--preference=F c3", f"--output_dir={out}"])
    assert rc == 1 and "No space left" in capsys.readouterr().err
    assert list(tmp_path.iterdir()) == []  # neither the output folder nor the temporary one


def test_a_named_preference_of_a_suite_task(checkpoint: Path, tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    args = build_parser().parse_args(["--policy.path=P", "--env.type=seq_push", "--preference=phi2", "--output_dir=O"])
    resolve_named_preference(args)
    assert args.preference == "(!at_target_a U at_target_b) & F(at_target_a)" and args.vocabulary == "labels"
    # This checkpoint's skeleton is not stack_cube's: the name resolves, then grounding names the missing label.
    rc = main([f"--policy.path={checkpoint}", "--env.type=stack_cube", "--preference=phi1",
               f"--output_dir={tmp_path / 'phi1'}"])
    captured = capsys.readouterr()
    assert "named preference: F(red_on_green) & G(!green_on_red)" in captured.out
    assert rc == 1 and "green_on_red" in captured.err and "not a task label" in captured.err
    rc = main([f"--policy.path={checkpoint}", "--env.type=stack_cubes", "--preference=phi1",
               f"--output_dir={tmp_path / 'x'}"])
    assert rc == 1 and "not a task of the suite" in capsys.readouterr().err
    assert list(tmp_path.iterdir()) == []


def test_task_names_the_suite_task_as_in_eval(checkpoint: Path, tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    # --task means the env task in every command: phi1 is stack_cube's named preference, not a proposition.
    rc = main([f"--policy.path={checkpoint}", "--task=stack_cube", "--preference=phi1",
               f"--output_dir={tmp_path / 'phi1'}"])
    captured = capsys.readouterr()
    assert "stack_cube's named preference: F(red_on_green) & G(!green_on_red)" in captured.out
    assert rc == 1 and "'phi1'" not in captured.err
    # the VLM's task text has its own flag; without it the VLM gets the task's description
    from lerobot_restruct.envs import get_task
    from lerobot_restruct.scripts.steer import steer_options_from_args

    vlm = ["--vlm.base_url=http://127.0.0.1:9/v1", "--vlm.model=m"]
    args = build_parser().parse_args(["--policy.path=P", "--preference=p", "--output_dir=O", "--task=stack_cube", *vlm])
    assert steer_options_from_args(args).vlm.task == get_task("stack_cube").description
    args = build_parser().parse_args(["--policy.path=P", "--preference=p", "--output_dir=O",
                                      "--task_description=stack the cubes", *vlm])
    assert args.env_type is None and steer_options_from_args(args).vlm.task == "stack the cubes"
    assert steer_options_from_args(args).vlm.refinement_rounds == 1  # the paper's single refinement query
    args = build_parser().parse_args(["--policy.path=P", "--preference=p", "--output_dir=O", *vlm,
                                      "--vlm.refinement_rounds=4", "--vlm.images_per_cluster=7"])
    given = steer_options_from_args(args).vlm
    assert (given.refinement_rounds, given.images_per_cluster) == (4, 7)
    # without an endpoint and with a formula vocabulary no VLM settings are made
    args = build_parser().parse_args(["--policy.path=P", "--preference=p", "--output_dir=O", "--vocabulary=labels"])
    assert steer_options_from_args(args).vlm is None
    assert list(tmp_path.iterdir()) == []


def test_junction_threshold_flag_reaches_compositional_replay(monkeypatch: pytest.MonkeyPatch) -> None:
    import lerobot_restruct.steering.pipeline as pipeline

    parse = build_parser().parse_args
    base = ["--policy.path=x", "--preference=F c1", "--output_dir=y"]
    assert parse(base).junction_threshold is None  # the checkpoint's value then applies
    assert parse([*base, "--junction_threshold=inf"]).junction_threshold == float("inf")
    with pytest.raises(SystemExit):
        parse([*base, "--junction_threshold=0"])
    seen: dict = {}

    def fake(policy, preference, options):  # records what steer would get, then stops the command
        seen.update(vars(options))
        raise KeyboardInterrupt

    monkeypatch.setattr(pipeline, "steer_policy_with_result", fake)
    monkeypatch.setattr(RestructPolicy, "from_pretrained", classmethod(lambda cls, path: object()))
    from lerobot_restruct.scripts import steer as cli

    monkeypatch.setattr(cli, "_check_restruct", lambda src: None)
    monkeypatch.setattr(cli, "_check_output_dir", lambda out: None)
    monkeypatch.setattr(cli, "check_checkpoint", lambda *a, **k: None, raising=False)
    with pytest.raises(KeyboardInterrupt):
        cli.run(parse([*base, "--junction_threshold=2.5", "--replay=compositional"]))
    assert seen["junction_threshold"] == 2.5 and seen["replay"] == "compositional"
