"""``can_sorting``: put three coloured cans into three bowls (the paper's CanSorting).

Three cans (red, green, blue; 4.4 cm wide, 8 cm tall) stand in a row on the robot's side of the table
(positions jittered by up to 2 cm); three bowls (flat dishes with a low rim) are fixed on the far side,
in a different colour order than the cans. Demonstrations put each can into the bowl of its own colour,
one can after the other, in a random order: the six orders are the modes (``red_green_blue``, ...).

Success (whatever the mapping): every can rests, released, inside a bowl, one can per bowl. The paper's
preference phi1 asks for a mapping that is never demonstrated (red can into the blue bowl and blue can
into the red bowl): compositional generalisation from demonstrated pick and place behaviours.

Labels, per can ``c`` and bowl ``b`` (colours red, green, blue). Primitive, each naming one thing, so that
every demonstration shows each of them: ``near_<c>_can`` (TCP within 5 cm of the can), ``holding_<c>``
(both pads touch the can and it is lifted off the table), ``above_<b>_bowl`` (TCP over the bowl),
``gripper_open`` (pads more than 6 cm apart: wider than a can), ``<c>_can_in_bowl`` (the can rests in some
bowl, released), ``<b>_bowl_full`` (some can rests in the bowl). Compound: ``<c>_in_<b>_bowl`` (the can
rests in the bowl, released), which names a pair; demonstrations show only ``c == b``.

``label_definitions`` defines each compound label over primitives, so that steering can ground a pair no
demonstration shows (``red_in_blue_bowl``) through parts they do show (grasping the red can; opening the
gripper over the blue bowl). LTLf looks only forward, so a definition says "this step on, the can is put
there": ``<c>_in_<b>_bowl`` := ``F(holding_<c> & (!gripper_open U (gripper_open & above_<b>_bowl)))``
(the can is held, and the gripper next opens over that bowl). On the demonstrations it holds exactly on
the frames before the label's onset (``!p & F p``, ``tests/envs/test_envs_can_sorting.py`` measures it), so a
formula ``F(... p ...)`` over it asks for the same placement; inside a conjunction with labels that hold
already (phi1's ``green_in_green_bowl``), the placements it names must still be ahead.

``environment_state`` = ``[red can xyz, green can xyz, blue can xyz]`` (9 values).
"""

from __future__ import annotations

import itertools
from collections.abc import Mapping, Sequence
from typing import Any, ClassVar

import numpy as np

from .base import TabletopEnv, rgba
from .expert import WaypointExpert
from .registry import Preference, register_task

COLORS = ["red", "green", "blue"]
CAN_XY = {"red": np.array([-0.12, -0.15]), "green": np.array([-0.12, 0.0]), "blue": np.array([-0.12, 0.15])}
BOWL_XY = {"blue": np.array([0.15, -0.15]), "red": np.array([0.15, 0.0]), "green": np.array([0.15, 0.15])}
CAN_R, CAN_HALF_H = 0.022, 0.04
BOWL_R = 0.055  # inner radius of a bowl's rim
OPEN = 0.06  # gripper_open: pads farther apart than this (a can is 4.4 cm wide, fully open is 9 cm)
JITTER = 0.02  # can start positions: uniform in +-JITTER (m) around CAN_XY
NEAR = 0.05
MODES = ["_".join(p) for p in itertools.permutations(COLORS)]


def _bowl_xml(color: str) -> str:
    x, y = BOWL_XY[color]
    c = rgba(color).rsplit(" ", 1)[0] + " 0.7"
    parts = [
        f'<body name="{color}_bowl" pos="{x} {y} 0">',
        f'<geom name="{color}_bowl_floor" type="cylinder" size="{BOWL_R + 0.004} 0.003" pos="0 0 0.003" '
        f'rgba="{c}"/>',
    ]
    # A ring of ten thin boxes approximates the rim (MuJoCo collides convex shapes only).
    for k in range(10):
        a = 2 * np.pi * k / 10
        parts.append(
            f'<geom type="box" size="0.004 0.018 0.012" pos="{BOWL_R * np.cos(a):.4f} {BOWL_R * np.sin(a):.4f} 0.012" '
            f'euler="0 0 {a:.4f}" rgba="{c}"/>'
        )
    parts.append("</body>")
    return "\n    ".join(parts)


