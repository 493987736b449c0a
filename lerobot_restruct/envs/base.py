"""Shared MuJoCo tabletop for the task suite: scene assembly, a mocap-driven parallel gripper, the step loop.

Every task is a subclass of :class:`TabletopEnv` that supplies its objects as an MJCF fragment and
implements three hooks: ``_reset_objects`` (place the objects), ``_environment_state`` (object poses for
the observation) and ``_compute_labels`` / ``_compute_success`` (task labels and success, both read from
the simulator state).

The gripper. A free-floating hand (gravity compensated) is welded to a mocap body; the weld is soft, so
contacts stay physical instead of teleporting the hand through objects. Two fingers slide along the
hand's local y axis, each driven by a position actuator. The hand's origin is the tool centre point
(TCP) between the finger pads, so "gripper position" means "the point that closes on an object".

The action (float32 in [-1, 1]) is ``[dx, dy, dz, (dyaw), grip]``:

* ``dx, dy, dz``: TCP displacement this control step, times ``max_delta`` metres (0.015 m by default).
* ``dyaw`` (only for tasks with ``use_yaw = True``): hand rotation about the world z axis, times
  ``max_dyaw`` radians (0.12 rad by default).
* ``grip``: finger command, -1 fully open ... +1 fully closed (the finger target opening is
  ``max_opening * (1 - grip) / 2``), so a continuous value gives a partial opening.

The mocap target moves by the commanded delta but is kept within ``max_lag`` of the hand, so a blocked
hand cannot build up an unbounded pulling force.

Observations: ``agent_pos`` = ``[x, y, z, (sin yaw, cos yaw), opening, vx, vy, vz]`` of the TCP
(float32), ``environment_state`` = the task's object poses (float32), and with ``pixels=True`` an RGB
``pixels`` image (uint8, HxWx3) from the fixed ``front`` camera. ``info`` carries ``is_success`` (bool)
and ``labels`` (a frozenset of the task labels that hold now), at reset too.
"""

from __future__ import annotations

import math
import os
from collections.abc import Iterable
from typing import Any, ClassVar

import numpy as np

# Rendering is headless here; EGL is the backend that works on a CPU box with Mesa (see .ci/run).
# Must be set before mujoco is first imported; a user's own MUJOCO_GL wins.
os.environ.setdefault("MUJOCO_GL", "egl")

import gymnasium as gym  # noqa: E402
import mujoco  # noqa: E402
from gymnasium import spaces  # noqa: E402

TABLE_Z = 0.0  # table surface height (world z of the top face)
FINGER_HALF = (0.008, 0.006, 0.025)  # finger pad box half sizes (x, y thickness, z height)


def yaw_quat(yaw: float) -> np.ndarray:
    """Unit quaternion (w, x, y, z) of a rotation by ``yaw`` radians about the world z axis."""
    return np.array([math.cos(yaw / 2.0), 0.0, 0.0, math.sin(yaw / 2.0)])


def quat_yaw(quat: np.ndarray) -> float:
    """Yaw (rotation about z) of a unit quaternion (w, x, y, z); exact for pure z rotations."""
    w, x, y, z = (float(v) for v in quat)
    return math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


def wrap_angle(a: float) -> float:
    """Wrap an angle to [-pi, pi)."""
    return (a + math.pi) % (2.0 * math.pi) - math.pi


def rgba(name: str) -> str:
    """MJCF rgba string of a named colour used by the suite (so all tasks agree on what 'red' looks like)."""
    table = {
        "red": "0.85 0.15 0.15 1",
        "green": "0.15 0.7 0.2 1",
        "blue": "0.15 0.3 0.85 1",
        "orange": "1.0 0.55 0.1 1",
        "white": "0.95 0.95 0.95 1",
        "yellow": "0.95 0.85 0.1 1",
        "grey": "0.5 0.5 0.5 1",
        "dark": "0.25 0.25 0.28 1",
        "wood": "0.72 0.6 0.45 1",
    }
    if name not in table:
        raise KeyError(f"unknown colour {name!r}; known colours: {sorted(table)}")
    return table[name]


def _finger_xml(side: str, direction: int, half_open: float) -> str:
    """The MJCF body of the ``side`` finger, sliding along ``direction`` * y (+1 left, -1 right) up to ``half_open``."""
    fx, fy, fz = FINGER_HALF
    return f"""      <body name="{side}_finger" pos="0 0 0" gravcomp="1">
        <joint name="{side}_slide" type="slide" axis="0 {direction} 0" range="0 {half_open:.4f}" damping="2"/>
        <inertial pos="0 0 0.025" mass="0.05" diaginertia="1e-5 1e-5 1e-5"/>
        <geom name="{side}_pad" type="box" pos="0 {direction * fy} {fz - 0.005}" size="{fx} {fy} {fz}"
              friction="2 0.02 0.001" rgba="0.2 0.2 0.22 1"/>
      </body>"""


