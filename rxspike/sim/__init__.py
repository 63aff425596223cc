"""Event-driven, grid-free LIF simulation: one network description, one :func:`simulate`.

:class:`Network` (populations and exponential-synapse connections) is the description;
:func:`simulate` runs it with the feed-forward implementation (closed-form sources, bounds-
skipping post layer, batched) or the priority-queue implementation (any graph), same result.
:func:`simulate_constant` is the closed form of populations under constant input with its
exact filtered read-out (the direct form's hot path).
"""

from __future__ import annotations

from rxspike.sim.backend import available_backends
from rxspike.sim.constant import ConstantResult, simulate_constant
from rxspike.sim.network import (
    METHODS,
    Connection,
    Network,
    Population,
    SimulationResult,
    simulate,
)
from rxspike.sim.spikes import SpikeTrains, filtered_mean

__all__ = [
    "METHODS",
    "Connection",
    "ConstantResult",
    "Network",
    "Population",
    "SimulationResult",
    "SpikeTrains",
    "available_backends",
    "filtered_mean",
    "simulate",
    "simulate_constant",
]
