"""``lerobot-restruct benchmark`` end to end on the micro suite, and its markdown section handling.

The micro run trains every policy for a few steps, so its numbers mean nothing: the test checks that
every stage ran and that results.json and the report hold every table, never how well anything does.
"""

from __future__ import annotations

import json
import os
from dataclasses import asdict, replace
from pathlib import Path

import pytest

from lerobot_restruct import benchmark
from lerobot_restruct.benchmark import SUITES, render_report, replace_section
from lerobot_restruct.scripts import benchmark as benchmark_command
from lerobot_restruct.scripts.benchmark import main

TABLES = (
    "### Table 1: Base SR and preference SR/SRP",
    "### Table 3: skill_chain, first k of 5 skills in the asked order (%)",
    "### Table 4: ablations (phi1)",
    "### Appendix: representative trajectories for the PMM (PMM-data ablation, phi1)",
    "### Appendix: demonstrations for the base policy (base-data ablation, phi1)",
    "### Timings",
    "### Pictures",
    "### Targets",
)


@pytest.fixture(scope="module")
def micro_run(tmp_path_factory: pytest.TempPathFactory) -> tuple[int, Path, Path, Path]:
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    os.environ["HF_HUB_OFFLINE"] = "1"
    tmp = tmp_path_factory.mktemp("bench")
    out, md, images = tmp / "out", tmp / "BENCHMARKS.md", tmp / "images"
    md.write_text("# Benchmarks\n\n## Someone else's section\n\nkeep me\n")
    rc = main(["--suite", "micro", f"--output_dir={out}", f"--benchmarks_md={md}", f"--images_dir={images}"])
    return rc, out, md, images


def test_micro_suite_runs_every_stage(micro_run: tuple[int, Path, Path, Path]) -> None:
    rc, out, _, _ = micro_run
    res = json.loads((out / "results.json").read_text())
    assert res["failures"] == [], res["failures"]
    assert rc == 0
    suite = SUITES["micro"]
    # every training run finished (or had no demonstrations to train on), with its exact argv recorded
    for task, runs in res["train"].items():
        for method, rec in runs.items():
            assert rec is not None, (task, method)
            assert rec["rc"] == 0 or rec.get("reason"), (task, method, rec)
            if rec["rc"] == 0:
                assert rec["argv"][0] == "lerobot-train" and f"--steps={suite.steps_of(task)}" in rec["argv"]
                assert (out / "train" / task / method / "checkpoints" / "last" / "pretrained_model").is_dir()
    # per-task budgets and the ready configs reach lerobot-train
    assert suite.steps_of("skill_chain") == 2 != suite.steps_of("stack_cube")
    sc = res["train"]["skill_chain"]["restruct"]["argv"]
    assert "--policy.extraction.state_keys=observation.state" in sc and "--policy.scheduler_decay_steps=2" in sc
    info = json.loads((out / "data" / "skill_chain" / "meta" / "info.json").read_text())
    assert info["total_episodes"] == suite.episodes_of("skill_chain") == 6
    # reject filtering: the baselines' preference SRP comes from unsteered rollouts judged on the labels
    for task in suite.tasks:
        ev = res["eval"][task]
        for key in ("act__base", "act__rf__phi1", "diffusion__base", "diffusion__rf__phi1", "restruct__base",
                    "restruct__strict__phi1", "restruct__none__phi1"):
            r = ev[key]
            assert r is not None, (task, key)
            if not r.get("unsteerable"):
                assert 0.0 <= r["srp"] <= r["sr"] <= 1.0
                assert r["episodes"] == suite.eval_episodes * len(suite.eval_seeds)
        assert ev["act__rf__phi1"] and ev["act__rf__phi1"]["formula"]
    assert res["eval"]["skill_chain"]["act__rf__phi1"]["k_of_5"] is not None
    for key in ("restruct_no_ac__base", "restruct_pmm2__base", "restruct_data50__base"):
        assert res["eval"]["stack_cube"][key] is not None, key
    lat = res["timings"]["latency"]["rows"]
    want = {(p, b) for p in ("restruct", "act", "diffusion") for b in (1, 32)}
    assert {(r["policy"], r["batch"]) for r in lat} == want
    dfa = res["timings"]["dfa"]["rows"]
    assert dfa and all(r["builtin_ms"] is not None and r["builtin_ms"] > 0 for r in dfa)
    pics = res["pictures"]
    assert pics["skeletons"]["stack_cube"] and pics["episode_lengths"]["stack_cube"] and pics["tubes"]
    for f in (out / "pictures").glob("*.png"):
        assert f.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert (out / "pictures" / pics["tubes"]["file"]).is_file()


