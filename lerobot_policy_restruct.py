import lerobot_restruct  # noqa: F401  (LeRobot imports plugins by distribution name)

# MetaWorld 3.0.0 on MuJoCo 4 (lerobot-eval --env.type=metaworld); a no-op when MetaWorld is not installed.
from lerobot_restruct.envs import metaworld_compat  # noqa: E402, F401  (importing it installs the shim)
