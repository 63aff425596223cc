"""rxspike: reactive, event-driven Gaussian message passing with spiking nonlinear factors."""

from rxspike._version import __version__
from rxspike.errors import BuildError, GraphError, MessageError, RuleError, SimulationError

__all__ = [
    "BuildError",
    "GraphError",
    "MessageError",
    "RuleError",
    "SimulationError",
    "__version__",
]
