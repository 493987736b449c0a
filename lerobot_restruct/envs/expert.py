"""The scripted experts' base: a proportional controller that walks through a list of phases (one per task module).

Kept apart from ``base.py`` (the tabletop env) because an expert only drives an env from outside: it reads the
TCP and commands actions, as a policy would.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from .base import TabletopEnv, wrap_angle


class WaypointExpert:
    """Base of the scripted experts: a proportional controller that walks through a list of phases.

    A subclass's :meth:`plan` returns, for the current state, the target of the active phase as
    ``(pos, yaw, grip, done)``; ``done`` advances to the next phase. Gaussian noise of standard
    deviation ``noise`` is added to the motion components of every action (not to the gripper), so
    demonstrations differ while the controller corrects the perturbation in the following steps.
    :meth:`plan` may set ``self.noise_scale`` (reset to 1 before each call) to damp the noise in
    delicate phases, e.g. while placing or releasing an object.
    """

    gain: float = 1.0  # proportional gain: action = gain * error / max_delta (saturated)

    def __init__(self, env: TabletopEnv, mode: str, rng: np.random.Generator, noise: float = 0.0) -> None:
        self.env = env
        self.mode = mode
        self.rng = rng
        self.noise = float(noise)
        self.phase = 0
        self.phase_steps = 0
        self.noise_scale = 1.0

    def plan(self) -> tuple[np.ndarray, float | None, float, bool]:
        """Target TCP position, target yaw (None: keep), grip command, and whether the phase is done."""
        raise NotImplementedError

    def next_phase(self) -> None:
        """Advance to the next phase."""
        self.phase += 1
        self.phase_steps = 0

    def act(self, obs: dict[str, np.ndarray] | None = None, info: dict[str, Any] | None = None) -> np.ndarray:
        """The action for the current state (float32, in [-1, 1])."""
        env = self.env
        for _ in range(8):  # a phase may finish at once; skip through finished phases this step
            self.noise_scale = 1.0
            pos, yaw, grip, done = self.plan()
            if not done:
                break
            self.next_phase()
        self.phase_steps += 1
        err = (np.asarray(pos) - env.tcp_pos) / env.max_delta
        move = np.clip(self.gain * err, -1.0, 1.0)
        parts = [move]
        if env.use_yaw:
            dyaw = 0.0 if yaw is None else wrap_angle(yaw - env.tcp_yaw) / env.max_dyaw
            parts.append(np.array([np.clip(dyaw, -1.0, 1.0)]))
        action = np.concatenate(parts)
        if self.noise > 0:
            action = action + self.rng.normal(0.0, self.noise * self.noise_scale, size=action.shape)
        action = np.clip(action, -1.0, 1.0)
        return np.concatenate([action, [grip]]).astype(np.float32)

    def near(self, target: np.ndarray, tol: float) -> bool:
        """TCP within ``tol`` metres of ``target``."""
        return bool(np.linalg.norm(np.asarray(target) - self.env.tcp_pos) < tol)