class TabletopEnv(gym.Env):
    """Base class of the task suite: a table, a mocap-driven parallel gripper, and a task's objects.

    Subclasses set the class attributes below and implement the hooks. Construct through
    :func:`lerobot_restruct.envs.make_env` or ``gym.make("gym_<task>/<Task>-v0")``.

    Args:
        pixels: also return an RGB ``pixels`` observation.
        image_size: (height, width) of the ``pixels`` observation.
        render_size: (height, width) of :meth:`render` frames (evaluation videos).
        episode_length: episode length limit in control steps (truncation); default the task's own.
        terminate_on_success: end the episode (``terminated=True``) at the first successful step.
        render_mode: only ``"rgb_array"`` is supported.
    """

    metadata: ClassVar[dict[str, Any]] = {"render_modes": ["rgb_array"], "render_fps": 20}

    # --- per task (class attributes) ---
    task_name: ClassVar[str] = ""
    description: ClassVar[str] = ""
    labels: ClassVar[list[str]] = []
    use_yaw: ClassVar[bool] = False
    env_state_dim: ClassVar[int] = 0
    default_max_episode_steps: ClassVar[int] = 150
    fps: ClassVar[int] = 20
    # --- gripper and control ---
    timestep: ClassVar[float] = 0.002
    max_delta: ClassVar[float] = 0.015
    max_dyaw: ClassVar[float] = 0.12
    max_lag: ClassVar[float] = 0.03
    max_opening: ClassVar[float] = 0.09  # distance between the finger pads when fully open
    home: ClassVar[tuple[float, float, float]] = (0.0, 0.0, 0.15)
    workspace_low: ClassVar[tuple[float, float, float]] = (-0.35, -0.35, 0.005)
    workspace_high: ClassVar[tuple[float, float, float]] = (0.35, 0.35, 0.35)

    def __init__(
        self,
        pixels: bool = False,
        image_size: tuple[int, int] = (96, 96),
        render_size: tuple[int, int] = (240, 320),
        episode_length: int | None = None,
        terminate_on_success: bool = True,
        render_mode: str | None = "rgb_array",
    ) -> None:
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode must be 'rgb_array' or None, got {render_mode!r}")
        self.pixels = bool(pixels)
        self.image_size = (int(image_size[0]), int(image_size[1]))
        self.render_size = (int(render_size[0]), int(render_size[1]))
        self.render_mode = render_mode
        self.terminate_on_success = bool(terminate_on_success)
        self._max_episode_steps = int(episode_length or self.default_max_episode_steps)
        # LeRobot's eval reads these attributes from the sub-envs (task string for language policies).
        self.task = self.description
        self.task_description = self.description
        self.metadata = {**type(self).metadata, "render_fps": self.fps}

        self.n_substeps = max(1, round(1.0 / (self.fps * self.timestep)))
        self.model: mujoco.MjModel | None = None
        self.data: mujoco.MjData | None = None
        self._xml: str | None = None
        self._renderers: dict[tuple[int, int], mujoco.Renderer] = {}
        self._yaw_target = 0.0
        self._steps = 0
        self._last_labels: frozenset[str] = frozenset()
        self._build(self._default_scene_params())

        self.agent_dim = 3 + (2 if self.use_yaw else 0) + 1 + 3
        self.action_dim = 3 + (1 if self.use_yaw else 0) + 1
        self.action_space = spaces.Box(-1.0, 1.0, shape=(self.action_dim,), dtype=np.float32)
        obs_spaces: dict[str, spaces.Space] = {
            "agent_pos": spaces.Box(-np.inf, np.inf, shape=(self.agent_dim,), dtype=np.float32),
            "environment_state": spaces.Box(-np.inf, np.inf, shape=(self.env_state_dim,), dtype=np.float32),
        }
        if self.pixels:
            obs_spaces["pixels"] = spaces.Box(0, 255, shape=(*self.image_size, 3), dtype=np.uint8)
        self.observation_space = spaces.Dict(obs_spaces)

    # ------------------------------------------------------------------ hooks for subclasses
    def _default_scene_params(self) -> dict[str, Any]:
        """Parameters of the scene geometry that the MJCF depends on (e.g. peg size); {} if fixed."""
        return {}

    def _sample_scene_params(self, rng: np.random.Generator) -> dict[str, Any]:
        """Scene geometry for a new episode; the model is recompiled only when the MJCF changes."""
        return self._default_scene_params()

    def _objects_xml(self, params: dict[str, Any]) -> str:
        """MJCF ``<worldbody>`` fragment with the task's objects."""
        raise NotImplementedError

    def _reset_objects(self, rng: np.random.Generator) -> None:
        """Place the objects (write ``self.data.qpos``) for a new episode."""
        raise NotImplementedError

    def _environment_state(self) -> np.ndarray:
        """Object poses etc. for the ``environment_state`` observation (length ``env_state_dim``)."""
        raise NotImplementedError

    def _compute_labels(self) -> set[str]:
        """The task labels that hold in the current simulator state."""
        raise NotImplementedError

    def _compute_success(self) -> bool:
        """Whether the task is solved in the current simulator state."""
        raise NotImplementedError

    # ------------------------------------------------------------------ scene
    def _scene_xml(self, params: dict[str, Any]) -> str:
        half_open = self.max_opening / 2.0
        return f"""
<mujoco model="{self.task_name or "tabletop"}">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="{self.timestep}" integrator="implicitfast" cone="elliptic" impratio="10"/>
  <visual><global offwidth="640" offheight="480"/><quality shadowsize="1024"/></visual>
  <default>
    <geom solref="0.005 1" friction="1 0.01 0.0001"/>
  </default>
  <asset>
    <texture name="grid" type="2d" builtin="checker" rgb1="0.82 0.8 0.76" rgb2="0.76 0.74 0.7"
             width="256" height="256"/>
    <material name="table" texture="grid" texrepeat="6 6"/>
  </asset>
  <worldbody>
    <light pos="0 -0.4 1.2" dir="0 0.3 -1" diffuse="0.8 0.8 0.8"/>
    <light pos="0.5 0.5 1.0" dir="-0.4 -0.4 -1" diffuse="0.3 0.3 0.3"/>
    <camera name="front" pos="0.0 -0.62 0.5" xyaxes="1 0 0 0 0.6 0.8" fovy="45"/>
    <camera name="top" pos="0 0 1.0" xyaxes="1 0 0 0 1 0" fovy="45"/>
    <geom name="table" type="box" pos="0 0 {TABLE_Z - 0.02}" size="0.5 0.5 0.02" material="table"
          friction="0.8 0.01 0.0001"/>
    <body name="mocap" mocap="true" pos="{self.home[0]} {self.home[1]} {self.home[2]}"/>
    <body name="hand" pos="{self.home[0]} {self.home[1]} {self.home[2]}" gravcomp="1">
      <freejoint name="hand_free"/>
      <inertial pos="0 0 0.06" mass="0.5" diaginertia="0.002 0.002 0.002"/>
      <geom name="palm" type="box" pos="0 0 0.06" size="0.015 {half_open + 0.012:.4f} 0.01" rgba="0.3 0.3 0.35 1"/>
      <geom name="wrist" type="cylinder" pos="0 0 0.1" size="0.012 0.03" rgba="0.3 0.3 0.35 1"
            contype="0" conaffinity="0"/>
{_finger_xml("left", 1, half_open)}
{_finger_xml("right", -1, half_open)}
    </body>
{self._objects_xml(params)}
  </worldbody>
  <equality>
    <weld body1="mocap" body2="hand" solref="0.01 1"/>
  </equality>
  <contact>
    <exclude body1="hand" body2="left_finger"/>
    <exclude body1="hand" body2="right_finger"/>
    <exclude body1="left_finger" body2="right_finger"/>
  </contact>
  <actuator>
    <position name="left_act" joint="left_slide" kp="300" ctrlrange="0 {half_open:.4f}" forcerange="-15 15"/>
    <position name="right_act" joint="right_slide" kp="300" ctrlrange="0 {half_open:.4f}" forcerange="-15 15"/>
  </actuator>
</mujoco>
"""

    def _build(self, params: dict[str, Any]) -> None:
        """Compile the MJCF for ``params`` unless the compiled model already matches it."""
        xml = self._scene_xml(params)
        if xml == self._xml and self.model is not None:
            return
        self.model = mujoco.MjModel.from_xml_string(xml)
        self.data = mujoco.MjData(self.model)
        self._xml = xml
        self.scene_params = params
        for r in self._renderers.values():
            r.close()
        self._renderers = {}
        m = self.model
        self._hand_body = m.body("hand").id
        self._mocap_id = int(m.body_mocapid[m.body("mocap").id])
        self._hand_qpos = int(m.jnt_qposadr[m.joint("hand_free").id])
        self._hand_qvel = int(m.jnt_dofadr[m.joint("hand_free").id])
        self._finger_qpos = [int(m.jnt_qposadr[m.joint(n).id]) for n in ("left_slide", "right_slide")]
        self._left_pad = m.geom("left_pad").id
        self._right_pad = m.geom("right_pad").id
        self._on_model_built()

    def _on_model_built(self) -> None:
        """Cache ids of the task's bodies and geoms (called after every compile)."""

    # ------------------------------------------------------------------ helpers for subclasses
    def geom_ids(self, names: Iterable[str]) -> np.ndarray:
        """Ids of the named geoms."""
        return np.array([self.model.geom(n).id for n in names], dtype=np.int64)

    def body_geoms(self, body: str) -> np.ndarray:
        """Ids of all geoms attached to the named body."""
        bid = self.model.body(body).id
        return np.nonzero(self.model.geom_bodyid == bid)[0]

    def touching(self, geoms_a: np.ndarray, geoms_b: np.ndarray) -> bool:
        """Whether any geom of ``geoms_a`` is in contact with any geom of ``geoms_b`` now."""
        n = self.data.ncon
        if n == 0:
            return False
        g1 = self.data.contact.geom1[:n]
        g2 = self.data.contact.geom2[:n]
        # MuJoCo keeps contacts with small positive distance (margin); only count touching ones.
        close = self.data.contact.dist[:n] < 2e-3
        a1, b1 = np.isin(g1, geoms_a), np.isin(g2, geoms_b)
        a2, b2 = np.isin(g2, geoms_a), np.isin(g1, geoms_b)
        return bool(np.any(close & ((a1 & b1) | (a2 & b2))))

    def grasping(self, geoms: np.ndarray) -> bool:
        """Both finger pads touch the given geoms (the object is held between the fingers)."""
        left = np.array([self._left_pad])
        right = np.array([self._right_pad])
        return self.touching(left, geoms) and self.touching(right, geoms)

    def finger_touching(self, geoms: np.ndarray) -> bool:
        """Either finger pad touches the given geoms."""
        return self.touching(np.array([self._left_pad, self._right_pad]), geoms)

    def released(self, geoms: np.ndarray, half_width: float) -> bool:
        """The gripper has let go of an object ``2 * half_width`` wide: no pad touches it and the fingers opened
        clear of it. Contact alone is not enough: it flickers off for a step as a closed gripper sets an object
        down."""
        return not self.finger_touching(geoms) and self.opening > 2 * half_width + 0.01

    def body_pos(self, body: str) -> np.ndarray:
        """World position of a body (a copy)."""
        return self.data.body(body).xpos.copy()

    def body_quat(self, body: str) -> np.ndarray:
        """World orientation (w, x, y, z) of a body (a copy)."""
        return self.data.body(body).xquat.copy()

    def body_linvel(self, body: str) -> np.ndarray:
        """World linear velocity of a body's origin."""
        vel = np.zeros(6)
        mujoco.mj_objectVelocity(self.model, self.data, mujoco.mjtObj.mjOBJ_BODY, self.model.body(body).id, vel, 0)
        return vel[3:].copy()

    def set_free_pose(self, joint: str, pos: Iterable[float], quat: Iterable[float] = (1.0, 0.0, 0.0, 0.0)) -> None:
        """Set the pose of a free joint's body and zero its velocity."""
        j = self.model.joint(joint).id
        qa, va = int(self.model.jnt_qposadr[j]), int(self.model.jnt_dofadr[j])
        self.data.qpos[qa : qa + 3] = np.asarray(list(pos), dtype=np.float64)
        self.data.qpos[qa + 3 : qa + 7] = np.asarray(list(quat), dtype=np.float64)
        self.data.qvel[va : va + 6] = 0.0

    @property
    def tcp_pos(self) -> np.ndarray:
        """Tool centre point (between the finger pads), world frame."""
        return self.data.xpos[self._hand_body].copy()

    @property
    def tcp_yaw(self) -> float:
        """Hand yaw about world z."""
        return quat_yaw(self.data.xquat[self._hand_body])

    @property
    def opening(self) -> float:
        """Current distance between the finger pads."""
        return float(self.data.qpos[self._finger_qpos[0]] + self.data.qpos[self._finger_qpos[1]])

    def set_gripper(self, pos: Iterable[float], yaw: float = 0.0, opening: float | None = None) -> None:
        """Teleport hand and mocap to a pose (and the fingers to an opening); for resets and tests."""
        p = np.asarray(list(pos), dtype=np.float64)
        q = yaw_quat(yaw)
        self.data.qpos[self._hand_qpos : self._hand_qpos + 3] = p
        self.data.qpos[self._hand_qpos + 3 : self._hand_qpos + 7] = q
        self.data.qvel[self._hand_qvel : self._hand_qvel + 6] = 0.0
        self.data.mocap_pos[self._mocap_id] = p
        self.data.mocap_quat[self._mocap_id] = q
        self._yaw_target = float(yaw)
        if opening is not None:
            half = float(np.clip(opening / 2.0, 0.0, self.max_opening / 2.0))
            for qa in self._finger_qpos:
                self.data.qpos[qa] = half
            self.data.ctrl[:2] = half

    def forward(self) -> None:
        """Recompute derived quantities (positions, contacts) after editing the state by hand."""
        mujoco.mj_forward(self.model, self.data)
        self._last_labels = frozenset(self._compute_labels())

    # ------------------------------------------------------------------ gym API
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        """Start a new episode: new scene sample, objects placed, gripper at home and open."""
        super().reset(seed=seed)
        rng = self.np_random
        self._build(self._sample_scene_params(rng))
        mujoco.mj_resetData(self.model, self.data)
        self.set_gripper(self.home, yaw=0.0, opening=self.max_opening)
        self._reset_objects(rng)
        mujoco.mj_forward(self.model, self.data)
        # Let objects settle on the table so that the first observation is at rest.
        mujoco.mj_step(self.model, self.data, nstep=20)
        self._steps = 0
        self._last_labels = frozenset(self._compute_labels())
        return self._observation(), self._info()

    def step(self, action: np.ndarray):
        """Apply one control step (see the module docstring for the action's meaning)."""
        a = np.asarray(action, dtype=np.float64).reshape(-1)
        if a.shape[0] != self.action_dim:
            raise ValueError(f"{self.task_name}: action must have {self.action_dim} values, got shape {a.shape}")
        if not np.all(np.isfinite(a)):
            raise ValueError(f"{self.task_name}: action has non-finite values: {a}")
        a = np.clip(a, -1.0, 1.0)
        d, m = self.data, self.model
        hand = d.xpos[self._hand_body]
        target = d.mocap_pos[self._mocap_id] + a[:3] * self.max_delta
        target = hand + np.clip(target - hand, -self.max_lag, self.max_lag)
        d.mocap_pos[self._mocap_id] = np.clip(target, self.workspace_low, self.workspace_high)
        if self.use_yaw:
            self._yaw_target = wrap_angle(self._yaw_target + a[3] * self.max_dyaw)
            d.mocap_quat[self._mocap_id] = yaw_quat(self._yaw_target)
        half = self.max_opening * (1.0 - a[-1]) / 4.0
        d.ctrl[0] = half
        d.ctrl[1] = half
        mujoco.mj_step(m, d, nstep=self.n_substeps)
        self._steps += 1
        self._last_labels = frozenset(self._compute_labels())
        success = bool(self._compute_success())
        terminated = success and self.terminate_on_success
        truncated = self._steps >= self._max_episode_steps
        return self._observation(), float(success), terminated, truncated, self._info(success)

    def _agent_pos(self) -> np.ndarray:
        p = self.tcp_pos
        v = self.data.qvel[self._hand_qvel : self._hand_qvel + 3]
        parts = [p]
        if self.use_yaw:
            y = self.tcp_yaw
            parts.append(np.array([math.sin(y), math.cos(y)]))
        parts += [np.array([self.opening]), v]
        return np.concatenate(parts).astype(np.float32)

    def _observation(self) -> dict[str, np.ndarray]:
        obs = {
            "agent_pos": self._agent_pos(),
            "environment_state": np.asarray(self._environment_state(), dtype=np.float32),
        }
        if self.pixels:
            obs["pixels"] = self._render(self.image_size)
        return obs

    def _info(self, success: bool | None = None) -> dict[str, Any]:
        if success is None:
            success = bool(self._compute_success())
        return {"is_success": bool(success), "labels": self._last_labels}

    @property
    def current_labels(self) -> frozenset[str]:
        """Labels of the current state (as in the last ``info['labels']``)."""
        return self._last_labels

    def _render(self, size: tuple[int, int], camera: str = "front") -> np.ndarray:
        r = self._renderers.get(size)
        if r is None:
            r = mujoco.Renderer(self.model, height=size[0], width=size[1])
            self._renderers[size] = r
        r.update_scene(self.data, camera=camera)
        return r.render().copy()

    def render(self) -> np.ndarray:
        """RGB frame (uint8, ``render_size``) from the front camera."""
        return self._render(self.render_size)

    def close(self) -> None:
        """Free the offscreen renderers."""
        for r in self._renderers.values():
            r.close()
        self._renderers = {}