def test_micro_report_has_every_table(micro_run: tuple[int, Path, Path, Path]) -> None:
    _, out, md, images = micro_run
    report = (out / "BENCHMARKS_micro.md").read_text()
    for title in TABLES:
        assert title in report, title
    assert "lerobot-restruct benchmark --suite micro" in report and "machine:" in report and "seeds 0" in report
    text = md.read_text()
    assert "## Someone else's section\n\nkeep me\n" in text  # other sections untouched
    assert text.count("## Suite benchmark (lerobot-restruct benchmark --suite micro)") == 1
    for title in TABLES:
        assert title in text
    assert sorted(p.name for p in images.glob("*.png")) == sorted(p.name for p in (out / "pictures").glob("*.png"))
    # rerunning reuses every finished stage and rewrites the same section in place (no duplicate)
    rc = main(["--suite", "micro", f"--output_dir={out}", f"--benchmarks_md={md}", "--images_dir=none",
               "--stages=report"])
    assert rc == 0
    again = md.read_text()
    assert again.count("## Suite benchmark (lerobot-restruct benchmark --suite micro)") == 1
    assert "keep me" in again


def test_a_rerun_retrains_only_what_changed(micro_run: tuple[int, Path, Path, Path]) -> None:
    _, out, _, _ = micro_run
    suite = SUITES["micro"]
    same = benchmark.Benchmark(benchmark.Options(suite=suite, output_dir=out))
    jobs = [j for j in same.train_jobs() if same.trained(j.task, j.method)]
    assert jobs and all(same.up_to_date(j) for j in jobs)
    # More steps by default: stack_cube's runs are stale, skill_chain's (its own budget) are not.
    more = benchmark.Benchmark(benchmark.Options(suite=replace(suite, steps=suite.steps + 1),
                                                 output_dir=out))
    stale = {(j.task, j.method) for j in more.train_jobs() if more.trained(j.task, j.method) and not more.up_to_date(j)}
    assert ("stack_cube", "restruct") in stale and ("stack_cube", "act") in stale
    assert not any(task == "skill_chain" for task, _ in stale)
    # A retrained main model makes the runs that reuse its skeleton stale, not the others.
    rec = same.train_record("stack_cube", "restruct")
    # Newer than every record (a loaded machine can take minutes between the two waves of runs).
    later = max(p.stat().st_mtime for p in rec.parent.glob("*.json")) + 60
    os.utime(rec, (later, later))
    needs = {(j.task, j.method) for j in jobs if not same.up_to_date(j)}
    assert ("stack_cube", "restruct_no_ac") in needs and ("stack_cube", "restruct_data50") in needs
    assert ("stack_cube", "restruct") not in needs and ("stack_cube", "act") not in needs


def test_replace_section_keeps_other_sections(tmp_path: Path) -> None:
    md = tmp_path / "B.md"
    md.write_text("# B\n\n## A\n\na\n\n## Suite benchmark (x)\n\nold\n\n## C\n\nc\n")
    replace_section(md, "## Suite benchmark (x)", "new body")
    assert md.read_text() == "# B\n\n## A\n\na\n\n## Suite benchmark (x)\n\nnew body\n\n## C\n\nc\n"
    replace_section(tmp_path / "new.md", "## S", "body")
    assert (tmp_path / "new.md").read_text() == "# Benchmarks\n\n## S\n\nbody\n"


