"""The spiking transition node: a reactive ``Nonlinear`` node whose function is spiking.

The node subscribes to the forward messages on its inputs (``s_{t-1}``, ``u_t``) and to the
backward message on its output (``s_t``); whenever they change it evaluates the spiking function
at all sigma points of the unscented transform in one batched call (one run of the event-driven
simulator for all points) and emits the forward message on ``s_t`` and the backward messages on
``s_{t-1}`` and ``u_t`` from that one batch of evaluations.
"""

from __future__ import annotations

from collections.abc import Sequence

from rxspike.approx import Unscented
from rxspike.approx.base import Approximation
from rxspike.engine.edge import Edge
from rxspike.engine.nonlinear_node import Nonlinear
from rxspike.spiking.function import SpikingFunction

__all__ = ["spiking_node"]


def spiking_node(
    name: str,
    inputs: Sequence[Edge],
    out: Edge,
    function: SpikingFunction,
    method: Approximation | None = None,
) -> Nonlinear:
    """A :class:`~rxspike.engine.nonlinear_node.Nonlinear` node evaluated by spiking neurons.

    Args:
        name: Node name.
        inputs: Input edges in the function's input order (for a transition: ``s`` then ``u``).
        out: Output edge.
        function: A built spiking function (:func:`~rxspike.spiking.build_spiking_function`;
            the paper's Mountain Car transition is :func:`rxspike.mountain_car.build_mountain_car`).
        method: The approximation; default ``Unscented()`` (alpha = 1).

    Add it to a graph with ``graph.add(...)``; ``node.evaluations`` counts simulator runs.
    """
    return Nonlinear(name, inputs, out, function, method if method is not None else Unscented())
