"""``peg_insert``: pick a two-coloured peg and insert either end into a hole in a wall (the paper's PegInsert).

The peg is a square-section bar, its +x half orange and its -x half white. Each episode samples the
peg's half length from U[0.075, 0.10] m (length 0.15-0.20 m), its half width ("radius") from
U[0.015, 0.025] m, its position and yaw on the table (yaw over the full circle, so either end may
point anywhere), and the wall's position and yaw (+-0.3 rad). The wall has a square through-hole
of half size ``r_peg + 0.02`` m whose centre is ``HOLE_Z`` above the table.

The gripper grasps the peg across its middle, lifts it, turns it so that the chosen end points into
the hole, aligns and pushes. Success: either end at least 3 cm deep in the hole (the end and the
point where the peg's axis crosses the wall's front face both inside the hole's cross-section).
Modes: ``orange_in`` and ``white_in``.

``environment_state`` (13 values): peg centre xyz, the peg's orange-end axis (unit xyz), hole entry
centre xyz, the hole axis (x, y; it points into the wall), peg half length, peg half width.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from .base import TabletopEnv, rgba, wrap_angle
from .expert import WaypointExpert
from .registry import Preference, register_task

HOLE_Z = 0.09  # hole centre height above the table
CLEARANCE = 0.02  # hole half size = peg half width + this (the paper's hole radius r_peg + 2 cm)
WALL_HALF_T = 0.025  # wall half thickness (along the hole axis)
WALL_HALF_W = 0.13  # wall half width
WALL_HALF_H = 0.09  # wall half height (top at 0.18 m)
INSERT_DEPTH = 0.03  # success depth
PEG_HALF_LEN = (0.075, 0.10)
PEG_HALF_WIDTH = (0.015, 0.025)
PEG_X = (-0.10, 0.10)
PEG_Y = (-0.17, -0.08)
WALL_X = (-0.08, 0.08)
WALL_FACE_Y = (0.11, 0.16)
WALL_YAW = (-0.3, 0.3)
FACING_COS = math.cos(math.radians(30))  # axis within 30 degrees of the hole axis counts as facing it


class PegInsertEnv(TabletopEnv):
    """Insert the orange or the white end of a peg into a hole. See the module docstring."""

    task_name = "peg_insert"
    description = "insert one end of the peg into the hole"
    labels = [
        "near_peg",
        "holding_peg",
        "peg_lifted",
        "orange_facing_hole",
        "white_facing_hole",
        "peg_at_hole",
        "orange_end_in_hole",
        "white_end_in_hole",
        "gripper_open",
    ]
    modes = ["orange_in", "white_in"]
    env_state_names = [
        "peg_x",
        "peg_y",
        "peg_z",
        "axis_x",
        "axis_y",
        "axis_z",
        "hole_x",
        "hole_y",
        "hole_z",
        "hole_axis_x",
        "hole_axis_y",
        "peg_half_len",
        "peg_half_width",
    ]
    env_state_dim = 13
    use_yaw = True
    default_max_episode_steps = 150
    fps = 20
    max_opening = 0.08

    # ------------------------------------------------------------------ scene
    def _default_scene_params(self) -> dict[str, Any]:
        return {"half_len": 0.0875, "half_w": 0.02, "wall_x": 0.0, "wall_face_y": 0.13, "wall_yaw": 0.0}

    def _sample_scene_params(self, rng: np.random.Generator) -> dict[str, Any]:
        # Rounded so that the MJCF text (and so the compiled model) is a deterministic function of the seed.
        return {
            "half_len": round(float(rng.uniform(*PEG_HALF_LEN)), 4),
            "half_w": round(float(rng.uniform(*PEG_HALF_WIDTH)), 4),
            "wall_x": round(float(rng.uniform(*WALL_X)), 4),
            "wall_face_y": round(float(rng.uniform(*WALL_FACE_Y)), 4),
            "wall_yaw": round(float(rng.uniform(*WALL_YAW)), 4),
        }

    def _objects_xml(self, params: dict[str, Any]) -> str:
        hl, hw = params["half_len"], params["half_w"]
        hh = hw + CLEARANCE  # hole half size
        # The wall body's frame: origin at the hole's entry centre on the front face, local +y into the wall.
        yaw = params["wall_yaw"]
        fx = params["wall_x"]
        fy = params["wall_face_y"]
        cy = WALL_HALF_T  # wall centre behind the face
        side_w = (WALL_HALF_W - hh) / 2.0  # half width of the blocks left and right of the hole
        side_c = hh + side_w
        low_h = (HOLE_Z - hh) / 2.0  # block below the hole, from the table up
        top_h = (WALL_HALF_H * 2 - (HOLE_Z + hh)) / 2.0
        wall = rgba("wood")
        blocks = [
            ("wall_left", -side_c, 0.0, side_w, WALL_HALF_H),
            ("wall_right", side_c, 0.0, side_w, WALL_HALF_H),
            ("wall_low", 0.0, -(HOLE_Z - low_h), hh, low_h),
            ("wall_top", 0.0, (HOLE_Z + hh + top_h) - HOLE_Z, hh, top_h),
        ]
        geoms = []
        for name, x, dz, hx, hz in blocks:
            # z of each block relative to the hole centre; side blocks span the full wall height.
            z = (WALL_HALF_H - HOLE_Z) if name in ("wall_left", "wall_right") else dz
            geoms.append(
                f'<geom name="{name}" type="box" pos="{x:.4f} {cy:.4f} {z:.4f}" size="{hx:.4f} {WALL_HALF_T} {hz:.4f}"'
                f' rgba="{wall}" friction="0.3 0.005 0.0001"/>'
            )
        qw, qz = math.cos(yaw / 2), math.sin(yaw / 2)
        return f"""
    <body name="wall" pos="{fx} {fy} {HOLE_Z}" quat="{qw:.6f} 0 0 {qz:.6f}">
      {"".join(geoms)}
      <site name="hole" pos="0 0 0" size="0.004" rgba="0 0 0 0"/>
    </body>
    <body name="peg" pos="0 -0.12 {hw}">
      <freejoint name="peg_free"/>
      <geom name="peg_orange" type="box" pos="{hl / 2:.4f} 0 0" size="{hl / 2:.4f} {hw} {hw}" mass="0.04"
            rgba="{rgba("orange")}" friction="1.5 0.01 0.0001"/>
      <geom name="peg_white" type="box" pos="{-hl / 2:.4f} 0 0" size="{hl / 2:.4f} {hw} {hw}" mass="0.04"
            rgba="{rgba("white")}" friction="1.5 0.01 0.0001"/>
    </body>"""

    def _on_model_built(self) -> None:
        self._peg_geoms = self.body_geoms("peg")
        self.half_len = float(self.scene_params["half_len"])
        self.half_w = float(self.scene_params["half_w"])
        self.hole_half = self.half_w + CLEARANCE
        yaw = float(self.scene_params["wall_yaw"])
        self.hole_axis = np.array([-math.sin(yaw), math.cos(yaw), 0.0])  # into the wall
        self.hole_lateral = np.array([math.cos(yaw), math.sin(yaw), 0.0])
        self.hole_center = np.array([self.scene_params["wall_x"], self.scene_params["wall_face_y"], HOLE_Z])

    def _reset_objects(self, rng: np.random.Generator) -> None:
        x, y = rng.uniform(*PEG_X), rng.uniform(*PEG_Y)
        yaw = rng.uniform(-math.pi, math.pi)
        self.set_free_pose("peg_free", (x, y, self.half_w), (math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)))

    # ------------------------------------------------------------------ geometry
    def peg_pos(self) -> np.ndarray:
        """Peg centre (world)."""
        return self.body_pos("peg")

    def peg_axis(self) -> np.ndarray:
        """Unit vector from the peg centre towards its orange end (world)."""
        return self.data.body("peg").xmat.reshape(3, 3)[:, 0].copy()

    def end_pos(self, end: str) -> np.ndarray:
        """World position of the tip of the ``orange`` or ``white`` end."""
        sign = 1.0 if end == "orange" else -1.0
        return self.peg_pos() + sign * self.half_len * self.peg_axis()

    def _hole_coords(self, p: np.ndarray) -> tuple[float, float, float]:
        """(depth past the front face, lateral offset, vertical offset) of a point in the hole's frame."""
        d = p - self.hole_center
        return float(d @ self.hole_axis), float(d @ self.hole_lateral), float(d[2])

    def insertion_depth(self, end: str) -> float:
        """How deep the given end is in the hole (negative: in front of it; 0 if not inside the hole)."""
        tip = self.end_pos(end)
        depth, lat, vert = self._hole_coords(tip)
        if depth <= 0:
            return depth
        # The peg must pass through the opening: where its axis crosses the front face, and the tip itself.
        sign = 1.0 if end == "orange" else -1.0
        axis = sign * self.peg_axis()
        along = float(axis @ self.hole_axis)
        if along <= 1e-6:
            return 0.0
        cross = tip - axis * (depth / along)
        _, lat_c, vert_c = self._hole_coords(cross)
        inside = max(abs(lat), abs(vert), abs(lat_c), abs(vert_c)) < self.hole_half
        return depth if inside else 0.0

    def _environment_state(self) -> np.ndarray:
        return np.concatenate(
            [
                self.peg_pos(),
                self.peg_axis(),
                self.hole_center,
                self.hole_axis[:2],
                [self.half_len, self.half_w],
            ]
        )

    def _compute_labels(self) -> set[str]:
        labels: set[str] = set()
        peg = self.peg_pos()
        axis = self.peg_axis()
        if np.linalg.norm(self.tcp_pos - peg) < 0.05:
            labels.add("near_peg")
        holding = self.grasping(self._peg_geoms)
        if holding:
            labels.add("holding_peg")
        lifted = peg[2] > self.half_w + 0.02
        if lifted:
            labels.add("peg_lifted")
            c = float(axis @ self.hole_axis)
            if c > FACING_COS:
                labels.add("orange_facing_hole")
            elif c < -FACING_COS:
                labels.add("white_facing_hole")
        for end in ("orange", "white"):
            depth = self.insertion_depth(end)
            if depth >= INSERT_DEPTH:
                labels.add(f"{end}_end_in_hole")
            if -0.05 < depth and np.linalg.norm(self.end_pos(end) - self.hole_center) < 0.06:
                labels.add("peg_at_hole")
        if self.opening > 2 * self.half_w + 0.02:
            labels.add("gripper_open")
        return labels

    def _compute_success(self) -> bool:
        return max(self.insertion_depth("orange"), self.insertion_depth("white")) >= INSERT_DEPTH