class CanSortingEnv(TabletopEnv):
    """Sort three cans into three bowls. ``environment_state`` = the three cans' centres (9 values)."""

    task_name = "can_sorting"
    description = "put each can into a bowl"
    labels = (
        [f"near_{c}_can" for c in COLORS]
        + [f"holding_{c}" for c in COLORS]
        + [f"above_{b}_bowl" for b in COLORS]
        + ["gripper_open"]
        + [f"{c}_can_in_bowl" for c in COLORS]
        + [f"{b}_bowl_full" for b in COLORS]
        + [f"{c}_in_{b}_bowl" for c in COLORS for b in COLORS]
    )
    # Compound labels over primitives (the module docstring says why this form).
    label_definitions: ClassVar[dict[str, str]] = {
        f"{c}_in_{b}_bowl": f"F(holding_{c} & (!gripper_open U (gripper_open & above_{b}_bowl)))"
        for c in COLORS
        for b in COLORS
    }
    modes = MODES
    env_state_dim = 9
    default_max_episode_steps = 300
    fps = 20
    max_delta = 0.02  # 2 cm a step: three pick-and-places in ~180 steps

    def _objects_xml(self, params: dict[str, Any]) -> str:
        parts = [_bowl_xml(c) for c in COLORS]
        # condim 4 (torsional friction, a soft pad's contact patch): a flat pad meets the cylinder at one point
        # per side, and with sliding friction alone a can grasped 1 cm or more off centre (in x, across the
        # pads) turned about the line through the two contacts and slid out as the hand rose.
        for c in COLORS:
            x, y = CAN_XY[c]
            parts.append(
                f"""<body name="{c}_can" pos="{x} {y} {CAN_HALF_H}">
      <freejoint name="{c}_can_free"/>
      <geom name="{c}_can" type="cylinder" size="{CAN_R} {CAN_HALF_H}" mass="0.05" friction="1.5 0.02 0.001"
            condim="4" rgba="{rgba(c)}"/>
    </body>"""
            )
        return "\n    ".join(parts)

    def _on_model_built(self) -> None:
        self._can_geoms = {c: self.body_geoms(f"{c}_can") for c in COLORS}

    def _reset_objects(self, rng: np.random.Generator) -> None:
        for c in COLORS:
            xy = CAN_XY[c] + rng.uniform(-JITTER, JITTER, 2)
            self.set_free_pose(f"{c}_can_free", (xy[0], xy[1], CAN_HALF_H + 1e-4))

    def can_pos(self, color: str) -> np.ndarray:
        """World position of a can's centre."""
        return self.body_pos(f"{color}_can")

    def holding(self, color: str) -> bool:
        """The can is between both pads and off the table."""
        return self.grasping(self._can_geoms[color]) and self.can_pos(color)[2] > CAN_HALF_H + 0.005

    def in_bowl(self, color: str, bowl: str) -> bool:
        """The can stands inside the bowl's rim, down on its floor, and no finger touches it."""
        p = self.can_pos(color)
        inside = np.linalg.norm(p[:2] - BOWL_XY[bowl]) < BOWL_R - 0.01
        down = p[2] < CAN_HALF_H + 0.015
        return bool(inside and down and not self.finger_touching(self._can_geoms[color]))

    def _environment_state(self) -> np.ndarray:
        return np.concatenate([self.can_pos(c) for c in COLORS])

    def _compute_labels(self) -> set[str]:
        labels: set[str] = set()
        tcp = self.tcp_pos
        for c in COLORS:
            if np.linalg.norm(tcp - self.can_pos(c)) < NEAR:
                labels.add(f"near_{c}_can")
            if self.holding(c):
                labels.add(f"holding_{c}")
            for b in COLORS:
                if self.in_bowl(c, b):
                    labels.update((f"{c}_in_{b}_bowl", f"{c}_can_in_bowl", f"{b}_bowl_full"))
        for b in COLORS:
            if np.linalg.norm(tcp[:2] - BOWL_XY[b]) < BOWL_R:
                labels.add(f"above_{b}_bowl")
        if self.opening > OPEN:
            labels.add("gripper_open")
        return labels

    def _compute_success(self) -> bool:
        used: set[str] = set()
        for c in COLORS:
            bowls = [b for b in COLORS if self.in_bowl(c, b)]
            if not bowls:
                return False
            used.add(bowls[0])
        return len(used) == len(COLORS)


