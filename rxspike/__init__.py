"""rxspike: reactive, event-driven Gaussian message passing with spiking nonlinear factors.

The main layers (each a subpackage, importable on its own):

* :mod:`rxspike.gaussian` and :mod:`rxspike.rules`: Gaussian messages and the pure sum-product
  rules of every node type;
* :mod:`rxspike.engine`: the reactive factor-graph engine (edges carry reactivex streams);
  :mod:`rxspike.operators`: the stream-composition API (``kalman_filter``, ...);
* :mod:`rxspike.approx`: unscented transform and linearisation for nonlinear nodes;
* :mod:`rxspike.nef` and :mod:`rxspike.sim`: NEF populations of LIF neurons and the
  event-driven simulator; :mod:`rxspike.spiking`: spiking realisations of functions;
* :mod:`rxspike.agent`: the active-inference agent and the generic episode runner (any
  gymnasium environment, any controller); :mod:`rxspike.tracing`: message and spike traces.

The paper's application (its physics, gymnasium environment, spiking transition, agent factory
and live demo) is a subpackage of its own, built on these layers; none of them imports it, and
``import rxspike`` imports neither it nor gymnasium.
"""

from rxspike._version import __version__
from rxspike.approx import Linearization, Unscented, batched
from rxspike.engine import (
    Addition,
    Data,
    Edge,
    Equality,
    Evidence,
    FactorGraph,
    GaussianNode,
    Linear,
    LinearGaussian,
    Node,
    Prior,
)
from rxspike.engine.nonlinear_node import Nonlinear
from rxspike.errors import BuildError, GraphError, MessageError, RuleError, SimulationError
from rxspike.gaussian import Gaussian
from rxspike.operators import kalman_filter, kalman_smoother, nonlinear_filter, rts_smoother

__all__ = [
    "Addition",
    "BuildError",
    "Data",
    "Edge",
    "Equality",
    "Evidence",
    "FactorGraph",
    "Gaussian",
    "GaussianNode",
    "GraphError",
    "Linear",
    "LinearGaussian",
    "Linearization",
    "MessageError",
    "Node",
    "Nonlinear",
    "Prior",
    "RuleError",
    "SimulationError",
    "Unscented",
    "__version__",
    "batched",
    "kalman_filter",
    "kalman_smoother",
    "nonlinear_filter",
    "rts_smoother",
]
