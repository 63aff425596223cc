"""The receding-horizon active-inference agent of the paper's Algorithm 1.

Each step: execute the action, observe, update ``p(s_t | y_1:t)`` by message passing in the
one-slice state model (:class:`~rxspike.agent.state_filter.StateFilter`), plan
``p(u_{t+1:t+T} | y_1:t)`` by message passing in the extended model
(:class:`~rxspike.agent.planner.PlanningGraph`), slide. Both graphs are built once.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from rxspike.agent.actions import ActionRule, posterior_mean
from rxspike.agent.model import GoalSchedule, StateSpaceModel
from rxspike.agent.planner import PlanningGraph
from rxspike.agent.state_filter import StateFilter
from rxspike.approx import Unscented
from rxspike.approx.base import Approximation
from rxspike.errors import GraphError
from rxspike.gaussian import Gaussian

__all__ = ["ActiveInferenceAgent"]


class ActiveInferenceAgent:
    """Plans by message passing on the paper's extended generative model.

    Every modelling choice is a parameter, with the paper's values as defaults where it
    gives them (the paper's Mountain Car configuration is
    :func:`rxspike.mountain_car.mountain_car_agent`).

    Args:
        model: The generative model (transition, noises, observation).
        goal: The preference prior schedule over future observations.
        initial_belief: ``p(s_0)``; the paper uses ``N((-0.5, 0), 1e-12 I)``. ``None``: a
            belief from the first observation, ``N(y_0, R)`` (needs ``C = I``).
        horizon: Planning horizon ``T``.
        control_prior: ``p(u_k)``; default ``N(0, 1e12 I)`` (the paper).
        method: Approximation of the nonlinear nodes; default ``Unscented(alpha=1)``.
        action_rule: ``q(u_{t+1}) -> action``; default the posterior mean (the paper).
        name: Recorded in results.
    """

    def __init__(
        self,
        model: StateSpaceModel,
        goal: GoalSchedule,
        initial_belief: Gaussian | None = None,
        horizon: int = 20,
        control_prior: Gaussian | None = None,
        method: Approximation | None = None,
        action_rule: ActionRule = posterior_mean,
        name: str = "active-inference",
    ) -> None:
        du = model.control_dim
        if control_prior is None:
            control_prior = Gaussian(np.zeros(du), 1e12 * np.eye(du))
        if method is None:
            method = Unscented()
        if initial_belief is not None and initial_belief.dim != model.state_dim:
            raise GraphError(
                f"ActiveInferenceAgent: initial belief has dimension {initial_belief.dim}, "
                f"states have dimension {model.state_dim}"
            )
        self.name = name
        self.model = model
        self.goal = goal
        self.horizon = int(horizon)
        self.initial_belief = initial_belief
        self.action_rule: Callable[[Gaussian], np.ndarray] = action_rule
        self.method = method
        self.planner = PlanningGraph(model, goal, self.horizon, control_prior, method)
        self.filter = StateFilter(model, method)
        self.t = 0
        self.belief: Gaussian | None = initial_belief
        self.controls: list[Gaussian] = []
        self.tracer: object | None = None

    def reset(self, observation: np.ndarray | None = None) -> None:
        """Start an episode at ``t = 0`` from ``initial_belief`` (or from ``observation``)."""
        self.t = 0
        self.controls = []
        if self.initial_belief is not None:
            self.belief = self.initial_belief
            return
        if observation is None:
            raise GraphError("ActiveInferenceAgent.reset: no initial belief and no observation")
        C = self.model.observation
        if callable(C) or not np.array_equal(C, np.eye(self.model.state_dim)):
            raise GraphError(
                "ActiveInferenceAgent.reset: without initial_belief the observation model must "
                "be the identity"
            )
        self.belief = Gaussian(np.asarray(observation, dtype=float), self.model.observation_noise)

    def plan(self) -> list[Gaussian]:
        """Control posteriors ``q(u_{t+1}), ..., q(u_{t+T})`` from the current belief."""
        if self.belief is None:
            raise GraphError("ActiveInferenceAgent: call reset() before planning")
        if self.tracer is not None:
            self.tracer.step = self.t
        self.controls = self.planner.plan(self.belief, self.t)
        return self.controls

    def act(self) -> np.ndarray:
        """Plan and return the action for the next step, shape ``(du,)``."""
        action = np.atleast_1d(np.asarray(self.action_rule(self.plan()[0]), dtype=float))
        if action.shape != (self.model.control_dim,) or not np.isfinite(action).all():
            raise GraphError(f"ActiveInferenceAgent: action rule returned {action!r}")
        return action

    def observe(self, action: np.ndarray | float, observation: np.ndarray | None) -> None:
        """Update the belief with the executed ``action`` and the new ``observation``; slide."""
        if self.belief is None:
            raise GraphError("ActiveInferenceAgent: call reset() before observe()")
        self.belief = self.filter.update(self.belief, np.atleast_1d(action), observation)
        self.t += 1

    def set_tracer(self, tracer: object | None) -> None:
        """Record every message of both graphs and every spike of a spiking transition into
        ``tracer`` (a :class:`rxspike.tracing.Tracer`; None: stop). Events are stamped with
        the agent's step ``t``."""
        self.tracer = tracer
        for target in (self.planner.graph, self.filter.graph, self.model.transition):
            setter = getattr(target, "set_tracer", None)
            if callable(setter):
                setter(tracer)

    def planned_positions(self) -> np.ndarray | None:
        """Means of the first state component over the last plan (for drawing), or None."""
        states = self.planner.predicted_states()
        if not states:
            return None
        return np.array([q.mean[0] for q in states])

    @property
    def evaluations(self) -> int:
        """Batched evaluations of the transition function (planning and filtering)."""
        return self.planner.evaluations + self.filter.transition.evaluations

    @property
    def clipped(self) -> dict[str, int]:
        """Inputs clipped to a population's domain, per population, summed over every
        evaluation of a spiking transition (planning and filtering); empty for an analytic g."""
        total: dict[str, int] = {}
        for node in [*self.planner.transitions, self.filter.transition]:
            for name, count in getattr(node, "clipped", {}).items():
                total[name] = total.get(name, 0) + int(count)
        return total

    def dispose(self) -> None:
        """Release both graphs."""
        self.planner.dispose()
        self.filter.dispose()
