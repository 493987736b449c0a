"""Fault injection at the command line: every command, given bad input, refuses cleanly.

For each bad input the command must exit non-zero with one paragraph that names the problem and
the fix, print no traceback, and create, change or leave behind no file (the folders involved are
hashed before and after). The commands run in-process through their ``main(argv)`` (imports are
paid once); a few run as real subprocesses to prove "no traceback" end to end.

The checkpoint is a tiny stack_cube-shaped ReStruct policy (hand-made skeleton, untrained weights),
built once for the module.
"""

from __future__ import annotations

import hashlib
import json
import shutil
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path

import pytest
import torch
from command_env import command_env
from policy_helpers import save_checkpoint, stack_cube_skeleton

from lerobot_restruct.envs import get_task
from lerobot_restruct.evaluate import check_policy_fits_task, policy_task_mismatch
from lerobot_restruct.scripts.eval import main as eval_main
from lerobot_restruct.scripts.extract import main as extract_main
from lerobot_restruct.scripts.generate import main as generate_main
from lerobot_restruct.scripts.lerobot_restruct import main as top_main
from lerobot_restruct.scripts.steer import main as steer_main

torch.set_num_threads(1)


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return save_checkpoint(tmp_path_factory.mktemp("ckpt") / "pretrained_model")


@pytest.fixture(scope="module")
def damaged(checkpoint: Path, tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """Copies of the checkpoint with a truncated config.json, and without weights."""
    root = tmp_path_factory.mktemp("damaged")
    truncated = shutil.copytree(checkpoint, root / "truncated")
    text = (truncated / "config.json").read_text()
    (truncated / "config.json").write_text(text[: len(text) // 2])
    no_weights = shutil.copytree(checkpoint, root / "no_weights")
    (no_weights / "model.safetensors").unlink()
    broken = shutil.copytree(checkpoint, root / "broken_skeleton")
    cfg = json.loads((broken / "config.json").read_text())
    cfg["skeleton"]["pmm"]["edges"][0]["target"] = "q9"
    (broken / "config.json").write_text(json.dumps(cfg))
    act = shutil.copytree(checkpoint, root / "act")
    cfg = json.loads((act / "config.json").read_text())
    (act / "config.json").write_text(json.dumps({**cfg, "type": "act"}))
    return {"truncated": truncated, "no_weights": no_weights, "broken_skeleton": broken, "act": act}


@pytest.fixture(scope="module")
def fake_dataset(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A folder that passes extract's up-front checks (meta/info.json); its extraction is never reached."""
    root = tmp_path_factory.mktemp("dataset") / "stack"
    (root / "meta").mkdir(parents=True)
    (root / "meta" / "info.json").write_text(json.dumps({"features": {}}))
    return root


def snapshot(*folders: Path) -> dict[str, str]:
    """Every file and folder under ``folders`` (hidden ones too), with the sha256 of each file."""
    out: dict[str, str] = {}
    for folder in folders:
        for p in sorted(folder.rglob("*")):
            out[str(p)] = hashlib.sha256(p.read_bytes()).hexdigest() if p.is_file() else "dir"
    return out


def call(main: Callable[[list[str]], int], argv: list[str], capsys: pytest.CaptureFixture) -> tuple[int, str]:
    """Run a command in-process: its exit status (argparse's SystemExit included) and its stderr."""
    try:
        rc = main(argv)
    except SystemExit as e:
        rc = e.code if isinstance(e.code, int) else 1
    return rc, capsys.readouterr().err


def assert_refused(rc: int, err: str, *needles: str) -> None:
    """Non-zero exit, one paragraph (no blank line), no traceback, naming the problem and the fix."""
    assert rc != 0, err
    assert "Traceback" not in err, err
    text = err.strip()
    assert text and "\n\n" not in text, err
    for needle in needles:
        assert needle in text, f"{needle!r} not in {text!r}"


# -- eval ---------------------------------------------------------------------------------------------
EVAL_CASES = [
    # (extra argv, what the message must name)
    (["--episodes=0"], ["--episodes", "must be >= 1"]),
    (["--policy.attention_commit=maybe"], ["--policy.attention_commit", "expected true or false"]),
    (["--policy.clamp_items=0"], ["--policy.clamp_items", "must be >= 1"]),
    (["--policy.clamp_items=some"], ["--policy.clamp_items"]),
    (["--episodes=-1"], ["--episodes", "must be >= 1"]),
    (["--batch_size=0"], ["--batch_size", "must be >= 1"]),
    (["--seeds="], ["--seeds is empty", "e.g. --seeds=0,1,2"]),
    (["--seeds=-3"], ["seeds must be >= 0", "non-negative"]),
    (["--seeds=0,0,0"], ["seed(s) [0] given more than once", "give each seed once"]),
    (["--seeds=a,b"], ["--seeds must be comma-separated integers"]),
    (["--device=cuda:7"] if torch.cuda.is_available() else ["--device=cuda"], ["--device=cuda", "use"]),
    (["--device=tpu"], ["--device='tpu'", "use cpu"]),
    (["--preference="], ["--preference is empty", "leave it out for a base evaluation", "phi1: F(red_on_green)"]),
    (["--preference=phi9"], ["'phi9' is not a named preference of stack_cube", "phi1:", "phi3:"]),
    (["--preference=F_red_on_green & G(!green_on_red)"], ["two syntaxes are mixed", "as 'F red_on_green'"]),
    (["--preference=" + " & ".join(["red_on_green"] * 1000)], ["too many terms: 1000 joined by '&'", "split it"]),
    (["--output=/proc/restruct-no-such/out.json"], ["--output", "cannot write in /proc", "choose a writable place"]),
    (["--task=no_such_task"], ["unknown task 'no_such_task'; valid tasks: ['avoid_strip'"]),
]


@pytest.mark.parametrize(("extra", "needles"), EVAL_CASES, ids=[c[0][0][:40] for c in EVAL_CASES])
def test_eval_refuses_bad_input(checkpoint: Path, tmp_path: Path, capsys: pytest.CaptureFixture,
                                monkeypatch: pytest.MonkeyPatch, extra: list[str], needles: list[str]) -> None:
    import lerobot_restruct.evaluate as ev

    monkeypatch.setattr(ev, "rollout", _must_not_run("the evaluation"))
    monkeypatch.chdir(tmp_path)
    before = snapshot(tmp_path, checkpoint)
    argv = [f"--policy.path={checkpoint}", "--task=stack_cube", "--episodes=1", "--seeds=0", "--batch_size=1",
            f"--output={tmp_path / 'out' / 'result.json'}", *extra]
    rc, err = call(eval_main, argv, capsys)
    assert_refused(rc, err, *needles)
    assert len(err) < 2000  # a 15 KB formula is not echoed back
    assert snapshot(tmp_path, checkpoint) == before


def _must_not_run(what: str) -> Callable[..., None]:
    def fail(*args: object, **kwargs: object) -> None:
        raise AssertionError(f"{what} ran although the input was bad")

    return fail


@pytest.mark.parametrize(
    ("task", "needles"),
    [
        # same shapes as stack_cube: only the skeleton's labels tell
        ("skill_chain", ["does not fit the task skill_chain", "grounding labels ['green_on_red', 'near_red', "
                         "'red_on_green'] are not labels of skill_chain", "evaluate it on stack_cube"]),
        ("peg_insert", ["observation.state has shape (7,) in the policy but (9,) in peg_insert",
                        "observation.environment_state has shape (6,) in the policy but (13,)",
                        "action has shape (4,) but peg_insert's has (5,)", "evaluate it on stack_cube"]),
    ],
)
def test_eval_refuses_a_policy_of_another_task_before_the_first_step(
    checkpoint: Path, tmp_path: Path, capsys: pytest.CaptureFixture, monkeypatch: pytest.MonkeyPatch,
    task: str, needles: list[str],
) -> None:
    import lerobot_restruct.evaluate as ev

    monkeypatch.setattr(ev, "rollout", _must_not_run("the rollout"))
    before = snapshot(tmp_path, checkpoint)
    rc, err = call(eval_main, [f"--policy.path={checkpoint}", f"--task={task}", "--preference=phi1", "--episodes=1",
                               "--seeds=0", f"--output={tmp_path / 'r.json'}"], capsys)
    assert_refused(rc, err, *needles)
    assert snapshot(tmp_path, checkpoint) == before


def test_the_task_check_is_one_function_on_a_config(checkpoint: Path) -> None:
    from lerobot.configs import PreTrainedConfig

    cfg = PreTrainedConfig.from_pretrained(checkpoint)
    assert policy_task_mismatch(cfg, "stack_cube") == []
    check_policy_fits_task(cfg, get_task("stack_cube"))  # fits: no error
    assert len(policy_task_mismatch(cfg, "peg_insert")) == 4
    with pytest.raises(ValueError, match="grounding labels"):
        check_policy_fits_task(cfg, "skill_chain")


@pytest.mark.parametrize(
    ("which", "needles"),
    [
        ("truncated", ["config.json is not valid JSON", "truncated", "copy or save it again"]),
        ("no_weights", ["has no model.safetensors", "copy or save it again"]),
        ("missing", ["no such folder", "pretrained_model folder"]),
        ("hub_offline", ["no such folder", "HF_HUB_OFFLINE is set"]),
        ("file", ["is a file", "checkpoint folder"]),
    ],
)
def test_eval_and_steer_refuse_a_bad_checkpoint(damaged: dict[str, Path], tmp_path: Path,
                                                capsys: pytest.CaptureFixture, monkeypatch: pytest.MonkeyPatch,
                                                which: str, needles: list[str]) -> None:
    monkeypatch.setenv("HF_HUB_OFFLINE", "1")
    (tmp_path / "a_file").write_text("x")
    path = {"missing": str(tmp_path / "nope" / "pretrained_model"), "hub_offline": "someone/no-such-policy",
            "file": str(tmp_path / "a_file")}.get(which) or str(damaged.get(which))
    before = snapshot(tmp_path, *damaged.values())
    if which == "truncated":
        needles = [str(damaged["truncated"] / "config.json"), *needles]  # which file
    rc, err = call(eval_main, [f"--policy.path={path}", "--task=stack_cube", "--episodes=1", "--seeds=0"], capsys)
    assert_refused(rc, err, *needles)
    rc, err = call(steer_main, [f"--policy.path={path}", "--preference=F red_on_green",
                                f"--output_dir={tmp_path / 'steered'}"], capsys)
    assert_refused(rc, err, *needles)
    assert snapshot(tmp_path, *damaged.values()) == before


def test_eval_refuses_a_broken_skeleton_and_steer_a_checkpoint_of_another_type(
    damaged: dict[str, Path], tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    before = snapshot(tmp_path, *damaged.values())
    rc, err = call(eval_main, [f"--policy.path={damaged['broken_skeleton']}", "--task=stack_cube", "--episodes=1",
                               "--seeds=0"], capsys)
    assert_refused(rc, err, str(damaged["broken_skeleton"]), "dangling target state 'q9'")
    rc, err = call(steer_main, [f"--policy.path={damaged['act']}", "--preference=F red_on_green",
                                f"--output_dir={tmp_path / 'o'}"], capsys)
    assert_refused(rc, err, "is a 'act' checkpoint, which has no skeleton to steer", "--policy.type=restruct")
    assert snapshot(tmp_path, *damaged.values()) == before


def test_eval_reports_a_hub_id_the_hub_cannot_give(tmp_path: Path, capsys: pytest.CaptureFixture,
                                                    monkeypatch: pytest.MonkeyPatch) -> None:
    from lerobot.configs import PreTrainedConfig

    def unreachable(*args: object, **kwargs: object) -> None:
        raise OSError("We couldn't connect to 'https://huggingface.co'\nmore lines")

    monkeypatch.delenv("HF_HUB_OFFLINE", raising=False)
    monkeypatch.setattr(PreTrainedConfig, "from_pretrained", unreachable)
    monkeypatch.chdir(tmp_path)
    rc, err = call(eval_main, ["--policy.path=someone/no-such-policy", "--task=stack_cube", "--seeds=0"], capsys)
    assert_refused(rc, err, "someone/no-such-policy is not a local folder, and the hub could not give it",
                   "couldn't connect", "check the repo id and the network")
    assert "more lines" not in err and list(tmp_path.iterdir()) == []


def test_eval_never_overwrites_its_output(checkpoint: Path, tmp_path: Path, capsys: pytest.CaptureFixture,
                                          monkeypatch: pytest.MonkeyPatch) -> None:
    import lerobot_restruct.evaluate as ev

    monkeypatch.setattr(ev, "rollout", _must_not_run("the evaluation"))
    existing = tmp_path / "base.json"
    existing.write_text('{"mine": true}')
    (tmp_path / "a_folder").mkdir()
    (tmp_path / "a_file").write_text("x")
    before = snapshot(tmp_path)
    for output, needles in ((existing, ["already exists and would be overwritten", "choose a new path"]),
                            (tmp_path / "a_folder", ["is a folder", "give the path of a new file"]),
                            (tmp_path / "a_file" / "r.json", ["is a file, not a folder"])):
        rc, err = call(eval_main, [f"--policy.path={checkpoint}", "--task=stack_cube", f"--output={output}"], capsys)
        assert_refused(rc, err, "--output", *needles)
        rc, err = call(eval_main, [f"--policy.path={checkpoint}", "--task=stack_cube", f"--strip={output}"], capsys)
        assert_refused(rc, err, "--strip")
    assert snapshot(tmp_path) == before


def test_eval_writes_a_new_output_and_accepts_env_type(checkpoint: Path, tmp_path: Path,
                                                       capsys: pytest.CaptureFixture) -> None:
    # the happy path still works (one short episode), with lerobot-eval's spelling of the task flag
    out = tmp_path / "new" / "r.json"
    rc = eval_main([f"--policy.path={checkpoint}", "--env.type=stack_cube", "--episodes=1", "--seeds=0",
                    "--batch_size=1", f"--output={out}"])
    assert rc == 0, capsys.readouterr().err
    assert json.loads(out.read_text())["episodes"] == 1
    assert json.loads(out.read_text())["overrides"] == {}
    assert sorted(p.name for p in out.parent.iterdir()) == ["r.json"]  # no temporary file left
    # an inference-time option set on the loaded checkpoint is recorded; the checkpoint is not changed
    before = (checkpoint / "config.json").read_text()
    out = tmp_path / "commit.json"
    rc = eval_main([f"--policy.path={checkpoint}", "--task=stack_cube", "--episodes=1", "--seeds=0",
                    "--batch_size=1", f"--output={out}", "--policy.attention_commit=true", "--policy.clamp_items=16"])
    assert rc == 0, capsys.readouterr().err
    assert json.loads(out.read_text())["overrides"] == {"attention_commit": True, "clamp_items": 16}
    out = tmp_path / "whole.json"
    rc = eval_main([f"--policy.path={checkpoint}", "--task=stack_cube", "--episodes=1", "--seeds=0",
                    "--batch_size=1", f"--output={out}", "--policy.clamp_items=none"])
    assert rc == 0, capsys.readouterr().err
    assert json.loads(out.read_text())["overrides"] == {"clamp_items": None}
    assert (checkpoint / "config.json").read_text() == before


# -- steer --------------------------------------------------------------------------------------------
STEER_CASES = [
    (["--max_refinements", "-5"], ["--max_refinements", "must be >= 0, got -5"]),
    (["--threshold=0"], ["--threshold", "must be in (0.0, 1.0]"]),
    (["--threshold=nan"], ["--threshold", "must be in"]),
    (["--vlm.timeout=0"], ["--vlm.timeout", "must be in (0.0"]),
    (["--vlm.max_retries=-1"], ["--vlm.max_retries", "must be >= 0"]),
    (["--vlm.refinement_rounds=0"], ["--vlm.refinement_rounds", "must be >= 1"]),
    (["--preference="], ["--preference is empty", "give a formula"]),
    (["--preference=phi9", "--task=stack_cube"], ["phi9 is not a named preference of stack_cube",
                                                  "phi1: F(red_on_green) & G(!green_on_red)"]),
    (["--preference=phi9", "--env.type=stack_cube"], ["phi9 is not a named preference of stack_cube"]),
    (["--preference=phi1"], ["looks like a named preference", "add --task=TASK"]),
    (["--task=stack the cubes", "--preference=phi1"], ["is not a task of the suite", "--task_description"]),
    (["--output_dir=/proc/restruct-no-such/o"], ["--output_dir", "cannot write in /proc"]),
]


@pytest.mark.parametrize(("extra", "needles"), STEER_CASES, ids=[" ".join(c[0])[:40] for c in STEER_CASES])
def test_steer_refuses_bad_input(checkpoint: Path, tmp_path: Path, capsys: pytest.CaptureFixture,
                                 monkeypatch: pytest.MonkeyPatch, extra: list[str], needles: list[str]) -> None:
    import lerobot_restruct.steering.pipeline as pipeline

    monkeypatch.setattr(pipeline, "steer_policy_with_result", _must_not_run("steering"))
    before = snapshot(tmp_path, checkpoint)
    argv = [f"--policy.path={checkpoint}", "--preference=F red_on_green", f"--output_dir={tmp_path / 'o'}", *extra]
    rc, err = call(steer_main, argv, capsys)
    assert_refused(rc, err, *needles)
    assert snapshot(tmp_path, checkpoint) == before


def test_steer_refuses_an_output_that_is_a_file(checkpoint: Path, tmp_path: Path,
                                                capsys: pytest.CaptureFixture) -> None:
    (tmp_path / "o").write_text("mine")
    before = snapshot(tmp_path)
    rc, err = call(steer_main, [f"--policy.path={checkpoint}", "--preference=F red_on_green",
                                f"--output_dir={tmp_path / 'o'}"], capsys)
    assert_refused(rc, err, "--output_dir", "is a file", "choose a new folder")
    assert snapshot(tmp_path) == before


def test_a_killed_steer_leaves_a_temp_folder_the_next_run_removes(checkpoint: Path, tmp_path: Path,
                                                                  capsys: pytest.CaptureFixture) -> None:
    stale = tmp_path / f".o.tmp-{_dead_pid()}"
    (stale / "partial").mkdir(parents=True)
    live = tmp_path / ".o.tmp-1"  # PID 1 is alive: maybe another run writing right now
    live.mkdir()
    rc = steer_main([f"--policy.path={checkpoint}", "--preference=F red_on_green", f"--output_dir={tmp_path / 'o'}",
                     "--no_pictures"])
    assert rc == 0, capsys.readouterr().err
    assert sorted(p.name for p in tmp_path.iterdir()) == [".o.tmp-1", "o"]


# -- extract ------------------------------------------------------------------------------------------
def test_extract_refuses_bad_input_before_extracting(fake_dataset: Path, tmp_path: Path,
                                                     capsys: pytest.CaptureFixture,
                                                     monkeypatch: pytest.MonkeyPatch) -> None:
    import lerobot_restruct.skeleton.extract.dataset as dataset

    monkeypatch.setattr(dataset, "extract_from_dataset", _must_not_run("the extraction"))
    existing = tmp_path / "skeleton.json"
    existing.write_text("{}")
    (tmp_path / "a_folder").mkdir()
    broken = tmp_path / "broken"
    (broken / "meta").mkdir(parents=True)
    (broken / "meta" / "info.json").write_text('{"features": {"observation.st')
    root = f"--dataset.root={fake_dataset}"
    new = f"--output={tmp_path / 'new.json'}"
    cases = [
        ([root, f"--output={existing}"], ["already exists and would be overwritten", "choose a new path"]),
        ([root, f"--output={tmp_path / 'a_folder'}"], ["is a folder", "give the path of a new file"]),
        ([root, f"--output={tmp_path / 'no' / 'sk.json'}"], ["the folder", "does not exist", "create it first"]),
        ([root, "--output=/proc/sk.json"], ["cannot write in /proc"]),
        ([root, new, f"--picture={existing}"], ["--picture", "already exists"]),
        ([root, new, "--episodes=0,x"], ["--episodes must be comma-separated episode indices"]),
        ([root, new, "--episodes=1,1"], ["distinct episode indices"]),
        ([root, new, "--episodes=-2"], ["distinct episode indices >= 0"]),
        ([root, new, "--seed=-1"], ["--seed", "must be >= 0"]),
        ([f"--dataset.root={tmp_path / 'nope'}", new], ["no such folder", "lerobot-restruct generate"]),
        ([f"--dataset.root={tmp_path}", new], ["is not a LeRobotDataset (no meta/info.json)"]),
        ([f"--dataset.root={broken}", new], [str(broken / "meta" / "info.json"), "not valid JSON", "again"]),
    ]
    before = snapshot(tmp_path, fake_dataset)
    for argv, needles in cases:
        rc, err = call(extract_main, argv, capsys)
        assert_refused(rc, err, *needles)
    assert snapshot(tmp_path, fake_dataset) == before


def test_skeleton_save_into_a_folder_leaves_no_tmp(tmp_path: Path) -> None:
    (tmp_path / "sk.json").mkdir()
    with pytest.raises(OSError):
        stack_cube_skeleton().save(tmp_path / "sk.json")
    assert [p.name for p in tmp_path.iterdir()] == ["sk.json"] and not any((tmp_path / "sk.json").iterdir())


# -- generate -----------------------------------------------------------------------------------------
GENERATE_CASES = [
    (["--episodes", "0"], ["--episodes", "must be >= 1"]),
    (["--episodes", "2", "--seed", "-1"], ["--seed", "must be >= 0"]),
    (["--episodes", "2", "--noise", "-0.5"], ["--noise", "must be in [0.0"]),
    (["--episodes", "2", "--image-size", "0", "96"], ["--image-size", "must be >= 8"]),
    (["--episodes", "2", "--modes", "purple"], ["no mode(s) ['purple']", "valid modes"]),
]


@pytest.mark.parametrize(("extra", "needles"), GENERATE_CASES, ids=[" ".join(c[0]) for c in GENERATE_CASES])
def test_generate_refuses_bad_input(tmp_path: Path, capsys: pytest.CaptureFixture, extra: list[str],
                                    needles: list[str]) -> None:
    before = snapshot(tmp_path)
    rc, err = call(generate_main, ["--task", "stack_cube", "--root", str(tmp_path / "data"), *extra], capsys)
    assert_refused(rc, err, *needles)
    assert snapshot(tmp_path) == before


def test_generate_refuses_an_unusable_root(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    (tmp_path / "taken").mkdir()
    (tmp_path / "taken" / "mine").write_text("x")
    (tmp_path / "a_file").write_text("x")
    before = snapshot(tmp_path)
    for root, needles in ((tmp_path / "taken", ["already exists and is not empty"]),
                          (tmp_path / "a_file", ["is a file"]),
                          (tmp_path / "a_file" / "data", ["is a file, not a folder"]),
                          (Path("/proc/restruct-data"), ["cannot write in /proc"])):
        rc, err = call(generate_main, ["--task", "stack_cube", "--episodes", "1", "--root", str(root)], capsys)
        assert_refused(rc, err, "--root", *needles)
    assert snapshot(tmp_path) == before


def _dead_pid() -> int:
    """The PID of a process that has exited (what a killed run leaves in its temporary folder's name)."""
    proc = subprocess.Popen([sys.executable, "-c", "pass"])
    proc.wait()
    return proc.pid


def test_a_killed_generate_leaves_a_temp_folder_the_next_run_removes(tmp_path: Path) -> None:
    from lerobot_restruct.envs.generate import generate_dataset

    stale = tmp_path / f".data.tmp-{_dead_pid()}"
    (stale / "meta").mkdir(parents=True)
    (stale / "meta" / "info.json").write_text("{}")  # what a run killed mid-write leaves
    live = tmp_path / ".data.tmp-1"  # PID 1 is alive: not ours to remove
    live.mkdir()
    other = tmp_path / ".other.tmp-99999999"  # another dataset's: not ours either
    other.mkdir()
    generate_dataset("seq_push", 1, tmp_path / "data", seed=0, progress=False)
    assert sorted(p.name for p in tmp_path.iterdir()) == [".data.tmp-1", ".other.tmp-99999999", "data"]


# -- the top-level command, end to end (real processes) ------------------------------------------------
def test_top_level_dispatch_refuses_unknown_commands(capsys: pytest.CaptureFixture) -> None:
    rc, err = call(top_main, ["evaluate"], capsys)
    assert_refused(rc, err, "unknown command 'evaluate'", "did you mean 'eval'?", "lerobot-restruct --help")


def test_top_level_passes_refusals_on_and_turns_ctrl_c_into_a_message(
    checkpoint: Path, tmp_path: Path, capsys: pytest.CaptureFixture, monkeypatch: pytest.MonkeyPatch
) -> None:
    before = snapshot(tmp_path)
    rc, err = call(top_main, ["eval", f"--policy.path={checkpoint}", "--task=stack_cube", "--seeds=1,1"], capsys)
    assert rc == 2
    assert_refused(rc, err, "seed(s) [1] given more than once")
    import lerobot_restruct.scripts.eval as ev

    def interrupted(argv: list[str]) -> int:
        raise KeyboardInterrupt

    monkeypatch.setattr(ev, "main", interrupted)
    rc, err = call(top_main, ["eval", "--task=stack_cube"], capsys)
    assert rc == 130
    assert_refused(rc, err, "lerobot-restruct eval: interrupted; no output was kept")
    assert snapshot(tmp_path) == before


def _start(args: list[str], cwd: Path) -> subprocess.Popen[str]:
    exe = Path(sys.executable).with_name("lerobot-restruct")
    return subprocess.Popen([str(exe), *args], cwd=cwd, env=command_env(), stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)


def test_no_traceback_end_to_end(checkpoint: Path, fake_dataset: Path, tmp_path: Path) -> None:
    existing = tmp_path / "sk.json"
    existing.write_text("{}")
    before = snapshot(tmp_path, checkpoint, fake_dataset)
    cases = [
        (["eval", f"--policy.path={checkpoint}", "--task=peg_insert", "--episodes=1", "--seeds=0",
          f"--output={tmp_path / 'r.json'}"], "does not fit the task peg_insert"),
        (["extract", f"--dataset.root={fake_dataset}", f"--output={existing}"], "already exists"),
        (["steer", f"--policy.path={tmp_path / 'nope'}", "--preference=phi1", "--task=stack_cube",
          f"--output_dir={tmp_path / 'o'}"], "no such folder"),
    ]
    # Side by side: each process pays the torch/LeRobot import (~13 s of CPU) on its own.
    procs = [(_start(args, tmp_path), needle) for args, needle in cases]
    for proc, needle in procs:
        out, err = proc.communicate(timeout=300)
        assert_refused(proc.returncode, err, needle)
        assert "Traceback" not in out
    assert snapshot(tmp_path, checkpoint, fake_dataset) == before
