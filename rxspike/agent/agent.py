"""The receding-horizon active-inference agent of the paper's Algorithm 1.

Each step: plan ``p(u_{t+1:t+T} | y_1:t)`` by message passing in the extended model
(:class:`~rxspike.agent.planner.PlanningGraph`) and act; observe, and update ``p(s_t | y_1:t)``
by message passing in the one-slice state model
(:class:`~rxspike.agent.state_filter.StateFilter`) with the control the agent executed; slide.
Both graphs are built once, and serve every episode::

    obs, info = env.reset(seed=0)
    agent.reset(obs)                      # or agent.reset(obs, belief=...) for a new p(s_0)
    for t in range(steps):
        action = agent.act()              # the env's action; the agent keeps its control u
        obs, reward, terminated, truncated, info = env.step(action)
        agent.observe(obs)
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import asdict, dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from rxspike.agent.actions import Action, ActionRule, posterior_mean
from rxspike.agent.model import GoalSchedule, StateSpaceModel
from rxspike.agent.planner import PlanningGraph
from rxspike.agent.state_filter import StateFilter
from rxspike.approx import Unscented
from rxspike.approx.base import Approximation
from rxspike.engine.nonlinear_node import Nonlinear
from rxspike.errors import GraphError, MessageError, RuleError
from rxspike.gaussian import Gaussian

if TYPE_CHECKING:
    from rxspike.tracing.tracer import Tracer

__all__ = ["ERROR_POLICIES", "ActiveInferenceAgent", "StepFault"]

ERROR_POLICIES = ("terminate", "fallback")
"""The values of :class:`ActiveInferenceAgent`'s ``errors`` (what a failed step does)."""


@dataclass(frozen=True)
class StepFault:
    """A failed planning or filtering step that the agent survived (``errors="fallback"``).

    Attributes:
        step: The agent's step ``t`` when it failed (the ``act()`` before the ``t + 1``-th
            observation, or the ``observe()`` of the ``t + 1``-th).
        phase: ``"plan"`` (an :meth:`ActiveInferenceAgent.act`) or ``"filter"`` (an
            :meth:`ActiveInferenceAgent.observe`).
        error: The error, as ``"Type: message"``.
        fallback: What the agent did instead: ``"plan k"`` (the ``k``-th control of its last
            plan, ``k >= 1``), ``"safe control"``, or ``"belief kept"`` (the update skipped).
    """

    step: int
    phase: str
    error: str
    fallback: str

    def to_dict(self) -> dict[str, Any]:
        """The JSON record of the fault."""
        return asdict(self)


