"""The ready training configs shipped with the package, and their translation into lerobot-train flags."""

from __future__ import annotations

from pathlib import Path

import draccus
import pytest
from lerobot.configs.train import TrainPipelineConfig

import lerobot_restruct  # noqa: F401  (registers the policy and env types)
from lerobot_restruct.configs import CONFIG_DIR, policy_flags, ready_config

TASKS = sorted(p.stem for p in CONFIG_DIR.glob("*.json"))


def test_every_task_has_a_ready_config_and_the_repo_link_points_at_them() -> None:
    from lerobot_restruct.envs import TASKS as ENV_TASKS

    assert TASKS == sorted(ENV_TASKS)
    repo_link = Path(__file__).parents[1] / "configs" / "policy"
    assert sorted(p.stem for p in repo_link.glob("*.json")) == TASKS
    assert (repo_link / "peg_insert.json").read_text() == (CONFIG_DIR / "peg_insert.json").read_text()


@pytest.mark.parametrize("task", TASKS)
def test_flags_give_the_same_policy_config_as_the_file(task: str) -> None:
    flags = policy_flags(task)
    assert not any(f.startswith(("--policy.type=", "--policy.device=", "--policy.scheduler_decay_steps="))
                   for f in flags)
    with draccus.config_type("json"):
        from_file = draccus.parse(TrainPipelineConfig, str(CONFIG_DIR / f"{task}.json"), args=[])
    decay = ready_config(task)["policy"]["scheduler_decay_steps"]
    from_flags = draccus.parse(
        TrainPipelineConfig,
        args=["--policy.type=restruct", f"--dataset.repo_id=local/{task}", "--policy.device=cpu",
              "--policy.push_to_hub=false", f"--policy.scheduler_decay_steps={decay}", *flags],
    )
    assert from_flags.policy == from_file.policy


def test_exclude_drops_dotted_keys_and_unknown_tasks_name_the_choices() -> None:
    flags = policy_flags("peg_insert", exclude=frozenset({"extraction.representative_fraction", "list_dropout"}))
    assert "--policy.entry_lists=with_loop" in flags and "--policy.extraction.seed=0" in flags
    assert not any("representative_fraction" in f or "list_dropout" in f for f in flags)
    with pytest.raises(FileNotFoundError, match="tasks with one: .*stack_cube"):
        ready_config("stack_cub")
