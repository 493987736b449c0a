"""The demo (``make demo``, ``lerobot-restruct demo``): the main job, end to end, on the built-in default.

Stages (each shows its progress, and each is skipped when a previous run already
produced its output, unless ``--fresh`` is given):

1. generate ``stack_cube`` demonstrations of both modes (red on green, green on red);
2. train restruct on them with ``lerobot-train`` (the skeleton is extracted first);
3. steer the trained policy with "put the red cube on top" (phi1) and
   "put the green cube on top" (phi2), grounded through the task's labels;
4. evaluate the base policy, phi1 and phi2, and print a table of SR and SRP,
   with the paths of the checkpoints, the skeleton pictures and rollout strips.

The demo is a small suite of the benchmark (``lerobot_restruct.benchmark``): the same runner
does the four stages, in the demo's own folder layout, with restruct alone.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from lerobot_restruct.envs.rendering import offscreen_rendering

from .common import read_json
from .runner import Benchmark
from .suites import Suite

TASK = "stack_cube"
PREFERENCES = (("phi1", "put the red cube on top"), ("phi2", "put the green cube on top"))
DEMO_STAGES = ("data", "train", "steer", "eval")


def demo_suite(tiny: bool = False) -> Suite:
    """The demo's suite: ``tiny`` for CI and tests, else the sizes of the README's numbers."""
    episodes, steps, batch, eval_episodes, seeds = (12, 30, 64, 2, (0,)) if tiny else (100, 500, 128, 50, (0, 1, 2))
    return Suite(
        name="demo-tiny" if tiny else "demo", tasks=(TASK,), preferences=tuple(p for p, _ in PREFERENCES),
        episodes=episodes, steps=steps, batch_size=batch, eval_episodes=eval_episodes, eval_seeds=seeds,
        ablation_tasks=(), pmm_trajs=(), data_fractions=(), filtered_preferences=(), tube_task="", tube_rollouts=0,
        tube_noise=0.0, latency_calls=0, restruct_args=(
            f"--policy.scheduler_decay_steps={steps}",
            # The ready stack_cube config's extraction: without these a dataset can tip into a skeleton the
            # tracker cannot walk (BENCHMARKS.md, "stack_cube over data and training seeds").
            "--policy.extraction.alphabet.noise_frames=nearest", "--policy.extraction.lstar.deterministic=true",
        ),
        # restruct alone, with its own defaults; the unsteered policy is judged against each preference.
        # Rollout strips need offscreen rendering (EGL/OSMesa from the system); without it they are skipped.
        baselines=(), replay_ablation=False, every_demo_representative=False, base_judged_on_prefs=True,
        strips=offscreen_rendering()[0],
    )


def _run_name(key: str) -> tuple[str, str]:
    """``(run, preference)`` of an evaluation key: ``restruct__rf__phi1`` is base on phi1, ``..strict__phi1`` phi1."""
    method, mode, pref = key.split("__")
    return ("base" if mode == "rf" else pref), pref


class Demo(Benchmark):
    """The benchmark's runner in the demo's folder layout (``train/stack_cube``, ``steered/phi1``, ...)."""

    title = "lerobot-restruct"

    def run_dir(self, task: str, method: str) -> Path:
        """The lerobot-train output folder (the demo trains restruct alone)."""
        return self.out / "train" / task

    def train_log(self, task: str, method: str) -> Path:
        """The lerobot-train log, beside its output folder."""
        return self.out / "train" / f"{task}.log"

    def train_record(self, task: str, method: str) -> Path:
        """The JSON record of the training run (argv, wall time, exit status)."""
        return self.out / "train" / f"{task}.json"

    def steered_dir(self, task: str, method: str, replay: str, pref: str) -> Path:
        """The steered checkpoint of one preference."""
        return self.out / "steered" / pref

    def eval_path(self, task: str, key: str) -> Path:
        """The JSON result of one evaluation."""
        return self.out / "eval" / f"{key}.json"

    def strip_path(self, task: str, key: str) -> Path:
        """The strip of frames of an evaluation's first rollout: ``rollouts/<run>_<preference>.png``."""
        run, pref = _run_name(key)
        return self.out / "rollouts" / f"{run}_{pref}.png"

    def stage_title(self, stage: str) -> str:
        """The demo's headings of its four stages."""
        s = self.s
        return {
            "data": f"generate {s.episodes_of(TASK)} {TASK} demonstrations",
            "train": f"train restruct with lerobot-train ({s.steps_of(TASK)} steps)",
            "steer": "steer: " + ", ".join(f"{n} = {t!r}" for n, t in PREFERENCES),
            "eval": f"evaluate base, phi1, phi2 ({s.eval_episodes} episodes x seeds {list(s.eval_seeds)})",
        }.get(stage, stage)

    def rows(self) -> list[dict[str, Any]]:
        """One row per evaluation (base on each preference, then each steered policy), as ``results.json``."""
        rows = []
        for task, key, *_ in self.eval_jobs():
            run, pref = _run_name(key)
            r = self.result(task, key) or {"failed": True, "preference": pref}
            rows.append({"run": run, "strip": str(self.strip_path(task, key)),
                         **{k: v for k, v in r.items() if k != "records"}})
        return rows


