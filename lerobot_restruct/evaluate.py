"""Success rate (SR) and success under the preference (SRP); ``lerobot-restruct eval`` runs it.

SR counts episodes the task's own success test accepts, whatever the preference.
SRP counts those that also satisfy the preference, judged on the simulator's
ground-truth task labels (``info["labels"]``), never on the policy's clusters.
For ``skill_chain`` orders it also reports the paper's k/5 metric: the fraction
of episodes that complete the first k skills of the order, in that order.

Any LeRobot policy checkpoint works (restruct, act, diffusion, ...): the policy
class and its processors are loaded by LeRobot's own factory.
"""

from __future__ import annotations

import contextlib
import copy
import json
import numbers
import re
import statistics
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np


@dataclass
class EpisodeRecord:
    """The outcome of one rollout."""

    seed: int
    episode: int
    success: bool
    satisfied: bool
    length: int
    skills_in_order: int | None = None
    final_labels: list[str] = field(default_factory=list)  # the task labels after the last step (where each can is)


@dataclass
class EvalResult:
    """SR / SRP over seeds, with the counts behind them."""

    task: str
    policy: str
    preference: str | None
    formula: str | None
    seeds: list[int]
    episodes_per_seed: int
    sr: float
    srp: float
    sr_per_seed: list[float]
    srp_per_seed: list[float]
    successes: int
    satisfied_successes: int
    episodes: int
    k_of_5: dict[str, float] | None = None
    mean_length_success: float | None = None
    wall_s: float = 0.0
    records: list[EpisodeRecord] = field(default_factory=list)
    # Inference-time settings the evaluation changed on the loaded checkpoint (e.g. {"attention_commit": true}).
    overrides: dict[str, Any] = field(default_factory=dict)

    def to_json(self) -> dict[str, Any]:
        """The lossless JSON form (plain lists, dicts and numbers)."""
        return asdict(self)

    def summary(self) -> str:
        """One line: SR (and SRP, k/5) with counts, seeds and episodes."""
        line = (
            f"{self.task} [{self.preference or 'base'}] SR {100 * self.sr:.1f}% ({self.successes}/{self.episodes})"
        )
        if self.formula is not None:
            line += f"  SRP {100 * self.srp:.1f}% ({self.satisfied_successes}/{self.episodes})"
        if self.k_of_5:
            line += "  " + " ".join(f"{k}: {100 * v:.1f}%" for k, v in self.k_of_5.items())
        return line + f"  seeds={self.seeds} x {self.episodes_per_seed} episodes"


class EvalError(ValueError):
    """A bad evaluation request (unknown task or preference, unloadable policy)."""


_ENV_INPUTS = ("observation.state", "observation.environment_state")


def _skeleton_labels(config: Any, skeleton: Any = None) -> set[str]:
    """The task labels a policy's skeleton grounds preferences with (its label table's), if any."""
    table = getattr(skeleton, "label_table", None)
    if table is None:
        data = getattr(config, "skeleton", None)
        table = data.get("label_table") if isinstance(data, dict) else None
    return {label for row in (table or {}).values() for label in row}


def task_spec(name: str) -> Any:
    """The spec of a suite task, or of a two-moded MetaWorld task (``metaworld-button-press-v3``).

    ``KeyError`` listing both kinds for an unknown name.
    """
    from lerobot_restruct.envs import TASKS, get_task
    from lerobot_restruct.envs import metaworld_modes as mw_modes

    if mw_modes.is_metaworld_task(name):
        return mw_modes.task_spec(name)
    if name not in TASKS:
        metaworld = sorted(mw_modes.EVAL_PREFIX + t for t in mw_modes.MULTIMODAL_TASKS)
        raise KeyError(f"unknown task {name!r}; valid tasks: {sorted(TASKS)}, and in LeRobot's MetaWorld {metaworld}")
    return get_task(name)


def make_task_env(name: str, pixels: bool) -> Any:
    """A task's env for a rollout: the suite's, or LeRobot's ``MetaworldEnv`` with labels (always renders)."""
    from lerobot_restruct.envs import make_env
    from lerobot_restruct.envs import metaworld_modes as mw_modes

    if mw_modes.is_metaworld_task(name):
        return mw_modes.LabelledMetaworldEnv(name)
    return make_env(name, pixels=pixels)


