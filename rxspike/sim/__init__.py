"""Event-driven, grid-free LIF simulation of built NEF populations."""

from __future__ import annotations

from rxspike.sim.backend import available_backends
from rxspike.sim.constant import ConstantResult, simulate_constant
from rxspike.sim.network import NetworkResult, decoded_state, simulate_network
from rxspike.sim.queue import Connection, Population, QueueResult, simulate_queue
from rxspike.sim.spikes import SpikeTrains, filtered_mean

__all__ = [
    "Connection",
    "ConstantResult",
    "NetworkResult",
    "Population",
    "QueueResult",
    "SpikeTrains",
    "available_backends",
    "decoded_state",
    "filtered_mean",
    "simulate_constant",
    "simulate_network",
    "simulate_queue",
]