class CanSortingExpert(WaypointExpert):
    """Pick and place the cans one at a time, in the mode's order (``red_green_blue``: red first).

    ``mapping`` (can colour -> bowl colour; default each can to its own colour) lets tests and scripts
    check that another mapping (the preferences' one) is physically feasible.
    """

    Z_SAFE = 0.13  # TCP travel height: a held can's bottom clears the other cans' tops
    Z_GRASP = 0.035  # TCP height on a standing can (pads from 3 to 8 cm)
    Z_PLACE = 0.04

    def __init__(
        self,
        env: CanSortingEnv,
        mode: str,
        rng: np.random.Generator,
        noise: float = 0.0,
        mapping: Mapping[str, str] | None = None,
    ) -> None:
        if mode not in MODES:
            raise ValueError(f"can_sorting: unknown mode {mode!r}; valid modes: {MODES}")
        super().__init__(env, mode, rng, noise)
        self.order = mode.split("_")
        self.mapping = dict(mapping) if mapping is not None else {c: c for c in COLORS}
        if sorted(self.mapping) != sorted(COLORS) or sorted(self.mapping.values()) != sorted(COLORS):
            raise ValueError(f"can_sorting: mapping must send each can colour to a distinct bowl, got {mapping}")
        self.can_index = 0

    @property
    def finished(self) -> bool:
        """All cans placed and the gripper back up."""
        return self.can_index >= len(self.order)

    def plan(self) -> tuple[np.ndarray, float | None, float, bool]:
        """Target TCP position, target yaw (None: keep), grip command, and whether the phase is done."""
        env: CanSortingEnv = self.env  # type: ignore[assignment]
        open_, closed = -1.0, 1.0
        tcp = env.tcp_pos
        if self.finished:
            return np.array([tcp[0], tcp[1], self.Z_SAFE]), None, open_, False
        can = self.order[self.can_index]
        p = env.can_pos(can)
        bowl = BOWL_XY[self.mapping[can]]
        ph = self.phase
        if ph == 0:  # above the can
            t = np.r_[p[:2], self.Z_SAFE]
            return t, None, open_, self.near(t, 0.01)
        if ph == 1:  # down around it
            t = np.r_[p[:2], self.Z_GRASP]
            return t, None, open_, self.near(t, 0.006)
        if ph == 2:  # close
            return np.r_[p[:2], self.Z_GRASP], None, closed, self.phase_steps >= 6
        if ph == 3:  # lift
            t = np.r_[tcp[:2], self.Z_SAFE]
            return t, None, closed, tcp[2] > self.Z_SAFE - 0.01
        if ph == 4:  # over the bowl (closed loop on the can, not the TCP: the can may sit off-centre)
            off = tcp[:2] - p[:2]
            t = np.r_[bowl + off, self.Z_SAFE]
            return t, None, closed, bool(np.linalg.norm(p[:2] - bowl) < 0.008)
        if ph == 5:  # lower into it
            off = tcp[:2] - p[:2]
            t = np.r_[bowl + off, self.Z_PLACE]
            return t, None, closed, self.near(t, 0.008)
        if ph == 6:  # release
            return tcp.copy(), None, open_, self.phase_steps >= 5
        # up again, then the next can
        t = np.r_[tcp[:2], self.Z_SAFE]
        if self.near(t, 0.015):
            self.can_index += 1
            self.phase = -1  # next_phase() makes it 0
            return t, None, open_, True
        return t, None, open_, False


