"""``cone_cover``: cover a blue and a green block with two identical cones, in either order (the paper's ConeCover).

Two identical cones (hollow cups with a knob on top: MuJoCo collides convex shapes only, so a cup built
from five boxes stands in for a hollow cone) wait at a fixed source on the robot's side of the table
(jittered by up to 1 cm). Two fixed blocks, blue and green, stand on the far side. The robot takes a cone
from the source by its knob, puts it over one block, then takes the other cone from the source and
covers the other block. Modes: ``blue_first`` and ``green_first``.

The task tests memory: the cones look the same, and once one is placed, the policy must go back to the
source for the other one rather than re-pick the placed cone (the paper's failure example: lifting the
cone already on the blue block and moving it onto the green one). ``blue_uncovered`` (a block was covered
and is not any more) makes that failure visible in the labels.

Labels: ``holding_cone`` (both pads touch a cone's knob and it is off the table), ``near_source`` /
``near_blue`` / ``near_green`` (TCP within 6 cm (xy) of the source / a block), ``cone_at_source`` (a cone
still sits at the source), ``blue_covered`` / ``green_covered`` (a released cone rests over the block),
``blue_uncovered`` / ``green_uncovered`` (the block was covered earlier in the episode and is not now).
Success: both blocks covered, cones released.

``environment_state`` = ``[cone 1 xyz, cone 2 xyz, blue covered, green covered]`` (8 values).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from .base import TabletopEnv, rgba
from .expert import WaypointExpert
from .registry import Preference, register_task

SOURCE = [np.array([-0.12, -0.05]), np.array([-0.12, 0.05])]  # where the two cones start
BLOCKS = {"blue": np.array([0.12, -0.12]), "green": np.array([0.12, 0.12])}
BLOCK_HALF = 0.015  # 3 cm blocks
CUP_HALF = 0.03  # outer half width of a cone (cup)
CUP_H = 0.05  # height of the cup's walls
WALL = 0.004
KNOB_HALF = (0.012, 0.012, 0.015)
KNOB_Z = CUP_H + 2 * 0.002 + KNOB_HALF[2]  # knob centre above the cup's rim
JITTER = 0.01
NEAR = 0.06
COVER_TOL = 0.012  # cone centre within this (xy) of the block's centre, rim on the table = covered


def _cone_xml(i: int, xy: np.ndarray) -> str:
    c = rgba("orange")
    w, h, t = CUP_HALF, CUP_H / 2, WALL / 2
    kx, ky, kz = KNOB_HALF
    # Body origin = centre of the rim's footprint, on the table. The walls collide only with the blocks
    # (contype/conaffinity bit 2), not with the table: four small feet carry the cup, which keeps the
    # contact count (and the cost of a step) low. The knob collides with the fingers (bit 1).
    feet = "".join(
        f'<geom type="sphere" pos="{sx * (w - t)} {sy * (w - t)} 0.003" size="0.003" mass="0.002" rgba="{c}"/>'
        for sx in (-1, 1)
        for sy in (-1, 1)
    )
    wall = 'contype="2" conaffinity="2" mass="0.01"'
    return f"""<body name="cone{i}" pos="{xy[0]} {xy[1]} 0">
      <freejoint name="cone{i}_free"/>
      <geom name="cone{i}_wall_px" type="box" pos="{w - t} 0 {h}" size="{t} {w} {h}" {wall} rgba="{c}"/>
      <geom name="cone{i}_wall_nx" type="box" pos="{-(w - t)} 0 {h}" size="{t} {w} {h}" {wall} rgba="{c}"/>
      <geom name="cone{i}_wall_py" type="box" pos="0 {w - t} {h}" size="{w} {t} {h}" {wall} rgba="{c}"/>
      <geom name="cone{i}_wall_ny" type="box" pos="0 {-(w - t)} {h}" size="{w} {t} {h}" {wall} rgba="{c}"/>
      <geom name="cone{i}_top" type="box" pos="0 0 {CUP_H + 0.002}" size="{w} {w} 0.002" {wall} rgba="{c}"/>
      <geom name="cone{i}_knob" type="box" pos="0 0 {KNOB_Z}" size="{kx} {ky} {kz}" mass="0.01"
            friction="2 0.05 0.001" condim="4" rgba="{c}"/>
      {feet}
    </body>"""


class ConeCoverEnv(TabletopEnv):
    """Cover both blocks with the two cones. See the module docstring for labels and state."""

    task_name = "cone_cover"
    description = "cover the blue block and the green block with the cones"
    labels = [
        "holding_cone",
        "near_source",
        "near_blue",
        "near_green",
        "cone_at_source",
        "blue_covered",
        "green_covered",
        "blue_uncovered",
        "green_uncovered",
    ]
    modes = ["blue_first", "green_first"]
    env_state_dim = 8
    default_max_episode_steps = 250
    fps = 20
    max_delta = 0.02  # 2 cm a step: two pick-and-places in ~120 steps

    def _objects_xml(self, params: dict[str, Any]) -> str:
        parts = []
        for name, (x, y) in BLOCKS.items():
            parts.append(
                f'<geom name="{name}_block" type="box" pos="{x} {y} {BLOCK_HALF}" '
                f'size="{BLOCK_HALF} {BLOCK_HALF} {BLOCK_HALF}" rgba="{rgba(name)}" contype="3" conaffinity="3"/>'
            )
        parts.append(
            f'<geom name="source_pad" type="box" pos="{SOURCE[0][0]} 0 0.0005" size="0.05 0.11 0.0005" '
            f'rgba="{rgba("grey")}" contype="0" conaffinity="0"/>'
        )
        parts += [_cone_xml(i, xy) for i, xy in enumerate(SOURCE)]
        return "\n    ".join(parts)

    def _on_model_built(self) -> None:
        self._knobs = [np.array([self.model.geom(f"cone{i}_knob").id]) for i in range(2)]
        self._cone_geoms = [self.body_geoms(f"cone{i}") for i in range(2)]

    def _reset_objects(self, rng: np.random.Generator) -> None:
        for i, xy in enumerate(SOURCE):
            p = xy + rng.uniform(-JITTER, JITTER, 2)
            self.set_free_pose(f"cone{i}_free", (p[0], p[1], 1e-4))
        self.ever_covered: set[str] = set()

    def cone_pos(self, i: int) -> np.ndarray:
        """World position of cone ``i``'s origin (centre of its rim, on the table when it stands)."""
        return self.body_pos(f"cone{i}")

    def cone_held(self, i: int) -> bool:
        """Cone ``i`` is held by its knob and off the table."""
        return self.grasping(self._knobs[i]) and self.cone_pos(i)[2] > 0.005

    def covered(self, block: str) -> bool:
        """A released cone rests over the block."""
        for i in range(2):
            p = self.cone_pos(i)
            if (
                np.linalg.norm(p[:2] - BLOCKS[block]) < COVER_TOL
                and p[2] < 0.006
                and not self.finger_touching(self._cone_geoms[i])
            ):
                return True
        return False

    def at_source(self, i: int) -> bool:
        """Cone ``i`` stands at (near) its source spot."""
        p = self.cone_pos(i)
        return bool(np.linalg.norm(p[:2] - SOURCE[i]) < 0.03 and p[2] < 0.006)

    def _environment_state(self) -> np.ndarray:
        return np.concatenate(
            [self.cone_pos(0), self.cone_pos(1), [float(self.covered("blue")), float(self.covered("green"))]]
        )

    def _compute_labels(self) -> set[str]:
        if not hasattr(self, "ever_covered"):
            self.ever_covered = set()
        labels: set[str] = set()
        tcp = self.tcp_pos
        if any(self.cone_held(i) for i in range(2)):
            labels.add("holding_cone")
        if min(np.linalg.norm(tcp[:2] - s) for s in SOURCE) < NEAR:
            labels.add("near_source")
        if any(self.at_source(i) for i in range(2)):
            labels.add("cone_at_source")
        for b in BLOCKS:
            if np.linalg.norm(tcp[:2] - BLOCKS[b]) < NEAR:
                labels.add(f"near_{b}")
            if self.covered(b):
                labels.add(f"{b}_covered")
                self.ever_covered.add(b)
            elif b in self.ever_covered:
                labels.add(f"{b}_uncovered")
        return labels

    def _compute_success(self) -> bool:
        return self.covered("blue") and self.covered("green")


