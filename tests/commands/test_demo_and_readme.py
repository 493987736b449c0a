"""``make demo`` on tiny settings, and the README walkthrough's commands on its outputs.

The demo runs once per session (generate -> lerobot-train -> steer CLI -> eval); the README's other
commands (extract, lerobot-eval, eval CLI, steering from Python and the CLI) then run on what it made.
"""

from __future__ import annotations

import json
import subprocess
from pathlib import Path
from typing import Any

import pytest
from command_env import BIN, command_env

ENV = command_env()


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
    from lerobot_restruct.envs.rendering import offscreen_rendering

    for r in rows:
        assert 0.0 <= r["srp"] <= r["sr"] <= 1.0
        # A strip of frames needs offscreen rendering; without it the summary says why there is none.
        assert Path(r["strip"]).is_file() == offscreen_rendering()[0]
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
         "--vocabulary", "clusters", f"--output_dir={tmp_path / 'steered'}")
    assert (tmp_path / "steered" / "config.json").is_file()
    # Steering from Python, as the README shows.
    steered = policy.steer("F(red_on_green) & G(!green_on_red)")
    assert steered.unsteer() is policy
    for a, b in zip(policy.state_dict().values(), steered.state_dict().values(), strict=True):
        assert a.equal(b)


def _named_paths(text: str, root: Path) -> list[Path]:
    """Every path under ``root`` that ``text`` names (trailing punctuation of the prose stripped)."""
    return [Path(tok.rstrip(",;:)")) for tok in text.replace("(", " ").split() if tok.startswith(str(root))]


def test_demo_summary_names_only_files_that_exist(demo: Path) -> None:
    summary = (demo / "stdout.txt").read_text().split("\ncheckpoints:", 1)[1]
    named = _named_paths(summary, demo)
    assert len(named) >= 8, summary  # checkpoints, pictures, rollouts, results
    assert [p for p in named if not p.exists()] == []


def _fake_demo(root: Path) -> Any:
    """A demo run's outputs, written by hand: phi1's pictures were not drawn (DOT sources instead), phi2's were."""
    from lerobot_restruct.benchmark import Options, write_json
    from lerobot_restruct.benchmark import demo as demo_mod

    run = demo_mod.Demo(Options(suite=demo_mod.demo_suite(tiny=True), output_dir=root))
    ckpt = run.ckpt("stack_cube", "restruct")
    ckpt.mkdir(parents=True)
    (ckpt / "config.json").write_text("{}")
    for name in ("phi1", "phi2"):
        path = run.steered_dir("stack_cube", "restruct", "strict", name)
        path.mkdir(parents=True)
        (path / "config.json").write_text("{}")
    phi1, phi2 = (run.steered_dir("stack_cube", "restruct", "strict", n) for n in ("phi1", "phi2"))
    for dot in ("base_skeleton.dot", "steered_skeleton.dot", "dfa.dot"):
        (phi1 / dot).write_text("digraph {}")
    for png in ("base_skeleton.png", "steered_skeleton.png", "dfa.png"):
        (phi2 / png).write_bytes(b"\x89PNG\r\n\x1a\n")
    write_json(run.steer_record("stack_cube", "restruct", "strict", "phi1"),
               {"pictures": [], "pictures_skipped": "not drawn: no Graphviz (see phi1.log)"})
    for _, key, *_ in run.eval_jobs():
        write_json(run.eval_path("stack_cube", key), {"sr": 1.0, "srp": 0.5, "preference": key.split("__")[-1]})
    return run


def test_summary_says_when_pictures_were_skipped(tmp_path: Path) -> None:
    """Drawing failed for phi1: the summary says so and why, names no missing picture, and still lists phi2's."""
    from lerobot_restruct.benchmark.demo import summary

    run = _fake_demo(tmp_path)
    text = summary(run, 1.0)
    assert "after phi1     pictures skipped: not drawn: no Graphviz" in text
    assert "base_skeleton.dot" in text and "dfa.dot" in text
    assert str(tmp_path / "steered" / "phi2" / "steered_skeleton.png") in text
    assert str(tmp_path / "steered" / "phi1" / "steered_skeleton.png") not in text
    assert "no strip of frames was written" in text and "results:" not in text  # neither was written here
    assert [p for p in _named_paths(text, tmp_path) if not p.exists()] == []


def test_steer_stage_records_why_pictures_were_skipped(demo: Path, tmp_path: Path,
                                                       monkeypatch: pytest.MonkeyPatch) -> None:
    """A real steering whose drawing fails: the run records the reason, and the summary reports it."""
    from lerobot_restruct import skeleton
    from lerobot_restruct.benchmark import Options, read_json
    from lerobot_restruct.benchmark.demo import Demo, demo_suite, summary

    def no_graphviz(*args: object, **kwargs: object) -> None:
        raise skeleton.GraphvizError("no Graphviz here (test)")

    monkeypatch.setattr(skeleton, "skeleton_picture", no_graphviz)
    ckpt = demo / "train" / "stack_cube" / "checkpoints" / "last" / "pretrained_model"
    monkeypatch.setattr(Demo, "ckpt", lambda self, task, method: ckpt)
    monkeypatch.setattr(Demo, "trained", lambda self, task, method: True)
    run = Demo(Options(suite=demo_suite(tiny=True), output_dir=tmp_path))
    run.stage_steer()
    assert run.failures == []
    record = read_json(run.steer_record("stack_cube", "restruct", "strict", "phi1"))
    assert record["pictures"] == [] and "no Graphviz here (test)" in record["pictures_skipped"]
    text = summary(run, 1.0)
    assert text.count("pictures skipped: not drawn: no Graphviz here (test)") == 2
    assert "skeletons:    before steering: not drawn" in text
    assert [p for p in _named_paths(text, tmp_path) if not p.exists()] == []
