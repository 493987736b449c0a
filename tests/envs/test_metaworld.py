"""LeRobot's MetaWorld env on MuJoCo 4 (the shim) and ``lerobot-restruct generate --env metaworld``.

MetaWorld is in the ``test`` extra, so these run in CI. Rendering a MetaWorld frame costs ~0.5 s on a CPU
(software EGL, shadows of a 4096 map); the generation test renders small frames without shadows or
reflections (``cheap_rendering``), which does not change what is under test: the keys, shapes and dtypes
written, the resize, and that only successful episodes are kept.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path
from types import ModuleType
from typing import Any

import numpy as np
import pytest

pytest.importorskip(
    "metaworld", reason="MetaWorld is not installed: pip install -c requirements.lock -e '.[metaworld]'"
)

import mujoco  # noqa: E402

from lerobot_restruct.envs import metaworld as mw  # noqa: E402
from lerobot_restruct.envs import metaworld_compat, metaworld_modes  # noqa: E402
from lerobot_restruct.scripts import generate as generate_cli  # noqa: E402

FAST_TASK = "handle-press-v3"  # the scripted policy solves it in ~35 steps, the fewest frames to render


def test_metaworld_3_weld_reset_does_not_fit_mujoco_4_rows() -> None:
    """Why the shim exists: metaworld 3.0.0 assigns 11 values to a whole ``eq_data`` row."""
    if mujoco.mjNEQDATA == len(metaworld_compat.WELD_RESET):
        pytest.skip(f"MuJoCo {mujoco.__version__} has 11 eq_data fields: metaworld 3.0.0 runs unpatched")
    rows = np.zeros((2, mujoco.mjNEQDATA))
    with pytest.raises(ValueError, match="broadcast"):
        rows[0] = np.array(metaworld_compat.WELD_RESET)


@pytest.mark.gl
def test_shim_makes_a_reset_work_and_keeps_the_new_eq_data_field() -> None:
    assert metaworld_compat.install() == metaworld_compat.needs_shim()
    assert metaworld_compat.install() == metaworld_compat.needs_shim()  # idempotent
    import metaworld.sawyer_xyz_env as sawyer

    if metaworld_compat.needs_shim():
        assert getattr(sawyer.SawyerMocapBase.reset_mocap_welds, metaworld_compat.PATCH_MARKER, False)
    env = mw.make_env(FAST_TASK)
    try:
        env._ensure_env()  # its first MetaWorld reset() is the one that failed on MuJoCo 4
        model = env._env.model
        compiled = model.eq_data.copy()
        obs, info = env.reset(seed=3)
        welds = [i for i in range(model.neq) if model.eq_type[i] == mujoco.mjtEq.mjEQ_WELD]
        assert welds, "MetaWorld's Sawyer has a mocap weld"
        for i in welds:
            np.testing.assert_array_equal(model.eq_data[i, :11], metaworld_compat.WELD_RESET)
            np.testing.assert_array_equal(model.eq_data[i, 11:], compiled[i, 11:])  # MuJoCo 4's field, as compiled
        assert obs["pixels"].shape == (*mw.EVAL_IMAGE_SIZE, 3) and obs["agent_pos"].shape == (4,)
        assert info == {"is_success": False}
    finally:
        env.close()


def test_shim_leaves_an_unknown_metaworld_function_alone(caplog: pytest.LogCaptureFixture) -> None:
    class SawyerMocapBase:
        def reset_mocap_welds(self) -> None:  # a release that changed the function
            pass

    module = ModuleType("metaworld.sawyer_xyz_env")
    module.SawyerMocapBase = SawyerMocapBase  # type: ignore[attr-defined]
    unpatched = SawyerMocapBase.reset_mocap_welds
    with caplog.at_level("WARNING", logger=metaworld_compat.__name__):
        assert metaworld_compat.patch_module(module) is False
    assert SawyerMocapBase.reset_mocap_welds is unpatched
    assert "not the 3.0.0 function" in caplog.text and "left unpatched" in caplog.text


def test_shadow_switch_reads_on_and_off_and_refuses_anything_else(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv(metaworld_compat.SHADOWS_ENV, raising=False)
    assert metaworld_compat.shadows_enabled() is True  # unset: MetaWorld's own rendering
    for value, enabled in (("off", False), ("OFF", False), ("0", False), ("on", True), ("1", True)):
        monkeypatch.setenv(metaworld_compat.SHADOWS_ENV, value)
        assert metaworld_compat.shadows_enabled() is enabled, value
    monkeypatch.setenv(metaworld_compat.SHADOWS_ENV, "dim")
    with pytest.raises(ValueError, match="LEROBOT_RESTRUCT_METAWORLD_SHADOWS='dim' is not a switch.*'on'.*'off'"):
        metaworld_compat.shadows_enabled()


@pytest.mark.gl
def test_shadows_off_renders_the_same_scene_without_the_shadow_pass(monkeypatch: pytest.MonkeyPatch) -> None:
    """The switch is read at each frame; ``lerobot-eval`` and ``generate`` render through the same method."""
    monkeypatch.delenv(metaworld_compat.SHADOWS_ENV, raising=False)
    env = mw.make_env(FAST_TASK)
    try:
        env.reset(seed=3)
        model = env._env.model
        assert model.light_castshadow.any(), "MetaWorld's scene has a light that casts shadows"
        with_shadows = env.render().astype(np.int16)
        monkeypatch.setenv(metaworld_compat.SHADOWS_ENV, "off")
        without = env.render().astype(np.int16)
        assert not model.light_castshadow.any()
        change = np.abs(with_shadows - without)
        # The shadows are gone (pixels changed), the scene is the same (most pixels are not).
        assert change.max() > 30 and (change.max(axis=2) > 0).mean() < 0.9
    finally:
        env.close()


# Run by ``exec`` in the child: a function of this module would import this module, and with it the shim,
# in the child itself; the child must get the shim from the forkserver's preload alone, as LeRobot's do.
CHILD_CODE = f"""
import metaworld.sawyer_xyz_env as sawyer
queue.put(
    bool(getattr(sawyer.SawyerMocapBase.reset_mocap_welds, {metaworld_compat.PATCH_MARKER!r}, False))
    and bool(getattr(sawyer.SawyerXYZEnv.render, {metaworld_compat.SHADOWS_MARKER!r}, False))
)
"""


# A fresh interpreter: a forkserver reads its preload list once, when it starts, so in this (pytest) process an
# earlier test that started one would decide the result.
FORKSERVER_SCRIPT = f"""
import multiprocessing
from lerobot_restruct.envs import metaworld_compat
metaworld_compat.install()
queue = multiprocessing.get_context("forkserver").Queue()
child = multiprocessing.get_context("forkserver").Process(target=exec, args=({CHILD_CODE!r}, {{"queue": queue}}))
child.start()
print("patched" if queue.get(timeout=120) else "unpatched")
child.join(timeout=30)
"""


@pytest.mark.slow  # starts an interpreter and a forkserver that import this package (~10 s of CPU)
def test_forkserver_workers_get_the_shim() -> None:
    """lerobot-eval's MetaWorld workers are forkserver children (LeRobot's ``_LazyAsyncVectorEnv``)."""
    if not metaworld_compat.needs_shim():
        pytest.skip("this MuJoCo needs no shim")
    out = subprocess.run(
        [sys.executable, "-c", FORKSERVER_SCRIPT], capture_output=True, text=True, timeout=240, check=False
    )
    assert out.returncode == 0, out.stderr[-2000:]
    assert out.stdout.split()[-1:] == ["patched"], out.stdout + out.stderr[-2000:]


@pytest.fixture
def cheap_rendering(monkeypatch: pytest.MonkeyPatch) -> None:
    """MetaworldEnv rendering 32x32 frames with no shadows or reflections (~25 ms a frame instead of ~500)."""
    make_env = mw.make_env

    def make_cheap_env(task: str) -> Any:
        env = make_env(task)
        env._ensure_env()
        env._env.model.vis.quality.shadowsize = 0
        renderer = env._env.mujoco_renderer
        renderer.width = renderer.height = 32  # still larger than the stored frames: the resize runs
        scene = renderer._get_viewer("rgb_array").scn
        for flag in (
            mujoco.mjtRndFlag.mjRND_SHADOW,
            mujoco.mjtRndFlag.mjRND_REFLECTION,
            mujoco.mjtRndFlag.mjRND_SKYBOX,
        ):
            scene.flags[flag] = 0
        return env

    monkeypatch.setattr(mw, "make_env", make_cheap_env)


@pytest.mark.gl
def test_generate_writes_what_lerobot_eval_feeds_a_policy(cheap_rendering: None, tmp_path: Path) -> None:
    from lerobot.datasets.lerobot_dataset import LeRobotDataset
    from lerobot.envs.configs import MetaworldEnv as MetaworldEnvConfig
    from lerobot.envs.utils import env_to_policy_features
    from lerobot.utils.feature_utils import dataset_to_policy_features

    root = tmp_path / "mw"
    argv = [
        "--env",
        "metaworld",
        "--task",
        FAST_TASK,
        "--episodes",
        "2",
        "--root",
        str(root),
        "--image-size",
        "16",
        "20",
    ]
    assert generate_cli.main(argv) == 0

    ds = LeRobotDataset(f"local/metaworld_{FAST_TASK}", root=root)
    assert ds.meta.total_episodes == 2 and ds.fps == mw.FPS
    from_dataset = dataset_to_policy_features(ds.meta.features)
    from_env = env_to_policy_features(MetaworldEnvConfig(task=FAST_TASK))
    assert set(from_dataset) == set(from_env)  # observation.image, observation.state, action
    for key, feature in from_env.items():
        assert from_dataset[key].type == feature.type, key
        if key != "observation.image":  # the camera is stored at --image-size; the pre-processor resizes
            assert from_dataset[key].shape == feature.shape, key
    assert from_dataset["observation.image"].shape == (3, 16, 20)
    assert ds.meta.features["observation.image"]["dtype"] == "image"  # in parquet, like the suite's --pixels

    frame = ds[0]
    assert frame["observation.image"].shape == (3, 16, 20)
    assert frame["task"] == mw.lerobot_metaworld().TASK_DESCRIPTIONS[FAST_TASK]
    actions = np.stack([ds[i]["action"].numpy() for i in range(len(ds))])
    assert np.abs(actions).max() <= 1.0 and np.abs(actions[:, :3]).max() > 0.1  # the expert moved the hand
    # Both episodes end at the scripted policy's success (MetaworldEnv stops there), well before 500 steps.
    lengths = [int(ep["length"]) for ep in ds.meta.episodes]
    assert all(5 < n < 200 for n in lengths), lengths
    assert json.loads((root / mw.RENDER_INFO).read_text()) == {"shadows": True, "rendered_size": [480, 480]}


@pytest.mark.gl
def test_generate_without_shadows_says_so_in_the_dataset_and_the_output(
    cheap_rendering: None, tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    monkeypatch.setenv(metaworld_compat.SHADOWS_ENV, "off")
    root = tmp_path / "mw"
    argv = ["--env", "metaworld", "--task", FAST_TASK, "--episodes", "1", "--root", str(root), "--image-size", "8", "8"]
    assert generate_cli.main(argv) == 0
    assert json.loads((root / mw.RENDER_INFO).read_text())["shadows"] is False
    assert "LEROBOT_RESTRUCT_METAWORLD_SHADOWS=off lerobot-eval" in capsys.readouterr().out


def test_generate_refuses_a_bad_shadow_switch_before_writing(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    monkeypatch.setenv(metaworld_compat.SHADOWS_ENV, "maybe")
    root = tmp_path / "mw"
    assert generate_cli.main(["--env", "metaworld", "--task", FAST_TASK, "--episodes", "1", "--root", str(root)]) == 2
    assert "is not a switch" in capsys.readouterr().err
    assert not root.exists() and list(tmp_path.iterdir()) == []


def test_generate_rejects_an_unknown_task_and_the_suite_only_flags(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    root = tmp_path / "mw"
    assert (
        generate_cli.main(["--env", "metaworld", "--task", "button-press", "--episodes", "1", "--root", str(root)]) == 2
    )
    err = capsys.readouterr().err
    assert "unknown MetaWorld task 'button-press'" in err and "button-press-v3" in err and "valid tasks" in err
    assert (
        generate_cli.main(["--env", "metaworld", "--task", "stack_cube", "--episodes", "1", "--root", str(root)]) == 2
    )
    assert "unknown MetaWorld task 'stack_cube'" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        generate_cli.main(
            ["--env", "metaworld", "--task", FAST_TASK, "--episodes", "1", "--root", str(root), "--video"]
        )
    assert "--video is not supported with --env metaworld" in capsys.readouterr().err
    assert not root.exists()
    with pytest.raises(ValueError, match="unknown MetaWorld task 'nope-v3'"):
        mw.check_task("nope-v3")
    assert mw.check_task(f"metaworld-{FAST_TASK}") == FAST_TASK  # LeRobot's prefixed spelling


def test_missing_metaworld_says_which_extra_to_install(monkeypatch: pytest.MonkeyPatch) -> None:
    import sys

    monkeypatch.delitem(sys.modules, "lerobot.envs.metaworld", raising=False)
    monkeypatch.setitem(sys.modules, "metaworld", None)  # import metaworld -> ModuleNotFoundError
    with pytest.raises(ModuleNotFoundError, match=r"MetaWorld is not installed.*\.\[metaworld\]"):
        mw.lerobot_metaworld()


# --- the two-moded MetaWorld task (metaworld_modes) ---------------------------------------------------------


def _raw_obs(hand: tuple[float, float, float], obj: tuple[float, float, float]) -> np.ndarray:
    """A 39-dimensional MetaWorld observation with the hand at ``[0:3]`` and the object at ``[4:7]``."""
    raw = np.zeros(39)
    raw[0:3], raw[4:7] = hand, obj
    return raw


def test_side_labels_hold_only_well_beside_the_object() -> None:
    spec = metaworld_modes.MULTIMODAL_TASKS["button-press-v3"]
    obj = (0.05, 0.88, 0.115)
    assert spec.labels(_raw_obs((0.05 - spec.margin - 0.01, 0.6, 0.2), obj)) == {"hand_left_of_object"}
    assert spec.labels(_raw_obs((0.05 + spec.margin + 0.01, 0.6, 0.2), obj)) == {"hand_right_of_object"}
    assert spec.labels(_raw_obs((0.05 - spec.margin + 0.01, 0.6, 0.2), obj)) == frozenset()
    # At the start the hand is at x 0 and the button's x is in [-0.1, 0.1]: neither label may hold there.
    for x in (-0.1, 0.0, 0.1):
        assert spec.labels(_raw_obs((0.0, 0.4, 0.2), (x, 0.88, 0.115))) == frozenset()


def test_waypoint_expert_goes_beside_the_object_then_hands_over_to_the_scripted_policy() -> None:
    spec = metaworld_modes.MULTIMODAL_TASKS["button-press-v3"]
    scripted = np.array([0.3, 0.3, 0.3, -1.0], dtype=np.float32)
    for mode, sign in (("left", -1.0), ("right", 1.0)):
        expert = metaworld_modes.WaypointExpert(spec, mode, lambda raw: scripted)
        obj = (0.02, 0.88, 0.115)
        first = expert(_raw_obs((0.0, 0.4, 0.2), obj))
        assert np.sign(first[0]) == sign and first[1] > 0 and first[3] == -1.0  # towards the side, the grip kept
        assert expert.waypoint is not None and expert.waypoint[0] == pytest.approx(sign * spec.side)
        # At the waypoint the side label holds wherever the button is (its x range is [-0.1, 0.1]).
        for x in (-0.1, 0.1):
            assert spec.labels(_raw_obs((sign * spec.side, 0.6, 0.2), (x, 0.88, 0.115))) == {f"hand_{mode}_of_object"}
        at_waypoint = (float(expert.waypoint[0]), float(expert.waypoint[1]), 0.2)
        np.testing.assert_array_equal(expert(_raw_obs(at_waypoint, obj)), scripted)
        np.testing.assert_array_equal(expert(_raw_obs((0.0, 0.4, 0.2), obj)), scripted)  # handed over for good
    with pytest.raises(ValueError, match="unknown mode 'up'"):
        metaworld_modes.WaypointExpert(spec, "up", lambda raw: scripted)


@pytest.mark.gl
def test_generate_two_modes_stores_labels_that_judge_the_preferences(cheap_rendering: None, tmp_path: Path) -> None:
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    from lerobot_restruct.envs.preferences import satisfies

    root = tmp_path / "mw"
    argv = ["--env", "metaworld", "--task", "button-press-v3", "--episodes", "2", "--root", str(root)]
    assert generate_cli.main([*argv, "--image-size", "8", "8", "--modes", "left", "right"]) == 0
    ds = LeRobotDataset("local/metaworld_button-press-v3", root=root)
    assert ds.meta.features["labels"]["names"] == list(metaworld_modes.LABELS)
    assert "labels" not in ds.meta.features.get("observation.state", {})  # labels are no policy input
    episodes = np.asarray(ds.hf_dataset["episode_index"])
    labels = np.stack([np.asarray(row) for row in ds.hf_dataset["labels"]])
    modes = np.asarray(ds.hf_dataset["expert_mode"]).ravel()
    prefs = metaworld_modes.MULTIMODAL_TASKS["button-press-v3"].preferences
    for episode, mode in ((0, "left"), (1, "right")):
        rows = labels[episodes == episode]
        assert set(modes[episodes == episode]) == {metaworld_modes.MODES.index(mode)}
        assert not rows[0].any()  # no side label at the start
        trace = [{n for n, v in zip(metaworld_modes.LABELS, row, strict=True) if v} for row in rows]
        assert satisfies(prefs["phi1"].formula, trace) is (mode == "left")
        assert satisfies(prefs["phi2"].formula, trace) is (mode == "right")


def test_generate_refuses_modes_a_metaworld_task_does_not_have(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    root = tmp_path / "mw"
    base = ["--env", "metaworld", "--episodes", "1", "--root", str(root)]
    assert generate_cli.main([*base, "--task", FAST_TASK, "--modes", "left", "right"]) == 2
    assert f"{FAST_TASK!r} has no demonstrated modes" in capsys.readouterr().err
    assert generate_cli.main([*base, "--task", "button-press-v3", "--modes", "left", "up"]) == 2
    err = capsys.readouterr().err
    assert "unknown modes ['up']" in err and "valid modes: ['left', 'right']" in err
    with pytest.raises(SystemExit):
        generate_cli.main([*base, "--task", "button-press-v3", "--modes", "left=0.7", "right=0.3"])
    assert "with weights is not supported" in capsys.readouterr().err
    assert not root.exists()


def test_eval_knows_the_two_moded_metaworld_task_and_names_it_when_a_task_is_unknown() -> None:
    from lerobot_restruct.evaluate import task_spec

    spec = task_spec("metaworld-button-press-v3")
    assert spec.labels == list(metaworld_modes.LABELS) and set(spec.preferences) == {"phi1", "phi2"}
    assert (spec.state_dim, spec.env_state_dim, spec.action_dim) == (4, 0, 4)
    assert (
        spec.max_episode_steps == 500
        and spec.description == mw.lerobot_metaworld().TASK_DESCRIPTIONS["button-press-v3"]
    )
    with pytest.raises(KeyError, match=r"unknown task 'metaworld-drawer-open-v3'.*'metaworld-button-press-v3'"):
        task_spec("metaworld-drawer-open-v3")  # a MetaWorld task, but not a two-moded one


@pytest.mark.gl
def test_labelled_metaworld_env_reports_the_side_the_hand_is_on(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv(metaworld_compat.SHADOWS_ENV, "off")  # a third of the render time; labels do not look
    env = metaworld_modes.LabelledMetaworldEnv("metaworld-button-press-v3")
    try:
        obs, info = env.reset(seed=5)
        assert info["labels"] == [] and set(obs) == {"pixels", "agent_pos"}
        for _ in range(40):  # full speed towards -x: 1 cm a step, past the button's left by more than the margin
            obs, _, terminated, truncated, info = env.step(np.array([-1.0, 0.0, 0.0, 0.0], dtype=np.float32))
            if info["labels"]:
                break
        assert info["labels"] == ["hand_left_of_object"] and not info["is_success"]
    finally:
        env.close()
