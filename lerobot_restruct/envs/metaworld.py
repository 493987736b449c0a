"""MetaWorld demonstrations recorded through LeRobot's own ``MetaworldEnv`` (``lerobot-eval --env.type=metaworld``).

``lerobot-restruct generate --env metaworld --task button-press-v3 ...`` runs MetaWorld's scripted policy
(``metaworld.policies``, the one LeRobot's ``MetaworldEnv.expert_policy`` names) in LeRobot's wrapper, built
as ``lerobot-eval`` builds it (``obs_type="pixels_agent_pos"``), and writes a LeRobotDataset v3 whose
features are the ones ``lerobot-eval`` hands a policy:

* ``observation.image`` (dtype ``image``, stored in parquet as the suite's ``--pixels`` does): the
  ``corner2`` camera, flipped as LeRobot flips it, resized from the env's 480x480 to ``image_size`` with the
  resize the policy's pre-processor applies at evaluation (LeRobot's ``ImageCropResizeProcessorStep``:
  torchvision bilinear, antialiased);
* ``observation.state`` (float32, 4): LeRobot's ``agent_pos``, the hand position and the gripper opening;
* ``action`` (float32, 4, in [-1, 1]): the scripted policy's action;
* the task string (LeRobot's MetaWorld task description) of every frame.

The expert reads MetaWorld's raw 39-dimensional observation (object and goal positions), which the policy
never sees. Only successful episodes are kept: a failed one is replaced by the next seed (counted in the
summary), and frames end at the step that succeeded (``MetaworldEnv`` ends the episode there too).
``meta/metaworld_render.json`` records whether shadows were rendered (``LEROBOT_RESTRUCT_METAWORLD_SHADOWS``).
MetaWorld 3.0.0 needs the MuJoCo 4 shim of :mod:`.metaworld_compat`, applied on import.
"""

from __future__ import annotations

import json
import sys
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from . import metaworld_compat
from .generate import labels_to_multihot
from .metaworld_modes import LABELS, MODES, MULTIMODAL_TASKS, WaypointExpert, check_modes

metaworld_compat.install()

INSTALL_HINT = "install the metaworld extra: pip install -c requirements.lock -e '.[metaworld]'"
FPS = 80  # LeRobot's MetaworldEnv config (lerobot.envs.configs.MetaworldEnv.fps)
STATE_NAMES = ["hand_x", "hand_y", "hand_z", "gripper"]
ACTION_NAMES = ["dx", "dy", "dz", "grip"]
EVAL_IMAGE_SIZE = (480, 480)  # what MetaworldEnv renders, and lerobot-eval feeds a policy
RENDER_INFO = "meta/metaworld_render.json"  # how generate rendered the frames (shadows on or off)
MAX_ATTEMPTS_FACTOR = 3  # give up when this many times the requested episodes failed


def lerobot_metaworld() -> Any:
    """LeRobot's ``lerobot.envs.metaworld`` module, or a clear error when MetaWorld is not installed."""
    try:
        import lerobot.envs.metaworld as module
    except ModuleNotFoundError as e:
        if e.name and e.name.split(".")[0] in ("metaworld", "imageio"):
            raise ModuleNotFoundError(f"MetaWorld is not installed ({e}); {INSTALL_HINT}", name=e.name) from e
        raise
    return module


def task_names() -> list[str]:
    """MetaWorld tasks LeRobot's ``MetaworldEnv`` knows and has a scripted policy for (e.g. ``button-press-v3``)."""
    module = lerobot_metaworld()
    return sorted(set(module.TASK_DESCRIPTIONS) & set(module.TASK_POLICY_MAPPING))


def check_task(task: str) -> str:
    """``task`` without LeRobot's optional ``metaworld-`` prefix; ``ValueError`` naming valid tasks otherwise."""
    name = task.removeprefix("metaworld-")
    names = task_names()
    if name not in names:
        close = [n for n in names if name.split("-v")[0] in n]
        hint = f" (did you mean {close[:5]}?)" if close else ""
        raise ValueError(f"unknown MetaWorld task {task!r}{hint}; valid tasks: {names}")
    return name


