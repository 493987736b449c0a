"""Loading a checkpoint leaves no temporary file behind (LeRobot 0.6's config loader leaks one per load)."""

from __future__ import annotations

import tempfile
from pathlib import Path

import pytest
from policy_helpers import save_checkpoint

from lerobot_restruct import RestructConfig
from lerobot_restruct.configuration_restruct import load_pretrained_config
from lerobot_restruct.modeling_restruct import RestructPolicy


def test_loading_a_checkpoint_leaves_no_temp_file(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    ckpt = save_checkpoint(tmp_path / "ckpt")
    scratch = tmp_path / "scratch"
    scratch.mkdir()
    monkeypatch.setattr(tempfile, "tempdir", str(scratch))  # where LeRobot's NamedTemporaryFile would land
    config = load_pretrained_config(ckpt)
    policy = RestructPolicy.from_pretrained(ckpt)
    assert isinstance(config, RestructConfig) and isinstance(policy.config, RestructConfig)
    assert list(scratch.iterdir()) == []
    assert tempfile.tempdir == str(scratch)  # restored after each load