class PegInsertExpert(WaypointExpert):
    """Grasp the peg's middle, lift, turn the chosen end towards the hole, align, push it in."""

    def __init__(self, env: PegInsertEnv, mode: str, rng: np.random.Generator, noise: float = 0.0) -> None:
        if mode not in PegInsertEnv.modes:
            raise ValueError(f"peg_insert: unknown mode {mode!r}; valid modes: {PegInsertEnv.modes}")
        super().__init__(env, mode, rng, noise)
        self.end = mode.split("_")[0]
        self.grasp_yaw: float | None = None
        self.turn_yaw: float | None = None

    def _end_dir(self) -> np.ndarray:
        env: PegInsertEnv = self.env  # type: ignore[assignment]
        return (1.0 if self.end == "orange" else -1.0) * env.peg_axis()

    def plan(self) -> tuple[np.ndarray, float | None, float, bool]:
        """Target TCP position, target yaw (None: keep), grip command, and whether the phase is done."""
        env: PegInsertEnv = self.env  # type: ignore[assignment]
        peg, tcp = env.peg_pos(), env.tcp_pos
        open_, closed = -1.0, 1.0
        if self.grasp_yaw is None:
            # Fingers close along the hand's y axis, so the hand's x axis goes along the peg; of the two
            # equivalent yaws (the gripper is symmetric) take the one nearer the current yaw.
            ax = env.peg_axis()
            g = math.atan2(ax[1], ax[0])
            if abs(wrap_angle(g - env.tcp_yaw)) > math.pi / 2:
                g = wrap_angle(g + math.pi)
            self.grasp_yaw = g
        yaw_ok = abs(wrap_angle(self.grasp_yaw - env.tcp_yaw)) < 0.06
        if self.phase == 0:  # above the peg's middle, turned to grasp it
            t = np.array([peg[0], peg[1], 0.09])
            return t, self.grasp_yaw, open_, self.near(t, 0.012) and yaw_ok
        if self.phase == 1:  # down around it
            t = np.array([peg[0], peg[1], peg[2]])
            return t, self.grasp_yaw, open_, self.near(t, 0.005)
        if self.phase == 2:  # close
            return np.array([peg[0], peg[1], peg[2]]), self.grasp_yaw, closed, self.phase_steps >= 6
        if self.phase == 3:  # lift to the hole's height
            t = np.array([tcp[0], tcp[1], HOLE_Z + 0.01])
            return t, self.grasp_yaw, closed, tcp[2] > HOLE_Z - 0.02
        # Closed loop on the chosen end's tip from here: TCP target = where the tip must go + (tcp - tip).
        tip = env.end_pos(self.end)
        d = self._end_dir()
        if self.turn_yaw is None or self.phase == 4:
            # Hand yaw that turns the chosen end's direction onto the hole axis.
            want = math.atan2(env.hole_axis[1], env.hole_axis[0])
            have = math.atan2(d[1], d[0])
            self.turn_yaw = env.tcp_yaw + wrap_angle(want - have)
        if self.phase == 4:  # turn, while moving to a stand-off point in front of the hole
            stand = env.hole_center - env.hole_axis * (env.half_len + 0.06)
            t = np.array([stand[0], stand[1], HOLE_Z])
            aligned = float(d @ env.hole_axis) > math.cos(0.06)
            return t, self.turn_yaw, closed, self.near(t, 0.015) and aligned
        if self.phase == 5:  # put the tip just in front of the opening
            goal = env.hole_center - env.hole_axis * 0.02
            t = tcp + (goal - tip)
            return t, self.turn_yaw, closed, bool(np.linalg.norm(goal - tip) < 0.008)
        goal = env.hole_center + env.hole_axis * (INSERT_DEPTH + 0.02)  # push in
        t = tcp + (goal - tip)
        return t, self.turn_yaw, closed, False


PREFERENCES = [
    Preference(
        "phi1",
        "F(white_end_in_hole) & G(!orange_end_in_hole)",
        "insert the white end of the peg",
        mode="white_in",
    ),
    Preference(
        "phi2",
        "F(orange_end_in_hole) & G(!white_end_in_hole)",
        "insert the orange end of the peg",
        mode="orange_in",
    ),
]

SPEC = register_task(PegInsertEnv, PegInsertExpert, PREFERENCES)
