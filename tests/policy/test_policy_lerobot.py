"""restruct through LeRobot's own tools: lerobot-train (skeleton extracted inside), lerobot-eval, 2 processes."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
from pathlib import Path

import pytest
import torch
from command_env import BIN, command_env

EXTRACT_FAST = ["--policy.extraction.rnn.epochs=2", "--policy.extraction.rnn.steps_per_epoch=8"]


def _run(cmd: list[str], timeout: int = 400) -> subprocess.CompletedProcess:
    out = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, env=command_env())
    assert out.returncode == 0, f"{' '.join(cmd)} failed:\n{out.stdout[-3000:]}\n{out.stderr[-6000:]}"
    return out


@pytest.fixture(scope="module")
def stack_cube_dataset(tmp_path_factory: pytest.TempPathFactory) -> Path:
    from lerobot_restruct.envs.generate import generate_dataset

    root = tmp_path_factory.mktemp("sc") / "stack_cube"
    return Path(generate_dataset("stack_cube", 6, root, seed=0, progress=False))


@pytest.mark.slow
def test_lerobot_train_extracts_the_skeleton_then_lerobot_eval_runs(stack_cube_dataset: Path, tmp_path: Path) -> None:
    out_dir = tmp_path / "train"
    _run(
        [
            str(BIN / "lerobot-train"),
            "--policy.type=restruct",
            "--dataset.repo_id=local/stack_cube",
            f"--dataset.root={stack_cube_dataset}",
            "--policy.push_to_hub=false",
            "--policy.device=cpu",
            "--steps=20",
            "--batch_size=64",
            "--num_workers=0",
            "--save_freq=20",
            f"--output_dir={out_dir}",
            *EXTRACT_FAST,
        ]
    )
    ckpt = out_dir / "checkpoints" / "last" / "pretrained_model"
    cfg = json.loads((ckpt / "config.json").read_text())
    assert cfg["type"] == "restruct" and cfg["skeleton"]["pmm"]["edges"], "the extracted skeleton is in config.json"
    assert cfg["skeleton"]["feature_keys"] == ["observation.state", "observation.environment_state"]
    assert (ckpt / "model.safetensors").is_file()

    from lerobot_restruct.modeling_restruct import RestructPolicy

    policy = RestructPolicy.from_pretrained(ckpt)
    obs = {
        "observation.state": torch.zeros(2, cfg["input_features"]["observation.state"]["shape"][0]),
        "observation.environment_state": torch.zeros(
            2, cfg["input_features"]["observation.environment_state"]["shape"][0]
        ),
    }
    assert policy.select_action(obs).shape == (2, cfg["output_features"]["action"]["shape"][0])

    eval_dir = tmp_path / "eval"
    _run(
        [
            str(BIN / "lerobot-eval"),
            f"--policy.path={ckpt}",
            "--env.type=stack_cube",
            "--eval.n_episodes=2",
            "--eval.batch_size=2",
            f"--output_dir={eval_dir}",
        ]
    )
    info = json.loads((eval_dir / "eval_info.json").read_text())
    assert info["overall"]["n_episodes"] == 2


@pytest.mark.slow
@pytest.mark.skipif(shutil.which("accelerate", path=str(BIN)) is None, reason="accelerate is not installed")
def test_two_processes_share_one_skeleton(stack_cube_dataset: Path, tmp_path: Path) -> None:
    """accelerate launch with 2 CPU processes (gloo): rank 0 extracts, rank 1 receives the identical skeleton."""
    launch = [
        str(BIN / "accelerate"),
        "launch",
        "--multi_gpu",  # with no GPU, Accelerator(cpu=True) in each process makes a gloo group
        "--num_processes=2",
        "--num_machines=1",
        "--mixed_precision=no",
        "--dynamo_backend=no",
        f"--main_process_port={29500 + os.getpid() % 1000}",
    ]
    _run([*launch, str(Path(__file__).parent / "policy_dist_worker.py"), str(stack_cube_dataset), str(tmp_path)])
    ranks = [json.loads((tmp_path / f"rank{r}.json").read_text()) for r in (0, 1)]
    assert [r["world_size"] for r in ranks] == [2, 2]
    assert [r["extractions"] for r in ranks] == [1, 0]  # extracted once, broadcast to rank 1
    assert ranks[0]["skeleton_sha"] == ranks[1]["skeleton_sha"]
    assert ranks[0]["frame_edge_sha"] == ranks[1]["frame_edge_sha"]

    # And a real 2-process lerobot-train run (DDP over gloo) trains and saves a checkpoint.
    out_dir = tmp_path / "train"
    _run(
        [
            *launch,
            "-m",
            "lerobot.scripts.lerobot_train",
            "--policy.type=restruct",
            "--dataset.repo_id=local/stack_cube",
            f"--dataset.root={stack_cube_dataset}",
            "--policy.push_to_hub=false",
            "--policy.device=cpu",
            "--steps=4",
            "--batch_size=16",
            "--num_workers=0",
            "--save_freq=4",
            f"--output_dir={out_dir}",
            *EXTRACT_FAST,
        ]
    )
    cfg = json.loads((out_dir / "checkpoints" / "last" / "pretrained_model" / "config.json").read_text())
    assert cfg["skeleton"]["pmm"]["edges"]
