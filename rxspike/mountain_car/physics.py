"""Mountain Car dynamics of the paper (Ueltzhoeffer 2018 / van de Laar & de Vries 2019).

The state is ``s = (x, v)``: position and velocity, in the environment's dimensionless units, one
step of discrete time (dt = 1). All functions are vectorised: they accept arrays of any shape and
broadcast, so a batch of sigma points is evaluated in one call.

    v_t = v_{t-1} + F_g(x_{t-1}) + F_f(v_{t-1}) + F_a(u_t)
    x_t = x_{t-1} + v_t
"""

from __future__ import annotations

import numpy as np
from scipy.special import hyp2f1

__all__ = [
    "ENGINE_FORCE_LIMIT",
    "FRICTION",
    "engine_force",
    "friction_force",
    "gravity_force",
    "height",
    "transition",
    "velocity_increment",
]

ENGINE_FORCE_LIMIT = 0.04
"""F_lim of the paper: the engine force is bounded to [-0.04, 0.04]."""

FRICTION = 0.1
"""Friction coefficient: F_f(v) = -0.1 v."""


def gravity_force(x: np.ndarray | float) -> np.ndarray:
    """Horizontal gravitational force F_g(x) of the hilly landscape (paper eq. F_g).

    ``-0.05 (2x + 1)`` for ``x < 0``; ``-0.05 [(1+5x^2)^-1/2 + x^2 (1+5x^2)^-3/2 + x^4/16]`` else.
    """
    x = np.asarray(x, dtype=float)
    q = 1.0 + 5.0 * x * x
    right = -0.05 * (q**-0.5 + x * x * q**-1.5 + x**4 / 16.0)
    return np.where(x < 0.0, -0.05 * (2.0 * x + 1.0), right)


def friction_force(v: np.ndarray | float, coefficient: float = FRICTION) -> np.ndarray:
    """Friction force F_f(v) = -coefficient * v."""
    return -coefficient * np.asarray(v, dtype=float)


def engine_force(u: np.ndarray | float, limit: float = ENGINE_FORCE_LIMIT) -> np.ndarray:
    """Engine force F_a(u) = limit * tanh(u): bounded, saturating beyond |u| of about 3."""
    return limit * np.tanh(np.asarray(u, dtype=float))


def velocity_increment(
    x: np.ndarray, v: np.ndarray, u: np.ndarray, force_limit: float = ENGINE_FORCE_LIMIT
) -> np.ndarray:
    """F_g(x) + F_f(v) + F_a(u): the change of velocity in one step."""
    return gravity_force(x) + friction_force(v) + engine_force(u, force_limit)


def transition(
    s: np.ndarray, u: np.ndarray, force_limit: float = ENGINE_FORCE_LIMIT
) -> np.ndarray:
    """The paper's g(s_{t-1}, u_t): the next state, shape ``(..., 2)``.

    Args:
        s: previous states, shape ``(..., 2)`` (position, velocity).
        u: controls, shape ``(..., 1)`` or ``(...)``.
        force_limit: F_lim of the engine (the paper's 0.04).
    """
    s = np.asarray(s, dtype=float)
    u = np.asarray(u, dtype=float)
    if u.ndim == s.ndim:
        u = u[..., 0]
    x, v = s[..., 0], s[..., 1]
    v_next = v + velocity_increment(x, v, u, force_limit)
    return np.stack([x + v_next, v_next], axis=-1)


def height(x: np.ndarray | float) -> np.ndarray:
    """Height of the landscape whose slope gives the gravity force: dh/dx = -F_g(x) (for drawing).

    ``0.05 (x^2 + x)`` for ``x < 0``; for ``x >= 0`` the closed form with Gauss hypergeometric
    functions ``0.05 [x 2F1(1/2,1/2;3/2;-5x^2) + x^3 2F1(3/2,3/2;5/2;-5x^2)/3 + x^5/80]``.
    """
    x = np.asarray(x, dtype=float)
    xx = -5.0 * x * x
    right = 0.05 * (
        x * hyp2f1(0.5, 0.5, 1.5, xx) + x**3 * hyp2f1(1.5, 1.5, 2.5, xx) / 3.0 + x**5 / 80.0
    )
    return np.where(x < 0.0, 0.05 * (x * x + x), right)