def policy_task_mismatch(config: Any, task: Any, skeleton: Any = None) -> list[str]:
    """What makes a policy (its config, and its skeleton if it has one) unfit for ``task``; empty if it fits.

    Compared: the shapes of ``observation.state`` / ``observation.environment_state`` / ``action``
    with the task's, observation inputs the task's env does not provide, and the labels of the
    skeleton's label table (what preferences are grounded with) with the task's labels.
    """
    spec = task_spec(task) if isinstance(task, str) else task
    problems = []
    inputs = dict(getattr(config, "input_features", None) or {})
    want = {"observation.state": (spec.state_dim,), "observation.environment_state": (spec.env_state_dim,)}
    for key, shape in want.items():
        if key in inputs and tuple(inputs[key].shape) != shape:
            problems.append(f"{key} has shape {tuple(inputs[key].shape)} in the policy but {shape} in {spec.name}")
    foreign = sorted(k for k in inputs if k not in want and not k.startswith("observation.image"))
    if foreign:
        problems.append(f"the policy reads {foreign}, which {spec.name}'s env does not provide (it gives "
                        f"{list(_ENV_INPUTS)} and observation.image)")
    action = (getattr(config, "output_features", None) or {}).get("action")
    if action is not None and int(np.prod(action.shape)) != spec.action_dim:
        problems.append(f"the policy's action has shape {tuple(action.shape)} but {spec.name}'s has "
                        f"({spec.action_dim},)")
    labels = _skeleton_labels(config, skeleton)
    unknown = sorted(labels - set(spec.labels))
    if unknown:
        shown = unknown if len(unknown) <= 12 else [*unknown[:12], f"... ({len(unknown) - 12} more)"]
        problems.append(f"its skeleton's grounding labels {shown} are not labels of {spec.name} ({spec.labels})")
    return problems


def check_policy_fits_task(config: Any, task: Any, skeleton: Any = None) -> None:
    """Raise :class:`EvalError` naming every mismatch when the policy was not made for ``task``.

    ``eval`` calls it before the first step; a ``lerobot-eval`` path can call it with the policy's
    config and the ``--env.type``. The message lists the suite tasks the policy does fit.
    """
    from lerobot_restruct.envs import TASKS

    spec = task_spec(task) if isinstance(task, str) else task
    problems = policy_task_mismatch(config, spec, skeleton)
    if not problems:
        return
    fits = [name for name in sorted(TASKS) if not policy_task_mismatch(config, TASKS[name], skeleton)]
    hint = (f"evaluate it on {' or '.join(fits)}" if fits else "no task of the suite fits it")
    raise EvalError(f"the policy does not fit the task {spec.name}: {'; '.join(problems)}. It was made for "
                    f"another task: {hint}, or train a policy on {spec.name}'s demonstrations.")


def _saved_action_feature(config: Any) -> Any:
    """The action feature in the checkpoint's own ``config.json``, or ``None`` (no local checkpoint, no action).

    ``make_policy(cfg, env_cfg=...)`` replaces ``config.output_features`` with the env's, so the config in hand
    no longer says what action the checkpoint was trained for.
    """
    from lerobot.configs import FeatureType, PolicyFeature

    path = getattr(config, "pretrained_path", None)
    config_json = Path(path) / "config.json" if path else None
    if config_json is None or not config_json.is_file():
        return None
    try:
        shape = json.loads(config_json.read_text())["output_features"]["action"]["shape"]
    except (json.JSONDecodeError, UnicodeDecodeError, KeyError, TypeError):
        return None
    return PolicyFeature(type=FeatureType.ACTION, shape=tuple(shape))


def refuse_policy_of_another_task(config: Any) -> None:
    """Exit with :func:`check_policy_fits_task`'s message when ``lerobot-eval`` builds a policy for another task.

    Runs in ``RestructPolicy.__init__``. It acts only when the config's action feature names a task, which
    is when ``make_policy(cfg, env_cfg=<a suite env config>)`` filled it from the env
    (``envs.configs.TaskActionFeature``); otherwise it does nothing. It ends the run with ``SystemExit`` (the
    message, no traceback): ``lerobot-eval`` catches nothing, and a traceback through its frames would bury the
    one paragraph that says what to do.
    """
    outputs = getattr(config, "output_features", None) or {}
    task = getattr(outputs.get("action"), "task", "")
    if not task:
        return
    checkpoint_config = copy.copy(config)  # the checkpoint's features, without touching the policy's config
    saved_action = _saved_action_feature(config)
    if saved_action is not None:
        checkpoint_config.output_features = {**outputs, "action": saved_action}
    try:
        check_policy_fits_task(checkpoint_config, task)
    except EvalError as e:
        raise SystemExit(f"lerobot-eval --env.type={task}: {e}") from None


