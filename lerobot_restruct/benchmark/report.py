"""Stage 7's Markdown: the paper-style tables of a ``results.json``, and the ``BENCHMARKS.md`` section it replaces."""

from __future__ import annotations

import os
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

from .suites import METHOD_NAMES, main_reps, task_budget


def pct(x: float | None) -> str:
    """A rate in % with one decimal, "fail" when it was not measured."""
    return "fail" if x is None else f"{100 * x:.1f}"


def cell(r: dict[str, Any] | None, key: str, missing: str = "fail") -> str:
    """A table cell: ``r[key]`` in %, "n/s" for a preference that could not be steered, a dagger for a cell
    whose policy was steered with compositional replay after strict replay rejected every trajectory."""
    if r is None:
        return missing
    if r.get("unsteerable"):
        return "n/s"
    value: Any = r
    for part in key.split("."):
        value = value.get(part) if isinstance(value, dict) else None
    if value is None:
        return missing
    return f"{100 * value:.1f}" + ("†" if r.get("replay_used") == "compositional" else "")


def _row(cells: Iterable[Any]) -> str:
    return "| " + " | ".join(str(c) for c in cells) + " |"


def _table(header: Sequence[str], rows: Sequence[Sequence[Any]]) -> str:
    lines = [_row(header), "|" + "|".join("---" for _ in header) + "|"]
    lines += [_row(r) for r in rows]
    return "\n".join(lines)


def _get(res: dict[str, Any], task: str, key: str) -> dict[str, Any] | None:
    return (res["eval"].get(task) or {}).get(key)


def _prefs(res: dict[str, Any], task: str) -> list[str]:
    from lerobot_restruct.envs import get_task

    defined = get_task(task).preferences
    return [p for p in res["suite"]["preferences"] if p in defined]


def _provenance(res: dict[str, Any], what: str = "") -> str:
    s = res["suite"]
    seeds = ",".join(str(x) for x in s["eval_seeds"])
    return (f"*{what}Command: `{res['command']}`; evaluation seeds {seeds} x {s['eval_episodes']} episodes "
            f"(= {len(s['eval_seeds']) * s['eval_episodes']} rollouts a cell); training: {_budget_text(s)}, batch "
            f"{s['batch_size']}{_restruct_batch(s)}, seed 1000 (demonstrations: generation seed 0)"
            f"{_ready_text(s)}; machine: {res['machine']}; commit {res['commit']}, {res['date']}.*")


def _budget_text(s: dict[str, Any]) -> str:
    """``500 steps, 50 demonstrations a task``, or the per-task budgets where the suite has them."""
    per = {t: task_budget(s, t) for t in s["tasks"]}
    if len(set(per.values())) <= 1:
        n, steps = next(iter(per.values()), (s["episodes"], s["steps"]))
        return f"{steps} steps, {n} demonstrations a task"
    return "steps / demonstrations per task " + ", ".join(f"{t} {st:,} / {n}" for t, (n, st) in per.items())


def _ready_text(s: dict[str, Any]) -> str:
    return ("; restruct with its task's ready config (`configs/policy/<task>.json`)" if s.get("ready_configs")
            else "")


def _restruct_batch(s: dict[str, Any]) -> str:
    rb = s.get("restruct_batch_size")
    return f" (ReStruct: batch {rb}, same steps)" if rb and rb != s["batch_size"] else ""


def _made_by(res: dict[str, Any]) -> str:
    """The one-line provenance under each table."""
    s = res["suite"]
    return (f"*Made by `{res['command']}`; seeds {','.join(str(x) for x in s['eval_seeds'])} x "
            f"{s['eval_episodes']} episodes; training: {_budget_text(s)}, batch {s['batch_size']}"
            f"{_restruct_batch(s)}; machine: {res['machine']}.*")


