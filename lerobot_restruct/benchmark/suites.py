"""The benchmark's suites: which tasks, preferences, policies and ablations a run covers, and its budgets.

A ``Suite`` is plain data; the stages (``runner.Benchmark``) read everything they do from it. ``SUITES``
holds the three suites of ``lerobot-restruct benchmark`` (micro, small, full); the demo's suites
(``lerobot_restruct.benchmark.demo``) are built from the same type.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass, field, replace
from typing import Any

# 100-step chunks; Diffusion: a 260M-parameter U-Net over 64-step horizons). The small suite shrinks
# them as stated here (and in the report); every other setting is LeRobot's default.
ACT_SMALL = (
    "--policy.dim_model=128", "--policy.n_heads=4", "--policy.dim_feedforward=512",
    "--policy.n_encoder_layers=2", "--policy.n_vae_encoder_layers=2",
    "--policy.chunk_size=20", "--policy.n_action_steps=10",
    # LeRobot's ACT default lr (1e-5) is tuned for 100k steps; a short budget needs a larger one.
    "--policy.optimizer_lr=1e-4",
)
DIFFUSION_SMALL = (
    "--policy.down_dims=[64,128,256]", "--policy.horizon=16", "--policy.n_action_steps=8",
    "--policy.n_obs_steps=2", "--policy.drop_n_last_frames=7",
    # DDIM with 10 denoising steps at inference instead of DDPM's 100 (training is unchanged).
    "--policy.noise_scheduler_type=DDIM", "--policy.num_inference_steps=10",
)
BASELINES = ("act", "diffusion")  # the LeRobot policies a suite can train beside restruct
# Image observations (full suite): no ImageNet download at run time (offline machines).
NO_PRETRAINED_BACKBONE = ("--policy.pretrained_backbone_weights=null",)


@dataclass(frozen=True)
class TaskBudget:
    """One task's data and training budget in a suite (``None``: the suite's default).

    Attributes:
        episodes: demonstrations generated for the task.
        steps: training steps of every policy on the task.
    """

    episodes: int | None = None
    steps: int | None = None


@dataclass(frozen=True)
class Suite:
    """Sizes of one benchmark suite.

    Attributes:
        name: ``micro`` (CI smoke test), ``small`` (2 CPU cores, <= 60 min) or ``full`` (GPU, images).
        tasks: the tasks; ``skill_chain`` goes to the k/5 table (paper Table 3), the others to Table 1.
        preferences: the preference names evaluated per task (those the task defines).
        episodes: demonstrations per task (unless ``budgets`` gives the task its own).
        steps, batch_size: the training budget, the same for every policy (steps per task: ``budgets``).
        budgets: per-task ``TaskBudget`` overrides of ``episodes`` and ``steps``; every policy of a task
            (baselines, restruct, its ablations, the filtered retrain) trains on the same data for the
            same number of steps.
        ready_configs: train restruct with its task's ready config (``configs/policy/<task>.json``,
            ``lerobot_restruct.configs``) as a user would, instead of the bare defaults; the suite's own
            settings (representative trajectories, the step budget, the LR decay over it) still apply.
        eval_episodes, eval_seeds: rollouts per seed and the evaluation seeds.
        ablation_tasks: tasks that get the trained ablations (w/o attention+clamp, PMM data, base data).
        pmm_trajs: representative-trajectory counts of the PMM-data ablation; the largest is the main
            restruct model's.
        data_fractions: fractions of the demonstrations of the base-data ablation (1.0 is the main model).
        filtered_preferences: preferences whose filtered demos get an ACT retrain (steering-time table).
        tube_task, tube_rollouts, tube_noise: the deviation-tube figure (task, rollouts, action noise std).
        latency_calls: timed ``select_action`` calls per policy and batch size.
        pixels: add camera images to the datasets (the policies then see them).
        act_args, diffusion_args, restruct_args: extra ``lerobot-train`` flags per policy type.
        eval_batch: environments stepped side by side in evaluation.
        restruct_batch_size: restruct's batch size when it differs from ``batch_size`` (same number of steps).
            A restruct step reads single frames, an ACT/Diffusion step reads action chunks (LeRobot's
            delta-timestamp queries dominate their CPU time), so restruct at batch 256 still trains in
            less wall time than the baselines at batch 32; the report shows both and the wall times.
        baselines: the LeRobot policies trained beside restruct (``act``, ``diffusion``), judged by reject
            filtering; ``()`` trains restruct alone (the demo).
        replay_ablation: also steer with ``--replay none`` (the "w/o Replay" row of Table 4).
        every_demo_representative: the main restruct model keeps every demonstration as a representative
            trajectory (the suites); ``False`` keeps restruct's own default (the demo).
        base_judged_on_prefs: evaluate unsteered restruct against each preference (key
            ``restruct__rf__<pref>``: what the preference gets without steering) instead of once, unjudged.
        strips: draw the first rollout of each evaluation as a strip of frames (``Benchmark.strip_path``).
    """

    name: str
    tasks: tuple[str, ...]
    preferences: tuple[str, ...]
    episodes: int
    steps: int
    batch_size: int
    eval_episodes: int
    eval_seeds: tuple[int, ...]
    ablation_tasks: tuple[str, ...]
    pmm_trajs: tuple[int, ...]
    data_fractions: tuple[float, ...]
    filtered_preferences: tuple[str, ...]
    tube_task: str
    tube_rollouts: int
    tube_noise: float
    latency_calls: int
    pixels: bool = False
    act_args: tuple[str, ...] = ACT_SMALL
    diffusion_args: tuple[str, ...] = DIFFUSION_SMALL
    restruct_args: tuple[str, ...] = ()
    eval_batch: int = 8
    restruct_batch_size: int | None = None
    budgets: Mapping[str, TaskBudget] = field(default_factory=dict)
    ready_configs: bool = False
    baselines: tuple[str, ...] = ("act", "diffusion")
    replay_ablation: bool = True
    every_demo_representative: bool = True
    base_judged_on_prefs: bool = False
    strips: bool = False

    def __post_init__(self) -> None:
        unknown = [b for b in self.baselines if b not in BASELINES]
        if unknown:
            raise ValueError(f"suite {self.name!r}: unknown baseline(s) {unknown}; valid: {list(BASELINES)}")

    def episodes_of(self, task: str) -> int:
        """Demonstrations generated for ``task``."""
        return task_budget(asdict(self), task)[0]

    def steps_of(self, task: str) -> int:
        """Training steps of every policy on ``task``."""
        return task_budget(asdict(self), task)[1]


# The micro suite only proves that every stage runs and every table is filled (CI, < 90 s); its
# numbers mean nothing. Extraction is shrunk so that it takes a second.
MICRO_EXTRACTION = (
    "--policy.extraction.rnn.epochs=1", "--policy.extraction.rnn.steps_per_epoch=2",
    "--policy.extraction.rnn.batch_size=64", "--policy.extraction.lstar.max_rounds=3",
    "--policy.encoder_hidden_dims=[32]", "--policy.residual_hidden_dims=[32]", "--policy.embed_dim=16",
    "--policy.attention_dim=16",
)
SUITES: dict[str, Suite] = {
    "micro": Suite(
        name="micro", tasks=("stack_cube", "skill_chain"), preferences=("phi1",), episodes=8, steps=3, batch_size=8,
        eval_episodes=1, eval_seeds=(0,), ablation_tasks=("stack_cube",), pmm_trajs=(2, 6),
        data_fractions=(0.5, 1.0), filtered_preferences=("phi1",), tube_task="skill_chain",
        tube_rollouts=2, tube_noise=0.1, latency_calls=4, restruct_args=MICRO_EXTRACTION,
        act_args=ACT_SMALL + ("--policy.dim_model=32", "--policy.dim_feedforward=64", "--policy.n_heads=2"),
        diffusion_args=DIFFUSION_SMALL + ("--policy.down_dims=[16,32]", "--policy.horizon=8",
                                          "--policy.n_action_steps=4", "--policy.drop_n_last_frames=3",
                                          "--policy.num_inference_steps=2"),
        eval_batch=1, ready_configs=True, budgets={"skill_chain": TaskBudget(episodes=6, steps=2)},
    ),
    "small": Suite(
        name="small", tasks=("stack_cube", "peg_insert", "seq_push", "skill_chain"), preferences=("phi1", "phi2"),
        # 40 rollouts a cell (was 20, whose +-10-point noise decided peg_insert phi1's target: BENCHMARKS.md,
        # "peg_insert phi1 from the small suite, with more episodes"); the faster controller training paid for it.
        episodes=50, steps=500, batch_size=32, eval_episodes=20, eval_seeds=(0, 1),
        ablation_tasks=("stack_cube",), pmm_trajs=(10, 30, 50), data_fractions=(0.5, 0.75, 1.0),
        filtered_preferences=("phi1",), tube_task="skill_chain", tube_rollouts=64, tube_noise=0.1,
        latency_calls=200, eval_batch=20, restruct_batch_size=256, ready_configs=True,
        # Picked from runs on 2 cores (BENCHMARKS.md, "Suite budgets") to fit the suite's hour with ACT and
        # Diffusion at the same steps; every policy of a task gets the same budget.
        budgets={"peg_insert": TaskBudget(episodes=200, steps=2500), "seq_push": TaskBudget(episodes=100, steps=2000),
                 # skill_chain: with the config's leave-one-out lists and 4,000 steps, 100 demonstrations did
                 # both orders on 6 of 6 training seeds on the suite's data (7 of 8 runs with another dataset's),
                 # 50 on 2 of 4 (BENCHMARKS.md, "skill_chain over training seeds").
                 "skill_chain": TaskBudget(episodes=100, steps=4000)},
    ),
    "full": Suite(
        name="full",
        tasks=("stack_cube", "peg_insert", "seq_push", "skill_chain", "avoid_strip", "can_sorting", "cone_cover"),
        preferences=("phi1", "phi2", "phi3"), episodes=200, steps=20000, batch_size=64, eval_episodes=64,
        eval_seeds=(0, 1, 2, 3, 4, 5, 6, 7), ablation_tasks=("stack_cube", "peg_insert", "seq_push"),
        pmm_trajs=(10, 30, 50), data_fractions=(0.5, 0.75, 1.0), filtered_preferences=("phi1", "phi2", "phi3"),
        tube_task="skill_chain", tube_rollouts=64, tube_noise=0.1, latency_calls=1000, pixels=True,
        ready_configs=True, budgets={"peg_insert": TaskBudget(episodes=600)},
        act_args=NO_PRETRAINED_BACKBONE + ("--policy.optimizer_lr=1e-4",),
        diffusion_args=NO_PRETRAINED_BACKBONE + ("--policy.crop_shape=[84,84]",),
        eval_batch=16,
    ),
}

def override(args: Sequence[str], new: Sequence[str]) -> tuple[str, ...]:
    """``args`` with each ``--flag=value`` of ``new`` replacing the same flag's value (or appended)."""
    flags = {a.split("=", 1)[0] for a in new}
    return tuple(a for a in args if a.split("=", 1)[0] not in flags) + tuple(new)