def load_policy(path: str, device: str = "cpu") -> tuple[Any, Any, Any]:
    """Load any LeRobot policy checkpoint with its pre/post processors, as lerobot-eval does."""
    from lerobot.policies.factory import get_policy_class, make_pre_post_processors
    from lerobot.utils.import_utils import register_third_party_plugins

    from lerobot_restruct.cli_checks import UsageError, check_checkpoint
    from lerobot_restruct.configuration_restruct import load_pretrained_config

    try:
        check_checkpoint(path)
    except UsageError as e:
        raise EvalError(str(e)) from None
    register_third_party_plugins()
    try:
        cfg = load_pretrained_config(path)
    except (OSError, ValueError) as e:
        if Path(path).is_dir():
            raise
        # Not a local folder (checked above): the hub was asked and could not answer.
        raise EvalError(f"--policy.path={path} is not a local folder, and the hub could not give it "
                        f"({type(e).__name__}: {str(e).splitlines()[0] if str(e) else ''}); give a local "
                        "pretrained_model folder, or check the repo id and the network") from None
    cfg.device = device
    policy_cls = get_policy_class(cfg.type)
    policy = policy_cls.from_pretrained(path, config=cfg)
    policy.eval()
    pre, post = make_pre_post_processors(
        cfg, pretrained_path=path, preprocessor_overrides={"device_processor": {"device": device}}
    )
    return policy, pre, post


def resolve_preference(task: Any, preference: str | None) -> tuple[str | None, str | None, list[str] | None]:
    """``(name, formula over labels, skill order)`` for a preference name, a formula, or none.

    ``None``, ``"none"`` and ``"base"`` mean no preference; an empty or blank text is refused (a
    forgotten value must not silently run a base evaluation).
    """
    if preference in (None, "none", "base"):
        return None, None, None
    prefs = getattr(task, "preferences", {}) or {}
    named = "; ".join(f"{k}: {v.formula}" for k, v in sorted(prefs.items())) or "(none)"
    if not preference.strip():
        raise EvalError(f"--preference is empty; leave it out for a base evaluation, or give a named preference "
                        f"of {task.name} ({named}) or an LTLf formula over its labels")
    if preference in prefs:
        pref = prefs[preference]
        return preference, pref.formula, getattr(pref, "order", None)
    from lerobot_restruct.cli_checks import shorten
    from lerobot_restruct.logic import parse

    if re.fullmatch(r"phi\d+", preference) and preference not in task.labels:
        raise EvalError(f"{preference!r} is not a named preference of {task.name}; its named preferences are "
                        f"{named}")
    try:
        parse(preference, alphabet=task.labels)
    except ValueError as e:
        raise EvalError(
            f"preference {shorten(preference)} is neither a named preference of {task.name} "
            f"({named}) nor a valid LTLf formula over its labels: {e}"
        ) from None
    return preference, preference, None


def reads_cameras(config: Any) -> bool:
    """Whether a policy config takes camera inputs, so that its env must render frames."""
    return any(k.startswith("observation.image") for k in (config.input_features or {}))


