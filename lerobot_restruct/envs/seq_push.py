"""``seq_push``: push a puck onto two target regions, one after the other (the paper's SeqPushT).

A puck (radius 3 cm) starts at a random position in a 0.076 m x 0.20 m box (the paper's respawn box)
on the robot's side of the table. Two target regions lie on the far side: A at y = +0.13 m and B at
y = -0.13 m. The gripper, fingers closed, pushes the puck. A target counts as reached when the puck's
centre is within ``TARGET_TOL`` of the target's centre. Success: both targets reached, one after the
other (in either order). Modes: ``a_then_b`` and ``b_then_a``.

The paper pushes a T-shaped block and asks for IoU > 0.9 at each pose; a round puck keeps the scripted
expert reliable (no orientation to control) while keeping what matters for ReStruct: two demonstrated
orders of the same two sub-goals, chosen freely from the same start.

``environment_state`` = ``[puck x, puck y, visited_a, visited_b]``: which target has already been
reached is part of the state, so the task phase (and the mode, once the first target is reached) is
observable.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from .base import TabletopEnv, rgba
from .expert import WaypointExpert
from .registry import Preference, register_task

PUCK_R = 0.03  # puck radius (m)
PUCK_HALF_H = 0.01  # puck half height (m)
TARGET_A = np.array([0.12, 0.13])
TARGET_B = np.array([0.12, -0.13])
TARGET_TOL = 0.015  # puck centre within this distance of a target's centre = target reached
START_CENTRE = np.array([-0.1, 0.0])
START_HALF = np.array([0.038, 0.10])  # the paper's 0.076 m x 0.20 m respawn box
TOUCH_DIST = 0.004  # finger pad closer than this to the puck's rim counts as touching


class SeqPushEnv(TabletopEnv):
    """Push the puck to target A and to target B, in either order.

    ``environment_state`` = ``[puck x, puck y, visited_a, visited_b]`` (4 values).
    """

    task_name = "seq_push"
    description = "push the puck onto both target regions, one after the other"
    labels = ["at_target_a", "at_target_b", "visited_a", "visited_b", "touching_puck"]
    modes = ["a_then_b", "b_then_a"]
    env_state_dim = 4
    default_max_episode_steps = 200
    fps = 20

    def _objects_xml(self, params: dict[str, Any]) -> str:
        return f"""
    <body name="puck" pos="{START_CENTRE[0]} {START_CENTRE[1]} {PUCK_HALF_H}">
      <freejoint name="puck_free"/>
      <geom name="puck_geom" type="cylinder" size="{PUCK_R} {PUCK_HALF_H}" mass="0.1" rgba="{rgba("blue")}"
            friction="0.5 0.005 0.0001"/>
    </body>
    <geom name="target_a" type="cylinder" pos="{TARGET_A[0]} {TARGET_A[1]} 0.0005" size="{PUCK_R} 0.0005"
          rgba="1.0 0.55 0.1 0.6" contype="0" conaffinity="0"/>
    <geom name="target_b" type="cylinder" pos="{TARGET_B[0]} {TARGET_B[1]} 0.0005" size="{PUCK_R} 0.0005"
          rgba="0.15 0.7 0.2 0.6" contype="0" conaffinity="0"/>"""

    def _on_model_built(self) -> None:
        self._puck_geoms = self.body_geoms("puck")

    def _reset_objects(self, rng: np.random.Generator) -> None:
        xy = START_CENTRE + rng.uniform(-START_HALF, START_HALF)
        self.set_free_pose("puck_free", (xy[0], xy[1], PUCK_HALF_H + 1e-4))
        # Which targets were reached so far, in order: episode memory that the labels alone (which are
        # about the current state) cannot give.
        self.visited: list[str] = []

    def puck_pos(self) -> np.ndarray:
        """World position of the puck's centre."""
        return self.body_pos("puck")

    def _at(self, target: np.ndarray) -> bool:
        return bool(np.linalg.norm(self.puck_pos()[:2] - target) < TARGET_TOL)

    def _update_visited(self) -> None:
        for name, target in (("a", TARGET_A), ("b", TARGET_B)):
            if name not in self.visited and self._at(target):
                self.visited.append(name)

    def _environment_state(self) -> np.ndarray:
        p = self.puck_pos()
        return np.array([p[0], p[1], float("a" in self.visited), float("b" in self.visited)])

    def _compute_labels(self) -> set[str]:
        # Labels are computed once per step (and on reset / forward()), so this is where the episode
        # memory is updated: a target touched at any step stays "visited".
        if not hasattr(self, "visited"):
            self.visited = []
        self._update_visited()
        labels: set[str] = set()
        if self._at(TARGET_A):
            labels.add("at_target_a")
        if self._at(TARGET_B):
            labels.add("at_target_b")
        if "a" in self.visited:
            labels.add("visited_a")
        if "b" in self.visited:
            labels.add("visited_b")
        p = self.puck_pos()
        # The pads are boxes around the TCP; the puck counts as touched when the TCP is within the puck
        # radius plus the pad half size (plus a small margin) and at the puck's height.
        if np.linalg.norm(self.tcp_pos[:2] - p[:2]) < PUCK_R + 0.012 + TOUCH_DIST and self.tcp_pos[2] < 0.04:
            labels.add("touching_puck")
        return labels

    def _compute_success(self) -> bool:
        return len(self.visited) == 2


