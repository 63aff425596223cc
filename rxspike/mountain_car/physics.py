"""Mountain Car dynamics of the paper (Ueltzhoeffer 2018 / van de Laar & de Vries 2019).

The state is ``s = (x, v)``: position and velocity, in the environment's dimensionless units, one
step of discrete time (dt = 1). All functions are vectorised: they accept arrays of any shape and
broadcast, so a batch of sigma points is evaluated in one call.

    v_t = v_{t-1} + F_g(x_{t-1}) + F_f(v_{t-1}) + F_a(u_t)
    x_t = x_{t-1} + v_t
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray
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


def gravity_force(x: NDArray[np.float64] | float) -> NDArray[np.float64]:
    """Horizontal gravitational force F_g(x) of the hilly landscape (paper eq. F_g).

    ``-0.05 (2x + 1)`` for ``x < 0``; ``-0.05 [(1+5x^2)^-1/2 + x^2 (1+5x^2)^-3/2 + x^4/16]`` else.
    """
    x = np.asarray(x, dtype=np.float64)
    q = 1.0 + 5.0 * x * x
    right = -0.05 * (q**-0.5 + x * x * q**-1.5 + x**4 / 16.0)
    return np.where(x < 0.0, -0.05 * (2.0 * x + 1.0), right)


def friction_force(
    v: NDArray[np.float64] | float, coefficient: float = FRICTION
) -> NDArray[np.float64]:
    """Friction force F_f(v) = -coefficient * v."""
    return -coefficient * np.asarray(v, dtype=np.float64)


def engine_force(
    u: NDArray[np.float64] | float, limit: float = ENGINE_FORCE_LIMIT
) -> NDArray[np.float64]:
    """Engine force F_a(u) = limit * tanh(u): bounded, saturating beyond |u| of about 3."""
    return limit * np.tanh(np.asarray(u, dtype=np.float64))


def velocity_increment(
    x: NDArray[np.float64],
    v: NDArray[np.float64],
    u: NDArray[np.float64],
    force_limit: float = ENGINE_FORCE_LIMIT,
) -> NDArray[np.float64]:
    """F_g(x) + F_f(v) + F_a(u): the change of velocity in one step."""
    return gravity_force(x) + friction_force(v) + engine_force(u, force_limit)


def transition(
    s: ArrayLike, u: ArrayLike, force_limit: float = ENGINE_FORCE_LIMIT
) -> NDArray[np.float64]:
    """The paper's g(s_{t-1}, u_t): the next state, shape ``(..., 2)``.

    Args:
        s: previous states, shape ``(..., 2)`` (position, velocity).
        u: controls, shape ``(..., 1)`` or ``(...)``.
        force_limit: F_lim of the engine (the paper's 0.04).
    """
    s = np.asarray(s, dtype=np.float64)
    u = np.asarray(u, dtype=np.float64)
    if u.ndim == s.ndim:
        u = u[..., 0]
    x, v = s[..., 0], s[..., 1]
    v_next = v + velocity_increment(x, v, u, force_limit)
    return np.stack([x + v_next, v_next], axis=-1)


def height(x: NDArray[np.float64] | float) -> NDArray[np.float64]:
    """Height of the landscape whose slope gives the gravity force: dh/dx = -F_g(x) (for drawing).

    ``0.05 (x^2 + x)`` for ``x < 0``; for ``x >= 0`` the closed form with Gauss hypergeometric
    functions ``0.05 [x 2F1(1/2,1/2;3/2;-5x^2) + x^3 2F1(3/2,3/2;5/2;-5x^2)/3 + x^5/80]``.
    """
    x = np.asarray(x, dtype=np.float64)
    xx = -5.0 * x * x
    right = 0.05 * (
        x * hyp2f1(0.5, 0.5, 1.5, xx) + x**3 * hyp2f1(1.5, 1.5, 2.5, xx) / 3.0 + x**5 / 80.0
    )
    return np.where(x < 0.0, 0.05 * (x * x + x), right)