class ActiveInferenceAgent:
    """Plans by message passing on the paper's extended generative model.

    Every modelling choice is a parameter, with the paper's values as defaults where it
    gives them. The agent is a :class:`~rxspike.agent.runner.Controller`: ``act()`` returns the
    environment's action and ``observe(observation)`` takes what followed it.

    Args:
        model: The generative model (transition, noises, observation).
        goal: The preference prior schedule over future observations.
        initial_belief: ``p(s_0)``; the paper uses ``N((-0.5, 0), 1e-12 I)``. A callable
            ``initial_belief(y_0) -> Gaussian`` makes it from each episode's first observation
            (e.g. an angle from its cosine and sine). ``None``: ``N(y_0, R)`` (needs ``C = I``).
        horizon: Planning horizon ``T``.
        control_prior: ``p(u_k)``; default ``N(0, 1e12 I)`` (the paper).
        method: Approximation of the nonlinear nodes; default ``Unscented(alpha=1)``.
        action_rule: ``q(u_{t+1}) -> Action`` (env action and model control, see
            :mod:`rxspike.agent.actions`); default the posterior mean, for an env that takes
            the model's control itself (the paper).
        name: Recorded in results.
        errors: What a failed step does. ``"terminate"`` (default): the error is raised from
            :meth:`act` or :meth:`observe` (a RuleError naming the node) and the agent must be
            rebuilt. ``"fallback"``: both graphs roll the failed wave back
            (:class:`~rxspike.engine.FactorGraph`), the failure is recorded in :attr:`faults`,
            and the agent goes on: a failed plan acts with the next control of its last plan
            (the one for this step), or with ``safe_control`` when that plan is used up or
            there is none; a failed update keeps the belief (the step's prediction and update
            are skipped, as the filters' ``"skip"`` policy does).
        safe_control: The model's control a failed plan falls back on (shape ``(du,)``;
            default zeros), turned into an action by ``action_rule`` as a point mass.

    Attributes:
        faults: The :class:`StepFault` of every failed step of the current episode.
    """

    def __init__(
        self,
        model: StateSpaceModel,
        goal: GoalSchedule,
        initial_belief: Gaussian | Callable[[np.ndarray], Gaussian] | None = None,
        horizon: int = 20,
        control_prior: Gaussian | None = None,
        method: Approximation | None = None,
        action_rule: ActionRule = posterior_mean,
        name: str = "active-inference",
        errors: str = "terminate",
        safe_control: np.ndarray | None = None,
    ) -> None:
        du = model.control_dim
        if errors not in ERROR_POLICIES:
            raise GraphError(f"ActiveInferenceAgent: errors must be one of {ERROR_POLICIES}")
        safe = np.zeros(du) if safe_control is None else np.atleast_1d(safe_control)
        if safe.shape != (du,) or not np.isfinite(safe).all():
            raise GraphError(
                f"ActiveInferenceAgent: safe_control must be finite with shape ({du},), got "
                f"{safe_control!r}"
            )
        self.errors = errors
        self.safe_control = safe.astype(float)
        self.faults: list[StepFault] = []
        self._plan_step = 0  # the step t of the last successful plan (self.controls)
        if control_prior is None:
            control_prior = Gaussian(np.zeros(du), 1e12 * np.eye(du))
        if method is None:
            method = Unscented()
        self.name = name
        self.model = model
        if isinstance(initial_belief, Gaussian):
            self._check_belief(initial_belief, "initial belief")
        self.horizon = int(horizon)
        self.initial_belief = initial_belief
        self.action_rule: ActionRule = action_rule
        self.control_prior = control_prior
        self.method = method
        policy = "rollback" if errors == "fallback" else "terminate"
        self.planner = PlanningGraph(model, goal, self.horizon, control_prior, method, policy)
        self.filter = StateFilter(model, method, policy)
        self.t = 0
        self.belief = initial_belief if isinstance(initial_belief, Gaussian) else None
        self.controls: list[Gaussian] = []
        self.control: np.ndarray | None = None
        self.tracer: Tracer | None = None
        self.transition_record: dict[str, Any] | None = None
        """What the transition is (an application's ``{"kind", "form", "seed"}``), for
        episode records; None: not said."""

    @property
    def goal(self) -> GoalSchedule:
        """The goal schedule the agent plans towards (see :meth:`set_goal`)."""
        return self.planner.goal

    def set_goal(self, goal: GoalSchedule) -> None:
        """Plan towards ``goal`` (a new target, deadline, margin or variances) from the next
        :meth:`act` on; the graphs are not rebuilt. Typically called between episodes, e.g.
        ``agent.set_goal(dataclasses.replace(agent.goal, deadline=30))``.

        Raises:
            GraphError: the goal's mean does not have the observations' dimension.
        """
        self.planner.set_goal(goal)

    def reset(
        self, observation: np.ndarray | None = None, belief: Gaussian | None = None
    ) -> None:
        """Start an episode at ``t = 0``; the graphs are reused.

        The initial belief ``p(s_0)`` is ``belief`` if given (for this episode only), else
        ``initial_belief`` (or ``initial_belief(observation)`` if it is a callable), else
        ``N(observation, R)`` (which needs the identity observation model).

        Raises:
            GraphError: ``belief`` has the wrong dimension, or there is no belief to start from.
        """
        self.t = 0
        self.controls = []
        self.control = None
        self.faults = []
        if belief is None and callable(self.initial_belief):
            if observation is None:
                raise GraphError("ActiveInferenceAgent.reset: initial_belief needs an observation")
            belief = self.initial_belief(np.asarray(observation, dtype=np.float64))
        if belief is not None:
            self._check_belief(belief, "belief")
            self.belief = belief
            return
        if isinstance(self.initial_belief, Gaussian):  # (a callable one returned above)
            self.belief = self.initial_belief
            return
        if observation is None:
            raise GraphError("ActiveInferenceAgent.reset: no initial belief and no observation")
        C = self.model.observation
        if C is None or callable(C) or not np.array_equal(C, np.eye(self.model.state_dim)):
            raise GraphError(
                "ActiveInferenceAgent.reset: without initial_belief the observation model must "
                "be the identity"
            )
        self.belief = Gaussian(
            np.asarray(observation, dtype=np.float64), self.model.observation_noise
        )

    def _check_belief(self, belief: object, what: str) -> None:
        if not isinstance(belief, Gaussian) or belief.dim != self.model.state_dim:
            dim = belief.dim if isinstance(belief, Gaussian) else type(belief).__name__
            raise GraphError(
                f"ActiveInferenceAgent: the {what} must be a Gaussian of dimension "
                f"{self.model.state_dim} (the states'), got {dim}"
            )

    def plan(self) -> list[Gaussian]:
        """Control posteriors ``q(u_{t+1}), ..., q(u_{t+T})`` from the current belief."""
        if self.belief is None:
            raise GraphError("ActiveInferenceAgent: call reset() before planning")
        if self.tracer is not None:
            self.tracer.step = self.t
        self.controls = self.planner.plan(self.belief, self.t)
        return self.controls

    def act(self) -> np.ndarray:
        """Plan and return the environment's action for the next step.

        The model's control it amounts to is kept in :attr:`control`, for :meth:`observe`.

        Under ``errors="fallback"`` a failed plan (a RuleError or MessageError) is recorded in
        :attr:`faults` and the fallback control is used (see the class docstring).

        Raises:
            GraphError: the action rule returned a control of the wrong shape, or a
                non-finite action or control.
        """
        try:
            decided = self.action_rule(self.plan()[0])
            self._plan_step = self.t
        except (RuleError, MessageError) as exc:
            if self.errors != "fallback":
                raise
            decided = self._fallback(exc)
        if not isinstance(decided, Action):
            decided = Action(env=decided, control=decided)
        control = np.atleast_1d(np.asarray(decided.control, dtype=np.float64))
        action = np.asarray(decided.env, dtype=np.float64)
        if (
            control.shape != (self.model.control_dim,)
            or not np.isfinite(control).all()
            or not np.isfinite(action).all()
        ):
            raise GraphError(f"ActiveInferenceAgent: action rule returned {decided!r}")
        self.control = control
        return action

    def _fallback(self, exc: Exception) -> Action | Any:
        """The decision of a failed plan: the next control of the last plan, else the safe
        control (recorded in :attr:`faults`)."""
        ahead = self.t - self._plan_step
        if self.controls and 0 < ahead < len(self.controls):
            fallback, q = f"plan {ahead}", self.controls[ahead]
        else:
            fallback, q = "safe control", Gaussian.point(self.safe_control)
        self.faults.append(StepFault(self.t, "plan", f"{type(exc).__name__}: {exc}", fallback))
        return self.action_rule(q)

    def observe(self, observation: np.ndarray | None, control: np.ndarray | None = None) -> None:
        """Update the belief with the new ``observation`` (None: missing, predict only); slide.

        Args:
            observation: What followed the last action, shape ``(dy,)``.
            control: The model's control that was executed; default the one of the last
                :meth:`act` (pass it when something else was executed).

        Raises:
            GraphError: no :meth:`reset` yet, or no control (no :meth:`act` and none given).
        """
        if self.belief is None:
            raise GraphError("ActiveInferenceAgent: call reset() before observe()")
        executed = self.control if control is None else np.atleast_1d(control)
        if executed is None:
            raise GraphError("ActiveInferenceAgent.observe: no control: call act() first")
        try:
            self.belief = self.filter.update(self.belief, executed, observation)
        except (RuleError, MessageError) as exc:
            if self.errors != "fallback":
                raise
            self.faults.append(
                StepFault(self.t, "filter", f"{type(exc).__name__}: {exc}", "belief kept")
            )
        self.control = None
        self.t += 1

    def set_tracer(self, tracer: Tracer | None) -> None:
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
    def free_energy(self) -> float | None:
        """The state filter's free energy of the last :meth:`observe` (nats): the surprise of
        the observation under the agent's model, ``~ -log p(y_t | y_1:t-1, u_t)`` (sigma points:
        an approximation); None before the first step or where undefined."""
        return self.filter.free_energy

    @property
    def evaluations(self) -> int:
        """Batched evaluations of the transition function (planning and filtering)."""
        transition = self.filter.transition
        assert isinstance(transition, Nonlinear)  # StateSpaceModel.transition is a callable
        return self.planner.evaluations + transition.evaluations

    @property
    def clipped(self) -> dict[str, int]:
        """Inputs clipped to a population's domain, per population, summed over every
        evaluation of a spiking transition (planning and filtering); empty for an analytic g."""
        total: dict[str, int] = {}
        for node in [*self.planner.transitions, self.filter.transition]:
            for name, count in getattr(node, "clipped", {}).items():
                total[name] = total.get(name, 0) + int(count)
        return total

    @property
    def operations(self) -> object | None:
        """Operation counts (:class:`~rxspike.spiking.counts.OperationCounts`) summed over
        every evaluation of a spiking transition (planning and filtering); None for an
        analytic g."""
        counts = [
            node.operations
            for node in [*self.planner.transitions, self.filter.transition]
            if hasattr(node, "operations")
        ]
        return sum(counts[1:], counts[0]) if counts else None

    def dispose(self) -> None:
        """Release both graphs."""
        self.planner.dispose()
        self.filter.dispose()
