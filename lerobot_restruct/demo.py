"""``make demo`` / ``lerobot-restruct demo``: the main job, end to end, on the built-in default.

Stages (each shows its progress, and each is skipped when a previous run already
produced its output, unless ``--fresh`` is given):

1. generate ``stack_cube`` demonstrations of both modes (red on green, green on red);
2. train restruct on them with ``lerobot-train`` (the skeleton is extracted first);
3. steer the trained policy with "put the red cube on top" (phi1) and
   "put the green cube on top" (phi2), grounded through the task's labels;
4. evaluate the base policy, phi1 and phi2, and print a table of SR and SRP,
   with the paths of the checkpoints, the skeleton pictures and rollout strips.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

EPILOG = """examples:
  lerobot-restruct demo                      # the full demo (2-core CPU, about 8 minutes)
  lerobot-restruct demo --tiny               # a smoke run on tiny settings (CI)
  lerobot-restruct demo --fresh              # start over, ignoring earlier outputs
  lerobot-restruct demo --output_dir=/tmp/restruct_demo
"""


@dataclass(frozen=True)
class DemoSettings:
    """Sizes of each stage; ``tiny`` is for CI and tests, ``full`` for the README's numbers."""

    episodes: int
    steps: int
    batch_size: int
    eval_episodes: int
    eval_seeds: tuple[int, ...]


FULL = DemoSettings(episodes=100, steps=500, batch_size=128, eval_episodes=50, eval_seeds=(0, 1, 2))
TINY = DemoSettings(episodes=12, steps=30, batch_size=64, eval_episodes=2, eval_seeds=(0,))

TASK = "stack_cube"
PREFERENCES = (("phi1", "put the red cube on top"), ("phi2", "put the green cube on top"))


def _stage(n: int, title: str) -> None:
    print(f"\n[{n}/4] {title}", flush=True)


def generate(out: Path, s: DemoSettings, fresh: bool) -> Path:
    """Stage 1: the demonstrations (reused when present)."""
    from lerobot_restruct.envs.generate import generate_dataset

    root = out / "data" / TASK
    if root.exists() and (root / "meta" / "info.json").exists() and not fresh:
        print(f"  reusing {root}")
        return root
    if root.exists():
        shutil.rmtree(root)
    root.parent.mkdir(parents=True, exist_ok=True)
    generate_dataset(TASK, s.episodes, root, seed=0)
    print(f"  wrote {s.episodes} demonstrations to {root}")
    return root


def train(out: Path, data: Path, s: DemoSettings, fresh: bool) -> Path:
    """Stage 2: lerobot-train (reused when a checkpoint exists)."""
    run = out / "train" / TASK
    ckpt = run / "checkpoints" / "last" / "pretrained_model"
    if ckpt.exists() and not fresh:
        print(f"  reusing {ckpt}")
        return ckpt
    if run.exists():
        shutil.rmtree(run)
    cmd = [
        _tool("lerobot-train"),
        "--policy.type=restruct",
        f"--dataset.repo_id=local/{TASK}",
        f"--dataset.root={data}",
        "--policy.push_to_hub=false",
        "--policy.device=cpu",
        f"--steps={s.steps}",
        f"--batch_size={s.batch_size}",
        f"--policy.scheduler_decay_steps={s.steps}",
        f"--save_freq={s.steps}",
        "--num_workers=0",
        "--wandb.enable=false",
        f"--output_dir={run}",
    ]
    print("  " + " ".join(cmd), flush=True)
    env = dict(os.environ, HF_HUB_OFFLINE="1")
    t0 = time.perf_counter()
    subprocess.run(cmd, check=True, env=env)
    print(f"  trained in {time.perf_counter() - t0:.0f} s -> {ckpt}")
    return ckpt


