"""Time slices of state-space factor graphs: one transition factor, one observation factor, and
the one-slice streaming filter built from them.

The filter operators (:mod:`rxspike.models.operators`, :mod:`rxspike.models.state_space`) and
the agent (its state filter and its planning graph, :mod:`rxspike.agent`) build their graphs from
these two factors, so every filter of the library uses the same wiring. Shapes: state ``d``,
control ``c``, observation ``k``.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

from rxspike.approx import Unscented
from rxspike.approx.base import Approximation
from rxspike.engine import Data, Edge, FactorGraph, GaussianNode, LinearGaussian, Node, Prior
from rxspike.engine.latest import Latest
from rxspike.engine.nonlinear_node import Nonlinear
from rxspike.errors import GraphError, MessageError, WaveError
from rxspike.gaussian import Gaussian

__all__ = ["OneSlice", "add_observation", "add_transition"]


def add_transition(
    graph: FactorGraph,
    name: str,
    state: Edge,
    control: Edge | None,
    transition: Callable[..., np.ndarray] | Any,
    noise: Any,
    method: Approximation | None = None,
) -> tuple[Edge, Node]:
    """``x' ~ N(f(state[, control]), Q)`` and the new state edge ``name``.

    A callable ``transition`` is a :class:`~rxspike.engine.nonlinear_node.Nonlinear` node
    ``name + ".g"`` (inputs ``state`` and, if given, ``control``) on edge ``name + ".f"``, followed
    by the noise node ``name + ".noise"``; a matrix ``A`` ``(d, d)`` (no control) is one
    :class:`~rxspike.engine.LinearGaussian` node ``name + ".transition"``. Returns the new state
    edge and the node that holds ``f`` or ``A`` (``evaluations`` counts the calls of ``f``).
    """
    d = state.dim
    out = graph.edge(name, d)
    if not callable(transition):
        if control is not None:
            raise GraphError(f"transition {name!r}: a matrix transition takes no control")
        node = graph.add(LinearGaussian(f"{name}.transition", state, out, transition, noise))
        return out, node
    mean_edge = graph.edge(f"{name}.f", d)
    inputs = [state] if control is None else [state, control]
    # a transition that brings its own node (a spiking function: its node streams the spikes)
    make_node = getattr(transition, "make_node", None)
    if callable(make_node):
        nonlinear = graph.add(make_node(f"{name}.g", inputs, mean_edge, method))
    else:
        nonlinear = graph.add(Nonlinear(f"{name}.g", inputs, mean_edge, transition, method))
    graph.add(GaussianNode(f"{name}.noise", mean_edge, out, noise))
    return out, nonlinear


def add_observation(
    graph: FactorGraph,
    name: str,
    state: Edge,
    observation: Callable[..., np.ndarray] | Any,
    noise: Any,
    method: Approximation | None = None,
) -> Edge:
    """``y ~ N(h(state), R)`` (callable ``h``: node ``name + ".h"`` then ``name + ".noise"``) or
    ``N(C state, R)`` (matrix ``C``: node ``name + ".obs"``); returns the observation edge
    ``name`` of dimension ``R.shape[0]`` (its head is left to the caller)."""
    k = np.atleast_2d(np.asarray(noise, dtype=float)).shape[0]
    out = graph.edge(name, k)
    if callable(observation):
        mean_edge = graph.edge(f"{name}.h", k)
        graph.add(Nonlinear(f"{name}.h", [state], mean_edge, observation, method))
        graph.add(GaussianNode(f"{name}.noise", mean_edge, out, noise))
    else:
        graph.add(LinearGaussian(f"{name}.obs", state, out, observation, noise))
    return out


class OneSlice:
    """One reactive time slice, reused for every step: ``Prior -> x_prev -> transition [<- u] ->
    x -> observation -> y -> Data``. Each :meth:`step` is one batch wave; the marginal of ``x``
    is the filtered posterior.

    Args:
        transition: A matrix ``A`` ``(d, d)`` or a callable ``f(x)`` / ``f(x, u)`` (see
            :func:`add_transition`).
        Q: Transition noise covariance ``(d, d)``.
        observation: A matrix ``C`` ``(k, d)`` or a callable ``h(x)``.
        R: Observation noise covariance ``(k, k)``.
        dim: The state dimension ``d``.
        control_dim: ``c`` when the transition takes a control, else None.
        method: Approximation of the nonlinear nodes (default ``Unscented()``, shared).
        state: Name of the state edge (``state + "_prev"`` is the previous state's).
        free_energy: Also record each wave's free energy in :attr:`free_energy`.
        graph: Graph to build in (default ``FactorGraph(suppress=False, errors=errors)``: every
            wave brings a new prior and observation, so suppression would only cost).
        errors: The error policy of the default graph (see
            :class:`~rxspike.engine.FactorGraph`). Under ``"rollback"`` a step whose wave fails
            raises the :class:`~rxspike.errors.WaveError` and leaves the slice as it was before
            the step, ready for the next one.

    Attributes:
        graph, prior_node, control_node, data_node: The graph and its sources (``control_node``
            is None without a control).
        transition: The node holding ``f`` or ``A``; observation: the nonlinear observation node
            (None for a matrix ``C``).
        state: The edge whose marginal is the posterior.
        free_energy: Free energy (nats) of the last step's wave, ``-log p(y_t | y_1:t-1)`` for a
            linear model; None if not recorded, not computed, or undefined (then
            :attr:`free_energy_error` holds the reason).
    """

    def __init__(
        self,
        transition: Callable[..., np.ndarray] | Any,
        Q: Any,
        observation: Callable[..., np.ndarray] | Any,
        R: Any,
        dim: int,
        *,
        control_dim: int | None = None,
        method: Approximation | None = None,
        state: str = "x",
        free_energy: bool = False,
        graph: FactorGraph | None = None,
        errors: str = "terminate",
    ) -> None:
        g = FactorGraph(suppress=False, errors=errors) if graph is None else graph
        self.graph = g
        self._wave_errors: list[Exception] = []
        self._free_energy_failure: Exception | None = None
        self._errors = g.errors.subscribe(self._wave_errors.append)
        if callable(transition) or callable(observation):
            method = Unscented() if method is None else method
        previous = g.edge(f"{state}_prev", dim)
        self.prior_node = g.add(Prior(f"{state}_prev.prior", previous))
        self.control_node: Prior | None = None
        control = None
        if control_dim is not None:
            if int(control_dim) < 1:
                raise GraphError(f"control_dim must be >= 1, got {control_dim!r}")
            control = g.edge("u", int(control_dim))
            self.control_node = g.add(Prior("u.control", control))
        self.state, self.transition = add_transition(
            g, state, previous, control, transition, Q, method
        )
        y = add_observation(g, "y", self.state, observation, R, method)
        self.observation = g.nodes.get("y.h")
        self.data_node = g.add(Data("y.data", y))
        what = f"filter slice: the marginal of {state!r}"
        self._posterior: Latest[Gaussian] = Latest(self.state.marginal, what)
        self._free_energy: Latest[float] | None = None
        if free_energy:
            self._free_energy = Latest(g.free_energy, "the free energy")

    @property
    def free_energy(self) -> float | None:
        return None if self._free_energy is None else self._free_energy.value

    @property
    def free_energy_error(self) -> Exception | None:
        """Why the free energy is undefined (its stream terminated; under the rollback policy:
        why it was not computed in the last step), or None."""
        if self._free_energy is None:
            return None
        return self._free_energy.error or self._free_energy_failure

    def step(self, belief: Gaussian, observation: Any, control: Gaussian | None = None) -> Gaussian:
        """One wave: ``belief`` about the previous state, the control ``u_t`` (a Gaussian, a point
        mass for a known control; required iff the slice has one) and the observation
        (``(k,)``; None: missing, predict only). Returns the posterior.

        Raises MessageError for bad data (nothing is pushed then), or the RuleError that
        reached the marginal (naming the node); under the rollback policy, the WaveError of
        the failed wave (the slice is left as before the step). A failing free energy does not
        stop the filter (see :attr:`free_energy_error`)."""
        if (control is None) != (self.control_node is None):
            raise MessageError(
                "filter slice: the transition takes a control, but none was given"
                if control is None
                else "filter slice: a control was given, but the transition takes none"
            )
        self._posterior.clear()
        if self._free_energy is not None:
            self._free_energy.clear()
        self._wave_errors.clear()
        with self.graph.batch():
            self.data_node.push(observation)  # first: bad data raises before anything changed
            if self.control_node is not None:
                assert control is not None  # given iff the slice has a control (tested above)
                self.control_node.push(control)
            self.prior_node.push(belief)
        self._free_energy_failure = None
        for error in self._wave_errors:
            if isinstance(error, WaveError):
                raise error
            self._free_energy_failure = error  # an undefined free energy is no step failure
        return self._posterior.get()

    def dispose(self) -> None:
        """Release the slice's graph."""
        self._posterior.dispose()
        self._errors.dispose()
        if self._free_energy is not None:
            self._free_energy.dispose()
        self.graph.dispose()
