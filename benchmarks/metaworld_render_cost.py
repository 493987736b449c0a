"""Where a MetaWorld frame's render time goes on a CPU (issue 21: the cost of lerobot-eval there).

    MUJOCO_GL=egl python benchmarks/metaworld_render_cost.py [--task button-press-v3] [--frames 8]

Builds LeRobot's ``MetaworldEnv`` as lerobot-eval does (480x480, ``corner2``), resets it, and times
``render()`` with MuJoCo's scene flags as the env sets them, then with shadows off, then also without
reflections and the skybox. Prints seconds per frame and the mean absolute pixel change against the
default frame. The env is unchanged outside this script: lerobot-eval renders with the defaults.
Results: BENCHMARKS.md, "LeRobot's MetaWorld: where a frame's render time goes".
"""

from __future__ import annotations

import argparse
import time

import numpy as np


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--task", default="button-press-v3")
    ap.add_argument("--frames", type=int, default=8, help="frames timed per setting")
    args = ap.parse_args()
    import mujoco

    from lerobot_restruct.envs.metaworld import make_env

    env = make_env(args.task)
    env.reset(seed=0)
    inner = env._env  # MetaWorld's own env; LeRobot's wrapper renders through it

    def timed() -> tuple[float, np.ndarray]:
        t0 = time.perf_counter()
        for _ in range(args.frames):
            frame = np.asarray(inner.render())
        return (time.perf_counter() - t0) / args.frames, frame

    settings = [("as lerobot-eval renders", ()),
                ("shadows off", (mujoco.mjtRndFlag.mjRND_SHADOW,)),
                ("shadows, reflections off", (mujoco.mjtRndFlag.mjRND_REFLECTION,)),
                ("shadows, reflections, skybox off", (mujoco.mjtRndFlag.mjRND_SKYBOX,))]
    scene = None
    base = None
    print(f"{args.task}, {args.frames} frames a setting, shadow map {inner.model.vis.quality.shadowsize}")
    print("| setting | s / frame | mean abs pixel change |\n|---|---|---|")
    for name, flags in settings:
        if flags:
            scene = scene or inner.mujoco_renderer._get_viewer("rgb_array").scn
            for flag in flags:
                scene.flags[flag] = 0
        sec, frame = timed()
        base = frame if base is None else base
        change = float(np.abs(frame.astype(np.int16) - base.astype(np.int16)).mean())
        print(f"| {name} | {sec:.3f} | {change:.1f} |", flush=True)
    env.close()


if __name__ == "__main__":
    main()
