"""Exception types raised by rxspike.

Every error names the object it is about (message, node, edge, parameter) so that a user can find
the offending piece of a model without a debugger.
"""

from __future__ import annotations

__all__ = [
    "BuildError",
    "CommandError",
    "GraphError",
    "MessageError",
    "RuleError",
    "SimulationError",
]


class MessageError(ValueError):
    """A Gaussian message failed validation or an operation on it is undefined.

    Raised, for example, for non-finite values, mismatched shapes, an asymmetric or
    negative-definite covariance, or asking for the mean of a flat (uninformative) message.
    """


class GraphError(ValueError):
    """A factor graph is wired incorrectly (an edge end attached twice, a dimension mismatch...)."""


class RuleError(RuntimeError):
    """A node's update rule failed; the message names the node and the outbound edge.

    Inside a graph this error is not raised to the caller that pushed the data: it reaches the
    subscribers of the node's outbound streams through ``on_error``.
    """


class BuildError(ValueError):
    """A neural population or network could not be built from the given parameters."""


class SimulationError(RuntimeError):
    """The event-driven simulator was given inputs it cannot simulate."""


class CommandError(Exception):
    """An expected failure of a command-line subcommand: printed as one line, exit status 2."""
