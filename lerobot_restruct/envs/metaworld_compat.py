"""MetaWorld 3.0.0 on MuJoCo >= 4: a shim for ``SawyerMocapBase.reset_mocap_welds``.

MetaWorld 3.0.0 (the release LeRobot 0.6.1's ``metaworld`` extra pins) resets each weld constraint with
``model.eq_data[i] = <11 values>``. MuJoCo 4 added a 12th ``eq_data`` field (``mjNEQDATA == 12``: anchor 3,
relpos 3, relquat 4, torquescale 1, then the new one), so the first ``reset()`` of every MetaWorld env
fails with "could not broadcast input array from shape (11,) into shape (12,)". The shim writes the same
11 values into the first 11 fields and keeps the 12th as MuJoCo compiled it; with it MetaWorld's own
scripted policies solve button-press, drawer-open and pick-place as on MuJoCo 3.

:func:`install` applies it once (idempotent), only when MetaWorld is installed and ``mjNEQDATA != 11``,
and only to the exact function of MetaWorld 3.0.0 (its source is checked against a hash): a MetaWorld
release that changed it is left alone, with a log line saying why. MetaWorld is not imported here: the
patch is applied the moment ``metaworld.sawyer_xyz_env`` is imported (an import hook), so importing the
plugin costs nothing when MetaWorld is never used.

``lerobot-eval --env.type=metaworld`` builds its envs in worker processes started by a ``forkserver``
(LeRobot's ``_LazyAsyncVectorEnv``), which do not inherit this process's patches; :func:`install` adds
this module to the forkserver's preload list, so every worker has the hook before it imports MetaWorld.
Importing this module installs the shim (that is what the forkserver preload relies on).

**Shadows.** A MetaWorld frame costs ~0.2-0.6 s with MuJoCo's software EGL, two thirds of it the shadow pass
(BENCHMARKS.md, "where a frame's render time goes"). With ``LEROBOT_RESTRUCT_METAWORLD_SHADOWS=off`` in the
environment, every ``SawyerXYZEnv.render`` first switches the lights' shadows off, in this process and in
lerobot-eval's workers (which inherit the environment), for ``generate --env metaworld`` and ``lerobot-eval``
alike. A policy must be evaluated on frames rendered as its training frames were: set it for both or neither.
Unset or ``on``, frames are rendered as MetaWorld renders them.
"""

from __future__ import annotations

import hashlib
import importlib.abc
import importlib.machinery
import importlib.util
import inspect
import logging
import os
import sys
import textwrap
from types import ModuleType
from typing import Any

logger = logging.getLogger(__name__)

TARGET_MODULE = "metaworld.sawyer_xyz_env"
# sha256 of the dedented source of metaworld 3.0.0's SawyerMocapBase.reset_mocap_welds.
EXPECTED_SOURCE_SHA256 = "ca396758a0e6dd0373a8e0e8f43cde7a6542c82a01c8dff6a4b53b911536dc86"
# The weld reset metaworld 3.0.0 writes: anchor, relpos, relquat (identity, w = -1), torquescale 5.
WELD_RESET = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0, -1.0, 0.0, 0.0, 0.0, 5.0)
PATCH_MARKER = "__restruct_mujoco4_compat__"
SHADOWS_ENV = "LEROBOT_RESTRUCT_METAWORLD_SHADOWS"
SHADOWS_MARKER = "__restruct_shadows_switch__"
_ON, _OFF = ("on", "1", "true", "yes"), ("off", "0", "false", "no")

_installed = False
_weld_shim_active = False


def shadows_enabled() -> bool:
    """Whether MetaWorld frames are rendered with shadows: ``LEROBOT_RESTRUCT_METAWORLD_SHADOWS`` (default on)."""
    value = os.environ.get(SHADOWS_ENV, "on").strip().lower()
    if value in _ON:
        return True
    if value in _OFF:
        return False
    raise ValueError(
        f"{SHADOWS_ENV}={os.environ[SHADOWS_ENV]!r} is not a switch: set it to 'on' (MetaWorld's rendering, the "
        "default) or 'off' (no shadow pass, ~3x faster on a CPU), the same for recording and evaluation"
    )


def needs_shim() -> bool:
    """Whether MetaWorld is installed and MuJoCo's weld rows are not the 11 values MetaWorld 3.0.0 writes."""
    if importlib.util.find_spec("metaworld") is None:
        return False
    import mujoco

    return int(mujoco.mjNEQDATA) != len(WELD_RESET)


def _source_sha256(func: Any) -> str | None:
    try:
        return hashlib.sha256(textwrap.dedent(inspect.getsource(func)).encode()).hexdigest()
    except (OSError, TypeError):  # no source shipped (a compiled install): cannot tell what it is
        return None


