"""restruct against LeRobot's ACT and Diffusion on LeRobot's MetaWorld, evaluated with ``lerobot-eval``.

Usage:
    MUJOCO_GL=egl python benchmarks/metaworld_compare.py --work_dir W \
        [--tasks button-press-v3,drawer-open-v3,pick-place-v3] [--methods restruct,act,diffusion] \
        [--demos 20] [--steps 1000] [--batch_size 32] [--episodes 20] [--seed 0] [--shadows off] [--jobs 1]

For every task it runs the project's and LeRobot's own commands, each stage skipped when its output exists
(so a run resumes):

1. ``lerobot-restruct generate --env metaworld --task T --episodes N --seed G`` (MetaWorld's scripted policy
   through LeRobot's ``MetaworldEnv``);
2. ``lerobot-train`` of every method on those demonstrations, with the same steps and batch size (restruct
   with its defaults; ACT and Diffusion with the small suite's sizes, ``lerobot_restruct.benchmark.suites``,
   and no downloaded backbone weights);
3. ``lerobot-eval --env.type=metaworld --env.task=T --eval.n_episodes=E`` of every checkpoint (LeRobot's
   seeds, 500-step episodes).

lerobot-eval renders 480x480 frames and the demonstrations store 96x96. restruct's saved pre-processor resizes
(``--policy.resize_shape``); LeRobot's ACT has no such option and Diffusion's ``resize_shape`` resizes inside the
model, after the shapes it was trained on are fixed. So each baseline checkpoint gets LeRobot's own
``image_crop_resize_processor`` (to the dataset's image size) inserted into its saved ``policy_preprocessor.json``,
the edit issue 21's user made by hand: without it ACT sees 480x480 frames it never trained on and Diffusion
fails at the first step (a shape mismatch).

``--shadows off`` (the default here) sets ``LEROBOT_RESTRUCT_METAWORLD_SHADOWS=off`` for recording and
evaluation alike: on a CPU the shadow pass is two thirds of a frame (BENCHMARKS.md). It prints one row per
task and method: SR, training and evaluation wall times (``W/results.json`` keeps them).
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

from lerobot_restruct.benchmark.suites import ACT_SMALL, DIFFUSION_SMALL, NO_PRETRAINED_BACKBONE

BIN = Path(sys.executable).parent
METHOD_ARGS = {
    "restruct": ("--policy.type=restruct",),
    "act": ("--policy.type=act", *ACT_SMALL, *NO_PRETRAINED_BACKBONE),
    "diffusion": ("--policy.type=diffusion", *DIFFUSION_SMALL, *NO_PRETRAINED_BACKBONE),
}


def run(cmd: list[str], log: Path, env: dict[str, str]) -> float:
    """Run ``cmd`` with its output in ``log``; its wall time in seconds, or ``RuntimeError`` naming the log."""
    t0 = time.perf_counter()
    with open(log, "w") as f:
        code = subprocess.run(cmd, stdout=f, stderr=subprocess.STDOUT, env=env, check=False).returncode
    if code != 0:
        raise RuntimeError(f"{' '.join(cmd[:3])} ... failed ({code}); see {log}")
    return time.perf_counter() - t0


def add_resize_step(ckpt: Path, size: tuple[int, int]) -> None:
    """Insert LeRobot's ``image_crop_resize_processor`` (to ``size``) after the batch step of a saved pre-processor."""
    path = ckpt / "policy_preprocessor.json"
    pipeline = json.loads(path.read_text())
    steps = pipeline["steps"]
    if any(s.get("registry_name") == "image_crop_resize_processor" for s in steps):
        return
    at = next((i + 1 for i, s in enumerate(steps) if s.get("registry_name") == "to_batch_processor"), 0)
    steps.insert(at, {"registry_name": "image_crop_resize_processor",
                      "config": {"crop_params_dict": None, "resize_size": list(size)}})  # fmt: skip
    path.write_text(json.dumps(pipeline, indent=2) + "\n")