REHEARSAL = "-rehearsal"  # suffix of a rehearsal's suite name


def suite_flags(name: str) -> str:
    """The ``--suite`` value (and ``--rehearse``) that selects the suite called ``name``."""
    return name.removesuffix(REHEARSAL) + (" --rehearse" if name.endswith(REHEARSAL) else "")


def rehearsal(suite: Suite) -> Suite:
    """``suite`` at the micro suite's sizes: every task, preference, ablation, picture and setting (images,
    ready configs, the policies' own flags) of ``suite``, but a few demonstrations and steps each.

    It checks in minutes, on a CPU, that every stage of a long run gets through (the full suite before
    its GPU hours); its numbers mean nothing.
    """
    micro = SUITES["micro"]
    # The micro suite's policy sizes, over the suite's own policy flags (e.g. the full suite's backbone).
    act = override(suite.act_args, micro.act_args[len(ACT_SMALL):])
    diffusion = override(suite.diffusion_args, micro.diffusion_args[len(DIFFUSION_SMALL):])
    return replace(
        suite, name=suite.name + REHEARSAL, episodes=micro.episodes, steps=micro.steps,
        batch_size=micro.batch_size, eval_episodes=micro.eval_episodes, eval_seeds=micro.eval_seeds,
        pmm_trajs=micro.pmm_trajs, tube_rollouts=micro.tube_rollouts, latency_calls=micro.latency_calls,
        eval_batch=micro.eval_batch, restruct_batch_size=None, budgets={},
        restruct_args=override(suite.restruct_args, micro.restruct_args), act_args=act, diffusion_args=diffusion,
    )


METHOD_NAMES = {
    "act": "ACT",
    "diffusion": "Diffusion Policy",
    "restruct": "ReStruct",
}


def task_budget(s: dict[str, Any], task: str) -> tuple[int, int]:
    """(demonstrations, steps) of ``task`` in the suite dict ``s`` (``asdict(Suite)``)."""
    b = (s.get("budgets") or {}).get(task) or {}
    episodes = b.get("episodes")
    steps = b.get("steps")
    return (s["episodes"] if episodes is None else episodes, s["steps"] if steps is None else steps)


def main_reps(s: dict[str, Any], task: str) -> int:
    """Representative trajectories of the main restruct model on ``task``: every demonstration, at least the
    PMM-data ablation's largest count (with fewer demonstrations, all of them are representative anyway)."""
    return max(max(s["pmm_trajs"], default=0), task_budget(s, task)[0])
