"""rxspike: reactive, event-driven Gaussian message passing with spiking nonlinear factors."""

from rxspike._version import __version__
from rxspike.envs import ENV_ID, MountainCarParkingEnv, register_envs
from rxspike.errors import BuildError, GraphError, MessageError, RuleError, SimulationError

register_envs()

__all__ = [
    "ENV_ID",
    "BuildError",
    "GraphError",
    "MessageError",
    "MountainCarParkingEnv",
    "RuleError",
    "SimulationError",
    "__version__",
    "register_envs",
]
