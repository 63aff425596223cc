"""The paper's Mountain Car parking problem as a gymnasium environment.

Dynamics (one step, dt = 1, from :func:`rxspike.mountain_car.physics.transition`)::

    v_t = v_{t-1} + F_g(x_{t-1}) - 0.1 v_{t-1} + 0.04 tanh(u_t)
    x_t = x_{t-1} + v_t

The action is the raw control ``u`` (shape ``(1,)``, float64); the engine applies ``tanh``, so every
finite real ``u`` is valid and ``|u|`` beyond about 20 is full throttle. The action space is
``Box(-ACTION_BOUND, ACTION_BOUND)`` with ``ACTION_BOUND = 1e12`` so that samplers draw finite
values and active-inference posterior means (about 1e6-1e7) lie inside it; ``step`` applies any
finite ``u``, also beyond the bound. ``gymnasium.utils.env_checker.check_env`` passes; its only
remark is the generic advice to normalise Box action spaces to [-1, 1], which does not fit a raw
control whose useful range is the whole real line.

The observation is ``(x, v)`` (float64, shape ``(2,)``), optionally with additive Gaussian noise of
variance ``obs_noise`` on each component (the paper's noisy setting is 1e-4), drawn from the
environment's seeded ``np_random`` so that ``reset(seed=s)`` makes the noise reproducible. The
episode never terminates by default (a parking agent should be able to stay at the goal); it is
truncated after ``max_episode_steps`` steps by gymnasium's TimeLimit when made through
``gymnasium.make`` (100 by default). The reward is ``-(x - goal)^2``.

Making it: importing this module (or :mod:`rxspike.mountain_car`) registers the id
``rxspike/MountainCarParking-v0``; ``import rxspike`` alone does not (it does not import
gymnasium). Gymnasium 1.x reads no plugin entry points, but its module prefix imports the
registering module for you, so this works in a fresh interpreter::

    gymnasium.make("rxspike.mountain_car:rxspike/MountainCarParking-v0", goal=0.5)
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from rxspike.mountain_car.physics import ENGINE_FORCE_LIMIT, engine_force, transition
from rxspike.mountain_car.render import render_frame

__all__ = ["ACTION_BOUND", "INITIAL_STATE", "MountainCarParkingEnv"]

ACTION_BOUND = 1e12
"""Bound of the action space (raw control u); see the module docstring."""

INITIAL_STATE = (-0.5, 0.0)
"""Start state (x, v) of the paper."""

_OBS_BOUND = np.finfo(np.float64).max


def _finite_float(value: Any, name: str) -> float:
    try:
        out = float(value)
    except (TypeError, ValueError) as exc:
        raise ValueError(
            f"MountainCarParkingEnv: {name} must be a real number, got {value!r}"
        ) from exc
    if not np.isfinite(out):
        raise ValueError(f"MountainCarParkingEnv: {name} must be finite, got {value!r}")
    return out


class MountainCarParkingEnv(gym.Env):
    """Mountain Car parking environment (paper section 4.1); see the module docstring.

    Args:
        goal: goal position ``y*`` (position units): flag position, reward centre and, if
            ``terminate_at_goal``, the termination threshold.
        obs_noise: variance of the additive Gaussian observation noise per component, or None
            (or 0) for exact observations.
        initial_state: start state ``(x, v)``.
        terminate_at_goal: end the episode (``terminated=True``) once ``x >= goal``.
        render_mode: None or ``"rgb_array"`` (a ``(400, 600, 3)`` uint8 picture).
        force_limit: the engine's F_lim (default the paper's 0.04; another value makes a car
            whose engine differs from the model's, e.g. to test online adaptation).

    ``info`` of ``reset`` and ``step`` holds the true ``state`` (array ``(2,)``), ``position``,
    ``velocity``, and for ``step`` also the executed ``action`` u and the applied
    ``engine_force`` F_a(u).
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 10}  # noqa: RUF012 (gymnasium API)

    def __init__(
        self,
        goal: float = 0.5,
        obs_noise: float | None = None,
        initial_state: tuple[float, float] = INITIAL_STATE,
        terminate_at_goal: bool = False,
        render_mode: str | None = None,
        force_limit: float = ENGINE_FORCE_LIMIT,
    ) -> None:
        self.goal = _finite_float(goal, "goal")
        if obs_noise is not None:
            obs_noise = _finite_float(obs_noise, "obs_noise")
            if obs_noise < 0.0:
                raise ValueError(
                    f"MountainCarParkingEnv: obs_noise is a variance and must be >= 0, "
                    f"got {obs_noise!r}"
                )
        self.obs_noise = obs_noise
        init = np.asarray(initial_state, dtype=np.float64)
        if init.shape != (2,) or not np.all(np.isfinite(init)):
            raise ValueError(
                f"MountainCarParkingEnv: initial_state must be two finite numbers (x, v), "
                f"got {initial_state!r}"
            )
        self.initial_state = init
        self.terminate_at_goal = bool(terminate_at_goal)
        self.force_limit = _finite_float(force_limit, "force_limit")
        if self.force_limit <= 0.0:
            raise ValueError(
                f"MountainCarParkingEnv: force_limit must be > 0, got {force_limit!r}"
            )
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(
                f"MountainCarParkingEnv: render_mode must be None or one of "
                f"{self.metadata['render_modes']}, got {render_mode!r}"
            )
        self.render_mode = render_mode
        self.action_space = spaces.Box(-ACTION_BOUND, ACTION_BOUND, shape=(1,), dtype=np.float64)
        self.observation_space = spaces.Box(-_OBS_BOUND, _OBS_BOUND, shape=(2,), dtype=np.float64)
        self._state = init.copy()
        self._plan: np.ndarray | None = None

    @property
    def state(self) -> np.ndarray:
        """A copy of the true state (x, v)."""
        state: np.ndarray = self._state.copy()
        return state

    def _observe(self) -> np.ndarray:
        obs: np.ndarray = self._state.copy()
        if self.obs_noise:
            obs += np.sqrt(self.obs_noise) * self.np_random.standard_normal(2)
        return obs

    def _info(self) -> dict[str, Any]:
        return {
            "state": self._state.copy(),
            "position": float(self._state[0]),
            "velocity": float(self._state[1]),
        }

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """Put the car at ``initial_state`` (or ``options["initial_state"]``); clear the plan."""
        super().reset(seed=seed)
        init = self.initial_state
        if options and "initial_state" in options:
            init = np.asarray(options["initial_state"], dtype=np.float64)
            if init.shape != (2,) or not np.all(np.isfinite(init)):
                raise ValueError(
                    "MountainCarParkingEnv.reset: options['initial_state'] must be two finite "
                    f"numbers (x, v), got {options['initial_state']!r}"
                )
        self._state = init.copy()
        self._plan = None
        return self._observe(), self._info()

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        """Apply control ``u`` (shape ``(1,)`` or a scalar) for one step."""
        u = np.asarray(action, dtype=np.float64).reshape(-1)
        if u.size != 1:
            raise ValueError(
                f"MountainCarParkingEnv.step: action must hold one control u (shape (1,)), "
                f"got shape {np.shape(action)}"
            )
        u_val = float(u[0])
        if not np.isfinite(u_val):
            raise ValueError(f"MountainCarParkingEnv.step: action u must be finite, got {u_val!r}")
        self._state = transition(self._state, u_val, self.force_limit)
        x = float(self._state[0])
        reward = -((x - self.goal) ** 2)
        terminated = self.terminate_at_goal and x >= self.goal
        info = self._info()
        info["action"] = u_val
        info["engine_force"] = float(engine_force(u_val, self.force_limit))
        return self._observe(), reward, terminated, False, info

    def set_plan(self, positions: np.ndarray | list[float] | None) -> None:
        """Planned future positions to overlay as dots in ``render`` (None clears them)."""
        if positions is None:
            self._plan = None
            return
        plan = np.asarray(positions, dtype=np.float64).reshape(-1)
        if not np.all(np.isfinite(plan)):
            raise ValueError("MountainCarParkingEnv.set_plan: positions must be finite")
        self._plan = plan

    def render(self) -> np.ndarray | None:
        """The ``rgb_array`` picture (``(400, 600, 3)`` uint8), or None without a render mode."""
        if self.render_mode is None:
            return None
        return render_frame(float(self._state[0]), goal=self.goal, plan=self._plan)


ENV_ID = "rxspike/MountainCarParking-v0"
"""Gymnasium id of the Mountain Car parking environment."""


def register_envs() -> None:
    """Register ``rxspike/MountainCarParking-v0`` with gymnasium; calling it again does nothing.

    Importing this module (or :mod:`rxspike.mountain_car`) calls it.
    """
    if ENV_ID not in gym.registry:
        gym.register(
            id=ENV_ID,
            entry_point="rxspike.mountain_car.env:MountainCarParkingEnv",
            max_episode_steps=100,
        )


register_envs()