def dataset_image_size(root: Path) -> tuple[int, int]:
    """The stored ``observation.image``'s (height, width), from the dataset's ``meta/info.json``."""
    shape = json.loads((root / "meta" / "info.json").read_text())["features"]["observation.image"]["shape"]
    return int(shape[0]), int(shape[1])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--work_dir", required=True, type=Path)
    ap.add_argument("--tasks", default="button-press-v3,drawer-open-v3,pick-place-v3")
    ap.add_argument("--methods", default="restruct,act,diffusion")
    ap.add_argument("--demos", type=int, default=20)
    ap.add_argument("--steps", type=int, default=1000)
    ap.add_argument("--batch_size", type=int, default=32)
    ap.add_argument("--episodes", type=int, default=20, help="lerobot-eval episodes a cell")
    ap.add_argument("--eval_batch", type=int, default=5)
    ap.add_argument("--seed", type=int, default=0, help="generation and training seed")
    ap.add_argument("--shadows", choices=("on", "off"), default="off")
    ap.add_argument("--jobs", type=int, default=1, help="cells (train + eval) run at once")
    args = ap.parse_args()
    methods = args.methods.split(",")
    unknown = sorted(set(methods) - set(METHOD_ARGS))
    if unknown:
        ap.error(f"unknown methods {unknown}; choose from {sorted(METHOD_ARGS)}")
    env = {**os.environ, "LEROBOT_RESTRUCT_METAWORLD_SHADOWS": args.shadows, "HF_HUB_OFFLINE": "1"}
    work = args.work_dir
    work.mkdir(parents=True, exist_ok=True)
    results_path = work / "results.json"
    results: dict[str, dict] = json.loads(results_path.read_text()) if results_path.exists() else {}

    def save() -> None:
        results_path.write_text(json.dumps(results, indent=2, sort_keys=True) + "\n")

    def dataset(task: str) -> Path:
        root = work / "data" / task
        if not root.exists():
            wall = run(
                [str(BIN / "lerobot-restruct"), "generate", "--env", "metaworld", "--task", task,
                 "--episodes", str(args.demos), "--seed", str(args.seed), "--root", str(root)],
                work / f"generate_{task}.log", env,
            )  # fmt: skip
            results[f"{task}/generate"] = {"wall_s": round(wall, 1)}
            save()
        return root

    def cell(task: str, method: str, root: Path) -> None:
        key = f"{task}/{method}"
        out = work / "runs" / f"{task}_{method}"
        ckpt = out / "train" / "checkpoints" / "last" / "pretrained_model"
        entry = results.setdefault(key, {})
        if not ckpt.exists():
            shutil.rmtree(out / "train", ignore_errors=True)  # a killed training: lerobot-train refuses to resume
            out.mkdir(parents=True, exist_ok=True)
            entry["train_wall_s"] = round(
                run(
                    [str(BIN / "lerobot-train"), *METHOD_ARGS[method], f"--dataset.repo_id=local/metaworld_{task}",
                     f"--dataset.root={root}", "--policy.device=cpu", "--policy.push_to_hub=false",
                     f"--steps={args.steps}", f"--batch_size={args.batch_size}", f"--save_freq={args.steps}",
                     f"--seed={args.seed}", "--num_workers=0", "--wandb.enable=false",
                     f"--output_dir={out / 'train'}"],
                    out / "train.log", env,
                ), 1,
            )  # fmt: skip
            save()
        if method != "restruct":
            add_resize_step(ckpt, dataset_image_size(root))
        info = out / "eval" / "eval_info.json"
        if not info.exists():
            shutil.rmtree(out / "eval", ignore_errors=True)
            entry["eval_wall_s"] = round(
                run(
                    [str(BIN / "lerobot-eval"), f"--policy.path={ckpt}", "--env.type=metaworld",
                     f"--env.task={task}", f"--eval.n_episodes={args.episodes}",
                     f"--eval.batch_size={args.eval_batch}", "--policy.device=cpu", f"--output_dir={out / 'eval'}"],
                    out / "eval.log", env,
                ), 1,
            )  # fmt: skip
        overall = json.loads(info.read_text())["overall"]
        entry["sr"] = overall["pc_success"]
        entry["n_episodes"] = overall.get("n_episodes", args.episodes)
        save()
        print(f"{task:18s} {method:10s} SR {entry['sr']:5.1f}", flush=True)

    tasks = args.tasks.split(",")
    with ThreadPoolExecutor(max_workers=max(1, args.jobs)) as pool:
        futures = [pool.submit(cell, task, method, dataset(task)) for task in tasks for method in methods]
        for future in futures:
            future.result()

    print(f"\n{args.demos} demonstrations, {args.steps} steps at batch {args.batch_size}, seed {args.seed}, "
          f"shadows {args.shadows}, {args.episodes} lerobot-eval episodes a cell")  # fmt: skip
    print("| task | method | SR (%) | train wall (s) | eval wall (s) |\n|---|---|---|---|---|")
    for task in tasks:
        for method in methods:
            e = results.get(f"{task}/{method}", {})
            print(f"| {task} | {method} | {e.get('sr', 'n/a')} | {e.get('train_wall_s', 'n/a')} | "
                  f"{e.get('eval_wall_s', 'n/a')} |")  # fmt: skip


if __name__ == "__main__":
    main()