def rollout(
    policy: Any,
    pre: Any,
    post: Any,
    task_name: str,
    seeds: Sequence[int],
    episodes_per_seed: int,
    formula: str | None = None,
    order: Sequence[str] | None = None,
    batch_size: int = 8,
    pixels: bool | None = None,
    progress: bool = True,
    strip_path: str | Path | None = None,
    on_step: Callable[[int, dict[str, np.ndarray]], None] | None = None,
) -> list[EpisodeRecord]:
    """Run ``episodes_per_seed`` episodes for each seed, ``batch_size`` envs at a time.

    With ``strip_path``, the first episode is also drawn as a strip of frames (a PNG).
    ``on_step(i, obs)`` is called after every env step of the ``i``-th episode (in the order of
    the returned records) with its new observation, for analyses of the rollouts' states.
    """
    import torch
    from lerobot.envs.utils import preprocess_observation
    from tqdm import tqdm

    from lerobot_restruct.envs.preferences import satisfies

    task = task_spec(task_name)
    if pixels is None:
        pixels = reads_cameras(policy.config)
    jobs = [(s, i) for s in seeds for i in range(episodes_per_seed)]
    envs = [make_task_env(task_name, pixels) for _ in range(min(batch_size, len(jobs)))]
    records: list[EpisodeRecord] = []
    bar = tqdm(total=len(jobs), desc=f"eval {task_name}", disable=not progress, leave=False)
    with contextlib.ExitStack() as cleanup:
        cleanup.callback(bar.close)
        for env in envs:
            cleanup.callback(env.close)
        # A stochastic policy (Diffusion Policy's noise) draws from torch's global RNG: each chunk seeds
        # it from its first episode, so that an evaluation repeats exactly, in a fork that gives the
        # caller's RNG state back.
        cleanup.enter_context(torch.random.fork_rng(devices=range(torch.cuda.device_count())))
        for start in range(0, len(jobs), len(envs)):
            chunk = jobs[start : start + len(envs)]
            scene_seeds = [seed * 100_003 + ep for seed, ep in chunk]
            torch.manual_seed(scene_seeds[0])
            obs = [env.reset(seed=s)[0] for env, s in zip(envs, scene_seeds, strict=False)]
            infos: list[dict] = [{} for _ in chunk]
            traces: list[list[frozenset[str]]] = [[] for _ in chunk]
            success = [False] * len(chunk)
            done = [False] * len(chunk)
            length = [0] * len(chunk)
            policy.reset()
            max_steps = task.max_episode_steps
            strip: list[np.ndarray] | None = [] if strip_path is not None and start == 0 else None
            for _ in range(max_steps):
                if strip is not None and not done[0]:
                    strip.append(envs[0].render())
                if all(done):
                    break
                batch_obs = {k: np.stack([o[k] for o in obs]) for k in obs[0]}
                batch = preprocess_observation(batch_obs)
                batch["task"] = [task.description] * len(chunk)
                batch = pre(batch)
                with torch.inference_mode():
                    action = policy.select_action(batch)
                action = post(action).to("cpu").numpy()
                for j in range(len(chunk)):
                    if done[j]:
                        continue
                    o, _, terminated, truncated, info = envs[j].step(action[j])
                    obs[j], infos[j] = o, info
                    if on_step is not None:
                        on_step(start + j, o)
                    traces[j].append(frozenset(info.get("labels", ())))
                    length[j] += 1
                    success[j] = success[j] or bool(info.get("is_success", False))
                    done[j] = bool(terminated or truncated)
            if strip:
                save_strip(strip, strip_path)
            for j, (seed, ep) in enumerate(chunk):
                ok = formula is None or (bool(traces[j]) and satisfies(formula, traces[j]))
                k = None
                if order is not None:
                    from lerobot_restruct.envs.preferences import skill_chain_progress

                    k = skill_chain_progress(order, traces[j])
                records.append(EpisodeRecord(seed, ep, success[j], ok, length[j], k,
                                             sorted(traces[j][-1]) if traces[j] else []))
            bar.update(len(chunk))
    return records


def save_strip(frames: Sequence[np.ndarray], path: str | Path, count: int = 8) -> Path:
    """``count`` evenly spaced frames of an episode side by side, as one PNG."""
    from PIL import Image

    idx = np.linspace(0, len(frames) - 1, num=min(count, len(frames))).round().astype(int)
    strip = np.concatenate([frames[i] for i in idx], axis=1)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    Image.fromarray(strip).save(path)
    return path


