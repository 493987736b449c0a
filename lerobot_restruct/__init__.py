"""ReStruct as a LeRobot policy plugin.

Importing this package registers the ``restruct`` policy type with LeRobot, and
the task suite's environments (gym ids and ``EnvConfig`` types). ``RestructPolicy`` and
``make_restruct_pre_post_processors`` are imported on first use (they pull torch and LeRobot's
policy and processor packages, which registering the config does not need).
"""

from . import _quiet

_quiet.install()  # before anything reads a dataset

from typing import TYPE_CHECKING, Any  # noqa: E402

from .configuration_restruct import RestructConfig  # noqa: E402

if TYPE_CHECKING:
    from .modeling_restruct import RestructPolicy
    from .processor_restruct import make_restruct_pre_post_processors

__all__ = ["RestructConfig", "RestructPolicy", "make_restruct_pre_post_processors"]
__version__ = "0.1.0"


def __getattr__(name: str) -> Any:
    if name == "RestructPolicy":
        from .modeling_restruct import RestructPolicy

        return RestructPolicy
    if name == "make_restruct_pre_post_processors":
        from .processor_restruct import make_restruct_pre_post_processors

        return make_restruct_pre_post_processors
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


try:  # The task suite registers its gym ids and EnvConfig types on import.
    from . import envs as _envs  # noqa: F401
except ImportError as _e:  # pragma: no cover - only while the suite's optional pieces are missing
    import logging

    logging.getLogger(__name__).debug("task suite not registered: %s", _e)
