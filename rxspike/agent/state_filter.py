"""The state update of the paper's Algorithm 1: ``p(s_t | y_1:t)`` by message passing.

One reactive time slice (its Fig. "FFG of one time step"), built once: the previous belief and
the executed control enter as priors (the control as a point mass), the observation as data;
the posterior is the marginal of the new state edge. Every step is one wave.
"""

from __future__ import annotations

import numpy as np

from rxspike.agent.model import StateSpaceModel
from rxspike.agent.slices import add_observation, add_transition
from rxspike.approx.base import Approximation
from rxspike.engine import Data, FactorGraph, Prior
from rxspike.errors import GraphError
from rxspike.gaussian import Gaussian

__all__ = ["StateFilter"]


class StateFilter:
    """Bayesian filter of the agent's state through its own (possibly spiking) transition.

    Args:
        model: The generative model.
        method: Approximation of the nonlinear nodes.
    """

    def __init__(self, model: StateSpaceModel, method: Approximation) -> None:
        self.model = model
        # every update brings a new prior, action and observation, so nothing is suppressed:
        # a posterior equal to the previous one (a parked car, a filter at its fixed point) is
        # still emitted and returned
        self.graph = FactorGraph(suppress=False)
        g = self.graph
        previous = g.edge("s_prev", model.state_dim)
        control = g.edge("u", model.control_dim)
        self.prior = g.add(Prior("s_prev.prior", previous))
        self.control = g.add(Prior("u.executed", control))
        state, self.transition = add_transition(g, "s", previous, control, model, method)
        y = add_observation(g, "y", state, model, method)
        self.data = g.add(Data("y.data", y))
        self._posterior: Gaussian | None = None
        self.error: Exception | None = None
        state.marginal.subscribe(self._set, self._failed)

    def _set(self, message: Gaussian) -> None:
        self._posterior = message

    def _failed(self, error: Exception) -> None:
        if self.error is None:
            self.error = error

    def update(
        self, belief: Gaussian, action: np.ndarray, observation: np.ndarray | None
    ) -> Gaussian:
        """One step: predict ``belief`` through the transition under ``action`` (shape
        ``(du,)``), then condition on ``observation`` (``(dy,)``; ``None``: missing, predict
        only). Returns the posterior ``p(s_t | y_1:t)``.

        A rule that failed in the graph is raised here (a RuleError naming the node)."""
        action = np.atleast_1d(np.asarray(action, dtype=float))
        if action.shape != (self.model.control_dim,) or not np.isfinite(action).all():
            raise GraphError(
                f"StateFilter: action must be finite with shape ({self.model.control_dim},), "
                f"got {action!r}"
            )
        self._posterior = None
        with self.graph.batch():
            self.prior.push(belief)
            self.control.push(Gaussian.point(action))
            self.data.push(observation)
        if self.error is not None:
            raise self.error
        if self._posterior is None:
            raise GraphError("StateFilter: the wave produced no posterior")
        return self._posterior

    def dispose(self) -> None:
        """Release the graph's subscriptions."""
        self.graph.dispose()
