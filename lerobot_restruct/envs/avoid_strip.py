"""``avoid_strip``: carry an object to the far end of the table past a power strip (the paper's PassTeaPot).

The object (a 4 cm "teapot" cube) starts at a fixed pose (jittered by up to 1 cm) on the robot's side of
the table; the goal region is on the far side. A power strip (a flat 12 cm x 3 cm box) lies at a random
place along the path, on a random side (left or right), 5 to 8 cm off the straight line. Demonstrations
pass either close to the strip (mode ``near``: the carried object's centre passes ~3 cm from the strip's
edge) or far from it (mode ``far``: a detour to the other side, >= 15 cm away). The strip is lower than
the carry height, so both paths are collision free: the preference is about the trajectory's shape, not
its feasibility (the paper's "look-ahead trajectory shaping").

Labels: ``holding_object`` (both pads touch it and it is off the table), ``object_lifted``,
``near_obstacle`` (the object's centre is within 5 cm (xy) of the strip's rectangle), ``object_at_goal``
(the object rests in the goal region, released: no pad touches it and the hand is open). Success:
``object_at_goal``.

``environment_state`` = ``[object xyz, strip x, strip y]`` (5 values).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from .base import TabletopEnv, rgba
from .expert import WaypointExpert
from .registry import Preference, register_task

HALF = 0.02  # object half size
START = np.array([-0.2, 0.0])
GOAL = np.array([0.22, 0.0])
GOAL_TOL = 0.03
STRIP_HALF = (0.06, 0.015, 0.01)
STRIP_X = (-0.05, 0.05)  # range of the strip's centre x
STRIP_OFF = (0.05, 0.08)  # range of the strip's |y| (distance of its centre line from the straight path)
NEAR_DIST = 0.05
JITTER = 0.01


def rect_distance(p: np.ndarray, centre: np.ndarray, half: tuple[float, float]) -> float:
    """Distance (xy) from point ``p`` to an axis-aligned rectangle (0 inside)."""
    d = np.maximum(np.abs(np.asarray(p[:2]) - centre[:2]) - np.asarray(half), 0.0)
    return float(np.linalg.norm(d))


class AvoidStripEnv(TabletopEnv):
    """Carry the object to the goal region. ``environment_state`` = ``[object xyz, strip x, strip y]``."""

    task_name = "avoid_strip"
    description = "carry the teapot to the far end of the table"
    labels = ["holding_object", "object_lifted", "near_obstacle", "object_at_goal"]
    modes = ["near", "far"]
    env_state_dim = 5
    default_max_episode_steps = 200
    fps = 20

    def _objects_xml(self, params: dict[str, Any]) -> str:
        sx, sy, sz = STRIP_HALF
        return f"""
    <body name="pot" pos="{START[0]} {START[1]} {HALF}">
      <freejoint name="pot_free"/>
      <geom name="pot_geom" type="box" size="{HALF} {HALF} {HALF}" mass="0.05" rgba="{rgba("white")}"
            friction="1.2 0.01 0.0001"/>
    </body>
    <body name="strip" pos="0 0.065 {sz}">
      <geom name="strip_geom" type="box" size="{sx} {sy} {sz}" rgba="{rgba("dark")}"/>
      <geom name="strip_plug0" type="box" pos="-0.03 0 {sz}" size="0.006 0.008 0.002" rgba="{rgba("orange")}"
            contype="0" conaffinity="0"/>
      <geom name="strip_plug1" type="box" pos="0.0 0 {sz}" size="0.006 0.008 0.002" rgba="{rgba("orange")}"
            contype="0" conaffinity="0"/>
      <geom name="strip_plug2" type="box" pos="0.03 0 {sz}" size="0.006 0.008 0.002" rgba="{rgba("orange")}"
            contype="0" conaffinity="0"/>
    </body>
    <geom name="goal_region" type="cylinder" pos="{GOAL[0]} {GOAL[1]} 0.0005" size="{GOAL_TOL + HALF} 0.0005"
          rgba="0.15 0.7 0.2 0.5" contype="0" conaffinity="0"/>"""

    def _on_model_built(self) -> None:
        self._strip_body = self.model.body("strip").id
        self._pot_geoms = self.body_geoms("pot")

    def _reset_objects(self, rng: np.random.Generator) -> None:
        xy = START + rng.uniform(-JITTER, JITTER, 2)
        self.set_free_pose("pot_free", (xy[0], xy[1], HALF + 1e-4))
        side = 1.0 if rng.random() < 0.5 else -1.0
        self.set_strip(float(rng.uniform(*STRIP_X)), side * float(rng.uniform(*STRIP_OFF)))

    def set_strip(self, x: float, y: float) -> None:
        """Move the (fixed) power strip; call :meth:`forward` (or reset) afterwards."""
        # The strip has no joint: its pose lives in the model, which each env owns.
        self.model.body_pos[self._strip_body] = (x, y, STRIP_HALF[2])

    @property
    def strip_xy(self) -> np.ndarray:
        """Centre of the strip (xy)."""
        return self.model.body_pos[self._strip_body][:2].copy()

    def pot_pos(self) -> np.ndarray:
        """World position of the object's centre."""
        return self.body_pos("pot")

    def near_obstacle(self) -> bool:
        """The object's centre is within ``NEAR_DIST`` (xy) of the strip."""
        return rect_distance(self.pot_pos(), self.strip_xy, STRIP_HALF[:2]) < NEAR_DIST

    def _environment_state(self) -> np.ndarray:
        return np.concatenate([self.pot_pos(), self.strip_xy])

    def _at_goal(self) -> bool:
        p = self.pot_pos()
        resting = np.linalg.norm(p[:2] - GOAL) < GOAL_TOL and p[2] < HALF + 0.005
        # Contact alone ended 2-5 of 100 demonstrations before their release (BENCHMARKS.md, "avoid_strip phi2
        # below target: the cause"): ``released`` also asks for an open hand.
        return bool(resting and self.released(self._pot_geoms, HALF))

    def _compute_labels(self) -> set[str]:
        labels: set[str] = set()
        p = self.pot_pos()
        lifted = p[2] > HALF + 0.01
        if lifted:
            labels.add("object_lifted")
        if lifted and self.grasping(self._pot_geoms):
            labels.add("holding_object")
        if self.near_obstacle():
            labels.add("near_obstacle")
        if self._at_goal():
            labels.add("object_at_goal")
        return labels

    def _compute_success(self) -> bool:
        return self._at_goal()


