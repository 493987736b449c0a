import lerobot_restruct  # noqa: F401  (LeRobot imports plugins by distribution name)