class ConeCoverExpert(WaypointExpert):
    """Take a cone from the source by its knob, cover the mode's first block, then the same for the other.

    The cones are taken from the source in a fixed order (the one at y = -0.05 first): the expert never
    re-picks a placed cone, which is the memory the task tests.
    """

    Z_SAFE = 0.15  # TCP travel height: a held cone's rim clears the blocks and the other cone
    TOL = 0.008

    def __init__(self, env: ConeCoverEnv, mode: str, rng: np.random.Generator, noise: float = 0.0) -> None:
        if mode not in ConeCoverEnv.modes:
            raise ValueError(f"cone_cover: unknown mode {mode!r}; valid modes: {ConeCoverEnv.modes}")
        super().__init__(env, mode, rng, noise)
        self.blocks = ["blue", "green"] if mode == "blue_first" else ["green", "blue"]
        self.job = 0

    @property
    def finished(self) -> bool:
        """Both cones placed."""
        return self.job >= 2

    def plan(self) -> tuple[np.ndarray, float | None, float, bool]:
        """Target TCP position, target yaw (None: keep), grip command, and whether the phase is done."""
        env: ConeCoverEnv = self.env  # type: ignore[assignment]
        open_, closed = -1.0, 1.0
        tcp = env.tcp_pos
        if self.finished:
            return np.r_[tcp[:2], self.Z_SAFE], None, open_, False
        cone = self.job
        p = env.cone_pos(cone)
        block = BLOCKS[self.blocks[self.job]]
        grasp_z = KNOB_Z - 0.006  # TCP a little below the knob's centre: pads from 4.8 to 9.8 cm over the rim
        ph = self.phase
        if ph == 0:
            t = np.r_[p[:2], self.Z_SAFE]
            return t, None, open_, self.near(t, 0.012)
        if ph == 1:
            t = np.r_[p[:2], p[2] + grasp_z]
            return t, None, open_, self.near(t, 0.005)
        if ph == 2:
            return np.r_[p[:2], p[2] + grasp_z], None, closed, self.phase_steps >= 6
        if ph == 3:
            t = np.r_[tcp[:2], self.Z_SAFE]
            return t, None, closed, tcp[2] > self.Z_SAFE - 0.01
        off = tcp[:2] - p[:2]  # closed loop on the cone: it may hang slightly off the TCP
        if ph == 4:
            t = np.r_[block + off, self.Z_SAFE]
            return t, None, closed, bool(np.linalg.norm(p[:2] - block) < 0.005)
        if ph == 5:  # lower until the rim is just above the table
            t = np.r_[block + off, grasp_z + 0.001]
            return t, None, closed, bool(p[2] < 0.004)
        if ph == 6:
            return tcp.copy(), None, open_, self.phase_steps >= 5
        t = np.r_[tcp[:2], self.Z_SAFE]
        if self.near(t, 0.015):
            self.job += 1
            self.phase = -1
            return t, None, open_, True
        return t, None, open_, False


