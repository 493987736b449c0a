"""``make demo`` on tiny settings, and the README walkthrough's commands on its outputs.

The demo runs once per session (generate -> lerobot-train -> steer CLI -> eval); the README's other
commands (extract, lerobot-eval, eval CLI, steering from Python and the CLI) then run on what it made.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

BIN = Path(sys.executable).parent
ENV = dict(os.environ, HF_HUB_OFFLINE="1", MUJOCO_GL=os.environ.get("MUJOCO_GL", "egl"), OMP_NUM_THREADS="1")


def _run(*cmd: str, timeout: int = 600) -> str:
    out = subprocess.run(list(cmd), capture_output=True, text=True, timeout=timeout, env=ENV)
    assert out.returncode == 0, f"{cmd[0]} failed:\n{out.stdout[-3000:]}\n{out.stderr[-3000:]}"
    return out.stdout


@pytest.fixture(scope="module")
def demo(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("demo")
    stdout = _run(str(BIN / "lerobot-restruct"), "demo", "--tiny", f"--output_dir={out}", timeout=900)
    (out / "stdout.txt").write_text(stdout)
    return out


def test_demo_prints_the_table_and_writes_everything(demo: Path) -> None:
    stdout = (demo / "stdout.txt").read_text()
    for stage in ("[1/4]", "[2/4]", "[3/4]", "[4/4]"):
        assert stage in stdout
    assert "steered phi1" in stdout and "steered phi2" in stdout
    rows = json.loads((demo / "results.json").read_text())
    assert [(r["run"], r["preference"]) for r in rows] == [
        ("base", "phi1"), ("base", "phi2"), ("phi1", "phi1"), ("phi2", "phi2")
    ]
    for r in rows:
        assert 0.0 <= r["srp"] <= r["sr"] <= 1.0
        assert Path(r["strip"]).is_file()
    for name in ("phi1", "phi2"):
        steered = demo / "steered" / name
        for picture in ("base_skeleton.png", "dfa.png", "steered_skeleton.png"):
            assert (steered / picture).stat().st_size > 0
        assert (steered / "model.safetensors").is_file()


def test_second_demo_run_reuses_the_first(demo: Path) -> None:
    stdout = _run(str(BIN / "lerobot-restruct"), "demo", "--tiny", f"--output_dir={demo}", timeout=600)
    assert stdout.count("reusing") >= 4  # dataset, checkpoint, both steered checkpoints


def test_readme_commands_on_the_demo_outputs(demo: Path, tmp_path: Path) -> None:
    data = demo / "data" / "stack_cube"
    ckpt = demo / "train" / "stack_cube" / "checkpoints" / "last" / "pretrained_model"
    # Generate a fresh dataset, as the walkthrough's first step does (tiny).
    _run(str(BIN / "lerobot-restruct"), "generate", "--task", "stack_cube", "--episodes", "3",
         "--root", str(tmp_path / "gen"), "--seed", "0")
    assert (tmp_path / "gen" / "meta" / "info.json").is_file()
    # Look at the skeleton on its own.
    _run(str(BIN / "lerobot-restruct"), "extract", f"--dataset.root={data}", f"--output={tmp_path / 'sk.json'}",
         f"--picture={tmp_path / 'sk.png'}")
    assert (tmp_path / "sk.png").stat().st_size > 0
    # LeRobot's evaluator, and ours with a named preference.
    _run(str(BIN / "lerobot-eval"), f"--policy.path={ckpt}", "--env.type=stack_cube", "--eval.n_episodes=1",
         "--eval.batch_size=1", f"--output_dir={tmp_path / 'lerobot_eval'}")
    _run(str(BIN / "lerobot-restruct"), "eval", f"--policy.path={ckpt}", "--task=stack_cube", "--preference=phi1",
         "--episodes=1", "--seeds=0", f"--output={tmp_path / 'phi1.json'}")
    assert json.loads((tmp_path / "phi1.json").read_text())["episodes"] == 1
    # Steering from the CLI with a cluster formula in the paper's syntax.
    from lerobot_restruct.modeling_restruct import RestructPolicy

    policy = RestructPolicy.from_pretrained(str(ckpt))
    cluster = next(s for s in policy.skeleton.alphabet.symbols if s.startswith("c"))
    _run(str(BIN / "lerobot-restruct"), "steer", f"--policy.path={ckpt}", f"--preference=F_{cluster}",
         "--syntax", "clusters", f"--output_dir={tmp_path / 'steered'}")
    assert (tmp_path / "steered" / "config.json").is_file()
    # Steering from Python, as the README shows.
    steered = policy.steer("F(red_on_green) & G(!green_on_red)")
    assert steered.unsteer() is policy
    for a, b in zip(policy.state_dict().values(), steered.state_dict().values(), strict=True):
        assert a.equal(b)
