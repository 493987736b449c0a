"""The stages of a run, in order: data, train, steer, eval, timings, pictures, report.

``Benchmark`` joins the stage mixins (training in ``jobs``, timings, figures) with the stages defined
here; every stage writes under ``output_dir`` and reuses what an earlier run left there.
"""

from __future__ import annotations

import contextlib
import datetime as _dt
import os
import platform
import shutil
import time
import traceback
from collections.abc import Callable
from dataclasses import asdict
from pathlib import Path
from typing import Any

from .common import echo, git_commit, judged_srp, read_json, stale, write_json
from .figures import PictureStage, present_pictures
from .jobs import Trainer, TrainingStage
from .layout import STAGES, Options
from .report import render_report, replace_section
from .suites import suite_flags
from .timings import TimingStage


def pictures_warning(log_path: Path) -> str:
    """Why ``lerobot-restruct steer`` drew no picture, from its warning in the steering's log.

    The warning reads ``warning: pictures not drawn (<reason>); writing the DOT sources instead``; the
    reason may hold parentheses of its own, so the outer pair is matched by depth.
    """
    lines = log_path.read_text(errors="replace").splitlines() if log_path.is_file() else []
    rest = next((ln.split("pictures not drawn", 1)[1].strip() for ln in lines if "pictures not drawn" in ln), "")
    why, depth = "", 0
    for i, ch in enumerate(rest if rest.startswith("(") else ""):
        depth += {"(": 1, ")": -1}.get(ch, 0)
        if depth == 0:
            why = rest[1:i]
            break
    return (f"not drawn: {why}" if why else "not drawn") + (f" (see {log_path})" if log_path.is_file() else "")


