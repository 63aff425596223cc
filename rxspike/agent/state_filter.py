"""The state update of the paper's Algorithm 1: ``p(s_t | y_1:t)`` by message passing.

One reactive time slice (its Fig. "FFG of one time step"), built once by
:class:`~rxspike.models.slices.OneSlice`: the previous belief and the executed control enter as
priors (the control as a point mass), the observation as data; the posterior is the marginal of
the new state edge. Every step is one wave, which also gives the step's free energy (the
surprise of the observation under the model).
"""

from __future__ import annotations

import numpy as np

from rxspike.agent.model import StateSpaceModel
from rxspike.approx.base import Approximation
from rxspike.errors import GraphError
from rxspike.gaussian import Gaussian
from rxspike.models.slices import OneSlice

__all__ = ["StateFilter"]


class StateFilter(OneSlice):
    """Bayesian filter of the agent's state through its own (possibly spiking) transition.

    Args:
        model: The generative model.
        method: Approximation of the nonlinear nodes.
        errors: The graph's error policy (``"terminate"`` or ``"rollback"``: a failed update
            raises its WaveError and the slice stays usable).

    Attributes:
        free_energy: The Bethe free energy (nats) of the last update's wave (None if undefined,
            see ``free_energy_error``): for the model's slice, an approximation (sigma points) of
            ``-log p(y_t | y_1:t-1, u_t)``.
    """

    def __init__(
        self, model: StateSpaceModel, method: Approximation, errors: str = "terminate"
    ) -> None:
        self.model = model
        # every update brings a new prior, action and observation, so nothing is suppressed:
        # a posterior equal to the previous one (a parked car, a filter at its fixed point) is
        # still emitted and returned
        super().__init__(
            model.transition,
            model.transition_noise,
            model.observation,
            model.observation_noise,
            model.state_dim,
            control_dim=model.control_dim,
            method=method,
            state="s",
            free_energy=True,
            errors=errors,
        )

    def update(
        self, belief: Gaussian, action: np.ndarray, observation: np.ndarray | None
    ) -> Gaussian:
        """One step: predict ``belief`` through the transition under ``action`` (shape
        ``(du,)``), then condition on ``observation`` (``(dy,)``; ``None``: missing, predict
        only). Returns the posterior ``p(s_t | y_1:t)``.

        A rule that failed in the graph is raised here (a RuleError naming the node)."""
        action = np.atleast_1d(np.asarray(action, dtype=np.float64))
        if action.shape != (self.model.control_dim,) or not np.isfinite(action).all():
            raise GraphError(
                f"StateFilter: action must be finite with shape ({self.model.control_dim},), "
                f"got {action!r}"
            )
        return self.step(belief, observation, Gaussian.point(action))