def dataset_features(image_size: tuple[int, int], with_modes: bool = False) -> dict[str, dict[str, Any]]:
    """The dataset's features: the keys and shapes ``lerobot-eval --env.type=metaworld`` gives a policy.

    ``with_modes``: also the suite's ``labels`` (multi-hot over :data:`.metaworld_modes.LABELS`) and
    ``expert_mode`` columns, which are not ``observation.*`` keys and so no policy's input.
    """
    extra: dict[str, dict[str, Any]] = {}
    if with_modes:
        extra = {
            "labels": {"dtype": "float32", "shape": (len(LABELS),), "names": list(LABELS)},
            "expert_mode": {"dtype": "int64", "shape": (1,), "names": None},
        }
    return {
        "observation.image": {
            "dtype": "image",
            "shape": (int(image_size[0]), int(image_size[1]), 3),
            "names": ["height", "width", "channels"],
        },
        "observation.state": {"dtype": "float32", "shape": (len(STATE_NAMES),), "names": STATE_NAMES},
        "action": {"dtype": "float32", "shape": (len(ACTION_NAMES),), "names": ACTION_NAMES},
        **extra,
    }


def make_env(task: str) -> Any:
    """LeRobot's ``MetaworldEnv`` as ``lerobot-eval`` builds it (``lerobot.envs.configs.MetaworldEnv.gym_kwargs``).

    It renders 480x480 frames. Rendering at the stored size instead was measured no faster on this CPU
    (MuJoCo's software EGL spends its time on the scene, not the pixels: 0.35 s a frame at 32x32, 0.55 s at
    480x480), so frames are rendered as ``lerobot-eval`` renders them and resized.
    """
    return lerobot_metaworld().MetaworldEnv(task=task, obs_type="pixels_agent_pos", render_mode="rgb_array")


def resize_frame(frame: np.ndarray, image_size: tuple[int, int]) -> np.ndarray:
    """An HxWx3 uint8 frame resized as the policy's pre-processor resizes it (LeRobot's crop-resize step)."""
    if tuple(frame.shape[:2]) == tuple(image_size):
        return frame
    import torch
    import torchvision.transforms.functional as F

    chw = torch.from_numpy(np.ascontiguousarray(frame)).permute(2, 0, 1).float() / 255.0
    out = F.resize(chw, list(image_size)).clamp(0.0, 1.0)
    return (out * 255.0).round().to(torch.uint8).permute(1, 2, 0).numpy()


def keep_raw_obs(env: Any) -> tuple[dict[str, np.ndarray], Callable[[], None]]:
    """Catch MetaWorld's raw 39-dimensional observation where ``MetaworldEnv`` formats it (this instance only).

    Returns a dict whose ``"obs"`` holds the latest raw observation after every reset and step, and a function
    that puts ``env``'s own formatting back.
    """
    raw: dict[str, np.ndarray] = {}
    format_raw_obs = env._format_raw_obs

    def keep_raw(raw_obs: np.ndarray) -> Any:
        raw["obs"] = np.asarray(raw_obs, dtype=np.float64).copy()
        return format_raw_obs(raw_obs)

    def restore() -> None:
        env._format_raw_obs = format_raw_obs

    env._format_raw_obs = keep_raw
    return raw, restore


def rollout_expert(
    env: Any,
    seed: int,
    noise: float,
    image_size: tuple[int, int],
    mode: str | None = None,
) -> dict[str, Any]:
    """One scripted episode through ``env``: frames (observation before action ``t``, action ``t``), success.

    The expert acts on MetaWorld's raw observation, caught where ``MetaworldEnv`` formats it. With ``mode``
    (a task of :data:`.metaworld_modes.MULTIMODAL_TASKS`) it first passes that mode's waypoint, and every
    frame carries its ``labels`` (multi-hot over :data:`.metaworld_modes.LABELS`).
    """
    raw, restore = keep_raw_obs(env)
    rng = np.random.default_rng([seed, 7])
    frames: list[dict[str, np.ndarray]] = []
    success = False
    scripted = env.expert_policy.get_action
    modes = MULTIMODAL_TASKS[env.task] if mode is not None else None
    expert = scripted if modes is None else WaypointExpert(modes, mode, scripted)
    try:
        obs, _ = env.reset(seed=seed)
        for _ in range(env._max_episode_steps):
            labels = None if modes is None else modes.labels(raw["obs"])
            action = np.asarray(expert(raw["obs"]), dtype=np.float32)
            if noise > 0:
                action = action + rng.normal(0.0, noise, size=action.shape).astype(np.float32)
            action = np.clip(action, -1.0, 1.0)
            frame = {
                "observation.image": resize_frame(obs["pixels"], image_size),
                "observation.state": np.asarray(obs["agent_pos"], dtype=np.float32),
                "action": action,
            }
            if labels is not None:
                frame["labels"] = labels_to_multihot(labels, LABELS)
                frame["expert_mode"] = np.array([MODES.index(mode)], dtype=np.int64)
            frames.append(frame)
            obs, _, terminated, truncated, info = env.step(action)
            if info.get("is_success", False):
                success = True
                break
            if terminated or truncated:
                break
    finally:
        restore()
    return {"frames": frames, "success": success}