def steer(out: Path, ckpt: Path, fresh: bool) -> dict[str, Path]:
    """Steer with each preference through the real CLI; it also draws the base/DFA/steered pictures."""
    from lerobot_restruct.envs import get_task

    task = get_task(TASK)
    paths: dict[str, Path] = {}
    for name, text in PREFERENCES:
        target = out / "steered" / name
        paths[name] = target
        if (target / "config.json").exists() and not fresh:
            print(f"  reusing {target}")
            continue
        if target.exists():
            shutil.rmtree(target)
        formula = task.preferences[name].formula
        print(f"  {name}: {text!r} -> {formula}  (LTLf over the task's labels)", flush=True)
        cmd = [
            _tool("lerobot-restruct"), "steer", f"--policy.path={ckpt}", f"--preference={formula}",
            "--syntax=labels", f"--output_dir={target}",
        ]
        subprocess.run(cmd, check=True)
    return paths


def _tool(name: str) -> str:
    exe = Path(sys.executable).with_name(name)
    return str(exe) if exe.exists() else name


def evaluate_all(out: Path, ckpt: Path, steered: dict[str, Path], s: DemoSettings) -> list[dict]:
    """Base against each preference (its SRP is what the unsteered policy gives), then each steered policy."""
    from lerobot_restruct.evaluate import evaluate

    runs = [("base", ckpt, name) for name, _ in PREFERENCES] + [(name, path, name) for name, path in steered.items()]
    rows = []
    for run, path, pref in runs:
        strip = out / "rollouts" / f"{run}_{pref}.png"
        result = evaluate(str(path), TASK, pref, s.eval_episodes, s.eval_seeds, progress=True, strip_path=strip)
        row = {k: v for k, v in result.to_json().items() if k != "records"}
        rows.append({"run": run, "strip": str(strip), **row})
        print(f"  {run:<5} " + result.summary(), flush=True)
    (out / "results.json").write_text(json.dumps(rows, indent=2))
    return rows


def main(argv: list[str] | None = None) -> int:
    """The command-line entry point; returns the exit status."""
    p = argparse.ArgumentParser(
        prog="lerobot-restruct demo",
        description=__doc__.split("\n\n")[0],
        epilog=EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--output_dir", default="outputs/demo", help="where everything is written (default outputs/demo)")
    p.add_argument("--tiny", action="store_true", help="tiny settings for a smoke run (CI)")
    p.add_argument("--fresh", action="store_true", help="start over instead of reusing earlier outputs")
    args = p.parse_args(argv)
    s = TINY if args.tiny else FULL
    out = Path(args.output_dir)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    _stage(1, f"generate {s.episodes} {TASK} demonstrations")
    data = generate(out, s, args.fresh)
    _stage(2, f"train restruct with lerobot-train ({s.steps} steps)")
    ckpt = train(out, data, s, args.fresh)
    _stage(3, "steer: " + ", ".join(f"{n} = {t!r}" for n, t in PREFERENCES))
    steered = steer(out, ckpt, args.fresh)
    _stage(4, f"evaluate base, phi1, phi2 ({s.eval_episodes} episodes x seeds {list(s.eval_seeds)})")
    rows = evaluate_all(out, ckpt, steered, s)
    episodes = s.eval_episodes * len(s.eval_seeds)
    print(f"\n{'policy':<14} {'judged on':<10} {'SR':>7} {'SRP':>7}", end="")
    print(f"   ({episodes} episodes each, seeds {list(s.eval_seeds)})")
    for r in rows:
        name = "base" if r["run"] == "base" else f"steered {r['run']}"
        print(f"{name:<14} {r['preference']:<10} {100 * r['sr']:6.1f}% {100 * r['srp']:6.1f}%")
    print(f"\ncheckpoints:  base {ckpt}")
    for name, path in steered.items():
        print(f"              {name}   {path}")
    print("skeletons:    before steering " + str(next(iter(steered.values())) / "base_skeleton.png"))
    for name, path in steered.items():
        print(f"              after {name}     {path / 'steered_skeleton.png'}  (DFA: {path / 'dfa.png'})")
    print(f"rollouts:     {out / 'rollouts'}  (a strip of frames per policy and preference)")
    print(f"results:      {out / 'results.json'}   ({time.perf_counter() - t0:.0f} s in all)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
