"""Checks the commands run on their arguments before doing any work, and the files they write.

Every command (``generate``, ``extract``, ``steer``, ``eval``) refuses a bad argument up front with
one message that names the argument, what is wrong with it and what to do, and writes nothing
before the work is done. The helpers here are shared so that the commands agree:

* :func:`check_new_file` / :func:`check_new_folder`: an output that must not exist yet (no command
  overwrites a file; there is no ``--overwrite`` flag in any of them) and whose folder is writable;
* :func:`write_text_atomic`: a file written in a temporary sibling, then renamed into place;
* :func:`temp_sibling`: the temporary folder of an output folder, ``.NAME.tmp-PID``, after removing
  the stale ones that killed runs (dead PIDs) left behind;
* :func:`check_checkpoint`: a ``--policy.path`` that is a usable checkpoint folder, or a hub id;
* :func:`check_device`, :func:`parse_seeds`, and ``argparse`` types for bounded numbers.

Standard library only (any layer's command may import it).
"""

from __future__ import annotations

import argparse
import json
import os
import re
import shutil
import tempfile
from collections.abc import Callable
from pathlib import Path

MAX_ECHO = 120  # characters of a user's input quoted back in a message


class UsageError(ValueError):
    """A bad command-line argument; the message names it, says what is wrong and what to do."""


def shorten(text: str, limit: int = MAX_ECHO) -> str:
    """``text`` as ``repr``, cut to about ``limit`` characters (a 20 KB formula is not echoed whole)."""
    if len(text) <= limit:
        return repr(text)
    return f"{text[: limit // 2]!r} ... {text[-limit // 4 :]!r} ({len(text)} characters)"


# -- output files and folders -------------------------------------------------------------------------
def _nearest_existing(path: Path) -> Path:
    p = path.absolute()
    while not p.exists() and p != p.parent:
        p = p.parent
    return p


def check_writable_folder(folder: Path, flag: str) -> None:
    """Raise :class:`UsageError` unless files can be created in ``folder`` (or in the folders to be made).

    Probes by creating (and removing) a temporary file in the nearest existing folder: permission bits
    alone say nothing for root or on a read-only file system.
    """
    base = _nearest_existing(folder)
    if not base.is_dir():
        raise UsageError(f"{flag}: {base} is a file, not a folder, so nothing can be written under it; "
                         "choose a path in a folder")
    try:
        fd, probe = tempfile.mkstemp(prefix=".write-probe-", dir=base)
    except OSError as e:
        raise UsageError(f"{flag}: cannot write in {base} ({e.strerror or e}); choose a writable place") from None
    os.close(fd)
    os.unlink(probe)


def check_new_file(path: str | Path, flag: str, make_parents: bool = False) -> Path:
    """The output file ``path``, checked: it does not exist and its folder is writable.

    ``make_parents``: the command creates missing folders above it (else the folder must exist).
    """
    out = Path(path).expanduser()
    if str(path).strip() == "":
        raise UsageError(f"{flag} is empty; give the path of the file to write")
    if out.is_dir():
        raise UsageError(f"{flag}={out} is a folder; give the path of a new file (e.g. {out / 'result.json'})")
    if out.exists() or out.is_symlink():
        raise UsageError(f"{flag}={out} already exists and would be overwritten; choose a new path or remove "
                         "the file first")
    if not make_parents and not out.parent.is_dir():
        raise UsageError(f"{flag}: the folder {out.parent} does not exist; create it first or choose another path")
    check_writable_folder(out.parent, flag)
    return out


def check_new_folder(path: str | Path, flag: str) -> Path:
    """The output folder ``path``, checked: it does not exist or is empty, and its parent is writable."""
    out = Path(path).expanduser()
    if str(path).strip() == "":
        raise UsageError(f"{flag} is empty; give the path of the folder to create")
    if out.exists() and (not out.is_dir() or any(out.iterdir())):
        what = "is a file" if not out.is_dir() else "already exists and is not empty"
        raise UsageError(f"{flag}={out} {what}; choose a new folder (nothing was written)")
    check_writable_folder(out.parent, flag)
    return out