def generate_dataset(
    task: str,
    episodes: int,
    root: str | Path,
    seed: int = 0,
    image_size: tuple[int, int] = (96, 96),
    noise: float = 0.0,
    repo_id: str | None = None,
    progress: bool = True,
    modes: Sequence[str] | None = None,
) -> Path:
    """Record ``episodes`` successful scripted MetaWorld episodes of ``task`` into a new dataset at ``root``.

    Args:
        task: a MetaWorld task (:func:`task_names`), e.g. ``button-press-v3``.
        episodes: number of successful demonstrations.
        root: dataset folder; must not exist or be empty.
        seed: base seed; episode ``i`` resets with a seed derived from ``(seed, i, attempt)``.
        image_size: (height, width) of the stored ``observation.image``.
        noise: standard deviation of Gaussian noise added to the scripted actions (then clipped to [-1, 1]).
        repo_id: dataset repo id; default ``local/metaworld_<task>``.
        progress: show a progress bar.
        modes: demonstrate these modes of a two-moded task (:mod:`.metaworld_modes`), equally often in turn
            (episode ``i`` does ``modes[i % len(modes)]``), with per-frame ``labels`` and ``expert_mode``;
            ``None``: MetaWorld's scripted policy alone, no labels.

    Returns:
        The dataset root.
    """
    import datasets
    from lerobot.datasets.lerobot_dataset import LeRobotDataset
    from tqdm import tqdm

    from .generate import check_new_root, dataset_in_temp

    name = check_task(task)
    if episodes < 1:
        raise ValueError(f"episodes must be >= 1, got {episodes}")
    if noise < 0:
        raise ValueError(f"noise must be >= 0, got {noise}")
    if len(image_size) != 2 or min(int(s) for s in image_size) < 8:
        raise ValueError(f"image_size must be (height, width), both >= 8, got {tuple(image_size)}")
    image_size = (int(image_size[0]), int(image_size[1]))
    if modes is not None:
        check_modes(name, list(modes))
    metaworld_compat.shadows_enabled()  # a bad LEROBOT_RESTRUCT_METAWORLD_SHADOWS is refused before any work
    root = check_new_root(root)
    datasets.disable_progress_bars()  # one bar per saved episode would drown ours
    env = make_env(name)
    failures = 0
    try:
        with dataset_in_temp(root) as tmp:
            ds = LeRobotDataset.create(
                repo_id=repo_id or f"local/metaworld_{name}",
                fps=FPS,
                features=dataset_features(image_size, with_modes=modes is not None),
                root=tmp,
                robot_type="sawyer",
                use_videos=False,
            )
            bar = tqdm(total=episodes, desc=f"generate metaworld {name}", unit="demo", disable=not progress)
            for i in range(episodes):
                attempt = 0
                while True:
                    # Seeds derived from (seed, episode, attempt): a failed attempt does not shift later episodes.
                    ep_seed = int(np.random.default_rng([seed, i, attempt]).integers(0, 2**31 - 1))
                    mode = None if modes is None else modes[i % len(modes)]
                    result = rollout_expert(env, ep_seed, noise, image_size, mode)
                    if result["success"]:
                        break
                    failures += 1
                    attempt += 1
                    if failures > MAX_ATTEMPTS_FACTOR * episodes:
                        raise RuntimeError(
                            f"MetaWorld's scripted policy failed {failures} times on {name} (noise {noise}, "
                            f"mode {mode}); "
                            "lower --noise or choose another task"
                        )
                for frame in result["frames"]:
                    ds.add_frame({**frame, "task": env.task_description})
                ds.save_episode()
                bar.update(1)
            bar.close()
            ds.finalize()
            # How the frames were rendered: evaluation must render them the same way (metaworld_compat).
            render = {"shadows": metaworld_compat.shadows_enabled(), "rendered_size": list(EVAL_IMAGE_SIZE)}
            (Path(tmp) / RENDER_INFO).write_text(json.dumps(render, indent=2) + "\n")
    finally:
        env.close()
    if progress and failures:
        print(f"generate metaworld {name}: {failures} failed attempt(s) were replaced", file=sys.stderr)
    return root
