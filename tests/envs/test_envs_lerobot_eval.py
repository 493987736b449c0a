"""The real ``lerobot-eval`` CLI runs a task of the suite (in a subprocess, as a user would).

The policy is the test-only plugin in ``tests/envs/eval_plugin`` (``--policy.type=scripted_expert``), found by
LeRobot's own plugin discovery through ``PYTHONPATH``; it drives the stack_cube expert from observations.
A restruct checkpoint made for stack_cube (``policy_helpers.save_checkpoint``) is refused on another task before
the first step, with the same message as ``lerobot-restruct eval``, and still runs on stack_cube.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
from command_env import command_env
from policy_helpers import save_checkpoint  # the tiny stack_cube-shaped restruct checkpoint

PLUGIN_DIR = Path(__file__).parent / "eval_plugin"


@pytest.mark.slow
@pytest.mark.gl  # lerobot-eval records a video of the rollout
@pytest.mark.parametrize("mode", ["green_on_red"])
def test_lerobot_eval_runs_stack_cube_with_a_scripted_policy(tmp_path: Path, mode: str) -> None:
    exe = Path(sys.executable).with_name("lerobot-eval")
    assert exe.exists(), f"lerobot-eval not installed next to {sys.executable}"
    env = command_env(PYTHONPATH=os.pathsep.join([str(PLUGIN_DIR), os.environ.get("PYTHONPATH", "")]))
    out_dir = tmp_path / "eval"
    cmd = [
        str(exe),
        "--policy.type=scripted_expert",
        "--policy.device=cpu",
        f"--policy.mode={mode}",
        "--env.type=stack_cube",
        "--eval.n_episodes=2",
        "--eval.batch_size=2",
        f"--output_dir={out_dir}",
    ]
    proc = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-4000:]
    info = json.loads((out_dir / "eval_info.json").read_text())
    assert info["overall"]["n_episodes"] == 2
    assert info["overall"]["pc_success"] == 100.0, info["overall"]
    # Videos come from the env's render(): one per episode.
    assert len(list((out_dir / "videos").rglob("*.mp4"))) == 2


def _lerobot_eval(args: list[str]) -> subprocess.CompletedProcess:
    exe = Path(sys.executable).with_name("lerobot-eval")
    return subprocess.run([str(exe), "--policy.device=cpu", "--eval.n_episodes=1", "--eval.batch_size=1", *args],
                          env=command_env(), capture_output=True, text=True, timeout=600)


@pytest.fixture(scope="module")
def stack_cube_checkpoint(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return save_checkpoint(tmp_path_factory.mktemp("ckpt") / "pretrained_model")


@pytest.mark.slow
@pytest.mark.parametrize(
    ("task", "needles"),
    [
        # same shapes as stack_cube: only the skeleton's grounding labels tell (it used to run without a word)
        ("skill_chain", ["grounding labels ['green_on_red', 'near_red', 'red_on_green'] are not labels of "
                         "skill_chain"]),
        # other shapes: it used to end in a SkeletonError traceback from the policy's __init__
        ("peg_insert", ["observation.state has shape (7,) in the policy but (9,) in peg_insert",
                        "the policy's action has shape (4,) but peg_insert's has (5,)"]),
    ],
)
def test_lerobot_eval_refuses_a_restruct_checkpoint_of_another_task(
    stack_cube_checkpoint: Path, tmp_path: Path, task: str, needles: list[str]
) -> None:
    out_dir = tmp_path / "eval"
    proc = _lerobot_eval([f"--policy.path={stack_cube_checkpoint}", f"--env.type={task}", f"--output_dir={out_dir}"])
    assert proc.returncode != 0
    err = proc.stderr
    for needle in [f"lerobot-eval --env.type={task}: the policy does not fit the task {task}", *needles,
                   "evaluate it on stack_cube", f"or train a policy on {task}'s demonstrations"]:
        assert needle in err, err[-3000:]
    assert "Traceback" not in err + proc.stdout, err[-3000:]
    assert "Running rollout" not in err, "refused only after stepping"
    assert not out_dir.exists()  # nothing written


@pytest.mark.slow
@pytest.mark.gl  # lerobot-eval records a video of the rollout
def test_lerobot_eval_runs_a_restruct_checkpoint_on_its_task(stack_cube_checkpoint: Path, tmp_path: Path) -> None:
    out_dir = tmp_path / "eval"
    proc = _lerobot_eval([f"--policy.path={stack_cube_checkpoint}", "--env.type=stack_cube",
                          "--env.episode_length=3", f"--output_dir={out_dir}"])
    assert proc.returncode == 0, proc.stderr[-4000:]
    assert "does not fit" not in proc.stderr
    assert json.loads((out_dir / "eval_info.json").read_text())["overall"]["n_episodes"] == 1


def test_make_policy_with_a_suite_env_checks_the_task(stack_cube_checkpoint: Path) -> None:
    """The hook in-process: make_policy(cfg, env_cfg=...) is where lerobot-eval's policy meets the env."""
    from lerobot.configs import PreTrainedConfig
    from lerobot.envs.configs import EnvConfig
    from lerobot.policies.factory import make_policy

    def policy_config() -> PreTrainedConfig:
        cfg = PreTrainedConfig.from_pretrained(stack_cube_checkpoint)
        cfg.pretrained_path = stack_cube_checkpoint
        return cfg

    with pytest.raises(SystemExit, match="the policy does not fit the task skill_chain: its skeleton's grounding"):
        make_policy(policy_config(), env_cfg=EnvConfig.get_choice_class("skill_chain")())
    policy = make_policy(policy_config(), env_cfg=EnvConfig.get_choice_class("stack_cube")())
    assert policy.config.output_features["action"].task == "stack_cube"
