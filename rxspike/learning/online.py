"""Online error-driven decoder learning (PES-style) in a running agent.

After each observed transition ``(s_t, u_t, s_{t+1})`` the one-step prediction error of the
spiking function, ``e = f(s_t, u_t) - s_{t+1}`` (output space), is mapped to sum space,
``E = pinv(combine) e``, and every population that sees the point moves its decoders by the
PES rule (prescribed error sensitivity)::

    delta d_i = -(kappa / n) E a_i

with ``a_i`` the steady-state rate (Hz) of neuron ``i`` at the observed input, ``n`` the
population's size and ``kappa`` the learning rate (per transition, in 1/Hz^2: the decoded value
at the observed point moves by ``kappa * mean_i(a_i^2)`` times the error, per population).
Populations whose piece does not see the point have zero activity and do not change. In the
network form the weights ``w_ij = alpha_j e_j . d_i`` follow the decoders.

:class:`OnlineTransition` is the model's transition: the agent's graphs get their transition
nodes from it (:meth:`OnlineTransition.make_node`, spiking nodes that stream spikes and count
clipped inputs), and after each update every such node evaluates the new function
(:meth:`rxspike.spiking.SpikingNode.set_function`), so no graph is rebuilt.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

import numpy as np

from rxspike.learning.fit import activity_matrix, with_term_decoders
from rxspike.spiking import Evaluation, SpikingFunction, SpikingNode

if TYPE_CHECKING:
    from rxspike.agent import ActiveInferenceAgent

__all__ = ["DEFAULT_LEARNING_RATE", "OnlineLearningAgent", "OnlineTransition"]

DEFAULT_LEARNING_RATE = 1e-5
"""``kappa`` (1/Hz^2 per transition). For the paper's transition populations the summed correction
factor ``kappa * sum_p mean_i(a_i^2)`` is 0.4 to 1.15 over the valley (the rule diverges above 2,
i.e. from about ``kappa = 3e-5``)."""


class OnlineTransition:
    """A batched transition ``f(s, u)`` whose term decoders learn from each observed step.

    Args:
        function: the spiking function to start from (built or learned).
        learning_rate: ``kappa`` of the PES rule (see the module docstring); 0 only records.

    Attributes:
        function: the current :class:`~rxspike.spiking.SpikingFunction`.
        errors: one-step prediction errors ``f(s_t, u_t) - s_{t+1}`` (output space), one
            ``(m,)`` array per :meth:`update`, each made *before* that update.
    """

    batched = True

    def __init__(
        self, function: SpikingFunction, learning_rate: float = DEFAULT_LEARNING_RATE
    ) -> None:
        if not (np.isfinite(learning_rate) and learning_rate >= 0):
            raise ValueError(
                f"OnlineTransition: learning_rate must be >= 0 and finite, got {learning_rate!r}"
            )
        self.function = function
        self.learning_rate = float(learning_rate)
        self.errors: list[np.ndarray] = []
        self._matrices = [p.ensemble.decoders.matrix.copy() for ps in function.pieces for p in ps]
        self._sizes = [p.ensemble.n_neurons for ps in function.pieces for p in ps]
        self._to_sum = np.linalg.pinv(function.combine)
        self._nodes: list[SpikingNode] = []
        self.name = function.name

    def __call__(self, *inputs: np.ndarray) -> np.ndarray:
        """Batched evaluation by the current function (see ``SpikingFunction.__call__``)."""
        return self.function(*inputs)

    def evaluate(self, points: np.ndarray) -> Evaluation:
        """``SpikingFunction.evaluate`` of the current function."""
        return self.function.evaluate(points)

    @property
    def form(self) -> str:
        """The current function's realisation (``direct`` or ``network``)."""
        return self.function.form

    def make_node(
        self, name: str, inputs: Sequence[Any], out: Any, method: Any = None
    ) -> SpikingNode:
        """A spiking node evaluating this transition (kept in step with every update)."""
        node = SpikingNode(name, inputs, out, self.function, method)
        self._nodes.append(node)
        return node

    def rmse(self) -> np.ndarray:
        """RMSE ``(m,)`` of the recorded one-step prediction errors."""
        if not self.errors:
            return np.full(self.function.dim_out, np.nan)
        rmse: np.ndarray = np.sqrt(np.mean(np.square(self.errors), axis=0))
        return rmse

    def update(self, state: np.ndarray, control: np.ndarray, next_state: np.ndarray) -> np.ndarray:
        """Predict ``s_{t+1}`` from ``(s_t, u_t)``, record the error, apply the PES step.

        Returns the error ``(m,)`` made before the step.

        Raises:
            ValueError: non-finite values or sizes that do not match the function.
        """
        x = np.concatenate(
            [np.atleast_1d(np.asarray(state, float)), np.atleast_1d(np.asarray(control, float))]
        )[None, :]
        target = np.atleast_1d(np.asarray(next_state, dtype=np.float64))
        if x.shape[1] != self.function.dim_in or target.shape != (self.function.dim_out,):
            raise ValueError(
                f"OnlineTransition.update: state and control must stack to "
                f"{self.function.dim_in} values and next_state hold {self.function.dim_out}, got "
                f"{x.shape[1]} and {target.shape}"
            )
        if not (np.all(np.isfinite(x)) and np.all(np.isfinite(target))):
            raise ValueError(
                "OnlineTransition.update: state, control and next_state must be finite"
            )
        error: np.ndarray = self.function.evaluate(x).values[0] - target
        self.errors.append(error)
        if self.learning_rate > 0:
            big_e = self._to_sum @ error
            a, columns = activity_matrix(self.function, x)
            for i, cols in enumerate(columns):
                act = a[0, cols]
                if act.any():
                    step = self.learning_rate / self._sizes[i]
                    self._matrices[i] -= step * np.outer(act, big_e)
            self.function = with_term_decoders(self.function, self._matrices)
            for node in self._nodes:
                node.set_function(self.function)
        return error


class OnlineLearningAgent:
    """A controller that runs ``agent`` and feeds every observed transition to ``transition``
    (the :class:`OnlineTransition` of ``agent``'s model) before the agent's own update.

    The observation is taken as the state; the control is the model's control of the agent's
    last :meth:`act` (``agent.control``). A missing observation (None) teaches nothing. Other
    attributes are the agent's.
    """

    def __init__(self, agent: ActiveInferenceAgent, transition: OnlineTransition) -> None:
        self.agent = agent
        self.transition = transition
        self._last: np.ndarray | None = None

    def __getattr__(self, name: str) -> Any:
        return getattr(self.agent, name)

    def reset(self, observation: np.ndarray | None = None, belief: Any = None) -> None:
        """Start an episode at ``observation`` (see the agent's ``reset``)."""
        self._last = None if observation is None else np.asarray(observation, dtype=np.float64)
        self.agent.reset(observation, belief)

    def act(self) -> np.ndarray:
        """The agent's action (in the environment's units)."""
        return self.agent.act()

    def observe(self, observation: np.ndarray | None, control: np.ndarray | None = None) -> None:
        """Learn from ``(previous observation, executed control, observation)``, then let the
        agent infer and replan (``control`` as in the agent's ``observe``)."""
        executed = self.agent.control if control is None else control
        if self._last is not None and observation is not None and executed is not None:
            self.transition.update(self._last, executed, observation)
        self._last = None if observation is None else np.asarray(observation, dtype=np.float64)
        self.agent.observe(observation, control)
