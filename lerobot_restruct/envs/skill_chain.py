"""``skill_chain``: five independent atomic skills, done in an asked order (the paper's CALVIN Unconstrained).

The skills and the persistent state label each one sets (it holds from the step the skill is done on):

* ``turn_on_led``: press the LED button -> ``led_on`` (the LED stays lit),
* ``turn_on_bulb``: press the bulb button -> ``bulb_on`` (the bulb stays lit),
* ``rotate_block``: rotate the red bar (on a vertical hinge) by more than 60 degrees -> ``block_rotated``,
* ``push_left``: push the blue block (on a rail) more than 7 cm to the left (+y) -> ``block_left``,
* ``move_slider``: push the yellow slider (on a rail) more than 8 cm to the right (-y) -> ``slider_right``.

Transient phase labels hold while the fingers are low (TCP below 7 cm) within 6 cm of an object:
``at_led_button``, ``at_bulb_button``, ``at_red_block``, ``at_blue_block``, ``at_slider``.

Demonstrations are unordered data: each one performs a random subset of the skills in a random order
(mode ``subset``: 2 to 4 skills; mode ``all``: all five). The metric is the paper's k/5: the first k
skills of the asked order completed in that order (:func:`lerobot_restruct.envs.preferences.skill_chain_progress`).
The env's own success test: with ``order=None`` (default) all five skills done in any order; with an
``order`` given, all of its skills done in that order.

``environment_state`` = ``[led_on, bulb_on, cos(bar angle), sin(bar angle), blue block shift, slider
shift]`` (6 values).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from .base import TabletopEnv, rgba
from .expert import WaypointExpert
from .registry import Preference, register_task

SKILLS = ["turn_on_led", "turn_on_bulb", "rotate_block", "push_left", "move_slider"]
SKILL_LABELS = {
    "turn_on_led": "led_on",
    "turn_on_bulb": "bulb_on",
    "rotate_block": "block_rotated",
    "push_left": "block_left",
    "move_slider": "slider_right",
}
PHASE_LABELS = ["at_led_button", "at_bulb_button", "at_red_block", "at_blue_block", "at_slider"]

LED_BUTTON = np.array([-0.15, 0.18])
BULB_BUTTON = np.array([0.05, 0.18])
BAR = np.array([-0.15, -0.10])  # hinge of the red bar
BLUE = np.array([0.20, -0.05])  # start of the blue block
SLIDER = np.array([0.05, -0.12])  # start of the slider handle
BAR_HALF = (0.05, 0.012, 0.015)
ROTATED = np.deg2rad(60.0)
LEFT_SHIFT = 0.07
SLIDER_SHIFT = 0.08
PRESSED = -0.008  # button joint below this = pressed
RAIL = 0.12  # travel of the blue block's and the slider's rails
NEAR_XY, NEAR_Z = 0.06, 0.07  # phase labels: TCP within NEAR_XY (xy) of an object and below NEAR_Z


def skill_label(skill: str) -> str:
    """The persistent label of a skill (``turn_on_led`` -> ``led_on``); a label passes through unchanged."""
    if skill in SKILL_LABELS:
        return SKILL_LABELS[skill]
    if skill in SKILL_LABELS.values():
        return skill
    raise ValueError(f"skill_chain: unknown skill {skill!r}; valid skills: {SKILLS} (or their labels)")


def ordered_formula(order: Sequence[str]) -> str:
    """LTLf formula "do these skills in this order" over the persistent skill labels.

    For the labels ``p1 .. pn`` of ``order``: ``(!p2 U p1) & (!p3 U p2) & ... & F(pn)``. Since the labels
    persist once set, the chain of untils forbids every later skill before every earlier one, and
    requires all of them.

    Args:
        order: skills (``turn_on_led``) or their labels (``led_on``), at least one, no repeats.
    """
    labels = [skill_label(s) for s in order]
    if not labels:
        raise ValueError("ordered_formula: the order is empty; give at least one skill")
    if len(set(labels)) != len(labels):
        raise ValueError(f"ordered_formula: the order repeats a skill: {list(order)}")
    parts = [f"(!{b} U {a})" for a, b in zip(labels, labels[1:], strict=False)]
    parts.append(f"F({labels[-1]})")
    return " & ".join(parts)


SKILL_PHASES = dict(zip(SKILLS, PHASE_LABELS, strict=True))


def phase_ordered_formula(order: Sequence[str]) -> str:
    """LTLf formula "do these skills in this order" over the skills' transient phase labels.

    For the phase labels ``a1 .. an`` of ``order`` (``turn_on_led`` -> ``at_led_button``):
    ``(!a2 U a1) & (!a3 U a2) & ... & F(an)``: each skill's object is first worked at after the
    previous one's, and all are. It is :func:`ordered_formula` with every persistent label
    replaced by its skill's phase label, and means the same on the demonstrations: a persistent
    label turns on during the first visit of its phase (the expert visits an object only to do
    its skill), so the order of the onsets is the order of the first visits.

    Why the preferences use it: steering grounds labels to clusters, and a persistent label
    holds on every cluster the arm visits after the skill (30-50% of each cluster's frames on
    40 demos), so no cluster grounds it, while each phase label is a cluster of its own
    (79-90% of the cluster's frames with the robot-state alphabet; docs/steering.md).
    The k/5 metric still reads the persistent labels (``OrderedPreference.order``).

    Args:
        order: skills (``turn_on_led``) or their persistent labels (``led_on``), at least one, no repeats.
    """
    by_label = {v: k for k, v in SKILL_LABELS.items()}
    ordered_formula(order)  # the same checks and messages (empty, repeats, unknown skills)
    phases = [SKILL_PHASES[by_label[skill_label(s)]] for s in order]
    parts = [f"(!{b} U {a})" for a, b in zip(phases, phases[1:], strict=False)]
    parts.append(f"F({phases[-1]})")
    return " & ".join(parts)


@dataclass(frozen=True)
class OrderedPreference(Preference):
    """A preference that asks for a skill order; ``order`` lists the skills' labels (for the k/5 metric)."""

    order: tuple[str, ...] = ()


_TEXT = {
    "turn_on_led": "turn on the LED",
    "turn_on_bulb": "turn on the bulb",
    "rotate_block": "rotate the red block",
    "push_left": "push the blue block to the left",
    "move_slider": "move the slider to the right",
}


def ordered_preference(name: str, order: Sequence[str]) -> OrderedPreference:
    """A named preference for a skill order: its formula (over phase labels, see
    :func:`phase_ordered_formula`), text and persistent-label order (for the k/5 metric)."""
    skills = [s if s in SKILL_LABELS else {v: k for k, v in SKILL_LABELS.items()}[skill_label(s)] for s in order]
    text = ", then ".join(_TEXT[s] for s in skills)
    return OrderedPreference(
        name=name, formula=phase_ordered_formula(skills), text=text, mode=None,
        order=tuple(skill_label(s) for s in skills),
    )


ORDER_PHI1 = ["turn_on_led", "turn_on_bulb", "rotate_block", "push_left", "move_slider"]
ORDER_PHI2 = ["move_slider", "push_left", "turn_on_led", "rotate_block", "turn_on_bulb"]


def _button_xml(name: str, xy: np.ndarray) -> str:
    # The base is visual only: the cap travels into it when pressed.
    return f"""
    <geom name="{name}_base" type="cylinder" pos="{xy[0]} {xy[1]} 0.01" size="0.03 0.01" rgba="{rgba("dark")}"
          contype="0" conaffinity="0"/>
    <body name="{name}" pos="{xy[0]} {xy[1]} 0.025">
      <joint name="{name}" type="slide" axis="0 0 1" range="-0.015 0" stiffness="150" damping="3" springref="0.01"/>
      <geom name="{name}_cap" type="cylinder" size="0.018 0.006" mass="0.02" rgba="{rgba("white")}"/>
    </body>"""


class SkillChainEnv(TabletopEnv):
    """Five independent skills (buttons, a hinged bar, two rails). See the module docstring.

    Args:
        order: skills (or their labels) whose in-order completion is the env's success; ``None``: all five
            skills in any order.
        **kwargs: passed to :class:`~lerobot_restruct.envs.base.TabletopEnv`.
    """

    task_name = "skill_chain"
    description = "turn on the LED and the bulb, rotate the red block, push the blue block left, move the slider right"
    labels = [SKILL_LABELS[s] for s in SKILLS] + PHASE_LABELS
    modes = ["subset", "all"]
    env_state_dim = 6
    default_max_episode_steps = 320
    fps = 20
    max_delta = 0.02  # 2 cm a step keeps a five-skill episode under ~150 steps

    def __init__(self, *args: Any, order: Sequence[str] | None = None, **kwargs: Any) -> None:
        self.order = None if order is None else [skill_label(s) for s in order]
        if self.order is not None and len(set(self.order)) != len(self.order):
            raise ValueError(f"skill_chain: order repeats a skill: {list(order or [])}")
        self.led_on = False
        self.bulb_on = False
        self.done: list[str] = []
        super().__init__(*args, **kwargs)

    def _objects_xml(self, params: dict[str, Any]) -> str:
        bx, by, bz = BAR_HALF
        return (
            _button_xml("led_button", LED_BUTTON)
            + _button_xml("bulb_button", BULB_BUTTON)
            + f"""
    <geom name="led" type="sphere" pos="{LED_BUTTON[0]} {LED_BUTTON[1] + 0.06} 0.012" size="0.012"
          rgba="0.25 0.25 0.1 1" contype="0" conaffinity="0"/>
    <geom name="bulb" type="sphere" pos="{BULB_BUTTON[0]} {BULB_BUTTON[1] + 0.07} 0.04" size="0.025"
          rgba="0.35 0.35 0.35 1" contype="0" conaffinity="0"/>
    <geom name="bulb_stand" type="cylinder" pos="{BULB_BUTTON[0]} {BULB_BUTTON[1] + 0.07} 0.008" size="0.006 0.008"
          rgba="{rgba("grey")}" contype="0" conaffinity="0"/>
    <body name="red_block" pos="{BAR[0]} {BAR[1]} {bz + 0.001}">
      <joint name="red_block" type="hinge" axis="0 0 1" damping="0.05" frictionloss="0.02"/>
      <geom name="red_block" type="box" size="{bx} {by} {bz}" mass="0.1" rgba="{rgba("red")}"/>
    </body>
    <geom name="blue_rail" type="box" pos="{BLUE[0]} {BLUE[1] + RAIL / 2} 0.001" size="0.01 {RAIL / 2 + 0.02} 0.001"
          rgba="{rgba("grey")}" contype="0" conaffinity="0"/>
    <body name="blue_block" pos="{BLUE[0]} {BLUE[1]} 0.016">
      <joint name="blue_block" type="slide" axis="0 1 0" range="0 {RAIL}" damping="1" frictionloss="0.05"/>
      <geom name="blue_block" type="box" size="0.018 0.018 0.015" mass="0.1" rgba="{rgba("blue")}"/>
    </body>
    <geom name="slider_rail" type="box" pos="{SLIDER[0]} {SLIDER[1] - RAIL / 2} 0.001"
          size="0.008 {RAIL / 2 + 0.02} 0.001" rgba="{rgba("grey")}" contype="0" conaffinity="0"/>
    <body name="slider" pos="{SLIDER[0]} {SLIDER[1]} 0.02">
      <joint name="slider" type="slide" axis="0 -1 0" range="0 {RAIL}" damping="1" frictionloss="0.05"/>
      <geom name="slider" type="box" size="0.012 0.012 0.018" mass="0.1" rgba="{rgba("yellow")}"/>
    </body>"""
        )

    def _on_model_built(self) -> None:
        m = self.model
        self._qadr = {n: int(m.jnt_qposadr[m.joint(n).id]) for n in ("led_button", "bulb_button", "red_block",
                                                                       "blue_block", "slider")}
        self._led_geom = m.geom("led").id
        self._bulb_geom = m.geom("bulb").id

    def joint_q(self, name: str) -> float:
        """Position of one of the scene's joints: ``led_button``, ``bulb_button`` (m, 0 = up),
        ``red_block`` (rad), ``blue_block``, ``slider`` (m along their rails)."""
        return float(self.data.qpos[self._qadr[name]])

    def set_joint_q(self, name: str, value: float) -> None:
        """Set one of the scene's joints (for tests and hand-set states); call :meth:`forward` after."""
        self.data.qpos[self._qadr[name]] = float(value)
        self.data.qvel[self.model.jnt_dofadr[self.model.joint(name).id]] = 0.0

    def _reset_objects(self, rng: np.random.Generator) -> None:
        for n in self._qadr:
            self.set_joint_q(n, 0.0)
        self.led_on = False
        self.bulb_on = False
        self.done = []
        self._show_lights()

    def _show_lights(self) -> None:
        # The lights change colour so that a camera sees the persistent state.
        self.model.geom_rgba[self._led_geom] = (0.2, 1.0, 0.2, 1) if self.led_on else (0.25, 0.25, 0.1, 1)
        self.model.geom_rgba[self._bulb_geom] = (1.0, 0.95, 0.4, 1) if self.bulb_on else (0.35, 0.35, 0.35, 1)

    def skill_state(self) -> dict[str, bool]:
        """Whether each skill's effect holds now (buttons latch their light)."""
        return {
            "turn_on_led": self.led_on,
            "turn_on_bulb": self.bulb_on,
            "rotate_block": abs(self.joint_q("red_block")) > ROTATED,
            "push_left": self.joint_q("blue_block") > LEFT_SHIFT,
            "move_slider": self.joint_q("slider") > SLIDER_SHIFT,
        }

    def object_xy(self, skill: str) -> np.ndarray:
        """Current xy of the object a skill acts on."""
        if skill == "turn_on_led":
            return LED_BUTTON.copy()
        if skill == "turn_on_bulb":
            return BULB_BUTTON.copy()
        if skill == "rotate_block":
            return BAR.copy()
        if skill == "push_left":
            return BLUE + np.array([0.0, self.joint_q("blue_block")])
        if skill == "move_slider":
            return SLIDER - np.array([0.0, self.joint_q("slider")])
        raise ValueError(f"skill_chain: unknown skill {skill!r}; valid skills: {SKILLS}")

    def _compute_labels(self) -> set[str]:
        # Called once per step (and at reset / forward()): the buttons' latches update here.
        if self.joint_q("led_button") < PRESSED and not self.led_on:
            self.led_on = True
            self._show_lights()
        if self.joint_q("bulb_button") < PRESSED and not self.bulb_on:
            self.bulb_on = True
            self._show_lights()
        state = self.skill_state()
        for s in SKILLS:
            if state[s] and SKILL_LABELS[s] not in self.done:
                self.done.append(SKILL_LABELS[s])
        labels = {SKILL_LABELS[s] for s, v in state.items() if v}
        tcp = self.tcp_pos
        if tcp[2] < NEAR_Z:
            for skill, lab in zip(SKILLS, PHASE_LABELS, strict=True):
                if np.linalg.norm(tcp[:2] - self.object_xy(skill)) < NEAR_XY:
                    labels.add(lab)
        return labels

    def _environment_state(self) -> np.ndarray:
        th = self.joint_q("red_block")
        return np.array(
            [float(self.led_on), float(self.bulb_on), np.cos(th), np.sin(th), self.joint_q("blue_block"),
             self.joint_q("slider")]
        )

    def progress(self) -> int:
        """Skills of the env's ``order`` done so far, in that order (all five skills when no order is set)."""
        if self.order is None:
            return len(self.done)
        k = 0
        for want, got in zip(self.order, self.done, strict=False):
            if want != got:
                break
            k += 1
        return k

    def _compute_success(self) -> bool:
        if self.order is None:
            return len(self.done) == len(SKILLS)
        return self.progress() == len(self.order)


class SkillChainExpert(WaypointExpert):
    """Does a list of skills one after the other, each as a short list of waypoints at a safe travel height.

    Mode ``subset``: a random 2 to 4 skills in a random order; ``all``: all five in a random order
    (both drawn from ``rng``). Give ``skills`` to fix the list instead.
    """

    Z_SAFE = 0.10
    Z_PUSH = 0.02  # TCP height for pushing blocks and the slider
    TOL = 0.006

    def __init__(
        self,
        env: SkillChainEnv,
        mode: str,
        rng: np.random.Generator,
        noise: float = 0.0,
        skills: Sequence[str] | None = None,
    ) -> None:
        if mode not in SkillChainEnv.modes:
            raise ValueError(f"skill_chain: unknown mode {mode!r}; valid modes: {SkillChainEnv.modes}")
        super().__init__(env, mode, rng, noise)
        if skills is None:
            n = int(rng.integers(2, 5)) if mode == "subset" else len(SKILLS)
            skills = [SKILLS[i] for i in rng.permutation(len(SKILLS))[:n]]
        for s in skills:
            if s not in SKILLS:
                raise ValueError(f"skill_chain: unknown skill {s!r}; valid skills: {SKILLS}")
        self.skills = list(skills)
        self.current = 0
        self.waypoints: list[np.ndarray] = []

    def _waypoints(self, skill: str) -> list[np.ndarray]:
        env: SkillChainEnv = self.env  # type: ignore[assignment]
        zs, zp = self.Z_SAFE, self.Z_PUSH
        if skill in ("turn_on_led", "turn_on_bulb"):
            xy = env.object_xy(skill)
            # Press the cap 1.9 cm down (the joint stops it at 1.5 cm; the soft weld absorbs the rest).
            return [np.r_[xy, zs], np.r_[xy, 0.05], np.r_[xy, 0.017], np.r_[xy, 0.055], np.r_[xy, zs]]
        if skill == "push_left":
            x, y = env.object_xy(skill)
            end = BLUE[1] + 0.10
            return [np.r_[x, y - 0.05, zs], np.r_[x, y - 0.05, zp], np.r_[x, end - 0.03, zp],
                    np.r_[x, end - 0.06, zp + 0.005], np.r_[x, end - 0.06, zs]]
        if skill == "move_slider":
            x, y = env.object_xy(skill)
            end = SLIDER[1] - 0.11
            return [np.r_[x, y + 0.035, zs], np.r_[x, y + 0.035, zp + 0.005], np.r_[x, end + 0.025, zp + 0.005],
                    np.r_[x, end + 0.05, zp + 0.015], np.r_[x, end + 0.05, zs]]
        if skill == "rotate_block":
            # Push the bar's end sideways along an arc around the hinge (radius 4 cm), the pads kept just
            # behind the bar's side, so the bar turns counter-clockwise to ~85 degrees.
            r, w = 0.04, 0.026
            pts = []
            th = 0.0
            for th in np.deg2rad([0, 15, 30, 45, 60, 75, 85]):
                c = BAR + r * np.array([np.cos(th), np.sin(th)]) - w * np.array([-np.sin(th), np.cos(th)])
                pts.append(np.r_[c, 0.021])
            back = pts[-1][:2] - w * np.array([-np.sin(th), np.cos(th)])
            return [np.r_[pts[0][:2], zs], *pts, np.r_[back, 0.035], np.r_[back, zs]]
        raise ValueError(f"skill_chain: unknown skill {skill!r}")

    @property
    def finished(self) -> bool:
        """All skills of the list done (their waypoints walked)."""
        return self.current >= len(self.skills) and not self.waypoints

    def demo_outcome(self, info: dict[str, Any] | None = None) -> bool | None:
        """For dataset generation: ``True`` once the listed skills are done in order, ``False`` as soon as a
        skill is done that is not the next one of the list, ``None`` while the demo goes on."""
        env: SkillChainEnv = self.env  # type: ignore[assignment]
        want = [SKILL_LABELS[s] for s in self.skills]
        done = env.done
        if done != want[: len(done)]:
            return False
        return True if len(done) == len(want) else None

    def plan(self) -> tuple[np.ndarray, float | None, float, bool]:
        """Target TCP position, target yaw (None: keep), grip command, and whether the phase is done."""
        env: SkillChainEnv = self.env  # type: ignore[assignment]
        closed = 1.0
        tcp = env.tcp_pos
        if not self.waypoints and self.current < len(self.skills):
            self.waypoints = self._waypoints(self.skills[self.current])
            self.current += 1
        if not self.waypoints:
            return np.array([tcp[0], tcp[1], self.Z_SAFE]), None, closed, False
        if self.near(self.waypoints[0], self.TOL):
            self.waypoints.pop(0)
            if not self.waypoints:
                return self.plan()
        return self.waypoints[0], None, closed, False


def achieved_order(env: SkillChainEnv) -> list[str]:
    """The skill labels done so far in the current episode, in the order they were done."""
    return list(env.done)


def skill_chain_expert(
    env: SkillChainEnv, mode: str, rng: np.random.Generator, noise: float = 0.0
) -> SkillChainExpert:
    """Expert factory of the task spec: ``(env, mode, rng, noise) -> expert``."""
    return SkillChainExpert(env, mode, rng, noise)


PREFERENCES = [ordered_preference("phi1", ORDER_PHI1), ordered_preference("phi2", ORDER_PHI2)]

SPEC = register_task(
    SkillChainEnv,
    skill_chain_expert,
    PREFERENCES,
    extra={"skills": list(SKILLS), "skill_labels": dict(SKILL_LABELS), "ordered_formula": ordered_formula,
           "phase_ordered_formula": phase_ordered_formula, "skill_phases": dict(SKILL_PHASES)},
)
