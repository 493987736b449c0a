"""The ready training configs shipped with the package, and their translation into lerobot-train flags."""

from __future__ import annotations

import json
from pathlib import Path

import draccus
import pytest
from lerobot.configs.train import TrainPipelineConfig

import lerobot_restruct  # noqa: F401  (registers the policy and env types)
from lerobot_restruct.configs import CONFIG_DIR, policy_flags, ready_config

CONFIGS = sorted(p.stem for p in CONFIG_DIR.glob("*.json"))  # the tasks' ready configs and their variants
TASKS = sorted(c for c in CONFIGS if not any(c.startswith(t + "_") for t in CONFIGS if t != c))


def test_every_task_has_a_ready_config_and_the_repo_link_points_at_them() -> None:
    from lerobot_restruct.envs import TASKS as ENV_TASKS

    assert TASKS == sorted(ENV_TASKS)
    repo_link = Path(__file__).parents[2] / "configs" / "policy"
    stems = sorted(p.stem for p in repo_link.glob("*.json"))
    assert stems == CONFIGS
    assert set(TASKS) <= set(stems)
    # Any other config is a variant of a task, named <task>_<variant>, for that task's env
    # (stack_cube_camera.json: the same task from the camera).
    for stem in set(stems) - set(TASKS):
        task = next((t for t in TASKS if stem.startswith(t + "_")), None)
        assert task is not None, f"{stem}.json is neither a task's ready config nor <task>_<variant>.json"
        assert json.loads((repo_link / f"{stem}.json").read_text())["env"]["type"] == task
    assert (repo_link / "peg_insert.json").read_text() == (CONFIG_DIR / "peg_insert.json").read_text()


@pytest.mark.parametrize("task", CONFIGS)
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
    flags = policy_flags("peg_insert", exclude=frozenset({"extraction.representatives.fraction", "list_dropout"}))
    assert "--policy.entry_lists=with_loop" in flags and "--policy.extraction.seed=0" in flags
    assert not any("representatives.fraction" in f or "list_dropout" in f for f in flags)
    with pytest.raises(FileNotFoundError, match="tasks with one: .*stack_cube"):
        ready_config("stack_cub")


def test_extraction_groups_round_trip_through_config_json_and_old_flat_files_load(tmp_path: Path) -> None:
    import json

    from lerobot.configs import PreTrainedConfig

    from lerobot_restruct import RestructConfig
    from lerobot_restruct.skeleton.extract.config import AlphabetConfig, ExtractionConfig, LStarConfig

    extraction = ExtractionConfig(alphabet=AlphabetConfig(noise_frames="nearest"), lstar=LStarConfig(states="phase"))
    RestructConfig(extraction=extraction)._save_pretrained(tmp_path)
    saved = json.loads((tmp_path / "config.json").read_text())["extraction"]
    assert saved["alphabet"]["noise_frames"] == "nearest" and "noise_frames" not in saved  # groups only
    assert PreTrainedConfig.from_pretrained(tmp_path).extraction == extraction
    # A checkpoint saved before the groups (flat extraction keys), with two settings off their defaults.
    old = json.loads((Path(__file__).parents[1] / "fixtures" / "restruct_checkpoint_v0" / "config.json").read_text())
    old["extraction"].update(noise_frames="nearest", states="phase")
    (tmp_path / "config.json").write_text(json.dumps(old))
    assert PreTrainedConfig.from_pretrained(tmp_path).extraction == extraction
    # The grouped flags on the command line, as lerobot-train takes them; a bad choice is refused.
    parsed = draccus.parse(RestructConfig, args=["--extraction.alphabet.noise_frames=nearest",
                                                 "--extraction.lstar.states=phase"])
    assert parsed.extraction == extraction
    with pytest.raises(SystemExit):
        draccus.parse(RestructConfig, args=["--extraction.alphabet.noise_frames=drop"])
