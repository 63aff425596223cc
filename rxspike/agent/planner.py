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

from rxspike.agent.model import GoalSchedule, StateSpaceModel
from rxspike.approx.base import Approximation
from rxspike.engine import Equality, Evidence, FactorGraph, Prior
from rxspike.engine.latest import Latest
from rxspike.engine.nonlinear_node import Nonlinear
from rxspike.engine.stream import Stream
from rxspike.errors import GraphError, WaveError
from rxspike.gaussian import Gaussian
from rxspike.models.slices import add_observation, add_transition

__all__ = ["PlanningGraph"]


class PlanningGraph:
    """The extended model of the paper (its Fig. "FFG of the extended model"), as a factor graph.

    Args:
        model: The agent's generative model.
        goal: The goal schedule.
        horizon: ``T`` (>= 1).
        control_prior: ``p(u_k)``, the same for every step (default ``N(0, 1e12 I)``).
        method: The approximation of the transition (and a nonlinear observation) nodes.
        errors: The graph's error policy (see :class:`~rxspike.engine.FactorGraph`): under
            ``"rollback"`` a failed planning wave raises its :class:`~rxspike.errors.WaveError`
            from :meth:`plan` and the graph stays usable.
    """

    def __init__(
        self,
        model: StateSpaceModel,
        goal: GoalSchedule,
        horizon: int,
        control_prior: Gaussian,
        method: Approximation,
        errors: str = "terminate",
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
        self.graph = FactorGraph(errors=errors)
        g = self.graph
        self._wave_errors: list[Exception] = []
        g.errors.subscribe(self._wave_errors.append)
        state = g.edge("s0", model.state_dim)
        self.state_prior = g.add(Prior("s0.prior", state))
        self.transitions: list[Nonlinear] = []
        self.goals: list[Evidence] = []
        controls: list[Stream[Gaussian]] = []
        states: list[Stream[Gaussian]] = []
        for k in range(1, self.horizon + 1):
            control = g.edge(f"u{k}", model.control_dim)
            g.add(Prior(f"u{k}.prior", control, control_prior))
            s_k, node = add_transition(
                g, f"s{k}", state, control, model.transition, model.transition_noise, method
            )
            assert isinstance(node, Nonlinear)  # StateSpaceModel.transition is a callable
            self.transitions.append(node)
            following = g.edge(f"s{k}.next", model.state_dim)
            to_obs = g.edge(f"s{k}.obs", model.state_dim)
            g.add(Equality(f"s{k}.eq", [s_k], [following, to_obs]))
            y_k = add_observation(
                g, f"y{k}", to_obs, model.observation, model.observation_noise, method
            )
            self.goals.append(g.add(Evidence(f"y{k}.goal", y_k)))
            controls.append(control.marginal)
            states.append(s_k.marginal)
            state = following
        self._controls: list[Latest[Gaussian]] = [
            Latest(q, f"q(u{k + 1})") for k, q in enumerate(controls)
        ]
        self._states: list[Latest[Gaussian]] = [
            Latest(q, f"q(s{k + 1})") for k, q in enumerate(states)
        ]

    @property
    def error(self) -> Exception | None:
        """The first error that reached a control or state marginal (the graph is unusable)."""
        for latest in (*self._controls, *self._states):
            if latest.error is not None:
                return latest.error
        return None

    def set_goal(self, goal: GoalSchedule) -> None:
        """Plan towards ``goal`` from the next :meth:`plan` on (the graph is unchanged)."""
        if goal.mean.size != self.model.observation_dim:
            raise GraphError(
                f"PlanningGraph: goal mean has {goal.mean.size} entries, observations have "
                f"dimension {self.model.observation_dim}"
            )
        self.goal = goal

    @property
    def evaluations(self) -> int:
        """Total number of (batched) evaluations of the transition function so far."""
        return sum(node.evaluations for node in self.transitions)

    def plan(self, belief: Gaussian, t: int) -> list[Gaussian]:
        """Plan from the state belief ``p(s_t | y_1:t)`` at time ``t``.

        Returns the control posteriors ``q(u_{t+1}), ..., q(u_{t+T})`` (one wave of the graph).
        A rule that failed in the graph is raised here, a :class:`~rxspike.errors.RuleError`
        naming the node. Under the ``"terminate"`` policy (it reached the marginal streams
        through ``on_error``) the graph is then unusable and the agent must be rebuilt; under
        ``"rollback"`` it is the wave's :class:`~rxspike.errors.WaveError`, and the graph keeps
        the previous plan's messages.
        """
        variances = self.goal.variances(t, self.horizon)
        self._wave_errors.clear()
        with self.graph.batch():
            self.state_prior.push(belief)
            for node, variance in zip(self.goals, variances, strict=True):
                node.push(self.goal.message(float(variance)))
        for failed in self._wave_errors:
            if isinstance(failed, WaveError):
                raise failed
        error = self.error
        if error is not None:
            raise error
        missing = [k + 1 for k, q in enumerate(self._controls) if q.value is None]
        if missing:
            raise GraphError(f"PlanningGraph: no control posterior for steps {missing}")
        return [q.get() for q in self._controls]

    def predicted_states(self) -> list[Gaussian]:
        """The planned state marginals ``q(s_{t+1}), ..., q(s_{t+T})`` of the last plan."""
        return [q.value for q in self._states if q.value is not None]

    def dispose(self) -> None:
        """Release the graph's subscriptions."""
        self.graph.dispose()
