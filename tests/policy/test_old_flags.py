"""Old flat extraction flags (``--policy.extraction.rnn_epochs=3``, before the groups) on lerobot-train's parser."""

# No "from __future__ import annotations": parser.wrap reads the config class from the live annotation.
import json
import logging
import sys

import pytest
from lerobot.configs import parser
from lerobot.configs.train import TrainPipelineConfig

import lerobot_restruct  # noqa: F401  (registers the policy type, as lerobot-train's plugin discovery does)
from lerobot_restruct.skeleton.extract.config import FLAT_KEYS, ExtractionConfig

BASE = ["--policy.type=restruct", "--dataset.repo_id=local/x", "--policy.device=cpu", "--policy.push_to_hub=false"]


@parser.wrap()
def _parsed(cfg: TrainPipelineConfig) -> TrainPipelineConfig:
    """What lerobot-train's ``train`` receives: the config parsed from ``sys.argv`` by LeRobot's own wrapper."""
    return cfg


def _parse(monkeypatch: pytest.MonkeyPatch, flags: list[str]) -> TrainPipelineConfig:
    monkeypatch.setattr(sys, "argv", ["lerobot-train", *BASE, *flags])
    return _parsed()


def test_old_flat_flags_set_the_grouped_settings_and_warn_with_the_new_names(
    monkeypatch: pytest.MonkeyPatch, caplog: pytest.LogCaptureFixture
) -> None:
    old = ["--policy.extraction.rnn_epochs=3", "--policy.extraction.noise_frames=nearest",
           "--policy.extraction.deterministic=true", "--policy.extraction.representative_min=7"]
    new = ["--policy.extraction.rnn.epochs=3", "--policy.extraction.alphabet.noise_frames=nearest",
           "--policy.extraction.lstar.deterministic=true", "--policy.extraction.representatives.min_episodes=7"]
    with caplog.at_level(logging.WARNING):
        from_old = _parse(monkeypatch, old)
    assert from_old.policy == _parse(monkeypatch, new).policy
    extraction = from_old.policy.extraction
    assert (extraction.rnn.epochs, extraction.alphabet.noise_frames) == (3, "nearest")
    assert (extraction.lstar.deterministic, extraction.representatives.min_episodes) == (True, 7)
    warned = [r.getMessage() for r in caplog.records if "deprecated" in r.getMessage()]
    names = [(o.split("=")[0], n.split("=")[0]) for o, n in zip(old, new, strict=True)]
    assert warned == [f"{o} is deprecated; it is now {n}" for o, n in names]


def test_every_old_flat_name_maps_to_its_grouped_flag(monkeypatch: pytest.MonkeyPatch,
                                                      caplog: pytest.LogCaptureFixture) -> None:
    defaults = ExtractionConfig()
    for old, (group, name) in FLAT_KEYS.items():
        value = getattr(getattr(defaults, group), name)
        caplog.clear()
        with caplog.at_level(logging.WARNING):
            parsed = _parse(monkeypatch, [f"--policy.extraction.{old}={json.dumps(value).strip(chr(34))}"])
        assert getattr(getattr(parsed.policy.extraction, group), name) == value
        assert f"--policy.extraction.{old} is deprecated; it is now --policy.extraction.{group}.{name}" in caplog.text


def test_the_old_flag_with_a_bad_value_is_a_short_decoding_error(monkeypatch: pytest.MonkeyPatch,
                                                                 capsys: pytest.CaptureFixture[str]) -> None:
    monkeypatch.setattr(sys, "argv", ["lerobot-train", *BASE, "--policy.extraction.noise_frames=drop"])
    with pytest.raises(SystemExit) as exit_info:
        _parsed()
    err = capsys.readouterr().err
    assert exit_info.value.code == 1 and "extraction.alphabet.noise_frames" in err and "usage:" not in err


def test_the_old_names_stay_out_of_help_and_of_saved_configs(monkeypatch: pytest.MonkeyPatch,
                                                             capsys: pytest.CaptureFixture[str]) -> None:
    monkeypatch.setattr(sys, "argv", ["lerobot-train", "--policy.type=restruct", "--help"])
    with pytest.raises(SystemExit):
        _parsed()
    shown = capsys.readouterr().out
    assert "--policy.extraction.rnn.epochs" in shown and "rnn_epochs" not in shown
    saved = _parse(monkeypatch, ["--policy.extraction.rnn_epochs=3"]).policy.extraction.to_dict()
    assert saved["rnn"]["epochs"] == 3 and not set(FLAT_KEYS) & set(saved)