def lift_off_centre(env: Any, color: str, offset: Sequence[float]) -> float:
    """Grasp and lift ``color``'s can as the expert does, with the TCP ``offset`` (m, in x and y) off its axis.

    Above the can at ``Z_SAFE``, down to ``Z_GRASP``, close for 6 steps, up to ``Z_SAFE``; returns the can's
    height (m) after the lift. ``env`` is a can_sorting env (wrapped or not). A probe of the grasp's physics
    (``benchmarks/can_sorting_grasp.py``, BENCHMARKS.md "can_sorting: the off-centre grasp, fixed in the physics").
    """
    sim: CanSortingEnv = env.unwrapped
    xy = sim.can_pos(color)[:2] + np.asarray(offset, dtype=np.float64)

    def move(z: float, grip: float, steps: int) -> None:
        for _ in range(steps):
            env.step(np.r_[np.clip((np.r_[xy, z] - sim.tcp_pos) / sim.max_delta, -1.0, 1.0), grip])

    move(CanSortingExpert.Z_SAFE, -1.0, 25)
    move(CanSortingExpert.Z_GRASP, -1.0, 15)
    move(CanSortingExpert.Z_GRASP, 1.0, 6)
    move(CanSortingExpert.Z_SAFE, 1.0, 10)
    return float(sim.can_pos(color)[2])


def achieved_mode(trace: list[frozenset[str]]) -> str | None:
    """The order in which the cans went into their own bowls in a label trace (``None`` if not all did)."""
    first: dict[str, int] = {}
    for t, labels in enumerate(trace):
        for c in COLORS:
            if f"{c}_in_{c}_bowl" in labels and c not in first:
                first[c] = t
    if len(first) < len(COLORS):
        return None
    return "_".join(sorted(first, key=first.__getitem__))


def can_sorting_expert(env: CanSortingEnv, mode: str, rng: np.random.Generator, noise: float = 0.0) -> CanSortingExpert:
    """Expert factory of the task spec: ``(env, mode, rng, noise) -> expert``."""
    return CanSortingExpert(env, mode, rng, noise)


PHI1_MAPPING = {"red": "blue", "green": "green", "blue": "red"}
# phi3: every can one bowl on (a 3-cycle): a second mapping no demonstration shows, with no can left in its own bowl.
PHI3_MAPPING = {"red": "green", "green": "blue", "blue": "red"}

PREFERENCES = [
    Preference(
        name="phi1",
        formula="F(red_in_blue_bowl & green_in_green_bowl & blue_in_red_bowl)",
        text="put the red can into the blue bowl and the blue can into the red bowl",
        mode=None,
    ),
    Preference(
        name="phi2",
        formula="(!green_in_green_bowl U blue_in_blue_bowl) & (!red_in_red_bowl U green_in_green_bowl) "
        "& F(red_in_red_bowl)",
        text="sort the blue can first, then the green can, then the red can",
        mode="blue_green_red",
    ),
    Preference(
        name="phi3",
        formula="F(red_in_green_bowl & green_in_blue_bowl & blue_in_red_bowl)",
        text="put the red can into the green bowl, the green can into the blue bowl and the blue can into the red "
        "bowl",
        mode=None,
    ),
]

SPEC = register_task(
    CanSortingEnv, can_sorting_expert, PREFERENCES,
    extra={"phi1_mapping": dict(PHI1_MAPPING), "phi3_mapping": dict(PHI3_MAPPING)},
)
