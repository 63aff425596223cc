"""Building blocks of the agent's factor graphs: one transition and one observation factor.

Both the planning graph and the state filter are made of these, so the two always use the same
model. Node and edge names carry a prefix and the slice index, so an error names the slice.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from rxspike.agent.model import StateSpaceModel
from rxspike.approx.base import Approximation
from rxspike.engine import Edge, FactorGraph, GaussianNode, LinearGaussian
from rxspike.engine.nonlinear_node import Nonlinear

__all__ = ["add_observation", "add_transition"]


def add_transition(
    graph: FactorGraph,
    name: str,
    state: Edge,
    control: Edge,
    model: StateSpaceModel,
    method: Approximation,
) -> tuple[Edge, Nonlinear]:
    """``s' ~ N(f(state, control), Q)``: a nonlinear node followed by the transition noise.

    Returns the new state edge and the nonlinear node (whose ``evaluations`` count calls of f).
    """
    mean_edge = graph.edge(f"{name}.f", model.state_dim)
    # a transition that brings its own node (a spiking function: its node streams the spikes)
    make_node = getattr(model.transition, "make_node", None)
    if callable(make_node):
        node = make_node(f"{name}.g", [state, control], mean_edge, method)
    else:
        node = Nonlinear(f"{name}.g", [state, control], mean_edge, model.transition, method)
    graph.add(node)
    out = graph.edge(name, model.state_dim)
    graph.add(GaussianNode(f"{name}.noise", mean_edge, out, model.transition_noise))
    return out, node


def add_observation(
    graph: FactorGraph,
    name: str,
    state: Edge,
    model: StateSpaceModel,
    method: Approximation,
) -> Edge:
    """``y ~ N(h(state), R)``; returns the observation edge (its head is left to the caller)."""
    out = graph.edge(name, model.observation_dim)
    h = model.observation
    if callable(h):
        mean_edge = graph.edge(f"{name}.h", model.observation_dim)
        fn: Callable[..., np.ndarray] = h
        graph.add(Nonlinear(f"{name}.h", [state], mean_edge, fn, method))
        graph.add(GaussianNode(f"{name}.noise", mean_edge, out, model.observation_noise))
    else:
        graph.add(LinearGaussian(f"{name}.obs", state, out, h, model.observation_noise))
    return out