def reset_mocap_welds(self: Any) -> None:
    """MetaWorld 3.0.0's weld reset, writing its 11 values into the first 11 ``eq_data`` fields only."""
    import mujoco

    if self.model.nmocap > 0 and self.model.eq_data is not None:
        for i in range(self.model.eq_data.shape[0]):
            if self.model.eq_type[i] == mujoco.mjtEq.mjEQ_WELD:
                self.model.eq_data[i, : len(WELD_RESET)] = WELD_RESET


setattr(reset_mocap_welds, PATCH_MARKER, True)


def patch_shadows(module: ModuleType) -> bool:
    """Make ``SawyerXYZEnv.render`` honour :func:`shadows_enabled`; returns whether the switch is in place.

    Read at each frame, not once: it costs microseconds, and an env's own model is switched whatever
    reloads or edits it. With shadows on the model is left as MetaWorld compiled it.
    """
    env_class = getattr(module, "SawyerXYZEnv", None)
    original = getattr(env_class, "render", None)
    if original is None:
        logger.warning("metaworld %s has no SawyerXYZEnv.render; shadows cannot be switched", _metaworld_version())
        return False
    if getattr(original, SHADOWS_MARKER, False):
        return True

    def render(self: Any, *args: Any, **kwargs: Any) -> Any:
        if not shadows_enabled():
            self.model.light_castshadow[:] = False
        return original(self, *args, **kwargs)

    setattr(render, SHADOWS_MARKER, True)
    env_class.render = render
    return True


def patch_module(module: ModuleType) -> bool:
    """Patch ``metaworld.sawyer_xyz_env`` in place; returns whether the weld shim is (now) active."""
    patch_shadows(module)
    if not needs_shim():
        return False
    base = getattr(module, "SawyerMocapBase", None)
    original = getattr(base, "reset_mocap_welds", None)
    if original is None:
        logger.warning(
            "metaworld %s has no SawyerMocapBase.reset_mocap_welds; the MuJoCo 4 shim is not applied",
            _metaworld_version(),
        )
        return False
    if getattr(original, PATCH_MARKER, False):
        return True
    digest = _source_sha256(original)
    if digest != EXPECTED_SOURCE_SHA256:
        logger.warning(
            "metaworld %s's SawyerMocapBase.reset_mocap_welds is not the 3.0.0 function the MuJoCo 4 shim was "
            "written for (source sha256 %s); left unpatched. If reset() fails with 'could not broadcast ... (11,) "
            "into ... (12,)', install metaworld==3.0.0 (pip install -c requirements.lock -e '.[metaworld]').",
            _metaworld_version(),
            digest,
        )
        return False
    base.reset_mocap_welds = reset_mocap_welds
    logger.debug("metaworld: reset_mocap_welds patched for mjNEQDATA != 11")
    return True


def _metaworld_version() -> str:
    from importlib import metadata

    try:
        return metadata.version("metaworld")
    except metadata.PackageNotFoundError:
        return "(unknown version)"


class _PatchOnImport(importlib.abc.MetaPathFinder):
    """Finds ``metaworld.sawyer_xyz_env`` like the path finder does and patches it right after it runs."""

    def find_spec(
        self, fullname: str, path: Any, target: ModuleType | None = None
    ) -> importlib.machinery.ModuleSpec | None:
        if fullname != TARGET_MODULE:
            return None
        spec = importlib.machinery.PathFinder.find_spec(fullname, path)
        if spec is None or spec.loader is None or not hasattr(spec.loader, "exec_module"):
            return None
        loader = spec.loader
        run_module = loader.exec_module

        def exec_module(module: ModuleType) -> None:
            run_module(module)
            patch_module(module)

        loader.exec_module = exec_module  # type: ignore[method-assign]  # this file's own loader instance
        return spec


def _add_forkserver_preload() -> None:
    """Preload this module in the multiprocessing forkserver, keeping whatever was preloaded already."""
    import multiprocessing
    import multiprocessing.forkserver as forkserver

    server = getattr(forkserver, "_forkserver", None)
    current = list(getattr(server, "_preload_modules", None) or ["__main__"])
    if __name__ not in current:
        multiprocessing.set_forkserver_preload([*current, __name__])


def install() -> bool:
    """Install the patches once (now, or when MetaWorld is imported).

    Returns whether the weld shim is (or, once MetaWorld is imported, will be) applied: ``False`` when MuJoCo
    does not need it, MetaWorld is not installed, or its function is not the one the shim was written for
    (logged). The shadow switch is installed whenever MetaWorld is.
    """
    global _installed, _weld_shim_active
    if _installed:
        return _weld_shim_active
    if importlib.util.find_spec("metaworld") is None:
        return False
    module = sys.modules.get(TARGET_MODULE)
    if module is not None:
        _weld_shim_active = patch_module(module)
    else:
        _weld_shim_active = needs_shim()
        if not any(isinstance(f, _PatchOnImport) for f in sys.meta_path):
            sys.meta_path.insert(0, _PatchOnImport())
    _add_forkserver_preload()
    _installed = True
    return _weld_shim_active


install()
