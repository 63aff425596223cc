"""Exception types raised by rxspike.

Every error names the object it is about (message, node, edge, parameter) so that a user can find
the offending piece of a model without a debugger.
"""

from __future__ import annotations

__all__ = [
    "BuildError",
    "CommandError",
    "DamagedFileWarning",
    "FileFormatError",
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


class DamagedFileWarning(UserWarning):
    """A file was read without its damaged part: a torn last line of an append-only file (a
    run killed while writing it) or lines that are not records. Names the file and lines."""


class FileFormatError(ValueError):
    """A file rxspike reads is damaged, truncated, of another kind or of an unknown format
    version. The message starts with the file's path and says what is wrong with it."""

    def __init__(self, path: object, problem: str) -> None:
        super().__init__(f"{path}: {problem}")
        self.path = path
        self.problem = problem

    def __reduce__(self) -> tuple[type, tuple[object, str]]:
        return type(self), (self.path, self.problem)
