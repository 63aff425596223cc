"""A settable Gaussian factor at the head of an edge (a likelihood, a goal or a soft constraint)."""

from __future__ import annotations

from rxspike.engine.edge import Edge
from rxspike.engine.node import HEAD, Node
from rxspike.errors import MessageError
from rxspike.gaussian import Gaussian

__all__ = ["Evidence"]


class Evidence(Node):
    """Sends ``message`` backward on ``inp`` (the node is the edge's head).

    The counterpart of :class:`~rxspike.engine.nodes.Prior` at the other end of an edge: a
    Gaussian factor ``N(x | m, V)`` on a variable, such as the goal prior ``p'(y_k)`` on a
    future observation in active inference. ``evidence.push(message)`` replaces the message and
    propagates (one wave unless inside ``graph.batch()``). A flat message removes the factor.
    """

    def __init__(self, name: str, inp: Edge, message: Gaussian | None = None) -> None:
        super().__init__(name)
        self.declare_interface("in", inp, HEAD)
        self.declare_outbound("in", self._current, depends=())
        self._dim = inp.dim
        self._message: Gaussian | None = None
        if message is not None:
            self._message = self._checked(message)

    @property
    def message(self) -> Gaussian | None:
        """The current message."""
        return self._message

    def _checked(self, message: Gaussian) -> Gaussian:
        if not isinstance(message, Gaussian):
            raise MessageError(
                f"Evidence {self.name!r}: expected a Gaussian, got {type(message).__name__}"
            )
        if message.dim != self._dim:
            edge = self._interfaces["in"].edge.name
            raise MessageError(
                f"Evidence {self.name!r}: message has dimension {message.dim}, "
                f"edge {edge!r} has dimension {self._dim}"
            )
        return message

    def _current(self) -> Gaussian | None:
        return self._message

    def push(self, message: Gaussian) -> None:
        """Set the message (MessageError, raised here, for a wrong type or dimension)."""
        self._message = self._checked(message)
        self.invalidate("in")
