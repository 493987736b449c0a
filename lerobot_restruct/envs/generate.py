"""``lerobot-restruct generate``: write scripted demonstrations of a task as a LeRobotDataset v3.

Features of the dataset:

* ``observation.state`` (float32, the env's ``agent_pos``), ``observation.environment_state``
  (float32, object poses), optionally ``observation.image`` (dtype ``image``: stored in parquet, so the
  round trip needs no video decoder; with ``--video``, dtype ``video``: MP4 files, LeRobot's default);
* ``action`` (float32, the expert's action, in [-1, 1]);
* ``labels`` (float32 multi-hot over ``TaskSpec.labels``, ``names`` = the labels): the ground-truth
  task labels of each frame. Not an ``observation.*`` key, so LeRobot policies do not take it as input;
* ``expert_mode`` (int64, index into ``TaskSpec.modes``), for analysis;
* the task string (``TaskSpec.description``) of every frame.

Only successful demonstrations are kept (a failed one is replaced by the next seed, counted in the
summary). Everything is written into a temporary sibling folder that is renamed into place at the
end, so an interrupted run leaves no half-written dataset. Given the same arguments the output is
identical (episode ``i`` uses seeds derived from ``(seed, i)``).
"""

from __future__ import annotations

import contextlib
import os
import shutil
import sys
from collections.abc import Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from .registry import TaskSpec, get_task, make_env, make_expert

DEFAULT_NOISE = 0.1
MAX_ATTEMPTS_FACTOR = 3  # give up when this many times the requested episodes failed


def state_names(spec: TaskSpec) -> list[str]:
    """Names of the ``observation.state`` components."""
    yaw = ["sin_yaw", "cos_yaw"] if spec.state_dim == 9 else []
    return ["x", "y", "z", *yaw, "opening", "vx", "vy", "vz"]


def action_names(spec: TaskSpec) -> list[str]:
    """Names of the action components."""
    return ["dx", "dy", "dz", *(["dyaw"] if spec.action_dim == 5 else []), "grip"]


def dataset_features(
    spec: TaskSpec, pixels: bool, image_size: tuple[int, int], video: bool = False
) -> dict[str, dict[str, Any]]:
    """The LeRobotDataset feature spec of a task's demonstrations (camera as ``video`` when ``video``)."""
    env_names = list(getattr(spec.env_class, "env_state_names", []) or []) or [
        f"e{i}" for i in range(spec.env_state_dim)
    ]
    feats: dict[str, dict[str, Any]] = {
        "observation.state": {"dtype": "float32", "shape": (spec.state_dim,), "names": state_names(spec)},
        "observation.environment_state": {"dtype": "float32", "shape": (spec.env_state_dim,), "names": env_names},
        "action": {"dtype": "float32", "shape": (spec.action_dim,), "names": action_names(spec)},
        "labels": {"dtype": "float32", "shape": (len(spec.labels),), "names": list(spec.labels)},
        "expert_mode": {"dtype": "int64", "shape": (1,), "names": None},
    }
    if pixels:
        feats["observation.image"] = {
            "dtype": "video" if video else "image",
            "shape": (image_size[0], image_size[1], 3),
            "names": ["height", "width", "channels"],
        }
    return feats


def labels_to_multihot(labels: Sequence[str] | frozenset[str], names: Sequence[str]) -> np.ndarray:
    """Multi-hot float32 vector of ``labels`` over ``names``."""
    present = set(labels)
    return np.array([1.0 if n in present else 0.0 for n in names], dtype=np.float32)


def mode_schedule(
    spec: TaskSpec, episodes: int, modes: Sequence[str] | Mapping[str, float] | None, rng: np.random.Generator
) -> list[str]:
    """The mode of each episode: exact shares of the requested mix, in a seeded random order.

    ``modes`` is ``None`` (all modes, equally often), a list of mode names (those, equally often) or a
    mapping mode -> weight. Counts are allocated by largest remainder, so 10 episodes of a 50/50 mix are
    exactly 5 + 5.
    """
    if modes is None:
        weights = {m: 1.0 for m in spec.modes}
    elif isinstance(modes, Mapping):
        weights = {str(m): float(w) for m, w in modes.items()}
    else:
        weights = {str(m): 1.0 for m in modes}
    bad = [m for m in weights if m not in spec.modes]
    if bad:
        raise ValueError(f"task {spec.name!r} has no mode(s) {bad}; valid modes: {spec.modes}")
    if not weights or any(w < 0 for w in weights.values()) or sum(weights.values()) <= 0:
        raise ValueError(f"mode weights must be non-negative with a positive sum, got {weights}")
    total = sum(weights.values())
    exact = {m: episodes * w / total for m, w in weights.items()}
    counts = {m: int(np.floor(x)) for m, x in exact.items()}
    rest = episodes - sum(counts.values())
    for m in sorted(exact, key=lambda m: (-(exact[m] - counts[m]), spec.modes.index(m)))[:rest]:
        counts[m] += 1
    schedule = [m for m in spec.modes if m in counts for _ in range(counts[m])]
    rng.shuffle(schedule)
    return schedule