def render_report(res: dict[str, Any], image_prefix: str = "pictures") -> str:
    """The paper-style tables of a ``results.json``, as markdown (headings at level 3)."""
    s = res["suite"]
    out: list[str] = []

    def table(header: Sequence[str], rows: Sequence[Sequence[Any]]) -> str:
        return _table(header, rows) + "\n\n" + _made_by(res)

    def phi1_cells(task: str, base_key: str, phi1_key: str) -> list[str]:
        """``task``'s Base SR, phi1 SR and phi1 SRP cells: the unsteered run ``base_key``, the steered ``phi1_key``."""
        base, phi1 = _get(res, task, base_key), _get(res, task, phi1_key)
        return [cell(base, "sr"), cell(phi1, "sr"), cell(phi1, "srp")]

    out.append(
        "ReStruct against LeRobot's ACT and Diffusion Policy trained with `lerobot-train` on the same "
        "demonstrations and the same number of training steps (batch sizes and training wall times below). "
        "Baselines are steered by **reject filtering**, as the paper's "
        "behaviour-cloning baselines: the policy runs unsteered and a rollout counts only if it satisfies the "
        "preference, so their preference SR equals their SRP. ReStruct is steered with "
        "`lerobot-restruct steer --vocabulary=labels` (LTLf over the task's labels, grounded to clusters). "
        "SR/SRP in %, mean over seeds; SRP is judged on the simulator's ground-truth labels.")
    out.append(_provenance(res))
    out.append(
        "Model sizes: ACT " + (" ".join(f"`{a}`" for a in s["act_args"]) or "LeRobot defaults")
        + "; Diffusion " + (" ".join(f"`{a}`" for a in s["diffusion_args"]) or "LeRobot defaults")
        + "; ReStruct " + (" ".join(f"`{a}`" for a in s["restruct_args"])
                           or ("each task's ready config (`configs/policy/<task>.json`; the exact flags are in each "
                               "run's `train.json`)" if s.get("ready_configs") else "defaults"))
        + ", every demonstration representative (the action lists hold all of them). Everything else is "
        "LeRobot's default."
        + (" Observations include camera images." if s["pixels"] else " Observations: state and environment state.")
    )
    st = res.get("stage_times") or {}
    if st:
        total = sum(x["wall_s"] for runs in st.values() for x in runs)
        runs = max(len(v) for v in st.values())
        train_sum = sum((r or {}).get("wall_s", 0.0) for t in res["train"].values() for r in t.values() if r)
        out.append(f"Wall time of the stages, summed over the {runs} invocation(s) of the command that produced "
                   f"these outputs (the command resumes from its output_dir): "
                   + ", ".join(f"{k} {sum(x['wall_s'] for x in v) / 60:.1f} min" for k, v in st.items())
                   + f"; total {total / 60:.1f} min (the training runs themselves: {train_sum / 60:.1f} min of wall "
                   f"time, up to {res.get('jobs', 1)} side by side).")
    out.append("Legend: `fail` = the stage failed (see the failures below); `n/s` = not steerable (no "
               "representative trajectory, nor a stitching of them, satisfies the preference); `†` = strict replay "
               "rejected every representative trajectory and the policy was steered with `--replay compositional`; "
               "`—` = not run.")
    if res["failures"]:
        out.append("**Failures in this run** (their cells read `fail`): " + "; ".join(res["failures"]))

    # Table 1
    t1 = [t for t in s["tasks"] if t != "skill_chain"]
    if t1:
        out.append("### Table 1: Base SR and preference SR/SRP")
        header = ["Method"]
        for t in t1:
            header.append(f"{t} Base SR")
            for p in _prefs(res, t):
                header += [f"{t} {p} SR", f"{t} {p} SRP"]
        rows = []
        for m in ("act", "diffusion"):
            row: list[Any] = [f"{METHOD_NAMES[m]} (reject filtering)"]
            for t in t1:
                b = _get(res, t, f"{m}__base")
                row.append(cell(b, "sr"))
                for p in _prefs(res, t):
                    r = _get(res, t, f"{m}__rf__{p}")
                    row += [cell(r, "srp")] * 2
            rows.append(row)
        row = ["ACT retrained on preference-filtered demos"]
        for t in t1:
            row.append("—")
            for p in _prefs(res, t):
                r = _get(res, t, f"act_filtered_{p}__{p}")
                row += [cell(r, "sr", "—"), cell(r, "srp", "—")]
        rows.append(row)
        row = ["**ReStruct**"]
        for t in t1:
            b = _get(res, t, "restruct__base")
            row.append(cell(b, "sr"))
            for p in _prefs(res, t):
                r = _get(res, t, f"restruct__strict__{p}")
                row += [cell(r, "sr"), cell(r, "srp")]
        rows.append(row)
        out.append(table(header, rows))
        same = []
        for t in t1:
            evs = [r for r in (res["eval"].get(t) or {}).values() if r and r.get("identical_rollouts") is not None]
            n_same = sum(bool(r["identical_rollouts"]) for r in evs)
            if n_same:
                same.append(f"{t}: {n_same} of {len(evs)}")
        if same:
            out.append("Evaluations in which every rollout was the same (same outcome and length; a fixed scene and "
                       "a deterministic policy, so the cell can only read 0 or 100): " + "; ".join(same) + ".")
        out.append("The ACT retrain row is not in the paper: it is the LeRobot user's other option (retraining on "
                   "the demonstrations that satisfy the preference), with the same step budget; — where no "
                   "demonstration satisfies the preference or it was not run (only for "
                   f"{', '.join(s['filtered_preferences'])}).")

    # Table 3
    if "skill_chain" in s["tasks"]:
        out.append("### Table 3: skill_chain, first k of 5 skills in the asked order (%)")
        prefs = _prefs(res, "skill_chain")
        header = ["Method", "Params (M)"] + [f"{p} {k}/5" for p in prefs for k in (3, 4, 5)]
        rows = []
        keys = [("ACT (reject filtering)", "act__rf__{p}"),
                ("Diffusion Policy (reject filtering)", "diffusion__rf__{p}"),
                ("ACT retrained on preference-filtered demos", "act_filtered_{p}__{p}"),
                ("**ReStruct**", "restruct__strict__{p}")]
        for label, pattern in keys:
            row = [label]
            params = None
            cells = []
            for p in prefs:
                r = _get(res, "skill_chain", pattern.format(p=p))
                params = params or (r or {}).get("params")
                for k in (3, 4, 5):
                    cells.append(cell(r, f"k_of_5.{k}/5", "—"))
            row.append(f"{params / 1e6:.3f}" if params else "—")
            rows.append(row + cells)
        out.append(table(header, rows))
        out.append("For the unsteered baselines k/5 is measured on their own rollouts: how far they get in the asked "
                   "order by chance (the demonstrations do random subsets of the skills in random orders).")

    # Table 4
    abl_tasks = [t for t in s["tasks"] if t != "skill_chain" and _prefs(res, t)]
    if abl_tasks:
        out.append("### Table 4: ablations (phi1)")
        header = ["Method"] + [f"{t} {c}" for t in abl_tasks for c in ("Base SR", "phi1 SR", "phi1 SRP")]
        rows = []
        for label, base_key, key in (("**ReStruct**", "restruct__base", "restruct__strict__phi1"),
                                     ("w/o Replay", "restruct__base", "restruct__none__phi1"),
                                     ("w/o Attention + Clamp", "restruct_no_ac__base", "restruct_no_ac__strict__phi1")):
            row = [label]
            for t in abl_tasks:
                ran = t in s["ablation_tasks"] or "no_ac" not in key
                row += phi1_cells(t, base_key, key) if ran else ["—"] * 3
            rows.append(row)
        out.append(table(header, rows))
        out.append("w/o Replay: the product skeleton with the base action lists (`--replay none`); its Base SR is "
                   "ReStruct's (same unsteered policy). w/o Attention + Clamp: trained separately with "
                   "`--policy.use_attention_clamp=false` on ReStruct's skeleton (each list collapses to its mean); "
                   f"trained only on {', '.join(s['ablation_tasks'])} (— elsewhere).")

        ab = [t for t in s["ablation_tasks"] if t in s["tasks"]]
        if ab:
            out.append("### Appendix: representative trajectories for the PMM (PMM-data ablation, phi1)")
            header = ["Method"] + [f"{t} {c}" for t in ab for c in ("Base SR", "phi1 SR", "phi1 SRP")]
            rows = []
            mains = [main_reps(s, t) for t in ab]
            for k in [None, *sorted(s["pmm_trajs"], reverse=True)]:
                if k is not None and all(k >= n for n in mains):
                    continue  # that count is the main model's (every demonstration) on each task
                row = [f"**ReStruct (all {' / '.join(str(n) for n in mains)} trajs)**" if k is None else f"- {k} trajs"]
                for t, n in zip(ab, mains, strict=True):
                    if k is not None and k >= n:
                        row += ["—"] * 3
                        continue
                    m = "restruct" if k is None else f"restruct_pmm{k}"
                    row += phi1_cells(t, f"{m}__base", f"{m}__strict__phi1")
                rows.append(row)
            out.append(table(header, rows))
            out.append("Each row is trained separately (`--policy.extraction.representatives.min_episodes=K`), on "
                       "100 % of the demonstrations; with fewer demonstrations than K all of them are representative.")
            out.append("### Appendix: demonstrations for the base policy (base-data ablation, phi1)")
            rows = []
            for f in sorted(s["data_fractions"], reverse=True):
                m = "restruct" if f >= 1.0 else f"restruct_data{round(100 * f)}"
                row = [f"**ReStruct ({round(100 * f)} % demos)**" if f >= 1.0 else f"- {round(100 * f)} % demos"]
                for t in ab:
                    row += phi1_cells(t, f"{m}__base", f"{m}__strict__phi1")
                rows.append(row)
            out.append(table(header, rows))
            out.append("The controller is trained on the first X % of the demonstrations (`--dataset.episodes`); "
                       "the skeleton is ReStruct's, extracted from all of them (`--policy.skeleton_path`).")

    # Timings
    out.append("### Timings")
    lat = (res["timings"] or {}).get("latency")
    if lat:
        rows = []
        for r in lat["rows"]:
            if "error" in r:
                rows.append([r["policy"], "—", "—", "—", "—", "—", r["error"]])
                continue
            rows.append([METHOD_NAMES.get(r["policy"], r["policy"]), r["batch"], r["what"], f"{r['mean_ms']:.3f}",
                         f"{r['median_ms']:.3f}", f"{r['p90_ms']:.3f}", f"{r['params'] / 1e6:.3f}"])
        out.append(f"`select_action` latency on {lat['task']} observations (trained checkpoints, device "
                   f"{res['device']}, torch threads 1). ACT and Diffusion act in chunks: their `select_action` "
                   "mostly pops a queue (the mean over calls is the amortised cost, the median is a queue pop), so a "
                   "full model call (empty queue) is shown too.")
        out.append(table(["Policy", "Batch", "What", "Mean ms", "Median ms", "p90 ms", "Params (M)"], rows))
    rows = []
    for t, runs in res["train"].items():
        for m, r in runs.items():
            if not r:
                rows.append([t, m, "—", "—", "—", "—", "fail"])
            elif r.get("reason"):
                rows.append([t, m, "—", "—", "—", 0, r["reason"]])
            else:
                n = len(r["episodes"]) if r.get("episodes") is not None else task_budget(s, t)[0]
                rows.append([t, m, r["policy_type"], r["steps"], r["batch_size"], n,
                             f"{r['wall_s']:.0f}" if r["rc"] == 0 else f"fail (exit {r['rc']})"])
    if rows:
        out.append("Training runs (`lerobot-train`; wall time of the run including start-up, data loading and "
                   "saving; for restruct also the skeleton extraction, except where the skeleton is shared).")
        out.append(table(["Task", "Run", "Policy", "Steps", "Batch", "Demos", "Wall s"], rows))
    rows = []
    for t in s["tasks"]:
        for p in _prefs(res, t):
            st = (res["steer"].get(t) or {}).get(f"restruct__strict__{p}")
            tr = (res["train"].get(t) or {}).get(f"act_filtered_{p}")
            if st is None and tr is None:
                continue
            unsteerable = bool(st and st.get("unsteerable"))
            if unsteerable:
                st = None
            compute = (st or {}).get("timings_ms", {}).get("total")
            n_eps = len(tr["episodes"]) if tr and tr.get("episodes") is not None else None
            retrain = tr.get("wall_s") if tr and tr.get("rc") == 0 else None
            missing = "n/s" if unsteerable else "fail"
            rows.append([t, p, f"{compute:.1f}" if compute is not None else missing,
                         f"{st['wall_s']:.1f}" if st else missing,
                         f"{retrain:.0f}" if retrain is not None else ("no demos" if n_eps == 0 else "—"),
                         n_eps if n_eps is not None else "—",
                         f"{retrain / st['wall_s']:.0f}x" if retrain and st else "—"])
    if rows:
        out.append(f"Steering against retraining: ReStruct's steering compute (parse, ground, DFA, product, replay) "
                   f"and the whole `lerobot-restruct steer` call (load, steer, save, pictures), against "
                   f"`lerobot-train` of ACT on the demonstrations that satisfy the preference (the task's "
                   f"steps, batch {s['batch_size']}; wall time of the run, data loading and saving included).")
        out.append(table(["Task", "Pref", "Steer compute ms", "Steer CLI s", "ACT retrain s", "Demos kept",
                           "Retrain / steer"], rows))
    dfa = (res["timings"] or {}).get("dfa")
    if dfa and dfa["rows"]:
        rows = []
        for r in dfa["rows"]:
            def ms(k: str, r: dict[str, Any] = r) -> str:
                return "n/a" if r.get(k) is None else f"{r[k]:.2f}"
            rows.append([r["task"], r["preference"], r["letters"], r.get("builtin_states", "—"), ms("builtin_ms"),
                         ms("spot_ms"), ms("mona_ms")])
        out.append(f"DFA compile time of each steered formula over the skeleton's clusters (median of "
                   f"{dfa['repeats']}; MONA through ltlf2dfa, a subprocess per formula).")
        out.append(table(["Task", "Pref", "Letters", "DFA states", "builtin ms", "Spot ms", "MONA ms"], rows))

    # Pictures
    pics = res.get("pictures") or {}
    if pics:
        out.append("### Pictures")
        for t, d in (pics.get("skeletons") or {}).items():
            items = [f"![{t} {k}]({image_prefix}/{f})" for k, f in sorted(d.items())]
            out.append(f"{t}: skeleton before (base) and after steering with phi1.\n\n" + "\n".join(items))
        for t, d in (pics.get("episode_lengths") or {}).items():
            desc = ", ".join(f"{k}: n={v['n']}, median {v['median']}" for k, v in d.items() if isinstance(v, dict))
            out.append(f"{t}: episode lengths of successful phi1 rollouts ({desc}).\n\n"
                       f"![{t} episode lengths]({image_prefix}/{d['file']})")
        tube = pics.get("tubes")
        if tube:
            desc = "; ".join(f"{k}: mean median deviation {v['mean_median_deviation_m']:.3f} m, mean 10-90 % band "
                             f"{v['mean_band_width_m']:.3f} m" for k, v in tube["summary"].items())
            out.append(f"Deviation tubes ({tube['preference']}): {tube['rollouts']} rollouts from start seed "
                       f"{tube['seed']}, Gaussian action noise std {tube['noise']}, gripper distance to the scripted "
                       f"expert's noise-free reference doing the preference ({desc}).\n\n"
                       f"![deviation tubes]({image_prefix}/{tube['file']})")
        skipped = pics.get("skipped") or {}
        if skipped:
            out.append("Not drawn: " + "; ".join(f"{what} ({why})" for what, why in sorted(skipped.items())) + ".")

    # Targets
    tg = res.get("targets") or []
    if tg:
        out.append("### Targets")
        rows = []
        for r in tg:
            def yn(v: bool | None) -> str:
                return "n/a" if v is None else ("met" if v else "**missed**")
            rows.append([r["task"], r["preference"], METHOD_NAMES.get(r["best_baseline"] or "", "—"),
                         r.get("metric", "SRP"), pct(r["restruct_srp"]), pct(r["baseline_srp"]),
                         yn(r["srp_margin_met"]),
                         pct(r["restruct_base_sr"]), pct(r["baseline_base_sr"]), yn(r["base_sr_met"])])
        out.append("Issue targets: ReStruct's SRP at least 30 points above the best reject-filtering baseline's, "
                   "and its Base SR within 5 points of the best baseline's. On skill_chain the score judged is 5/5 "
                   "(all five skills done in the asked order, on the skills' persistent labels, as Table 3), not "
                   "the SRP over the phase labels the formula is written in.")
        out.append(table(["Task", "Pref", "Best baseline", "Judged", "ReStruct", "Baseline", "+30",
                           "ReStruct Base SR", "Baseline Base SR", "Base SR -5"], rows))
    return "\n\n".join(out) + "\n"


def replace_section(path: Path, heading: str, body: str) -> None:
    """Replace the ``heading`` section of a markdown file (up to the next ``## `` heading) with ``body``.

    The file is created when absent; a missing section is appended. Other sections are kept byte for byte.
    """
    text = path.read_text() if path.is_file() else "# Benchmarks\n"
    block = f"{heading}\n\n{body.rstrip()}\n"
    lines = text.splitlines(keepends=True)
    start = next((i for i, ln in enumerate(lines) if ln.rstrip("\n") == heading), None)
    if start is None:
        new = text.rstrip("\n") + "\n\n" + block
    else:
        end = next((j for j in range(start + 1, len(lines)) if lines[j].startswith("## ")), len(lines))
        tail = "".join(lines[end:])
        new = "".join(lines[:start]) + block + ("\n" + tail if tail else "")
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    tmp.write_text(new)
    os.replace(tmp, path)
