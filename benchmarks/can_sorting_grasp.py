"""Does a can grasped off centre come up with the hand? A sweep over the grasp's offset, per axis.

Usage:
    python benchmarks/can_sorting_grasp.py [--seeds 3] [--offsets 0,0.5,1,1.3,1.6,2]

For each offset (cm) along x (across the pads, which close along y) and along y, on ``--seeds`` scenes: the
hand goes above the red can shifted by the offset, descends to the expert's grasp height, closes for 6 steps
and rises to 13 cm, as the expert does. Prints, per offset and axis, how many grasps lifted the can above
12 cm, and the lowest can height reached (BENCHMARKS.md, "can_sorting: the off-centre grasp").
"""

from __future__ import annotations

import argparse

import numpy as np

from lerobot_restruct.envs import make_env
from lerobot_restruct.envs.can_sorting import lift_off_centre


def grasp(seed: int, axis: int, offset: float) -> float:
    """The red can's height (m) after an off-centre grasp and lift on the scene of ``seed``."""
    env = make_env("can_sorting", seed=seed)
    shift = np.zeros(2)
    shift[axis] = offset if seed % 2 == 0 else -offset
    height = lift_off_centre(env, "red", shift)
    env.close()
    return height


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seeds", type=int, default=3, help="scenes per cell (seeds 0..N-1)")
    ap.add_argument("--offsets", default="0,0.5,1,1.3,1.6,2", help="grasp offsets from the can's axis, cm")
    args = ap.parse_args()
    offsets = [float(o) / 100 for o in args.offsets.split(",")]
    print("| offset (cm) | axis | lifted | lowest can height (cm) |")
    print("|---|---|---|---|")
    for axis, name in ((0, "x (across the pads)"), (1, "y (the pads' closing axis)")):
        for off in offsets:
            heights = [grasp(s, axis, off) for s in range(args.seeds)]
            lifted = sum(h > 0.12 for h in heights)
            print(f"| {off * 100:.1f} | {name} | {lifted} / {len(heights)} | {min(heights) * 100:.1f} |", flush=True)


if __name__ == "__main__":
    main()