def _pictures_line(demo: Demo, name: str) -> list[str]:
    """The summary's lines for one steered policy's pictures: only files on disk, else why they are missing."""
    path = demo.steered_dir(TASK, "restruct", "strict", name)
    steered, dfa = path / "steered_skeleton.png", path / "dfa.png"
    if steered.is_file():
        return [f"              after {name}     {steered}" + (f"  (DFA: {dfa})" if dfa.is_file() else "")]
    record = demo.steer_record(TASK, "restruct", "strict", name)
    info: dict[str, Any] = read_json(record) if record.is_file() else {}
    if info.get("unsteerable"):
        why = "not steerable"
    elif not (path / "config.json").is_file():
        why = "not steered (see the failures above)"
    else:
        why = info.get("pictures_skipped") or f"lerobot-restruct steer drew no picture into {path}"
    dots = sorted(p.name for p in path.glob("*.dot")) if path.is_dir() else []
    line = f"              after {name}     pictures skipped: {why}"
    return [line + (f"; DOT sources instead in {path}: {', '.join(dots)}" if dots else "")]


def summary(demo: Demo, seconds: float) -> str:
    """The table of SR and SRP and the paths of what the demo made; it names only files that exist."""
    s = demo.s
    rows = demo.rows()
    lines = [f"\n{'policy':<14} {'judged on':<10} {'SR':>7} {'SRP':>7}   "
             f"({s.eval_episodes * len(s.eval_seeds)} episodes each, seeds {list(s.eval_seeds)})"]
    for r in rows:
        name = "base" if r["run"] == "base" else f"steered {r['run']}"
        if r.get("failed") or r.get("unsteerable"):
            what = "not steerable" if r.get("unsteerable") else "failed (see above)"
            lines.append(f"{name:<14} {r['preference']:<10} {what}")
            continue
        mark = "  (compositional replay)" if r.get("replay_used") == "compositional" else ""
        lines.append(f"{name:<14} {r['preference']:<10} {100 * r['sr']:6.1f}% {100 * r['srp']:6.1f}%{mark}")
    ckpt = demo.ckpt(TASK, "restruct")
    lines.append(f"\ncheckpoints:  base {ckpt}" if (ckpt / "config.json").is_file()
                 else "\ncheckpoints:  base not trained (see the failures above)")
    steered = {n: demo.steered_dir(TASK, "restruct", "strict", n) for n, _ in PREFERENCES}
    for name, path in steered.items():
        if (path / "config.json").is_file():
            lines.append(f"              {name}   {path}")
    base = next((p / "base_skeleton.png" for p in steered.values() if (p / "base_skeleton.png").is_file()), None)
    lines.append(f"skeletons:    before steering {base}" if base else "skeletons:    before steering: not drawn")
    for name in steered:
        lines += _pictures_line(demo, name)
    strips = [Path(r["strip"]) for r in rows if Path(r["strip"]).is_file()]
    if strips:
        lines.append(f"rollouts:     {strips[0].parent}  ({len(strips)} strips of frames, one per policy and "
                     f"preference: {', '.join(p.name for p in strips)})")
    else:
        ok, why = offscreen_rendering()
        lines.append("rollouts:     no strip of frames was written" + ("" if ok else f" ({why})"))
    results = demo.out / "results.json"
    if results.is_file():
        lines.append(f"results:      {results}   ({seconds:.0f} s in all)")
    return "\n".join(lines)
