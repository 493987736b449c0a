"""Training: the benchmark's ``lerobot-train`` runs (which ones, their exact argv) and the children that run them.

Every policy is trained through LeRobot's own ``lerobot-train`` entry point, in a child process
(``Trainer``); a run whose record shows the same argv, on the same dataset, is reused.
"""

from __future__ import annotations

import multiprocessing as mp
import os
import shlex
import shutil
import subprocess
import sys
import time
import traceback
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from multiprocessing.connection import Connection
from pathlib import Path
from typing import Any

from .common import echo, log_tail, read_json, stale, tool, write_json
from .layout import Layout


@dataclass
class TrainJob:
    """One ``lerobot-train`` run of the benchmark.

    Attributes:
        task: the task (and dataset) name.
        method: key of the run, e.g. ``restruct``, ``restruct_no_ac``, ``restruct_pmm10``,
            ``restruct_data50``, ``act``, ``diffusion``, ``act_filtered_phi1``.
        policy_type: ``restruct``, ``act`` or ``diffusion``.
        args: extra ``lerobot-train`` flags.
        episodes: train on these episodes only (``--dataset.episodes``), or all.
        needs: a method of the same task whose checkpoint must exist first (its skeleton is reused).
    """

    task: str
    method: str
    policy_type: str
    args: list[str] = field(default_factory=list)
    episodes: list[int] | None = None
    needs: str | None = None


