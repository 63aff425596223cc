"""Action rules: how the agent turns its control posterior ``q(u_{t+1})`` into an action.

A rule returns an :class:`Action`: the environment's action (what ``env.step`` takes, in the
environment's units) and the control ``u`` of the agent's model that it amounts to (what the
agent's state filter is told was executed). A rule may instead return a plain array: then the
environment takes the model's control itself.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import NamedTuple

import numpy as np

from rxspike.errors import GraphError
from rxspike.gaussian import Gaussian

__all__ = ["Action", "ActionRule", "ExpectedEffect", "PosteriorMean", "posterior_mean"]


class Action(NamedTuple):
    """What an action rule decided.

    Attributes:
        env: The environment's action (``env.step`` takes it), any shape the env accepts.
        control: The model's control ``u`` it amounts to, shape ``(du,)``.
    """

    env: np.ndarray
    control: np.ndarray


ActionRule = Callable[[Gaussian], "Action | np.ndarray"]
"""``rule(q_u) -> Action`` (or a plain control array of shape ``(du,)`` that the env takes)."""


class PosteriorMean:
    """The paper's rule: execute the posterior mean ``m`` of the first future control.

    Args:
        effect: ``effect(u) -> env action`` on arrays (for example ``2 tanh(u)`` for a torque
            bounded by 2); None: the environment takes ``u`` itself.
    """

    def __init__(self, effect: Callable[[np.ndarray], np.ndarray] | None = None) -> None:
        self.effect = effect

    def __call__(self, q_u: Gaussian) -> Action:
        u = np.array(q_u.mean, dtype=np.float64)
        env = u if self.effect is None else np.asarray(self.effect(u), dtype=np.float64)
        return Action(env=env, control=u)


posterior_mean = PosteriorMean()
"""The paper's rule for an environment that takes the model's control ``u`` itself."""


class ExpectedEffect:
    """Execute the control whose effect equals the expected effect under ``q(u)``.

    For a bounded actuator ``effect(u) = F tanh(u)`` (an engine force, a motor torque) the agent
    applies ``E_q[effect(u)]`` rather than ``effect(E_q[u])``: when the
    posterior is uncertain about the sign of the control the expected effect is small, so the
    agent can hold a state the mean rule overshoots. The expectation uses Gauss-Hermite
    quadrature with ``n_points`` nodes (controls of dimension 1 only).

    Args:
        effect: ``effect(u)`` on arrays, componentwise and monotone (in the env's units).
        inverse: ``inverse(effect) -> u``; must accept the boundary values of ``effect``'s
            range (clip inside it).
        env_units: True: the environment's action is the expected effect itself (an env that
            takes a torque); False (default): the environment takes the control
            ``u = inverse(E_q[effect(u)])`` and applies ``effect`` itself.
        n_points: Quadrature nodes (odd, so the mean itself is one of them).
    """

    def __init__(
        self,
        effect: Callable[[np.ndarray], np.ndarray],
        inverse: Callable[[np.ndarray], np.ndarray],
        *,
        env_units: bool = False,
        n_points: int = 41,
    ) -> None:
        self.effect = effect
        self.inverse = inverse
        self.env_units = bool(env_units)
        nodes, weights = np.polynomial.hermite_e.hermegauss(int(n_points))
        self._nodes = nodes
        self._weights = weights / weights.sum()

    def expected_effect(self, q_u: Gaussian) -> np.ndarray:
        """``E_q[effect(u)]``, shape ``(1,)``."""
        if q_u.dim != 1:
            raise GraphError(f"ExpectedEffect: controls of dimension 1 only, got {q_u.dim}")
        std = float(np.sqrt(max(q_u.cov[0, 0], 0.0)))
        values = self.effect(q_u.mean[0] + std * self._nodes)
        return np.array([float(self._weights @ values)])

    def __call__(self, q_u: Gaussian) -> Action:
        expected = self.expected_effect(q_u)
        u = np.asarray(self.inverse(expected), dtype=np.float64).reshape(1)
        return Action(env=expected if self.env_units else u, control=u)
