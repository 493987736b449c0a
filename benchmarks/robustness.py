"""A task over data and training seeds: generate -> train -> steer -> eval on a grid, and the table.

Usage:
    python benchmarks/robustness.py --task stack_cube --work_dir /tmp/stack_grid \
        --demos 50 --gen_seeds 11,23,5 --train_seeds 0,1 [--steps 500] [--episodes 50] [--eval_seeds 0,1,2]
    python benchmarks/robustness.py --task avoid_strip --work_dir /tmp/avoid_grid --demos 100 \
        --train_args="--policy.extraction.alphabet.noise_frames=nearest"

For every number of demonstrations N, generation seed G and training seed S it runs, through the
project's own commands (each stage is skipped when its output already exists, so a grid can be
resumed or grown):

1. ``lerobot-restruct generate --task T --episodes N --seed G``;
2. ``lerobot-train --config_path=<the ready config of T> --seed=S --steps=... <--train_args>``;
3. ``lerobot-restruct steer`` with the task's phi1 and phi2 (``--preferences``), over the task's labels
   (``--steer_args`` added); a preference steering refuses (``SteeringError``: no plan satisfies it) is
   reported as refused, not as a failed run;
4. ``lerobot-restruct eval``: the base policy's SR, and each steered policy's SRP on its preference.

Steps 3 and 4 call the commands' ``main`` in this process (the same code and arguments, imported once).

``--steps`` defaults to the ready config's budget (stack_cube 1,500: at the demo's 500, 2 of 12 runs grasp
the cube 1-2 cm off centre and it slides off the stack; BENCHMARKS.md). A work dir holds one task;
runs with ``--train_args``, ``--steer_args`` or ``--generate_args`` go to their own folder (``runs/<hash of the
args>/``, the args written beside them; datasets made with ``--generate_args``, e.g. ``--pixels``, to
``data/<hash>/``), so a grid over flags resumes too.

It prints one line per run and, per N, the mean and range over the runs (BENCHMARKS.md, "stack_cube
over data and training seeds", "avoid_strip (issue 19)"). ``--jobs`` runs that many grid cells at once
(trainings dominate).
"""

from __future__ import annotations

import argparse
import contextlib
import hashlib
import json
import os
import shlex
import subprocess
import sys
import threading
from collections.abc import Iterator
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

PREFS = ("phi1", "phi2")
# Grid defaults that differ from "100 demonstrations": stack_cube's cliff at 30/50/100 (its earlier script's
# runs); peg_insert's config needs 600.
DEFAULT_DEMOS = {"stack_cube": [30, 50, 100], "peg_insert": [600]}


@dataclass(frozen=True)
class Cell:
    """One run of the grid: N demonstrations at generation seed G, trained with seed S."""

    demos: int
    gen_seed: int
    train_seed: int


def _tool(name: str) -> str:
    exe = Path(sys.executable).with_name(name)
    return str(exe) if exe.exists() else name


def _run(cmd: list[str], log: Path) -> None:
    env = dict(os.environ, HF_HUB_OFFLINE="1", OMP_NUM_THREADS=os.environ.get("OMP_NUM_THREADS", "1"))
    env.setdefault("MUJOCO_GL", "egl")
    with log.open("w") as f:
        f.write(" ".join(cmd) + "\n")
        f.flush()
        code = subprocess.run(cmd, stdout=f, stderr=subprocess.STDOUT, env=env).returncode
    if code != 0:
        tail = log.read_text()[-2000:]
        raise RuntimeError(f"{cmd[0]} exited {code}; the end of {log}:\n{tail}")


_IN_PROCESS = threading.Lock()


@contextlib.contextmanager
def _captured(log: Path, header: str) -> Iterator[None]:
    """One in-process command at a time (they print through ``sys.stdout``), its output to ``log``."""
    with _IN_PROCESS, log.open("w") as f, contextlib.redirect_stdout(f), contextlib.redirect_stderr(f):
        print(header, flush=True)
        yield


def _run_main(module: str, argv: list[str], log: Path) -> None:
    """``lerobot-restruct <command> argv`` in this process (``module.main``), its output to ``log``.

    On the shared 2-core box a fresh ``lerobot-restruct`` process spends minutes importing torch,
    LeRobot and MuJoCo before a 20-second evaluation; the grid imports them once.
    """
    import importlib

    main = importlib.import_module(module).main
    with _captured(log, f"lerobot-restruct ({module}) " + " ".join(argv)):
        code = main(argv)
    if code != 0:
        raise RuntimeError(f"{module} {' '.join(argv)} exited {code}; the end of {log}:\n{log.read_text()[-2000:]}")