def achieved_mode(trace: list[frozenset[str]]) -> str | None:
    """Which block was covered first in a label trace (``None`` unless both ended covered)."""
    first: dict[str, int] = {}
    for t, labels in enumerate(trace):
        for b in ("blue", "green"):
            if f"{b}_covered" in labels and b not in first:
                first[b] = t
    if not trace or not {"blue_covered", "green_covered"} <= set(trace[-1]):
        return None
    return "blue_first" if first["blue"] < first["green"] else "green_first"


def cone_cover_expert(env: ConeCoverEnv, mode: str, rng: np.random.Generator, noise: float = 0.0) -> ConeCoverExpert:
    """Expert factory of the task spec: ``(env, mode, rng, noise) -> expert``."""
    return ConeCoverExpert(env, mode, rng, noise)


PREFERENCES = [
    Preference(
        name="phi1",
        formula="(!green_covered U blue_covered) & F(green_covered) & G(!blue_uncovered)",
        text="cover the blue block first, then the green block",
        mode="blue_first",
    ),
    Preference(
        name="phi2",
        formula="(!blue_covered U green_covered) & F(blue_covered) & G(!green_uncovered)",
        text="cover the green block first, then the blue block",
        mode="green_first",
    ),
]

SPEC = register_task(ConeCoverEnv, cone_cover_expert, PREFERENCES)
