"""``stack_cube``: stack a red and a green cube, either one on top (the paper's StackCube (Fixed)).

The two cubes start at fixed positions on either side of the gripper (red at x = -0.12 m, green at
x = +0.12 m). Success: one cube rests on the other, centred within half a cube width, is static, and
no finger touches it. Modes: ``red_on_green`` and ``green_on_red``.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from .base import TabletopEnv, rgba
from .expert import WaypointExpert
from .registry import Preference, register_task

HALF = 0.02  # cube half size (4 cm cubes)
RED_XY = (-0.12, 0.0)
GREEN_XY = (0.12, 0.0)
STATIC_SPEED = 0.02  # m/s: below this the top cube counts as static
LIFT_HEIGHT = 0.015  # cube centre this far above its resting height counts as lifted


class StackCubeEnv(TabletopEnv):
    """Stack one cube on the other. ``environment_state`` = [red xyz, green xyz] (6 values)."""

    task_name = "stack_cube"
    description = "stack one cube on top of the other"
    labels = [
        "near_red",
        "near_green",
        "holding_red",
        "holding_green",
        "red_lifted",
        "green_lifted",
        "red_on_green",
        "green_on_red",
        "gripper_open",
    ]
    modes = ["red_on_green", "green_on_red"]
    env_state_dim = 6
    default_max_episode_steps = 120
    fps = 20

    def _objects_xml(self, params: dict[str, Any]) -> str:
        cubes = []
        for name, (x, y) in (("red", RED_XY), ("green", GREEN_XY)):
            cubes.append(
                f"""
    <body name="{name}_cube" pos="{x} {y} {HALF}">
      <freejoint name="{name}_free"/>
      <geom name="{name}_geom" type="box" size="{HALF} {HALF} {HALF}" mass="0.05" rgba="{rgba(name)}"
            friction="1.2 0.01 0.0001"/>
    </body>"""
            )
        return "".join(cubes)

    def _on_model_built(self) -> None:
        self._geoms = {c: self.body_geoms(f"{c}_cube") for c in ("red", "green")}

    def _reset_objects(self, rng: np.random.Generator) -> None:
        for name, (x, y) in (("red", RED_XY), ("green", GREEN_XY)):
            self.set_free_pose(f"{name}_free", (x, y, HALF))

    def cube_pos(self, color: str) -> np.ndarray:
        """World position of the centre of the ``red`` or ``green`` cube."""
        return self.body_pos(f"{color}_cube")

    def _environment_state(self) -> np.ndarray:
        return np.concatenate([self.cube_pos("red"), self.cube_pos("green")])

    def _on_top(self, top: str, bottom: str) -> bool:
        t, b = self.cube_pos(top), self.cube_pos(bottom)
        dz = t[2] - b[2]
        return bool(np.linalg.norm(t[:2] - b[:2]) < HALF and abs(dz - 2 * HALF) < 0.006 and b[2] < HALF + 0.005)

    def _compute_labels(self) -> set[str]:
        labels: set[str] = set()
        tcp = self.tcp_pos
        for c in ("red", "green"):
            p = self.cube_pos(c)
            if np.linalg.norm(tcp - p) < 0.05:
                labels.add(f"near_{c}")
            if self.grasping(self._geoms[c]):
                labels.add(f"holding_{c}")
            other = "green" if c == "red" else "red"
            if p[2] > HALF + LIFT_HEIGHT and not self._on_top(c, other):
                labels.add(f"{c}_lifted")
        if self._on_top("red", "green"):
            labels.add("red_on_green")
        if self._on_top("green", "red"):
            labels.add("green_on_red")
        if self.opening > 3 * HALF:
            labels.add("gripper_open")
        return labels

    def _compute_success(self) -> bool:
        for top, bottom in (("red", "green"), ("green", "red")):
            if self._on_top(top, bottom):
                static = np.linalg.norm(self.body_linvel(f"{top}_cube")) < STATIC_SPEED
                if static and self.released(self._geoms[top], HALF):
                    return True
        return False


class StackCubeExpert(WaypointExpert):
    """Pick the source cube, place it on the other, release, retreat. Mode ``<src>_on_<dst>``."""

    def __init__(self, env: StackCubeEnv, mode: str, rng: np.random.Generator, noise: float = 0.0) -> None:
        if mode not in StackCubeEnv.modes:
            raise ValueError(f"stack_cube: unknown mode {mode!r}; valid modes: {StackCubeEnv.modes}")
        super().__init__(env, mode, rng, noise)
        self.src, self.dst = mode.split("_on_")
        self.grip_offset = np.zeros(3)

    def plan(self) -> tuple[np.ndarray, float | None, float, bool]:
        """Target TCP position, target yaw (None: keep), grip command, and whether the phase is done."""
        env: StackCubeEnv = self.env  # type: ignore[assignment]
        src, dst, tcp = env.cube_pos(self.src), env.cube_pos(self.dst), env.tcp_pos
        open_, closed = -1.0, 1.0
        if self.phase == 0:  # above the source cube
            t = np.array([src[0], src[1], 0.08])
            return t, None, open_, self.near(t, 0.012)
        if self.phase == 1:  # down around it
            t = np.array([src[0], src[1], src[2] - 0.004])
            return t, None, open_, self.near(t, 0.005)
        if self.phase == 2:  # close the fingers
            t = np.array([src[0], src[1], src[2] - 0.004])
            done = self.phase_steps >= 6
            if done:
                self.grip_offset = tcp - src
            return t, None, closed, done
        if self.phase == 3:  # lift
            t = np.array([tcp[0], tcp[1], 0.10])
            return t, None, closed, tcp[2] > 0.09
        # From here on the TCP target keeps the held cube over the destination (closed loop on the cube).
        offset = tcp - src
        if self.phase == 4:  # over the destination cube
            t = np.array([dst[0], dst[1], dst[2] + 2 * HALF + 0.03]) + np.array([offset[0], offset[1], offset[2]])
            return t, None, closed, bool(np.linalg.norm(src[:2] - dst[:2]) < 0.004 and abs(t[2] - tcp[2]) < 0.01)
        if self.phase >= 5:
            self.noise_scale = 0.3  # placing and releasing: a shove now would knock the stack over
        if self.phase == 5:  # lower onto it
            t = np.array([dst[0], dst[1], dst[2] + 2 * HALF + 0.002]) + offset
            return t, None, closed, bool(src[2] - dst[2] < 2 * HALF + 0.004)
        if self.phase == 6:  # release
            return tcp.copy(), None, open_, self.phase_steps >= 5
        t = np.array([tcp[0], tcp[1], 0.15])  # retreat and wait
        return t, None, open_, False


PREFERENCES = [
    Preference(
        "phi1",
        "F(red_on_green) & G(!green_on_red)",
        "put the red cube on top of the green cube",
        mode="red_on_green",
    ),
    Preference(
        "phi2",
        "F(green_on_red) & G(!red_on_green)",
        "put the green cube on top of the red cube",
        mode="green_on_red",
    ),
    Preference(
        "phi3",
        "(!holding_red) U holding_green",
        "pick up the green cube first",
        mode="green_on_red",
    ),
]

SPEC = register_task(StackCubeEnv, StackCubeExpert, PREFERENCES)