def write_text_atomic(path: str | Path, text: str) -> Path:
    """Write ``text`` to ``path`` through a temporary sibling and a rename: a failure leaves no partial file."""
    path = Path(path)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.tmp-", dir=path.parent)
    try:
        with os.fdopen(fd, "w") as f:
            f.write(text)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # someone else's live process
        return True
    return True


def remove_stale_temps(target: str | Path) -> list[Path]:
    """Remove the ``.NAME.tmp-PID`` siblings of ``target`` whose process is gone (a killed run's leftovers).

    A live PID's folder is left alone: it may be another run writing right now.
    """
    target = Path(target)
    pattern = re.compile(rf"\.{re.escape(target.name)}\.tmp-(\d+)")
    removed = []
    if not target.parent.is_dir():
        return removed
    for p in target.parent.iterdir():
        m = pattern.fullmatch(p.name)
        if m and p.is_dir() and not p.is_symlink() and not _pid_alive(int(m.group(1))) and int(m.group(1)) > 0:
            shutil.rmtree(p, ignore_errors=True)
            removed.append(p)
    return removed


def temp_sibling(target: str | Path) -> Path:
    """A new empty folder ``.NAME.tmp-PID`` beside ``target`` (stale ones of dead PIDs removed first).

    The PID in the name is what lets a later run tell a killed run's leftovers from a live run's work.
    """
    target = Path(target)
    remove_stale_temps(target)
    tmp = target.parent / f".{target.name}.tmp-{os.getpid()}"
    if tmp.exists():  # this very process made it earlier (an in-process retry): it is ours to replace
        shutil.rmtree(tmp)
    tmp.parent.mkdir(parents=True, exist_ok=True)
    tmp.mkdir()
    return tmp


# -- checkpoints --------------------------------------------------------------------------------------
def _offline() -> bool:
    return os.environ.get("HF_HUB_OFFLINE", "").strip().lower() in ("1", "true", "yes", "on")


def looks_like_path(text: str) -> bool:
    """Whether ``text`` is meant as a local path rather than a hub repo id (``owner/name``)."""
    return (
        text.startswith(("/", ".", "~"))
        or "\\" in text
        or text.count("/") != 1
        or text.endswith(("pretrained_model", ".json", ".safetensors"))
    )