class AvoidStripExpert(WaypointExpert):
    """Pick the object, carry it through a via point beside the strip (``near``) or across from it
    (``far``), put it down in the goal region."""

    Z_CARRY = 0.07  # TCP height while carrying: the object's bottom is ~3 cm above the strip

    def __init__(self, env: AvoidStripEnv, mode: str, rng: np.random.Generator, noise: float = 0.0) -> None:
        if mode not in AvoidStripEnv.modes:
            raise ValueError(f"avoid_strip: unknown mode {mode!r}; valid modes: {AvoidStripEnv.modes}")
        super().__init__(env, mode, rng, noise)
        sx, sy = env.strip_xy
        side = np.sign(sy) or 1.0
        # near: 4.5 cm from the strip's centre line (3 cm from its edge), on the path's side of it;
        # far: 12 cm on the other side of the straight path.
        self.via = np.array([sx, sy - side * 0.045]) if mode == "near" else np.array([sx, -side * 0.12])

    def plan(self) -> tuple[np.ndarray, float | None, float, bool]:
        """Target TCP position, target yaw (None: keep), grip command, and whether the phase is done."""
        env: AvoidStripEnv = self.env  # type: ignore[assignment]
        open_, closed = -1.0, 1.0
        p, tcp = env.pot_pos(), env.tcp_pos
        ph = self.phase
        if ph == 0:  # above the object
            t = np.r_[p[:2], 0.08]
            return t, None, open_, self.near(t, 0.012)
        if ph == 1:  # down around it
            t = np.r_[p[:2], p[2] - 0.004]
            return t, None, open_, self.near(t, 0.005)
        if ph == 2:
            return np.r_[p[:2], p[2] - 0.004], None, closed, self.phase_steps >= 6
        if ph == 3:  # lift
            t = np.r_[tcp[:2], self.Z_CARRY]
            return t, None, closed, tcp[2] > self.Z_CARRY - 0.01
        off = tcp[:2] - p[:2]
        if ph == 4:  # through the via point (the object's centre, not the TCP, follows the path)
            t = np.r_[self.via + off, self.Z_CARRY]
            return t, None, closed, bool(np.linalg.norm(p[:2] - self.via) < 0.015)
        if ph == 5:  # over the goal
            t = np.r_[GOAL + off, self.Z_CARRY]
            return t, None, closed, bool(np.linalg.norm(p[:2] - GOAL) < 0.006)
        if ph == 6:  # lower until the object, not the TCP, is 2 mm into the table
            # The object sits 4-7 mm above the TCP in the grasp: a TCP target of HALF - 0.002 held it
            # ~4 mm up, and the demonstration waited (up to 40 steps) for it to slip down.
            t = np.r_[GOAL + off, HALF - 0.002 + tcp[2] - p[2]]
            return t, None, closed, bool(p[2] < HALF + 0.003)
        if ph == 7:  # release
            return tcp.copy(), None, open_, self.phase_steps >= 5
        return np.r_[tcp[:2], 0.12], None, open_, False


def achieved_mode(trace: list[frozenset[str]]) -> str:
    """``near`` if the object came near the strip at some step of a label trace, else ``far``."""
    return "near" if any("near_obstacle" in labels for labels in trace) else "far"


def avoid_strip_expert(
    env: AvoidStripEnv, mode: str, rng: np.random.Generator, noise: float = 0.0
) -> AvoidStripExpert:
    """Expert factory of the task spec: ``(env, mode, rng, noise) -> expert``."""
    return AvoidStripExpert(env, mode, rng, noise)


PREFERENCES = [
    Preference(
        name="phi1",
        formula="G(!near_obstacle)",
        text="keep the teapot away from the power strip",
        mode="far",
    ),
    Preference(
        name="phi2",
        formula="F(near_obstacle)",
        text="pass the teapot close by the power strip",
        mode="near",
    ),
]

SPEC = register_task(AvoidStripEnv, avoid_strip_expert, PREFERENCES)