def _steer_in_process(argv: list[str], log: Path) -> str | None:
    """``lerobot-restruct steer argv`` in this process; the ``SteeringError`` message if the preference is refused.

    A refusal (no plan satisfies the preference: can_sorting's phi1 on its state alphabet) is a result of the
    method, reported in the table; any other error is a failure of the run.
    """
    from lerobot_restruct.scripts.steer import build_parser, run
    from lerobot_restruct.steering.errors import SteeringError

    args = build_parser().parse_args(argv)
    with _captured(log, "lerobot-restruct steer " + " ".join(argv)):
        try:
            run(args)
        except SteeringError as e:
            print(f"refused: {type(e).__name__}: {e}", flush=True)
            return f"{type(e).__name__}: {e}"
    return None


def _short_hash(value: object) -> str:
    """The 8-hex-digit name of a folder or file suffix for a set of flags (stable across runs)."""
    text = value if isinstance(value, str) else json.dumps(value)
    return hashlib.sha1(text.encode()).hexdigest()[:8]


def _int_list(text: str) -> list[int]:
    try:
        return [int(x) for x in text.split(",") if x.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated integers, got {text!r}") from None


class Grid:
    """The grid's folders and stages; datasets are shared by the runs that use them."""

    def __init__(self, args: argparse.Namespace) -> None:
        self.args = args
        self.task: str = args.task
        self.work = Path(args.work_dir)
        self.work.mkdir(parents=True, exist_ok=True)
        stamp = self.work / "task.txt"
        if stamp.exists() and stamp.read_text().strip() != self.task:
            raise SystemExit(f"{self.work} holds a {stamp.read_text().strip()} grid; give another --work_dir")
        stamp.write_text(self.task + "\n")
        self._locks: dict[tuple[int, int], threading.Lock] = {}
        self._guard = threading.Lock()
        self.config = str(resources.files("lerobot_restruct.configs.policy").joinpath(f"{self.task}.json"))
        self.train_args: list[str] = shlex.split(args.train_args)
        self.steer_args: list[str] = shlex.split(args.steer_args)
        self.generate_args: list[str] = shlex.split(args.generate_args)
        # Evaluation flags change no training: the same runs, other result files (eval_<name>_<hash>.json).
        self.eval_args: list[str] = shlex.split(args.eval_args)
        self.eval_suffix = "_" + _short_hash(self.eval_args) if self.eval_args else ""
        self.data = self.work / "data"
        if self.generate_args:  # other datasets (e.g. --pixels): their own folder, named by the flags
            self.data = self.data / _short_hash(self.generate_args)
        self.runs = self.work / "runs"
        if self.train_args or self.steer_args or self.generate_args:
            # Flags change the runs: their own folder, named by the flags, so a grid over flags resumes.
            named = {"train_args": self.train_args, "steer_args": self.steer_args}
            if self.generate_args:  # (absent otherwise, so the folders of earlier grids keep their names)
                named["generate_args"] = self.generate_args
            flags = json.dumps(named)
            self.runs = self.runs / _short_hash(flags)
            self.runs.mkdir(parents=True, exist_ok=True)
            (self.runs / "args.json").write_text(flags + "\n")

    def dataset(self, demos: int, seed: int) -> Path:
        """The dataset of ``demos`` demonstrations at generation seed ``seed`` (generated once)."""
        with self._guard:
            lock = self._locks.setdefault((demos, seed), threading.Lock())
        root = self.data / f"n{demos}_g{seed}"
        with lock:
            if not (root / "meta" / "info.json").exists():
                root.parent.mkdir(parents=True, exist_ok=True)
                cmd = [_tool("lerobot-restruct"), "generate", "--task", self.task, "--episodes", str(demos),
                       "--root", str(root), "--seed", str(seed), *self.generate_args]
                _run(cmd, self.data / f"n{demos}_g{seed}.log")
        return root

    def run(self, cell: Cell) -> dict[str, float | None]:
        """Every stage of one cell; returns base SR and the steered SRPs (fractions; ``None``: refused)."""
        a = self.args
        data = self.dataset(cell.demos, cell.gen_seed)
        out = self.runs / f"n{cell.demos}_g{cell.gen_seed}_s{cell.train_seed}"
        out.mkdir(parents=True, exist_ok=True)
        ckpt = out / "train" / "checkpoints" / "last" / "pretrained_model"
        if not (ckpt / "config.json").exists():
            cmd = [_tool("lerobot-train"), f"--config_path={self.config}", f"--dataset.root={data}",
                   f"--steps={a.steps}", f"--save_freq={a.steps}", f"--policy.scheduler_decay_steps={a.steps}",
                   f"--seed={cell.train_seed}", "--wandb.enable=false", f"--output_dir={out / 'train'}",
                   *self.train_args]
            if (out / "train").exists():
                import shutil

                shutil.rmtree(out / "train")  # an interrupted run: lerobot-train refuses an existing folder
            _run(cmd, out / "train.log")
        from lerobot_restruct.envs import get_task

        task = get_task(self.task)
        result: dict[str, float | None] = {}
        policies = {"base": ckpt}
        for p in self.args.preferences:
            target = out / p
            refused = out / f"steer_{p}.refused"  # the steering error's message: a result, not a failure
            if refused.exists():
                result[p] = None
                continue
            if not (target / "config.json").exists():
                argv = [f"--policy.path={ckpt}", f"--preference={task.preferences[p].formula}", "--vocabulary=labels",
                        f"--output_dir={target}", *self.steer_args]
                try:
                    why = _steer_in_process(argv, out / f"steer_{p}.log")
                except Exception:  # noqa: BLE001  (seen once in a worker thread; the command itself is the reference)
                    import shutil
                    import traceback

                    (out / f"steer_{p}.inprocess_error.log").write_text(traceback.format_exc())
                    shutil.rmtree(target, ignore_errors=True)
                    _run([_tool("lerobot-restruct"), "steer", *argv], out / f"steer_{p}.log")
                    why = None
                if why is not None:
                    refused.write_text(why + "\n")
                    result[p] = None
                    continue
            policies[p] = target
        seeds = ",".join(str(s) for s in a.eval_seeds)
        for name, path in policies.items():
            res = out / f"eval_{name}{self.eval_suffix}.json"
            if not res.exists():
                pref = "phi1" if name == "base" else name
                argv = [f"--policy.path={path}", f"--task={self.task}", f"--preference={pref}",
                        f"--episodes={a.episodes}", f"--seeds={seeds}", f"--output={res}", *self.eval_args]
                _run_main("lerobot_restruct.scripts.eval", argv, out / f"eval_{name}{self.eval_suffix}.log")
            r = json.loads(res.read_text())
            result[name] = r["sr"] if name == "base" else r["srp"]
            if name == "base":
                result["base_phi1"] = r["srp"]
                result["episodes"] = r["episodes"]
        return result


def _pct(value: float | None) -> str:
    return "refused" if value is None else f"{100 * value:5.1f}"


def _fmt(values: list[float], refused: int = 0) -> str:
    """Mean [min, max] in %, and how many runs refused the preference (steering found no plan)."""
    if not values:
        return f"refused ({refused} runs)"
    pct = [100 * v for v in values]
    out = f"{sum(pct) / len(pct):5.1f} [{min(pct):5.1f}, {max(pct):5.1f}]"
    return out + (f", {refused} refused" if refused else "")


def main(argv: list[str] | None = None) -> int:
    """The command-line entry point; returns the exit status."""
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    from lerobot_restruct.envs import TASKS

    p.add_argument("--task", required=True, choices=sorted(TASKS), help="the task (its ready config is trained)")
    p.add_argument("--work_dir", required=True, help="where datasets, checkpoints and results go (reused)")
    p.add_argument("--demos", type=_int_list, default=None,
                   help="numbers of demonstrations, e.g. 30,50,100 (default 100; stack_cube 30,50,100; peg_insert 600)")
    p.add_argument("--gen_seeds", type=_int_list, default=[11, 23, 5], help="dataset generation seeds")
    p.add_argument("--train_seeds", type=_int_list, default=[0, 1], help="training seeds")
    p.add_argument("--steps", type=int, default=None,
                   help="training steps (default: the ready config's)")
    p.add_argument("--train_args", default="",
                   help="extra lerobot-train flags, one string, e.g. \"--policy.extraction.lstar.deterministic=true\"")
    p.add_argument("--steer_args", default="",
                   help="extra lerobot-restruct steer flags, e.g. \"--replay=compositional\"")
    p.add_argument("--generate_args", default="",
                   help="extra lerobot-restruct generate flags, e.g. \"--pixels --image-size 64 64\" (own data folder)")
    p.add_argument("--eval_args", default="",
                   help="extra lerobot-restruct eval flags, e.g. \"--policy.attention_commit=true\" (the same trained "
                   "runs, their own result files)")
    p.add_argument("--episodes", type=int, default=50, help="evaluation episodes per eval seed")
    p.add_argument("--eval_seeds", type=_int_list, default=[0, 1, 2], help="evaluation seeds")
    p.add_argument("--jobs", type=int, default=2, help="grid cells run at once (default 2)")
    p.add_argument("--preferences", type=lambda s: [x.strip() for x in s.split(",") if x.strip()],
                   default=list(PREFS), help="the task's named preferences to steer and evaluate (default phi1,phi2)")
    args = p.parse_args(argv)
    from lerobot_restruct.envs import get_task

    unknown = [x for x in args.preferences if x not in get_task(args.task).preferences]
    if unknown or not args.preferences:
        p.error(f"--preferences: {args.task} has the named preferences {sorted(get_task(args.task).preferences)}, "
                f"got {args.preferences}")
    if args.demos is None:
        args.demos = DEFAULT_DEMOS.get(args.task, [100])
    if args.steps is None:
        config = resources.files("lerobot_restruct.configs.policy").joinpath(f"{args.task}.json")
        args.steps = json.loads(config.read_text())["steps"]
    for name in ("demos", "gen_seeds", "train_seeds", "eval_seeds"):
        if not getattr(args, name):
            p.error(f"--{name} is empty; give at least one value")
    if args.steps < 1 or args.episodes < 1 or args.jobs < 1:
        p.error("--steps, --episodes and --jobs must be >= 1")
    if any(n < 2 for n in args.demos):
        p.error("--demos: each number of demonstrations must be >= 2 (both modes)")

    grid = Grid(args)
    cells = [Cell(n, g, s) for n in args.demos for g in args.gen_seeds for s in args.train_seeds]
    results: dict[Cell, dict[str, float | None] | str] = {}

    def one(cell: Cell) -> None:
        try:
            results[cell] = grid.run(cell)
        except Exception as e:  # noqa: BLE001  (one failed cell must not stop the grid; it is reported)
            results[cell] = f"failed: {type(e).__name__}: {e}"
        r = results[cell]
        prefs = "  ".join(f"{p} SRP {_pct(r[p])}" for p in args.preferences) if not isinstance(r, str) else ""
        line = r if isinstance(r, str) else (f"base SR {100 * r['base']:5.1f}  {prefs}  "
                                             f"({int(r['episodes'])} episodes each)")
        print(f"n={cell.demos:<4} gen seed {cell.gen_seed:<3} train seed {cell.train_seed}: {line}", flush=True)

    with ThreadPoolExecutor(max_workers=args.jobs) as pool:
        list(pool.map(one, cells))

    flags = " ".join(grid.generate_args + grid.train_args + grid.steer_args + grid.eval_args)
    print(f"\n{args.task}, ready config{' + ' + flags if flags else ''}, {args.steps} steps; "
          f"eval {args.episodes} episodes x seeds {args.eval_seeds}")
    print(f"{'demos':>5}  {'runs':>4}  {'base SR mean [min, max]':>24}  "
          + "  ".join(f"{p + ' SRP':>20}" for p in args.preferences))
    failed = 0
    for n in args.demos:
        ok = [r for c, r in results.items() if c.demos == n and not isinstance(r, str)]
        failed += sum(1 for c, r in results.items() if c.demos == n and isinstance(r, str))
        if not ok:
            print(f"{n:>5}  {0:>4}  (no run finished)")
            continue
        cols = [_fmt([r[k] for r in ok if r[k] is not None], sum(r[k] is None for r in ok))
                for k in ("base", *args.preferences)]
        print(f"{n:>5}  {len(ok):>4}  {cols[0]:>24}  " + "  ".join(f"{c:>20}" for c in cols[1:]))
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
