"""Shared helper of the task tests (tests/test_envs_<task>.py): one scripted-expert episode."""

from __future__ import annotations

from typing import Any

from lerobot_restruct.envs import get_task, make_env, make_expert


def rollout(name: str, mode: str, seed: int, noise: float = 0.1, env: Any = None, expert: Any = None) -> dict[str, Any]:
    """Run one expert episode of task ``name`` in ``mode``.

    Returns a dict with ``success`` (the env's success at any step), ``trace`` (label sets, the reset's
    first), ``steps``, ``env`` and ``expert``. An expert with ``demo_outcome`` ends the episode when it says
    so (as dataset generation does) and its outcome is ``outcome``.
    """
    spec = get_task(name)
    env = env or make_env(name)
    obs, info = env.reset(seed=seed)
    expert = expert(env) if callable(expert) else make_expert(spec, env, mode, seed, noise)
    trace = [info["labels"]]
    success, outcome, steps = False, None, 0
    judge = getattr(expert, "demo_outcome", None)
    for _ in range(env._max_episode_steps):
        obs, _, terminated, truncated, info = env.step(expert.act(obs, info))
        steps += 1
        trace.append(info["labels"])
        success = success or bool(info["is_success"])
        if judge is not None:
            outcome = judge(info)
            if outcome is not None:
                break
        if terminated or truncated:
            break
    return {"success": success, "trace": trace, "steps": steps, "env": env, "expert": expert, "outcome": outcome}