class SeqPushExpert(WaypointExpert):
    """Closed-loop pusher: get behind the puck on the line to the current target, then push along it.

    The push direction is recomputed every step from the puck's position, so drift is corrected; when
    the pusher falls off the line (the puck slid sideways), it lifts over the puck and re-approaches.
    Mode ``a_then_b`` or ``b_then_a``.
    """

    Z_PUSH = 0.009  # TCP height while pushing (pad bottom ~4 mm above the table)
    Z_SAFE = 0.05  # TCP height that clears the puck
    BACK = PUCK_R + 0.012 + 0.004  # TCP distance behind the puck centre at contact

    def __init__(self, env: SeqPushEnv, mode: str, rng: np.random.Generator, noise: float = 0.0) -> None:
        if mode not in SeqPushEnv.modes:
            raise ValueError(f"seq_push: unknown mode {mode!r}; valid modes: {SeqPushEnv.modes}")
        super().__init__(env, mode, rng, noise)
        self.order = ["a", "b"] if mode == "a_then_b" else ["b", "a"]
        self.pushing = False

    def plan(self) -> tuple[np.ndarray, float | None, float, bool]:
        """Target TCP position, target yaw (None: keep), grip command, and whether the phase is done."""
        env: SeqPushEnv = self.env  # type: ignore[assignment]
        closed = 1.0
        tcp = env.tcp_pos
        todo = [t for t in self.order if t not in env.visited]
        if not todo:  # both reached: lift away and wait
            return np.array([tcp[0], tcp[1], 0.1]), None, closed, False
        goal = TARGET_A if todo[0] == "a" else TARGET_B
        p = env.puck_pos()[:2]
        d = goal - p
        dist = float(np.linalg.norm(d))
        u = d / max(dist, 1e-6)
        pre = p - u * (self.BACK + 0.02)
        rel = tcp[:2] - p
        along = float(-rel @ u)  # how far behind the puck the TCP is, along the push line
        lateral = abs(float(rel @ np.array([-u[1], u[0]])))
        if self.pushing and (along < self.BACK - 0.01 or lateral > 0.012 or tcp[2] > self.Z_PUSH + 0.015):
            self.pushing = False  # fell off the push line: re-approach
        to_pre = float(np.linalg.norm(tcp[:2] - pre))
        if not self.pushing and to_pre < 0.008 and abs(tcp[2] - self.Z_PUSH) < 0.01:
            self.pushing = True
        if self.pushing:
            # Slow down near the goal so the puck stops inside the tolerance instead of sliding past.
            speed = min(env.max_delta, 0.3 * dist + 0.004)
            target = np.r_[p - u * (self.BACK - 0.006) + u * speed, self.Z_PUSH]
        elif to_pre > 0.02:
            # Travel above the puck height; go up first when low, so the pusher never sweeps the puck.
            if tcp[2] < self.Z_SAFE - 0.01:
                target = np.r_[tcp[:2], self.Z_SAFE]
            else:
                target = np.r_[pre, self.Z_SAFE]
        else:
            target = np.r_[pre, self.Z_PUSH]
        return target, None, closed, False


def achieved_mode(env: SeqPushEnv) -> str | None:
    """The mode the current episode realised so far (``None`` until both targets are reached)."""
    if env.visited == ["a", "b"]:
        return "a_then_b"
    if env.visited == ["b", "a"]:
        return "b_then_a"
    return None


def seq_push_expert(env: SeqPushEnv, mode: str, rng: np.random.Generator, noise: float = 0.0) -> SeqPushExpert:
    """Expert factory of the task spec: ``(env, mode, rng, noise) -> expert``."""
    return SeqPushExpert(env, mode, rng, noise)


PREFERENCES = [
    Preference(
        name="phi1",
        formula="(!at_target_b U at_target_a) & F(at_target_b)",
        text="push the puck to target A first, then to target B",
        mode="a_then_b",
    ),
    Preference(
        name="phi2",
        formula="(!at_target_a U at_target_b) & F(at_target_a)",
        text="push the puck to target B first, then to target A",
        mode="b_then_a",
    ),
]

SPEC = register_task(SeqPushEnv, seq_push_expert, PREFERENCES)