def summarize(
    records: list[EpisodeRecord],
    task: str,
    policy: str,
    preference: str | None,
    formula: str | None,
    seeds: Sequence[int],
    episodes_per_seed: int,
    order: Sequence[str] | None = None,
    wall_s: float = 0.0,
) -> EvalResult:
    """Aggregate episode records into SR / SRP (means over seeds) and k/5."""
    sr_seed, srp_seed = [], []
    for s in seeds:
        rs = [r for r in records if r.seed == s]
        sr_seed.append(sum(r.success for r in rs) / max(1, len(rs)))
        srp_seed.append(sum(r.success and r.satisfied for r in rs) / max(1, len(rs)))
    k_of_5 = None
    if order is not None:
        n = len(order)
        k_of_5 = {
            f"{k}/{n}": sum((r.skills_in_order or 0) >= k for r in records) / max(1, len(records))
            for k in range(1, n + 1)
        }
    lengths = [r.length for r in records if r.success]
    return EvalResult(
        task=task,
        policy=policy,
        preference=preference,
        formula=formula,
        seeds=list(seeds),
        episodes_per_seed=episodes_per_seed,
        sr=statistics.fmean(sr_seed) if sr_seed else 0.0,
        srp=statistics.fmean(srp_seed) if srp_seed else 0.0,
        sr_per_seed=sr_seed,
        srp_per_seed=srp_seed,
        successes=sum(r.success for r in records),
        satisfied_successes=sum(r.success and r.satisfied for r in records),
        episodes=len(records),
        k_of_5=k_of_5,
        mean_length_success=statistics.fmean(lengths) if lengths else None,
        wall_s=wall_s,
        records=records,
    )


def evaluate(
    policy_path: str,
    task: str,
    preference: str | None = None,
    episodes: int = 50,
    seeds: Sequence[int] = (0, 1, 2),
    batch_size: int = 8,
    device: str = "cpu",
    progress: bool = True,
    policy: Any = None,
    strip_path: str | Path | None = None,
    attention_commit: bool | None = None,
    clamp_items: int | None | str = "checkpoint",
) -> EvalResult:
    """Evaluate a checkpoint (or an already loaded ``(policy, pre, post)`` triple) on ``task``.

    ``attention_commit`` (a restruct policy only; ``None``: the checkpoint's) sets the inference-time
    ``RestructConfig.attention_commit`` on the loaded policy, so that one trained checkpoint is evaluated
    both ways; the result's ``overrides`` records it. ``clamp_items`` likewise sets
    ``RestructConfig.clamp_items`` (an int >= 1, or ``None``: the whole list); ``"checkpoint"`` keeps the
    checkpoint's.
    """
    try:
        spec = task_spec(task)
    except (KeyError, ValueError) as e:
        raise EvalError(str(e.args[0] if isinstance(e, KeyError) and e.args else e)) from None
    seeds = list(seeds)
    if isinstance(episodes, bool) or not isinstance(episodes, numbers.Integral) or episodes < 1:
        raise EvalError(f"episodes must be an integer >= 1 (episodes per seed), got {episodes!r}")
    if isinstance(batch_size, bool) or not isinstance(batch_size, numbers.Integral) or batch_size < 1:
        raise EvalError(f"batch_size must be an integer >= 1 (environments side by side), got {batch_size!r}")
    if not seeds or any(not isinstance(s, numbers.Integral) or s < 0 for s in seeds) or len(set(seeds)) != len(seeds):
        raise EvalError(f"seeds must be distinct non-negative integers, at least one, got {seeds}")
    name, formula, order = resolve_preference(spec, preference)
    if policy is None:
        from lerobot_restruct.skeleton import SkeletonError

        try:
            policy = load_policy(policy_path, device)
        except SkeletonError as e:
            raise EvalError(f"{policy_path}: {e}") from None
    policy, pre, post = policy
    check_policy_fits_task(policy.config, spec, getattr(policy, "skeleton", None))
    overrides: dict[str, Any] = {}
    if attention_commit is not None:
        if getattr(policy.config, "type", None) != "restruct":
            raise EvalError(f"attention_commit is a restruct option; {policy_path} is a {policy.config.type!r} policy")
        policy.config.attention_commit = bool(attention_commit)
        overrides["attention_commit"] = bool(attention_commit)
    if clamp_items != "checkpoint":
        if getattr(policy.config, "type", None) != "restruct":
            raise EvalError(f"clamp_items is a restruct option; {policy_path} is a {policy.config.type!r} policy")
        from lerobot_restruct.configuration_restruct import check_clamp_items

        try:
            check_clamp_items(clamp_items)
        except ValueError as e:
            raise EvalError(str(e)) from None
        policy.config.clamp_items = None if clamp_items is None else int(clamp_items)
        overrides["clamp_items"] = policy.config.clamp_items
    t0 = time.perf_counter()
    records = rollout(
        policy, pre, post, task, list(seeds), episodes, formula, order, batch_size, progress=progress,
        strip_path=strip_path,
    )
    result = summarize(records, task, str(policy_path), name, formula, seeds, episodes, order, time.perf_counter() - t0)
    result.overrides = overrides
    return result