class Benchmark(TrainingStage, TimingStage, PictureStage):
    """All stages of one benchmark run; each one reuses what an earlier run left in ``output_dir``."""

    title = "benchmark"  # how the run names itself in its last line

    def __init__(self, opts: Options) -> None:
        super().__init__(opts)
        self.trainer = Trainer(opts.launcher, opts.jobs, opts.threads)

    def stage_title(self, stage: str) -> str:
        """The heading printed when ``stage`` starts."""
        return stage

    # -- stage 1: datasets --------------------------------------------------------------------------
    def stage_data(self) -> None:
        """Stage: generate every task's dataset (reused when present with the suite's number of demonstrations)."""
        from lerobot_restruct.envs.generate import generate_dataset

        for task in self.s.tasks:
            root = self.data_root(task)
            n = self.s.episodes_of(task)
            info = root / "meta" / "info.json"
            if info.is_file() and not self.redo("data"):
                have = read_json(info).get("total_episodes")
                if have == n:
                    echo(f"  data {task}: reusing {root}")
                    continue
                echo(f"  data {task}: {root} holds {have} demonstrations, the suite asks for {n}: generating again")
            if root.exists():
                shutil.rmtree(root)
            t0 = time.perf_counter()
            generate_dataset(task, n, root, seed=0, pixels=self.s.pixels)
            echo(f"  data {task}: {n} demonstrations in {time.perf_counter() - t0:.1f} s -> {root}")

    # -- stage 3: steering --------------------------------------------------------------------------
    def steer_jobs(self) -> list[tuple[str, str, str, str]]:
        """``(task, method, replay, pref)`` of every steered policy."""
        out = []
        for task in self.s.tasks:
            prefs = self.prefs(task)
            for pref in prefs:
                out.append((task, "restruct", "strict", pref))
            if prefs and self.s.replay_ablation:
                out.append((task, "restruct", "none", prefs[0]))
        for task in self.ablation_tasks():
            prefs = self.prefs(task)
            if not prefs:
                continue
            for method in self.ablation_methods(task):
                out.append((task, method, "strict", prefs[0]))
        return out

    def ablation_methods(self, task: str) -> list[str]:
        """The restruct variants trained for the ablations on ``task``."""
        methods = ["restruct_no_ac"]
        methods += [f"restruct_pmm{k}" for k in self.s.pmm_trajs if k < self.main_reps(task)]
        methods += [f"restruct_data{round(100 * f)}" for f in self.s.data_fractions if f < 1.0]
        return methods

    def stage_steer(self) -> None:
        """Steer through ``lerobot-restruct steer``'s own ``run``; strict replay first, then compositional.

        When strict replay rejects every representative trajectory (possible with few of them, e.g. in
        the PMM-data ablation), the benchmark does what the error message advises a user to do and
        retries with ``--replay compositional``; tables mark such cells with a dagger. A preference that
        neither mode can steer is a result ("n/s": not steerable), not a failure of the run.
        """
        from tqdm import tqdm

        from lerobot_restruct.envs import get_task
        from lerobot_restruct.scripts import steer as steer_cli
        from lerobot_restruct.steering.errors import SteeringError

        jobs = self.steer_jobs()
        for task, method, replay, pref in tqdm(jobs, desc="steer", unit="policy"):
            target = self.steered_dir(task, method, replay, pref)
            record = self.steer_record(task, method, replay, pref)
            if not self.redo("steer") and not stale(record, self.ckpt(task, method) / "config.json"):
                rec = read_json(record)
                if rec.get("unsteerable") or (target / "config.json").is_file():
                    echo(f"  steer {task}/{method}/{replay}/{pref}: reusing {target}")
                    continue
            if not self.trained(task, method):
                self._fail(f"steer {task}/{method}/{replay}/{pref}: skipped, {method} did not train")
                continue
            formula = get_task(task).preferences[pref].formula
            target.parent.mkdir(parents=True, exist_ok=True)
            log_path = target.parent / f"{target.name}.log"
            modes = [replay] + (["compositional"] if replay == "strict" else [])
            errors: list[str] = []
            crashed = False
            t0 = time.perf_counter()
            done = None
            with open(log_path, "w") as log, contextlib.redirect_stdout(log), contextlib.redirect_stderr(log):
                for mode in modes:
                    if target.exists():
                        shutil.rmtree(target)
                    argv = [f"--policy.path={self.ckpt(task, method)}", f"--preference={formula}",
                            "--vocabulary=labels", f"--replay={mode}", f"--output_dir={target}"]
                    t0 = time.perf_counter()
                    try:
                        steer_cli.run(steer_cli.build_parser().parse_args(argv))
                    except SteeringError as e:  # the preference cannot be steered this way: a result
                        errors.append(f"{mode}: {e}")
                        print(f"replay {mode}: {e}")
                        continue
                    except Exception as e:  # a bug in a lower layer: keep the benchmark going, keep the trace
                        traceback.print_exc()
                        errors.append(f"{mode}: {type(e).__name__}: {e}")
                        crashed = True
                        break
                    done = (mode, argv)
                    break
            wall = time.perf_counter() - t0
            if done is None:
                if not crashed:
                    write_json(record, {"unsteerable": True, "reason": errors, "replay": replay})
                    echo(f"  steer {task}/{method}/{replay}/{pref}: not steerable ({errors[-1][:160]})")
                else:
                    self._fail(f"steer {task}/{method}/{replay}/{pref}: {errors[-1] if errors else 'failed'}; "
                               f"see {log_path}")
                continue
            mode, argv = done
            info = read_json(target / "steering.json")
            pictures = sorted(p.name for p in target.glob("*.png"))
            skipped = None if pictures else pictures_warning(log_path)
            write_json(record, {"wall_s": wall, "argv": ["lerobot-restruct", "steer", *argv],
                                "timings_ms": info.get("timings_ms", {}), "formula_over_clusters": info.get("formula"),
                                "replay": replay, "replay_used": mode, "strict_error": errors[0] if errors else None,
                                "pictures": pictures, "pictures_skipped": skipped})
            if self.o.verbose:
                how = "" if mode == replay else f", with --replay {mode} ({replay} replay could not)"
                echo(f"  steer {task}/{method}/{replay}/{pref}: {formula} (LTLf over the task's labels{how}) -> "
                     f"{target} in {wall:.1f} s")

    def record_stage_time(self, stage: str, wall: float) -> None:
        """Append this invocation's wall time of ``stage`` to ``stage_times.json`` (a resumed run has several)."""
        path = self.out / "stage_times.json"
        data = read_json(path) if path.is_file() and not (self.o.fresh and stage == "data") else {}
        data.setdefault(stage, []).append({"wall_s": wall, "tasks": list(self.s.tasks),
                                           "date": _dt.datetime.now(_dt.UTC).strftime("%Y-%m-%d %H:%M UTC")})
        write_json(path, data)

    # -- stage 4: evaluation ------------------------------------------------------------------------
    def eval_jobs(self) -> list[tuple[str, str, Path | None, str | None, str]]:
        """``(task, key, policy path, preference, trained method)`` of every evaluation."""
        out: list[tuple[str, str, Path | None, str | None, str]] = []
        for task in self.s.tasks:
            prefs = self.prefs(task)
            for method in self.s.baselines:
                out.append((task, f"{method}__base", self.ckpt(task, method), None, method))
                for pref in prefs:  # reject filtering: the unsteered policy judged against the preference
                    out.append((task, f"{method}__rf__{pref}", self.ckpt(task, method), pref, method))
            for pref in self.s.filtered_preferences:
                if pref in prefs:
                    m = f"act_filtered_{pref}"
                    out.append((task, f"{m}__{pref}", self.ckpt(task, m), pref, m))
            if self.s.base_judged_on_prefs:  # what each preference gets from the unsteered policy
                out += [(task, f"restruct__rf__{p}", self.ckpt(task, "restruct"), p, "restruct") for p in prefs]
            else:
                out.append((task, "restruct__base", self.ckpt(task, "restruct"), None, "restruct"))
        for task, method, replay, pref in self.steer_jobs():
            if method != "restruct":
                base_key = f"{method}__base"
                if not any(k == base_key and t == task for t, k, *_ in out):
                    out.append((task, base_key, self.ckpt(task, method), None, method))
            path = self.steered_dir(task, method, replay, pref)
            out.append((task, f"{method}__{replay}__{pref}", path, pref, method))
        return out

    def stage_eval(self) -> None:
        """Stage: steer restruct and evaluate every policy and preference."""
        from tqdm import tqdm

        from lerobot_restruct.evaluate import evaluate, load_policy

        jobs = self.eval_jobs()
        # Redo an evaluation whose checkpoint (or steering record) is newer than its result.
        todo = [j for j in jobs if self.redo("eval") or stale(
            self.eval_path(j[0], j[1]), *([Path(j[2]) / "config.json", Path(j[2]).parent / f"{Path(j[2]).name}.json"]
                                          if j[2] is not None else []))]
        if len(todo) < len(jobs):
            echo(f"  eval: reusing {len(jobs) - len(todo)} finished evaluation(s)")
        cache: tuple[Path | None, Any] = (None, None)
        for task, key, path, pref, method in tqdm(todo, desc="eval", unit="eval"):
            steer_rec = Path(path).parent / f"{Path(path).name}.json" if path is not None else None
            steer_info = read_json(steer_rec) if steer_rec is not None and steer_rec.is_file() else {}
            if steer_info.get("unsteerable"):
                write_json(self.eval_path(task, key), {"unsteerable": True, "reason": steer_info.get("reason"),
                                                        "method": method, "preference": pref})
                continue
            rec = self.train_record(task, method)
            if rec.is_file() and read_json(rec).get("reason"):
                continue  # deliberately not trained (no demonstration satisfies the preference)
            if path is None or not (Path(path) / "config.json").is_file():
                self._fail(f"eval {task}/{key}: skipped, no checkpoint at {path}")
                continue
            try:
                if cache[0] != path:
                    cache = (path, load_policy(str(path), self.o.device))
                strip = self.strip_path(task, key) if self.s.strips else None
                result = evaluate(str(path), task, pref, self.s.eval_episodes, self.s.eval_seeds,
                                  batch_size=self.s.eval_batch, device=self.o.device, progress=False, policy=cache[1],
                                  strip_path=strip)
            except Exception as e:  # keep the benchmark going; the cell reads "fail"
                self._fail(f"eval {task}/{key}: {type(e).__name__}: {e}")
                traceback.print_exc()
                continue
            data = result.to_json()
            data["params"] = sum(p.numel() for p in cache[1][0].parameters())
            data["method"] = method
            data["replay_used"] = steer_info.get("replay_used")
            write_json(self.eval_path(task, key), data)
            if self.o.verbose:
                echo(f"  eval {task}/{key}: {result.summary()}")

    # -- stage 7: report ----------------------------------------------------------------------------
    def results(self) -> dict[str, Any]:
        """Everything measured, gathered from the stages' files."""
        evals: dict[str, dict[str, Any]] = {}
        for task, key, *_ in self.eval_jobs():
            r = self.result(task, key)
            if r is not None:
                recs = r.get("records") or []
                r = {k: v for k, v in r.items() if k != "records"}
                # A fixed scene and a deterministic policy repeat the very same rollout: say so in the report.
                # (Only among successes: failed rollouts all run to the time limit anyway.)
                r["identical_rollouts"] = (len({(e["success"], e["satisfied"], e["length"]) for e in recs}) <= 1
                                           if len(recs) > 1 and any(e["success"] for e in recs) else None)
            evals.setdefault(task, {})[key] = r
        train = {}
        for job in self.train_jobs():
            rec = self.train_record(job.task, job.method)
            train.setdefault(job.task, {})[job.method] = read_json(rec) if rec.is_file() else None
        steer = {}
        for task, method, replay, pref in self.steer_jobs():
            rec = self.steer_record(task, method, replay, pref)
            steer.setdefault(task, {})[f"{method}__{replay}__{pref}"] = read_json(rec) if rec.is_file() else None
        timings = read_json(self.out / "timings.json") if (self.out / "timings.json").is_file() else {}
        pics = self.pictures_dir() / "pictures.json"
        return {
            "suite": asdict(self.s),
            "command": self.o.command,
            "machine": self.o.machine,
            "device": self.o.device,
            "jobs": self.o.jobs,
            "commit": git_commit(),
            "date": _dt.datetime.now(_dt.UTC).strftime("%Y-%m-%d %H:%M UTC"),
            "python": platform.python_version(),
            "train": train,
            "steer": steer,
            "eval": evals,
            "timings": timings,
            "pictures": present_pictures(read_json(pics), self.pictures_dir()) if pics.is_file() else {},
            "targets": self.targets(),
            "stage_times": read_json(self.out / "stage_times.json") if (self.out / "stage_times.json").is_file()
            else {},
            "failures": self.all_failures or self.failures,
        }

    def targets(self) -> list[dict[str, Any]]:
        """The issue's targets per task and preference: SRP margin >= 30 points, base SR within 5 points."""
        rows = []
        for task in self.s.tasks:
            base = self.best_baseline(task, None)
            r_base = self.result(task, "restruct__base")
            b_base = self.result(task, f"{base}__base") if base else None
            for pref in self.prefs(task):
                bb = self.best_baseline(task, pref)
                rb = self.result(task, f"{bb}__rf__{pref}") if bb else None
                rs = self.result(task, f"restruct__strict__{pref}")
                if rs is not None and rs.get("unsteerable"):
                    rs = {"srp": 0.0, "sr": 0.0}  # not steerable: ReStruct cannot satisfy it at all
                row: dict[str, Any] = {"task": task, "preference": pref, "best_baseline": bb,
                                       "restruct_srp": judged_srp(rs), "baseline_srp": judged_srp(rb),
                                       "metric": "5/5" if (rb or rs or {}).get("k_of_5") else "SRP",
                                       "restruct_base_sr": r_base["sr"] if r_base else None,
                                       "baseline_base_sr": b_base["sr"] if b_base else None}
                row["srp_margin_met"] = (None if rs is None or rb is None
                                         else row["restruct_srp"] - row["baseline_srp"] >= 0.30 - 1e-9)
                row["base_sr_met"] = (None if r_base is None or b_base is None
                                      else r_base["sr"] >= b_base["sr"] - 0.05 - 1e-9)
                rows.append(row)
        return rows

    def stage_report(self) -> None:
        """Stage: render the report and replace its section of BENCHMARKS.md."""
        res = self.results()
        write_json(self.out / "results.json", res)
        md = render_report(res, image_prefix="pictures")
        path = self.out / f"BENCHMARKS_{self.s.name}.md"
        path.write_text(f"# Suite benchmark (lerobot-restruct benchmark --suite {suite_flags(self.s.name)})\n\n{md}")
        echo(f"  report: {path}")
        prefix = "pictures"
        if self.o.images_dir is not None:
            self.o.images_dir.mkdir(parents=True, exist_ok=True)
            for f in sorted(self.pictures_dir().glob("*.png")):
                shutil.copy2(f, self.o.images_dir / f.name)
            root = self.o.benchmarks_md.parent if self.o.benchmarks_md else Path.cwd()
            try:
                prefix = os.path.relpath(self.o.images_dir, root)
            except ValueError:
                prefix = str(self.o.images_dir)
            echo(f"  pictures copied to {self.o.images_dir}")
        if self.o.benchmarks_md is not None:
            section = f"## Suite benchmark (lerobot-restruct benchmark --suite {suite_flags(self.s.name)})"
            body = render_report(res, image_prefix=prefix)
            replace_section(self.o.benchmarks_md, section, body)
            echo(f"  {self.o.benchmarks_md}: section {section!r} updated")

    # -- driver -------------------------------------------------------------------------------------
    def run(self) -> int:
        """Run every stage of the suite; returns the exit status (1 if a stage failed)."""
        t0 = time.perf_counter()
        self.out.mkdir(parents=True, exist_ok=True)
        stages: list[tuple[str, Callable[[], None]]] = [
            ("data", self.stage_data), ("train", self.stage_train), ("steer", self.stage_steer),
            ("eval", self.stage_eval), ("timings", self.stage_timings), ("pictures", self.stage_pictures),
            ("report", self.stage_report),
        ]
        chosen = [(n, f) for n, f in stages if n in self.o.stages]
        if "train" in self.o.stages:
            self.trainer.warm_up()
        fail_path = self.out / "failures.json"
        by_stage: dict[str, list[str]] = read_json(fail_path) if fail_path.is_file() and not self.o.fresh else {}
        for i, (name, fn) in enumerate(chosen, 1):
            echo(f"\n[{i}/{len(chosen)}] {self.stage_title(name)}  ({time.perf_counter() - t0:.0f} s so far)")
            before = len(self.failures)
            t_stage = time.perf_counter()
            if name == "report":  # the report lists the failures of every stage, this run's or an earlier one's
                self.all_failures = [f for st in STAGES if st != "report" for f in by_stage.get(st, [])]
            fn()
            by_stage[name] = self.failures[before:]
            write_json(fail_path, by_stage)
            if name != "report":
                self.record_stage_time(name, time.perf_counter() - t_stage)
        echo(f"\n{self.title} {self.s.name} finished in {time.perf_counter() - t0:.0f} s; results: {self.out}")
        if self.failures:
            echo(f"{len(self.failures)} failure(s):\n  " + "\n  ".join(self.failures))
            return 1
        earlier = [f for st, fs in by_stage.items() if st not in self.o.stages for f in fs]
        if earlier:
            echo(f"{len(earlier)} failure(s) of earlier runs remain in stages not rerun: {earlier}")
        return 0
