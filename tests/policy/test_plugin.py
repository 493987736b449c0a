"""The plugin is found by LeRobot's own discovery, as lerobot-train and lerobot-eval find it."""

import json
import subprocess
import sys


def test_lerobot_discovers_restruct_plugin() -> None:
    code = (
        "from lerobot.utils.import_utils import register_third_party_plugins\n"
        "from lerobot.configs import PreTrainedConfig\n"
        "register_third_party_plugins()\n"
        "cls = PreTrainedConfig.get_choice_class('restruct')\n"
        "import json; print(json.dumps([cls.__module__, cls.__name__]))\n"
    )
    # A fresh interpreter that never imported our package: only discovery can register it.
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    module, name = json.loads(out.stdout.strip().splitlines()[-1])
    assert (module, name) == ("lerobot_restruct.configuration_restruct", "RestructConfig")


def test_importing_the_package_registers_the_policy_type() -> None:
    from lerobot.configs import PreTrainedConfig

    import lerobot_restruct

    assert PreTrainedConfig.get_choice_class("restruct") is lerobot_restruct.RestructConfig
    assert lerobot_restruct.RestructConfig().type == "restruct"