@contextlib.contextmanager
def _fast_episode_writes() -> Iterator[None]:
    """Make LeRobot's image embedding batched, and skip it for episodes that have no image columns.

    LeRobot 0.6.1's ``DatasetWriter`` runs ``embed_images`` (a row-by-row ``datasets.map``) on every
    saved episode, even when no feature needs embedding; that is ~0.3 s an episode, most of the time
    of a state-only generation. ``embed_table_storage`` only changes image/audio/video columns, so
    returning the episode unchanged when it has none writes the same parquet, and mapping it over
    batches of rows embeds the same bytes. Restored on exit; a LeRobot without this function is left
    alone.
    """
    import lerobot.datasets.dataset_writer as writer
    from datasets.features.features import require_storage_embed
    from datasets.table import embed_table_storage

    original = getattr(writer, "embed_images", None)
    if original is None:
        yield
        return

    def embed_images(dataset: Any) -> Any:
        if not any(require_storage_embed(f) for f in dataset.features.values()):
            return dataset
        # Same embedding as LeRobot's, on whole batches of rows instead of one row at a time.
        fmt = dataset.format
        dataset = dataset.with_format("arrow").map(embed_table_storage, batched=True, batch_size=256)
        return dataset.with_format(**fmt)

    writer.embed_images = embed_images
    try:
        yield
    finally:
        writer.embed_images = original


def rollout_expert(spec: TaskSpec, env: Any, mode: str, seed: int, noise: float) -> dict[str, Any]:
    """One expert episode: per-step observations, actions and labels, and whether it succeeded.

    The stored frame ``t`` pairs the observation and labels *before* action ``t``; a successful
    episode ends with one more frame, the goal state, paired with a hold action.

    An expert may define ``demo_outcome(info) -> bool | None`` for demonstrations whose goal is not the
    env's own success (e.g. ``skill_chain`` demos that do a subset of the skills): ``None`` while the demo
    goes on, ``True`` / ``False`` when it is complete (succeeded / failed); the episode then ends there.
    """
    obs, info = env.reset(seed=seed)
    expert = make_expert(spec, env, mode, np.random.default_rng([seed, 7]), noise)
    outcome = getattr(expert, "demo_outcome", None)
    frames: list[dict[str, Any]] = []
    success = False
    for _ in range(env.unwrapped._max_episode_steps):
        action = expert.act(obs, info)
        frames.append({"obs": obs, "labels": info["labels"], "action": action})
        obs, _, terminated, truncated, info = env.step(action)
        if outcome is not None:
            done = outcome(info)
            if done is not None:
                success = bool(done)
                break
        else:
            success = success or bool(info["is_success"])
        if terminated or truncated:
            break
    if success and frames:
        # The goal state itself (the observation after the last action) would otherwise never be a
        # stored frame, so goal labels such as ``white_end_in_hole`` would never appear in the data
        # and preferences over them could not be grounded. Store it once, with a hold action: no
        # motion, the last grip command.
        hold = np.zeros_like(np.asarray(frames[-1]["action"], dtype=np.float32))
        hold[-1] = np.asarray(frames[-1]["action"], dtype=np.float32)[-1]
        frames.append({"obs": obs, "labels": info["labels"], "action": hold})
    return {"frames": frames, "success": success, "final_labels": info["labels"]}


def check_new_root(root: str | Path) -> Path:
    """``root`` resolved; refused unless it does not exist or is an empty folder (nothing is overwritten)."""
    root = Path(root).expanduser().resolve()
    if root.exists() and (not root.is_dir() or any(root.iterdir())):
        raise FileExistsError(f"dataset root {root} exists and is not empty; choose a new --root or remove it first")
    return root


@contextlib.contextmanager
def dataset_in_temp(root: Path) -> Iterator[Path]:
    """A temporary folder beside ``root`` to write a dataset into; moved to ``root`` only on success.

    A failed or interrupted generation leaves neither a half-written ``root`` nor its temporary folder
    (the ``.ROOT.tmp-PID`` folders of killed runs are removed at the next call). Episode writes go
    through ``_fast_episode_writes`` while inside.
    """
    from lerobot_restruct.cli_checks import remove_stale_temps

    remove_stale_temps(root)  # the .ROOT.tmp-PID folders of killed runs (dead PIDs)
    tmp = root.parent / f".{root.name}.tmp-{os.getpid()}"
    if tmp.exists():
        shutil.rmtree(tmp)
    root.parent.mkdir(parents=True, exist_ok=True)
    try:
        with _fast_episode_writes():
            yield tmp
        if root.exists():  # an empty folder: replace it
            root.rmdir()
        os.replace(tmp, root)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise


def generate_dataset(
    task: str,
    episodes: int,
    root: str | Path,
    seed: int = 0,
    pixels: bool = False,
    modes: Sequence[str] | Mapping[str, float] | None = None,
    noise: float = DEFAULT_NOISE,
    repo_id: str | None = None,
    image_size: tuple[int, int] = (96, 96),
    progress: bool = True,
    video: bool = False,
) -> Path:
    """Generate ``episodes`` successful expert demonstrations of ``task`` into a new dataset at ``root``.

    Args:
        task: task name (see ``lerobot_restruct.envs.TASKS``).
        episodes: number of demonstrations.
        root: dataset folder; must not exist or be empty.
        seed: base seed (deterministic output for a given seed).
        pixels: also store camera images as ``observation.image``.
        modes: mode mix (see :func:`mode_schedule`); default every mode equally often.
        noise: standard deviation of the expert's action noise.
        repo_id: dataset repo id; default ``local/<task>``.
        image_size: (height, width) of stored images.
        progress: show a progress bar.
        video: store the camera as MP4 video (``LeRobotDataset.create(..., use_videos=True)``); needs ``pixels``.

    Returns:
        The dataset root.
    """
    import datasets
    from lerobot.datasets.lerobot_dataset import LeRobotDataset
    from tqdm import tqdm

    datasets.disable_progress_bars()  # one bar per saved episode would drown ours

    spec = get_task(task)
    if episodes < 1:
        raise ValueError(f"episodes must be >= 1, got {episodes}")
    if noise < 0:
        raise ValueError(f"noise must be >= 0, got {noise}")
    if video and not pixels:
        raise ValueError("video=True stores the camera as video, so it needs pixels=True (--video needs --pixels)")
    root = check_new_root(root)
    schedule = mode_schedule(spec, episodes, modes, np.random.default_rng([seed, 1]))
    repo_id = repo_id or f"local/{task}"
    env = make_env(task, pixels=pixels, image_size=image_size)
    failures = 0
    try:
        with dataset_in_temp(root) as tmp:
            ds = LeRobotDataset.create(
                repo_id=repo_id,
                fps=spec.fps,
                features=dataset_features(spec, pixels, image_size, video=video),
                root=tmp,
                robot_type="mocap_parallel_gripper",
                use_videos=video,
            )
            attempt = 0
            bar = tqdm(total=episodes, desc=f"generate {task}", unit="demo", disable=not progress)
            for i, mode in enumerate(schedule):
                while True:
                    # Seeds derived from (seed, episode, attempt): a failed attempt does not shift later episodes.
                    ep_seed = int(np.random.default_rng([seed, i, attempt]).integers(0, 2**31 - 1))
                    result = rollout_expert(spec, env, mode, ep_seed, noise)
                    if result["success"]:
                        attempt = 0
                        break
                    failures += 1
                    attempt += 1
                    if failures > MAX_ATTEMPTS_FACTOR * episodes:
                        raise RuntimeError(
                            f"the {task} expert failed {failures} times (mode {mode!r}, noise {noise}); "
                            "lower --noise or check the task"
                        )
                mode_idx = np.array([spec.mode_index(mode)], dtype=np.int64)
                for fr in result["frames"]:
                    frame = {
                        "observation.state": fr["obs"]["agent_pos"],
                        "observation.environment_state": fr["obs"]["environment_state"],
                        "action": np.asarray(fr["action"], dtype=np.float32),
                        "labels": labels_to_multihot(fr["labels"], spec.labels),
                        "expert_mode": mode_idx,
                        "task": spec.description,
                    }
                    if pixels:
                        frame["observation.image"] = fr["obs"]["pixels"]
                    ds.add_frame(frame)
                ds.save_episode()
                bar.update(1)
            bar.close()
            ds.finalize()
            # The task's object-relative feature maps, for extraction.feature_type="relative" (and the variants it
            # declares, by name: extraction.feature_map, extraction.controller_feature_map).
            from .registry import RELATIVE_FEATURE_TASKS, RELATIVE_FEATURE_VARIANTS, write_relative_feature_map

            if task in RELATIVE_FEATURE_TASKS:
                write_relative_feature_map(str(tmp), task)
                for variant in RELATIVE_FEATURE_VARIANTS.get(task, ()):
                    write_relative_feature_map(str(tmp), task, variant, name=variant)
            if spec.label_definitions:  # compound labels over primitives, for steering (skeleton.meta at extraction)
                from ..skeleton.dataset import write_label_definitions

                write_label_definitions(tmp, spec.label_definitions)
    finally:
        env.close()
    if progress and failures:
        print(f"generate {task}: {failures} failed expert attempt(s) were replaced", file=sys.stderr)
    return root
