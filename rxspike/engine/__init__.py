"""Reactive message-passing engine: edges, streams, nodes, graphs and glitch-free propagation.

See ``docs/architecture.md`` for the semantics (heights, batch waves, suppression, budget,
errors, disposal).
"""

from __future__ import annotations

from rxspike.engine.edge import Edge
from rxspike.engine.graph import FactorGraph
from rxspike.engine.node import HEAD, TAIL, Interface, Node
from rxspike.engine.nodes import (
    Addition,
    Data,
    Equality,
    Evidence,
    GaussianNode,
    Linear,
    LinearGaussian,
    Prior,
)
from rxspike.engine.propagation import PropagationWarning
from rxspike.engine.stream import Stream
from rxspike.engine.template import SliceTemplate

__all__ = [
    "HEAD",
    "TAIL",
    "Addition",
    "Data",
    "Edge",
    "Equality",
    "Evidence",
    "FactorGraph",
    "GaussianNode",
    "Interface",
    "Linear",
    "LinearGaussian",
    "Node",
    "Prior",
    "PropagationWarning",
    "SliceTemplate",
    "Stream",
]
