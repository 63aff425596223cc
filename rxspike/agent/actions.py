"""Action rules: how the agent turns its control posterior ``q(u_{t+1})`` into an action."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from rxspike.errors import GraphError
from rxspike.gaussian import Gaussian

__all__ = ["ActionRule", "ExpectedEffect", "posterior_mean"]

ActionRule = Callable[[Gaussian], np.ndarray]
"""``rule(q_u) -> action`` with shape ``(du,)``."""


def posterior_mean(q_u: Gaussian) -> np.ndarray:
    """The paper's rule: execute the posterior mean of the first future control."""
    return np.array(q_u.mean, dtype=float)


class ExpectedEffect:
    """Execute the control whose effect equals the expected effect under ``q(u)``.

    For the Mountain Car, ``effect = F_a = F_lim tanh(u)``: the agent applies the expected engine
    force ``E_q[F_a(u)]`` (``u = atanh(E/F_lim)``), which, unlike the mean rule, can hold the car
    near the goal when the posterior is uncertain about the sign of the control. The expectation
    uses Gauss-Hermite quadrature with ``n_points`` nodes per control dimension (controls of
    dimension 1 only; the effect is applied componentwise).

    Args:
        effect: ``effect(u) -> force`` on arrays, componentwise and monotone.
        inverse: ``inverse(force) -> u``; must accept the boundary values of ``effect``'s range
            (clip inside it).
        n_points: Quadrature nodes (odd, so the mean itself is one of them).
    """

    def __init__(
        self,
        effect: Callable[[np.ndarray], np.ndarray],
        inverse: Callable[[np.ndarray], np.ndarray],
        n_points: int = 41,
    ) -> None:
        self.effect = effect
        self.inverse = inverse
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

    def __call__(self, q_u: Gaussian) -> np.ndarray:
        return np.asarray(self.inverse(self.expected_effect(q_u)), dtype=float)
