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
    "WaveError",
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


class WaveError(RuleError):
    """A rule failed in one wave of a graph whose error policy is ``"rollback"``.

    The wave was rolled back: none of its messages was emitted and the last settled messages
    stay in force. The error is reported on the graph's ``errors`` stream (and raised by the
    filters' ``step``); the original exception is its ``__cause__``.

    Attributes:
        node: Name of the node whose rule failed (None for a marginal's product).
        edge: Name of the edge the failed message was for.
        wave: Number of the failed wave (``1`` for a graph's first wave).
    """

    def __init__(self, message: str, *, node: str | None, edge: str, wave: int) -> None:
        super().__init__(message)
        self.node = node
        self.edge = edge
        self.wave = wave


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
