"""A fresh clone reproduces the measured setup: the lock holds, pictures need no system package, no noise."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT / "tools"))
import lock  # noqa: E402


def test_installed_versions_match_the_lock() -> None:
    problems = lock.drift(lock.read_lock())
    assert problems == [], "the venv drifted from requirements.lock (`make venv` reinstalls from it):\n" + "\n".join(
        problems)


def test_drift_is_reported_per_package(tmp_path: Path) -> None:
    import mujoco

    fake = tmp_path / "requirements.lock"
    fake.write_text(f"# a comment\nmujoco=={mujoco.__version__}\nMuJoCo_core==0.0.1  # renamed spelling\n")
    pins = lock.read_lock(fake)
    assert pins["mujoco"] == mujoco.__version__
    assert lock.drift(pins) == ["mujoco-core: locked 0.0.1, installed " + lock.metadata.version("mujoco-core")]
    fake.write_text("numpy>=2\n")
    with pytest.raises(ValueError, match="not a `name==version` pin"):
        lock.read_lock(fake)


def test_the_lock_covers_every_runtime_dependency() -> None:
    # Every distribution the project needs at run time is pinned, directly or transitively.
    from importlib import metadata

    from packaging.requirements import Requirement

    pins = lock.read_lock()
    seen, todo = set(), ["lerobot-policy-restruct"]
    while todo:
        name = todo.pop()
        if name in seen:
            continue
        seen.add(name)
        for text in metadata.requires(name) or []:
            req = Requirement(text)
            if req.marker is not None and "extra" in str(req.marker) and name != "lerobot-policy-restruct":
                continue  # another package's optional extras are not installed by ours
            dep = lock.canonical(req.name)
            try:
                metadata.version(dep)
            except metadata.PackageNotFoundError:
                continue  # an unselected extra or another platform's dependency
            assert dep in pins, f"{dep} (needed by {name}) is installed but not in requirements.lock"
            todo.append(dep)
    assert {"torch", "mujoco", "lerobot", "pygraphviz"} <= seen


def test_loading_a_dataset_prints_no_loader_traceback(tmp_path: Path) -> None:
    root = tmp_path / "ds"
    env = {**os.environ, "HF_HUB_OFFLINE": "1"}
    code = (
        "import lerobot_restruct\n"
        "from lerobot_restruct.envs.generate import generate_dataset\n"
        f"generate_dataset('stack_cube', 2, {str(root)!r}, seed=0, progress=False)\n"
        "from lerobot.datasets.lerobot_dataset import LeRobotDataset\n"
        f"ds = LeRobotDataset('local/x', root={str(root)!r})\n"
        "print(len(ds) > 0)\n"
    )
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=300)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip().endswith("True")
    assert "Traceback" not in proc.stderr and "torchcodec" not in proc.stderr, proc.stderr
