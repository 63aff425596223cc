"""The planning graph: the paper's extended generative model over a horizon of T future steps.

Built once; every planning step pushes the current state belief and the goal priors of the
schedule in one wave (``graph.batch()``), and the engine recomputes exactly the messages that
changed: a forward sweep of state messages through the T transition nodes and a backward sweep
from the goals to the controls. The control posteriors are the marginals of the control edges.

Per horizon step ``k = 1..T`` (names ``k`` in the graph)::

    u_k (Prior N(0, 1e12)) ─┐
    s_{k-1} ───────────────[g]── s_k.f ──[N(·, Q)]── s_k ──[=]── s_k.next ──> slice k+1
                                                             └── s_k.obs ──[N(C·, R)]── y_k ──[goal]
"""

from __future__ import annotations

from collections.abc import Callable

from rxspike.agent.model import GoalSchedule, StateSpaceModel
from rxspike.agent.slices import add_observation, add_transition
from rxspike.approx.base import Approximation
from rxspike.engine import Equality, Evidence, FactorGraph, Prior
from rxspike.engine.nonlinear_node import Nonlinear
from rxspike.engine.stream import Stream
from rxspike.errors import GraphError
from rxspike.gaussian import Gaussian

__all__ = ["PlanningGraph"]


class PlanningGraph:
    """The extended model of the paper (its Fig. "FFG of the extended model"), as a factor graph.

    Args:
        model: The agent's generative model.
        goal: The goal schedule.
        horizon: ``T`` (>= 1).
        control_prior: ``p(u_k)``, the same for every step (default ``N(0, 1e12 I)``).
        method: The approximation of the transition (and a nonlinear observation) nodes.
    """

    def __init__(
        self,
        model: StateSpaceModel,
        goal: GoalSchedule,
        horizon: int,
        control_prior: Gaussian,
        method: Approximation,
    ) -> None:
        if int(horizon) < 1:
            raise GraphError(f"PlanningGraph: horizon must be >= 1, got {horizon!r}")
        if control_prior.dim != model.control_dim:
            raise GraphError(
                f"PlanningGraph: control prior has dimension {control_prior.dim}, controls "
                f"have dimension {model.control_dim}"
            )
        self.model = model
        self.set_goal(goal)
        self.horizon = int(horizon)
        self.graph = FactorGraph()
        g = self.graph
        state = g.edge("s0", model.state_dim)
        self.state_prior = g.add(Prior("s0.prior", state))
        self.transitions: list[Nonlinear] = []
        self.goals: list[Evidence] = []
        self._controls: list[Stream[Gaussian]] = []
        self._states: list[Stream[Gaussian]] = []
        self.latest_controls: list[Gaussian | None] = [None] * self.horizon
        self.latest_states: list[Gaussian | None] = [None] * self.horizon
        for k in range(1, self.horizon + 1):
            control = g.edge(f"u{k}", model.control_dim)
            g.add(Prior(f"u{k}.prior", control, control_prior))
            s_k, node = add_transition(g, f"s{k}", state, control, model, method)
            self.transitions.append(node)
            following = g.edge(f"s{k}.next", model.state_dim)
            to_obs = g.edge(f"s{k}.obs", model.state_dim)
            g.add(Equality(f"s{k}.eq", [s_k], [following, to_obs]))
            y_k = add_observation(g, f"y{k}", to_obs, model, method)
            self.goals.append(g.add(Evidence(f"y{k}.goal", y_k)))
            self._controls.append(control.marginal)
            self._states.append(s_k.marginal)
            state = following
        self.error: Exception | None = None
        for k, stream in enumerate(self._controls):
            stream.subscribe(self._setter(self.latest_controls, k), self._failed)
        for k, stream in enumerate(self._states):
            stream.subscribe(self._setter(self.latest_states, k), self._failed)

    def set_goal(self, goal: GoalSchedule) -> None:
        """Plan towards ``goal`` from the next :meth:`plan` on (the graph is unchanged)."""
        if goal.mean.size != self.model.observation_dim:
            raise GraphError(
                f"PlanningGraph: goal mean has {goal.mean.size} entries, observations have "
                f"dimension {self.model.observation_dim}"
            )
        self.goal = goal

    @staticmethod
    def _setter(target: list[Gaussian | None], k: int) -> Callable[[Gaussian], None]:
        def set_value(message: Gaussian) -> None:
            target[k] = message

        return set_value

    def _failed(self, error: Exception) -> None:
        if self.error is None:
            self.error = error

    @property
    def evaluations(self) -> int:
        """Total number of (batched) evaluations of the transition function so far."""
        return sum(node.evaluations for node in self.transitions)

    def plan(self, belief: Gaussian, t: int) -> list[Gaussian]:
        """Plan from the state belief ``p(s_t | y_1:t)`` at time ``t``.

        Returns the control posteriors ``q(u_{t+1}), ..., q(u_{t+T})`` (one wave of the graph).
        A rule that failed in the graph (it reached the marginal streams through ``on_error``)
        is raised here, a :class:`~rxspike.errors.RuleError` naming the node; the graph is then
        unusable (its streams have terminated) and the agent must be rebuilt.
        """
        variances = self.goal.variances(t, self.horizon)
        with self.graph.batch():
            self.state_prior.push(belief)
            for node, variance in zip(self.goals, variances, strict=True):
                node.push(self.goal.message(float(variance)))
        if self.error is not None:
            raise self.error
        missing = [k + 1 for k, q in enumerate(self.latest_controls) if q is None]
        if missing:
            raise GraphError(f"PlanningGraph: no control posterior for steps {missing}")
        return list(self.latest_controls)  # type: ignore[arg-type]

    def predicted_states(self) -> list[Gaussian]:
        """The planned state marginals ``q(s_{t+1}), ..., q(s_{t+T})`` of the last plan."""
        return [q for q in self.latest_states if q is not None]

    def dispose(self) -> None:
        """Release the graph's subscriptions."""
        self.graph.dispose()
