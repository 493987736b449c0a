"""``lerobot-restruct benchmark``: ReStruct next to what a LeRobot user would pick instead, on the same data.

One command reproduces the paper's tables on our task suite and regenerates ``BENCHMARKS.md``:

1. **data**: scripted demonstrations of every task (``lerobot_restruct.envs.generate.generate_dataset``);
2. **train** with the real ``lerobot-train`` CLI, on the same datasets and the same step budgets:
   ``restruct``, LeRobot's ``act`` and ``diffusion``; the ablations ``restruct`` w/o attention+clamp
   (``--policy.use_attention_clamp=false``), the PMM-data ablation (10/30/50 representative
   trajectories, ``--policy.extraction.representatives.min_episodes``) and the base-data ablation (50/75/100 %
   of the demonstrations, ``--dataset.episodes``, skeleton shared through ``--policy.skeleton_path``);
   and, for the steering-time comparison, ``act`` retrained on the demonstrations that satisfy a
   preference (the LeRobot user's alternative to steering);
3. **steer** every restruct policy with every preference, through the real ``lerobot-restruct steer``
   entry point, with replay (strict) and without (the "w/o Replay" ablation);
4. **eval** Base SR and, per preference, SR/SRP (``lerobot_restruct.evaluate``): the baselines by
   reject filtering as in the paper (the policy runs unsteered and a rollout counts only if it
   satisfies the preference, so their preference SR equals their SRP), restruct steered;
   ``skill_chain`` also gets the paper's k/5 metric;
5. **timings**: ``select_action`` latency at batch 1 and 32 for the three policies, steering time
   against the time to retrain ACT on the preference-filtered demonstrations, DFA compile time
   (builtin, Spot, MONA);
6. **pictures**: skeleton of each task before/after steering, episode-length distributions of
   successful phi1 rollouts (the paper's "stateful" figure), and deviation tubes of noise-perturbed
   rollouts from one start (the paper's "error" figure);
7. **report**: ``results.json``, ``BENCHMARKS_<suite>.md`` with the paper-style tables, each with
   the command, seeds, episodes and machine, and the suite's section of the project's ``BENCHMARKS.md``.

Every stage writes its outputs under ``--output_dir`` and is skipped when a previous run already
produced them (unless ``--fresh``), so an interrupted run resumes where it stopped. A failed training
or evaluation is reported, its cells show "fail", and the other stages go on (exit status 1).

Modules: ``suites`` (the suites and their budgets), ``layout`` (a run's options and folders), ``jobs``
(the training runs and the children that run them), ``runner`` (the stages, ``Benchmark``), ``timings``,
``figures``, ``report`` (the Markdown), ``common`` (small helpers), ``demo`` (``make demo``: a small suite
of the same runner). The command, ``lerobot-restruct benchmark``, is ``lerobot_restruct.scripts.benchmark``.
"""

from .common import (
    default_machine,
    echo,
    git_commit,
    judged_srp,
    log_tail,
    project_root,
    read_json,
    stale,
    tool,
    write_json,
)
from .figures import TUBE_SEED, PictureStage, perturbed_deviation, present_pictures, reference_trajectory
from .jobs import Trainer, TrainingStage, TrainJob
from .layout import STAGES, Layout, Options
from .report import cell, pct, render_report, replace_section
from .runner import Benchmark
from .suites import (
    ACT_SMALL,
    BASELINES,
    DIFFUSION_SMALL,
    METHOD_NAMES,
    MICRO_EXTRACTION,
    NO_PRETRAINED_BACKBONE,
    REHEARSAL,
    SUITES,
    Suite,
    TaskBudget,
    main_reps,
    override,
    rehearsal,
    suite_flags,
    task_budget,
)
from .timings import TimingStage

__all__ = [
    "ACT_SMALL", "BASELINES", "DIFFUSION_SMALL", "METHOD_NAMES", "MICRO_EXTRACTION", "NO_PRETRAINED_BACKBONE",
    "REHEARSAL", "STAGES", "SUITES", "TUBE_SEED", "Benchmark", "Layout", "Options", "PictureStage", "Suite",
    "TaskBudget", "TimingStage", "TrainJob", "Trainer", "TrainingStage", "cell", "default_machine",
    "echo", "git_commit", "judged_srp", "log_tail", "main_reps", "override", "pct",
    "perturbed_deviation", "present_pictures", "project_root", "read_json", "reference_trajectory", "rehearsal",
    "render_report", "replace_section", "stale", "suite_flags", "task_budget", "tool", "write_json",
]
