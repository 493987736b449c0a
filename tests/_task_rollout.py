"""Shared helper of the task tests (tests/envs/test_envs_<task>.py): one scripted-expert episode."""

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


def expert_ok(name: str, mode: str, r: dict[str, Any]) -> bool:
    """Whether the episode ``r`` (from :func:`rollout`) is a successful demonstration of ``mode``.

    Success as dataset generation keeps it (the env's success; an expert with ``demo_outcome``: its
    outcome) AND the realised mode is the requested one, judged on ground-truth state / labels.
    """
    from lerobot_restruct.envs import avoid_strip, can_sorting, cone_cover, seq_push
    from lerobot_restruct.envs.preferences import satisfies

    if name == "skill_chain":
        return r["outcome"] is True
    if not r["success"]:
        return False
    if name == "seq_push":
        return seq_push.achieved_mode(r["env"]) == mode
    if name in ("avoid_strip", "can_sorting", "cone_cover"):
        module = {"avoid_strip": avoid_strip, "can_sorting": can_sorting, "cone_cover": cone_cover}[name]
        return module.achieved_mode(r["trace"]) == mode
    # stack_cube, peg_insert: the mode's own preference (phi1 / phi2) holds and the other one does not.
    prefs = [p for p in get_task(name).preferences.values() if p.name in ("phi1", "phi2") and p.mode is not None]
    if not prefs:
        raise ValueError(f"expert_ok: task {name!r} has no phi1/phi2 preference bound to a mode to judge by")
    return all(satisfies(p.formula, r["trace"]) == (p.mode == mode) for p in prefs)


def success_count(name: str, mode: str, seeds: range | list[int], noise: float = 0.1) -> tuple[int, list[int]]:
    """Successful demonstrations of ``mode`` (by :func:`expert_ok`) over ``seeds``, and the failed seeds."""
    env = make_env(name)
    failed = [s for s in seeds if not expert_ok(name, mode, rollout(name, mode, s, noise=noise, env=env))]
    return len(seeds) - len(failed), failed


def allowed_failures(n: int) -> int:
    """Failed seeds a test over ``n`` seeds tolerates: 5% of them, at least one.

    The suite's target is >= 98% expert success per mode over 100 seeds (benchmarks/expert_rates.py); a
    test runs fewer seeds, so it asserts a rate, not that every seed succeeds: one marginal seed on another
    engine release does not fail the suite, a real regression (several seeds) does.
    """
    if n < 1:
        raise ValueError(f"allowed_failures: need at least one seed, got {n}")
    return max(1, round(0.05 * n))


def assert_rate(what: str, failed: dict[int, str], n: int) -> None:
    """Fail unless at most :func:`allowed_failures` of ``n`` seeds failed; ``failed`` maps seed -> why."""
    if len(failed) > allowed_failures(n):
        detail = "; ".join(f"seed {s}: {why}" for s, why in sorted(failed.items()))
        raise AssertionError(
            f"{what}: {n - len(failed)}/{n} seeds succeeded, at most {allowed_failures(n)} may fail ({detail})"
        )