def test_bad_arguments_are_rejected_before_anything_runs(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    out = tmp_path / "o"
    assert main(["--suite", "micro", f"--output_dir={out}", "--tasks=stack_cub"]) == 2
    assert "unknown task" in capsys.readouterr().err and not out.exists()
    assert main(["--suite", "micro", f"--output_dir={out}", "--stages=trian"]) == 2
    assert "unknown stage" in capsys.readouterr().err and not out.exists()


def test_report_marks_missing_cells(tmp_path: Path) -> None:
    res = {
        "suite": asdict(SUITES["micro"]), "command": "c", "machine": "m", "device": "cpu", "commit": "x",
        "date": "d", "train": {}, "steer": {}, "timings": {}, "pictures": {}, "targets": [], "failures": ["boom"],
        "eval": {"stack_cube": {"restruct__strict__phi1": {"unsteerable": True}}},
    }
    text = render_report(res)
    assert "n/s" in text and "fail" in text and "boom" in text


def test_small_suite_budgets_and_schedule(tmp_path: Path) -> None:
    """Per-task budgets reach the argv, and the longest runs are scheduled first (no training here)."""
    bench = benchmark.Benchmark(benchmark.Options(suite=SUITES["small"], output_dir=tmp_path))
    jobs = bench.train_jobs()
    by_key = {(j.task, j.method): j for j in jobs}
    peg = bench.train_argv(by_key[("peg_insert", "restruct")])
    assert "--steps=2500" in peg and "--policy.entry_lists=with_loop" in peg  # budget and ready config
    assert "--policy.extraction.representatives.min_episodes=200" in peg  # every demonstration is representative
    assert "--steps=500" in bench.train_argv(by_key[("stack_cube", "diffusion")])
    order = sorted(jobs, key=bench.estimated_cost, reverse=True)
    rank = {(j.task, j.method): i for i, j in enumerate(order)}
    assert rank[("peg_insert", "restruct")] < rank[("seq_push", "act")] < rank[("stack_cube", "diffusion")]


def test_rehearsal_keeps_the_suite_and_shrinks_the_sizes(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    full, micro = SUITES["full"], SUITES["micro"]
    r = benchmark.rehearsal(full)
    assert (r.tasks, r.preferences, r.ablation_tasks) == (full.tasks, full.preferences, full.ablation_tasks)
    assert r.pixels and r.ready_configs
    assert all(r.episodes_of(t) == micro.episodes and r.steps_of(t) == micro.steps for t in r.tasks)
    assert (r.eval_episodes, r.eval_seeds) == (micro.eval_episodes, micro.eval_seeds)
    assert r.tube_rollouts == micro.tube_rollouts
    # The suite's own policy flags stay (no ImageNet download), the micro sizes replace the default ones once.
    assert "--policy.pretrained_backbone_weights=null" in r.act_args and "--policy.dim_model=32" in r.act_args
    assert "--policy.crop_shape=[84,84]" in r.diffusion_args and "--policy.horizon=8" in r.diffusion_args
    for args in (r.act_args, r.diffusion_args, r.restruct_args):
        flags = [a.split("=", 1)[0] for a in args]
        assert len(flags) == len(set(flags)), args
    assert benchmark.suite_flags(r.name) == "full --rehearse" and benchmark.suite_flags("small") == "small"
    out = tmp_path / "o"
    assert main(["--suite", "micro", "--rehearse", f"--output_dir={out}"]) == 2
    assert "already has them" in capsys.readouterr().err and not out.exists()
    args = benchmark_command.build_parser().parse_args(["--suite", "full", "--rehearse", f"--output_dir={out}"])
    opts = benchmark_command.options_from_args(args, ["--suite", "full", "--rehearse"])
    assert opts.suite == r and opts.benchmarks_md is None and opts.images_dir is None


def test_episode_length_figure_skips_an_unsteerable_preference(tmp_path: Path) -> None:
    """A phi1 that steering could not satisfy has no rollouts: the figure shows the baseline alone."""
    bench = benchmark.Benchmark(benchmark.Options(suite=SUITES["micro"], output_dir=tmp_path))
    benchmark.write_json(bench.eval_path("stack_cube", "restruct__strict__phi1"), {"unsteerable": True, "reason": "x"})
    records = [{"length": n, "success": True, "satisfied": True} for n in (40, 42, 45)]
    for method in ("act", "diffusion"):
        benchmark.write_json(bench.eval_path("stack_cube", f"{method}__rf__phi1"),
                             {"sr": 1.0, "srp": 1.0, "records": records})
    info = bench.episode_length_figure("stack_cube", tmp_path / "len.png")
    assert info is not None and (tmp_path / "len.png").is_file()
    assert info == {"ACT (reject filtering)": {"n": 3, "median": 42}}


def test_parallel_runs_report_each_child_exit_status(tmp_path: Path) -> None:
    # Runs started from several threads once read 255 for children that exited normally (two threads
    # polled one forkserver status pipe). A bad flag makes each run exit at once with draccus' status 2;
    # every one of them must come back as 2, never as 255.
    trainer = benchmark.Trainer("fork", jobs=4, threads=1)
    items = [(i, ["--no_such_flag=1"], tmp_path / f"{i}.log") for i in range(24)]
    seen: dict[int, int] = {}
    trainer.run_all(items, lambda key, rc, wall: seen.__setitem__(key, rc))
    assert sorted(seen) == list(range(24))
    assert set(seen.values()) == {2}, seen
    assert "no_such_flag" in (tmp_path / "0.log").read_text()


def test_log_tail_reads_progress_bars_as_lines(tmp_path: Path) -> None:
    log = tmp_path / "run.log"
    log.write_text("start\nTraining: 1/2\rTraining: 2/2\r\n\nTraceback (most recent call last):\nValueError: bad\n")
    tail = benchmark.log_tail(log, lines=3)
    assert tail == ["Training: 2/2", "Traceback (most recent call last):", "ValueError: bad"]
    assert benchmark.log_tail(tmp_path / "missing.log") == []


def test_pictures_manifest_and_report_name_only_drawn_files(tmp_path: Path) -> None:
    """Skeleton pictures the steering could not draw: the manifest and the report say so, and name no file."""
    suite = replace(SUITES["micro"], tasks=("stack_cube",), tube_task="")
    bench = benchmark.Benchmark(benchmark.Options(suite=suite, output_dir=tmp_path))
    src = bench.steered_dir("stack_cube", "restruct", "strict", "phi1")
    src.mkdir(parents=True)
    (src / "config.json").write_text("{}")
    why = "not drawn: no Graphviz (see phi1.log)"
    benchmark.write_json(bench.steer_record("stack_cube", "restruct", "strict", "phi1"),
                         {"pictures": [], "pictures_skipped": why})
    pics = bench.pictures_dir()
    # An earlier run's manifest names a picture this run did not draw.
    earlier = {"skeletons": {"stack_cube": {"base": "stack_cube_skeleton_base.png"}}}
    benchmark.write_json(pics / "pictures.json", earlier)
    bench.stage_pictures()
    manifest = benchmark.read_json(pics / "pictures.json")
    assert "skeletons" not in manifest and manifest["skipped"] == {"stack_cube skeletons": why}
    res = {
        "suite": asdict(suite), "command": "c", "machine": "m", "device": "cpu", "commit": "x", "date": "d",
        "train": {}, "steer": {}, "timings": {}, "pictures": manifest, "targets": [], "failures": [], "eval": {},
    }
    text = render_report(res)
    assert f"Not drawn: stack_cube skeletons ({why})." in text and ".png" not in text
    # A picture deleted after the pictures stage is dropped from what the report names.
    (pics / "a.png").write_bytes(b"\x89PNG\r\n\x1a\n")
    kept = benchmark.present_pictures({"skeletons": {"t": {"base": "a.png", "phi1": "gone.png"}},
                                       "tubes": {"file": "gone_too.png"}}, pics)
    assert kept["skeletons"] == {"t": {"base": "a.png"}} and "tubes" not in kept
    assert set(kept["skipped"]) == {"t skeletons", "deviation tubes"}


def test_pictures_warning_reads_the_reason_from_the_steer_log(tmp_path: Path) -> None:
    log = tmp_path / "phi1.log"
    log.write_text("summary\nwarning: pictures not drawn (no dot (exit 1)); writing the DOT sources instead\n")
    assert benchmark.runner.pictures_warning(log) == f"not drawn: no dot (exit 1) (see {log})"
    assert benchmark.runner.pictures_warning(tmp_path / "missing.log") == "not drawn"  # names no missing file