def _train_child(argv: list[str], log_path: str, threads: int, status: Connection) -> None:
    """Body of a training process: LeRobot's own ``lerobot-train`` entry point with ``argv``.

    The exit status is also sent on ``status``; see ``Trainer.run_one`` for why.
    """
    fd = os.open(log_path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
    os.dup2(fd, 1)
    os.dup2(fd, 2)
    sys.stdout = os.fdopen(1, "w", buffering=1, closefd=False)
    sys.stderr = os.fdopen(2, "w", buffering=1, closefd=False)
    os.environ["HF_HUB_OFFLINE"] = "1"
    code = 0
    try:
        import torch

        torch.set_num_threads(threads)
        from lerobot.scripts import lerobot_train

        sys.argv = ["lerobot-train", *argv]
        lerobot_train.main()
    except SystemExit as e:  # draccus exits on a bad flag
        code = int(e.code or 0) if not isinstance(e.code, str) else 2
    except BaseException:
        traceback.print_exc()
        code = 1
    sys.stdout.flush()
    sys.stderr.flush()
    status.send(code)
    status.close()
    os._exit(code)


class Trainer:
    """Runs ``lerobot-train`` jobs, ``jobs`` at a time.

    ``launcher="fork"`` (default) starts each run as a child of a fork server that has imported
    ``lerobot.scripts.lerobot_train`` once, and calls its ``main()`` with the run's argv: the same
    code path as the ``lerobot-train`` console script, without paying its ~10 s of imports per run
    (the benchmark has dozens of runs). ``launcher="exec"`` runs the ``lerobot-train`` executable.
    The wall time of a run is measured around the child process in both cases.
    """

    def __init__(self, launcher: str, jobs: int, threads: int) -> None:
        if launcher not in ("fork", "exec"):
            raise ValueError(f"launcher must be 'fork' or 'exec', got {launcher!r}")
        self.launcher, self.jobs, self.threads = launcher, max(1, jobs), threads
        self._ctx: Any = None

    def _context(self) -> Any:
        if self._ctx is None:
            ctx = mp.get_context("forkserver")
            # The server imports LeRobot's training script once; every run forks from it. It never runs
            # torch code itself, so its children start clean (no inherited thread pools).
            ctx.set_forkserver_preload(["lerobot.scripts.lerobot_train", "lerobot_restruct.modeling_restruct"])
            self._ctx = ctx
        return self._ctx

    def warm_up(self) -> None:
        """Start the fork server now, so that its imports overlap with the stages before training."""
        if self.launcher == "fork":
            from multiprocessing import forkserver

            self._context()
            forkserver.ensure_running()

    def run_one(self, argv: list[str], log_path: Path) -> tuple[int, float]:
        """Run one training; returns ``(exit status, wall seconds)``."""
        env = dict(os.environ, HF_HUB_OFFLINE="1", OMP_NUM_THREADS=str(self.threads))
        t0 = time.perf_counter()
        if self.launcher == "exec":
            with open(log_path, "w") as log:
                rc = subprocess.run([tool("lerobot-train"), *argv], stdout=log, stderr=subprocess.STDOUT,
                                    env=env, check=False).returncode
        else:
            # The child sends its own exit status: with runs started from several threads,
            # ``Process.exitcode`` can read 255 for a run that exited 0 (``Process.start`` polls every
            # other live process, so two threads read one forkserver status pipe and the loser gets EOF).
            # ``exitcode`` is used only when the child died before it could report (e.g. killed: -9).
            ctx = self._context()
            status_r, status_w = ctx.Pipe(duplex=False)
            proc = ctx.Process(target=_train_child, args=(argv, str(log_path), self.threads, status_w))
            proc.start()
            status_w.close()
            proc.join()
            reported = status_r.recv() if status_r.poll() else None
            status_r.close()
            rc = int(reported if reported is not None else proc.exitcode if proc.exitcode is not None else 1)
        return rc, time.perf_counter() - t0

    def run_all(self, items: list[tuple[Any, list[str], Path]], done: Callable[[Any, int, float], None]) -> None:
        """Run ``(key, argv, log)`` items, ``jobs`` at a time, calling ``done(key, rc, wall_s)`` after each."""
        from tqdm import tqdm

        if not items:
            return
        bar = tqdm(total=len(items), desc="train", unit="run")

        def work(item: tuple[Any, list[str], Path]) -> None:
            key, argv, log = item
            rc, wall = self.run_one(argv, log)
            done(key, rc, wall)
            bar.update(1)

        try:
            if self.jobs == 1:
                for it in items:
                    work(it)
            else:
                with ThreadPoolExecutor(self.jobs) as pool:
                    list(pool.map(work, items))
        finally:
            bar.close()


class TrainingStage(Layout):
    """Stage 2 of a run: every training job of the suite, planned, scheduled and recorded."""

    trainer: Trainer

    def filtered_episodes(self, task: str, pref: str) -> list[int]:
        """Indices of the demonstrations whose ground-truth label trace satisfies ``pref``."""
        from lerobot_restruct.envs import get_task
        from lerobot_restruct.envs.preferences import satisfies
        from lerobot_restruct.skeleton.dataset import load_dataset_episodes

        formula = get_task(task).preferences[pref].formula
        eps, _, _ = load_dataset_episodes(self.data_root(task))
        return [e.episode_index for e in eps if e.labels and satisfies(formula, e.labels)]

    def train_jobs(self) -> list[TrainJob]:
        """Every training run of the suite, main models first."""
        jobs: list[TrainJob] = []

        def rep_args(k: int) -> list[str]:
            return [f"--policy.extraction.representatives.min_episodes={k}",
                    "--policy.extraction.representatives.fraction=1e-9"]

        baseline_args = {"act": self.s.act_args, "diffusion": self.s.diffusion_args}
        for task in self.s.tasks:
            reps = rep_args(self.main_reps(task)) if self.s.every_demo_representative else []
            jobs.append(TrainJob(task, "restruct", "restruct", [*self.restruct_args(task), *reps]))
            for method in self.s.baselines:
                jobs.append(TrainJob(task, method, method, list(baseline_args[method])))
            for pref in self.s.filtered_preferences:
                if pref in self.prefs(task) and (self.data_root(task) / "meta" / "info.json").is_file():
                    eps = self.filtered_episodes(task, pref)
                    jobs.append(TrainJob(task, f"act_filtered_{pref}", "act", list(self.s.act_args), episodes=eps))
        for task in self.ablation_tasks():
            ckpt = str(self.ckpt(task, "restruct"))
            base = self.restruct_args(task)
            jobs.append(TrainJob(task, "restruct_no_ac", "restruct",
                                 [*base, "--policy.use_attention_clamp=false",
                                  f"--policy.skeleton_path={ckpt}"], needs="restruct"))
            for k in self.s.pmm_trajs:
                if k < self.main_reps(task):
                    jobs.append(TrainJob(task, f"restruct_pmm{k}", "restruct", [*base, *rep_args(k)]))
            n = self.s.episodes_of(task)
            for frac in self.s.data_fractions:
                if frac < 1.0:
                    keep = list(range(max(1, round(frac * n))))
                    jobs.append(TrainJob(task, f"restruct_data{round(100 * frac)}", "restruct",
                                         [*base, f"--policy.skeleton_path={ckpt}"],
                                         episodes=keep, needs="restruct"))
        return jobs

    def restruct_args(self, task: str) -> list[str]:
        """restruct's extra ``lerobot-train`` flags on ``task``: its ready config's model options (if the
        suite uses them; the LR decay then spans the suite's steps), then the suite's own."""
        if not self.s.ready_configs:
            return list(self.s.restruct_args)
        from lerobot_restruct.configs import policy_flags

        # The suite, not the ready config, decides how many demonstrations are representative.
        own = frozenset({"extraction.representatives.fraction", "extraction.representatives.min_episodes"})
        return [*policy_flags(task, exclude=own), f"--policy.scheduler_decay_steps={self.s.steps_of(task)}",
                *self.s.restruct_args]

    def train_argv(self, job: TrainJob) -> list[str]:
        """The exact lerobot-train argv of a training job."""
        argv = [
            f"--policy.type={job.policy_type}",
            f"--dataset.repo_id=local/{job.task}",
            f"--dataset.root={self.data_root(job.task)}",
            "--policy.push_to_hub=false",
            f"--policy.device={self.o.device}",
            f"--steps={self.s.steps_of(job.task)}",
            f"--batch_size={self.batch_size(job.policy_type)}",
            f"--save_freq={self.s.steps_of(job.task)}",
            "--num_workers=0",
            "--wandb.enable=false",
            "--seed=1000",
            f"--output_dir={self.run_dir(job.task, job.method)}",
            *job.args,
        ]
        if job.episodes is not None:
            argv.append(f"--dataset.episodes=[{','.join(str(e) for e in job.episodes)}]")
        return argv

    def batch_size(self, policy_type: str) -> int:
        """The training batch size of a policy type (restruct may have its own, see ``Suite``)."""
        if policy_type == "restruct" and self.s.restruct_batch_size:
            return self.s.restruct_batch_size
        return self.s.batch_size

    def estimated_cost(self, job: TrainJob) -> float:
        """A rough CPU cost of a training run, only to order the runs: its steps times a per-step cost measured
        on the 2-core dev box (Diffusion 0.23 s, ACT 0.13 s at batch 32; restruct at batch 256 grows with the
        demonstrations in its action lists, 0.07 s at 50 to 0.45 s at 200)."""
        steps = self.s.steps_of(job.task)
        if job.policy_type != "restruct":
            return steps * {"diffusion": 0.23, "act": 0.13}.get(job.policy_type, 0.2)
        demos = len(job.episodes) if job.episodes is not None else self.s.episodes_of(job.task)
        return steps * max(0.07, 0.0022 * demos)

    def up_to_date(self, job: TrainJob) -> bool:
        """Whether ``job`` finished earlier with the very argv it would run now, on the current dataset and (for a
        run that reuses another's skeleton) after that run (a changed budget, flag, dataset or skeleton retrains
        it; steering and evaluation follow the newer checkpoint)."""
        if not self.trained(job.task, job.method):
            return False
        rec = self.train_record(job.task, job.method)
        if read_json(rec).get("argv") != ["lerobot-train", *self.train_argv(job)]:
            return False
        inputs = [self.data_root(job.task) / "meta" / "info.json"]
        if job.needs:
            inputs.append(self.train_record(job.task, job.needs))
        return not stale(rec, *inputs)

    def trained(self, task: str, method: str) -> bool:
        """Whether ``method`` on ``task`` has a finished checkpoint."""
        rec = self.train_record(task, method)
        return (self.ckpt(task, method) / "config.json").is_file() and rec.is_file() and read_json(rec)["rc"] == 0

    def stage_train(self) -> None:
        """Stage: train every policy with lerobot-train (longest first, reusing finished runs)."""
        jobs = self.train_jobs()
        # Longest runs first, so that parallel runs finish together (the classic LPT schedule).
        waves = [sorted((j for j in jobs if (j.needs is None) == first), key=self.estimated_cost, reverse=True)
                 for first in (True, False)]
        for wave in waves:
            items = []
            for job in wave:
                if self.up_to_date(job) and not self.redo("train"):
                    echo(f"  train {job.task}/{job.method}: reusing {self.ckpt(job.task, job.method)}")
                    continue
                if job.needs and not self.trained(job.task, job.needs):
                    self._fail(f"train {job.task}/{job.method}: skipped, {job.needs} did not train")
                    continue
                if job.episodes is not None and not job.episodes:
                    # A result, not a failure: the user's retraining alternative does not exist here.
                    echo(f"  train {job.task}/{job.method}: not run, no demonstration satisfies the preference")
                    write_json(self.train_record(job.task, job.method),
                                {"rc": -1, "reason": "no demonstration satisfies the preference", "episodes": []})
                    continue
                run = self.run_dir(job.task, job.method)
                if run.exists():
                    shutil.rmtree(run)  # lerobot-train refuses an existing output_dir
                run.parent.mkdir(parents=True, exist_ok=True)
                items.append((job, self.train_argv(job), self.train_log(job.task, job.method)))
                if self.o.verbose:
                    echo(f"  lerobot-train {shlex.join(items[-1][1])}\n  (log: {items[-1][2]})")

            def done(job: TrainJob, rc: int, wall: float) -> None:
                rec = {"rc": rc, "wall_s": wall, "policy_type": job.policy_type,
                       "steps": self.s.steps_of(job.task),
                       "batch_size": self.batch_size(job.policy_type), "episodes": job.episodes,
                       "argv": ["lerobot-train", *self.train_argv(job)], "launcher": self.o.launcher}
                write_json(self.train_record(job.task, job.method), rec)
                status = "ok" if rc == 0 else f"FAILED (exit {rc}), see {self.train_log(job.task, job.method)}"
                echo(f"  train {job.task}/{job.method}: {status} in {wall:.0f} s -> {self.ckpt(job.task, job.method)}"
                     if rc == 0 else f"  train {job.task}/{job.method}: {status} in {wall:.0f} s")
                if rc != 0:
                    self.failures.append(f"train {job.task}/{job.method}: exit {rc}")
                    for line in log_tail(self.train_log(job.task, job.method)):
                        echo(f"    | {line}")

            self.trainer.run_all(items, done)
