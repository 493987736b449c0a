"""Test-only LeRobot policy plugin ``scripted_expert``: a task's scripted expert as a LeRobot policy.

It lives in tests/envs/ and is found by LeRobot's own plugin discovery when ``tests/envs/eval_plugin`` is on
``PYTHONPATH`` (the ``.dist-info`` folder next to it makes ``importlib.metadata`` list it), so the
real ``lerobot-eval`` CLI can run it: ``lerobot-eval --policy.type=scripted_expert --env.type=stack_cube``.
"""

from .configuration_scripted_expert import ScriptedExpertConfig

__all__ = ["ScriptedExpertConfig"]