def check_checkpoint(path: str, flag: str = "--policy.path") -> None:
    """Raise :class:`UsageError` unless ``path`` is a checkpoint folder with a readable ``config.json``.

    A path that does not exist is reported as "no such folder" when it looks like a path or when
    ``HF_HUB_OFFLINE`` is set (the hub cannot be asked); otherwise it is left to the hub's loader.
    """
    if str(path).strip() == "":
        raise UsageError(f"{flag} is empty; give a checkpoint folder (.../checkpoints/last/pretrained_model)")
    p = Path(path).expanduser()
    if not p.exists():
        if looks_like_path(path) or _offline():
            why = " (and HF_HUB_OFFLINE is set, so it is not looked up on the hub)" if not looks_like_path(path) else ""
            raise UsageError(f"{flag}={path}: no such folder{why}; give the pretrained_model folder lerobot-train "
                             "wrote (outputs/train/NAME/checkpoints/last/pretrained_model)")
        return
    if not p.is_dir():
        raise UsageError(f"{flag}={path} is a file; give the checkpoint folder that holds config.json")
    config = p / "config.json"
    if not config.is_file():
        raise UsageError(f"{flag}={path} has no config.json, so it is not a checkpoint folder; give the "
                         "pretrained_model folder (outputs/train/NAME/checkpoints/last/pretrained_model)")
    try:
        data = json.loads(config.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise UsageError(f"{config} is not valid JSON ({e}); the checkpoint is damaged (a truncated copy?): "
                         "copy or save it again") from None
    if not isinstance(data, dict) or "type" not in data:
        raise UsageError(f"{config} is not a LeRobot policy config (no 'type' field); give a checkpoint written "
                         "by lerobot-train or save_pretrained")
    if not (p / "model.safetensors").is_file():
        raise UsageError(f"{flag}={path} has no model.safetensors (the weights); the checkpoint is incomplete: "
                         "copy or save it again")


def check_device(device: str, flag: str = "--device") -> str:
    """``device`` if torch can use it here; else :class:`UsageError` saying which devices there are."""
    import torch

    try:
        dev = torch.device(device)
    except (RuntimeError, TypeError, ValueError):
        raise UsageError(f"{flag}={device!r} is not a device torch knows; use cpu, cuda, cuda:0 or mps") from None
    if dev.type == "cuda":
        if not torch.cuda.is_available():
            raise UsageError(f"{flag}={device}: no CUDA GPU is available on this machine; use --device=cpu")
        if dev.index is not None and dev.index >= torch.cuda.device_count():
            raise UsageError(f"{flag}={device}: there are only {torch.cuda.device_count()} CUDA device(s); "
                             f"use cuda:0 ... cuda:{torch.cuda.device_count() - 1}")
    elif dev.type == "mps" and not torch.backends.mps.is_available():
        raise UsageError(f"{flag}={device}: MPS is not available on this machine; use --device=cpu")
    elif dev.type not in ("cpu", "cuda", "mps"):
        raise UsageError(f"{flag}={device}: the commands run on cpu, cuda or mps")
    return device


# -- numbers ------------------------------------------------------------------------------------------
def parse_seeds(text: str, flag: str = "--seeds") -> list[int]:
    """Comma-separated distinct non-negative integers (``"0,1,2"``)."""
    items = [s.strip() for s in str(text).split(",")]
    if not any(items):
        raise UsageError(f"{flag} is empty; give comma-separated non-negative integers, e.g. {flag}=0,1,2")
    try:
        seeds = [int(s) for s in items if s]
    except ValueError:
        raise UsageError(f"{flag} must be comma-separated integers, e.g. {flag}=0,1,2; got {shorten(text)}") from None
    negative = [s for s in seeds if s < 0]
    if negative:
        raise UsageError(f"{flag}: seeds must be >= 0, got {negative}; use non-negative integers")
    dupes = sorted({s for s in seeds if seeds.count(s) > 1})
    if dupes:
        raise UsageError(f"{flag}: seed(s) {dupes} given more than once (a repeated seed repeats the same "
                         "episodes and would be counted twice); give each seed once")
    return seeds


def parse_bool(text: str) -> bool:
    """An ``argparse`` type: ``true``/``false`` (also 1/0, yes/no, on/off; any case)."""
    low = text.strip().lower()
    if low in ("1", "true", "yes", "on"):
        return True
    if low in ("0", "false", "no", "off"):
        return False
    raise argparse.ArgumentTypeError(f"expected true or false, got {shorten(text)}")


def int_or_none_at_least(low: int) -> Callable[[str], int | None]:
    """An ``argparse`` type: an integer ``>= low``, or ``none`` (any case) for ``None``."""
    as_int = int_at_least(low)

    def parse(text: str) -> int | None:
        return None if text.strip().lower() == "none" else as_int(text)

    return parse


def int_at_least(low: int) -> Callable[[str], int]:
    """An ``argparse`` type: an integer ``>= low``."""

    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected an integer, got {shorten(text)}") from None
        if value < low:
            raise argparse.ArgumentTypeError(f"must be >= {low}, got {value}")
        return value

    parse.__name__ = f"integer >= {low}"
    return parse


def float_in(low: float, high: float | None = None, low_open: bool = False) -> Callable[[str], float]:
    """An ``argparse`` type: a float in ``[low, high]`` (``(low, high]`` with ``low_open``)."""

    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected a number, got {shorten(text)}") from None
        too_low = value <= low if low_open else value < low
        if too_low or (high is not None and value > high) or value != value:
            left = "(" if low_open else "["
            right = f"{high}]" if high is not None else "inf)"
            raise argparse.ArgumentTypeError(f"must be in {left}{low}, {right}, got {text}")
        return value

    parse.__name__ = "number"
    return parse
