"""Edges of a Forney-style factor graph: two message streams and a lazy marginal.

An edge is a variable. It has a fixed orientation: the node attached as its *tail* sends the
``forward`` message, the node attached as its *head* sends the ``backward`` message. An end with
no node is an *open* (half-)edge end: it emits the flat message once, at the first wave after it
was created, which is the FFG convention for a variable connected to a single factor. A node
may still be attached to such an end later (incremental building): the flat message stands on
that stream until the new node sends its first message.

``edge.marginal`` is created on first access. It is itself a replay-latest stream; it subscribes
to the two message streams only when it gets its first observer (so unobserved marginals cost
nothing) and emits the product ``forward * backward`` once per wave, after all messages settled.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from rxspike.engine.stream import DirectObserver, Stream

if TYPE_CHECKING:
    from rxspike.engine.node import Interface
    from rxspike.engine.propagation import Propagator
    from rxspike.gaussian import Gaussian

__all__ = ["Edge"]


class Edge:
    """A variable of dimension ``dim`` with ``forward``/``backward`` message streams.

    Create edges with :meth:`rxspike.engine.FactorGraph.edge`, not directly.

    Attributes:
        name: Unique name within the graph.
        dim: Dimension of the variable (messages are ``dim``-variate Gaussians).
        forward: Stream of messages sent by the tail node (along the edge direction).
        backward: Stream of messages sent by the head node (against the edge direction).
        tail: The node interface attached as tail, or ``None`` (open end).
        head: The node interface attached as head, or ``None`` (open end).
    """

    __slots__ = (
        "_marginal",
        "_propagator",
        "_same",
        "_tracer",
        "backward",
        "dim",
        "forward",
        "head",
        "name",
        "tail",
    )

    def __init__(self, name: str, dim: int, propagator: Propagator, same: Any) -> None:
        self.name = name
        self.dim = dim
        self.forward: Stream[Gaussian] = propagator.stream(f"{name}.forward")
        self.backward: Stream[Gaussian] = propagator.stream(f"{name}.backward")
        self.tail: Interface | None = None
        self.head: Interface | None = None
        self._propagator = propagator
        self._same = same
        self._marginal: _Marginal | None = None
        self._tracer: Any = None

    def __repr__(self) -> str:
        return f"Edge({self.name!r}, dim={self.dim})"

    @property
    def marginal(self) -> Stream[Gaussian]:
        """Replay-latest stream of the marginal ``forward * backward`` (one emission per wave)."""
        if self._marginal is None:
            self._marginal = _Marginal(self)
            self._marginal.tracer = self._tracer
            if self.forward.is_disposed:  # the graph was disposed: subscribers complete at once
                self._marginal.stream._close()
                del self._marginal.edge  # marginal <-> edge
        return self._marginal.stream

    def set_tracer(self, tracer: Any) -> None:
        """Record this edge's marginals into ``tracer`` (None: stop); the messages on the
        edge are recorded by the nodes that send them (:meth:`Node.set_tracer`)."""
        self._tracer = tracer
        self._propagator.observed += 1
        if self._marginal is not None:
            self._marginal.tracer = tracer

class _Marginal(DirectObserver):
    """The task computing one edge's marginal (second phase of each wave), and the observer of
    the edge's two message streams (attached without a wrapper once the marginal is observed):
    each message schedules it; an error is kept as its ``failure`` (the first one wins) and
    schedules it too, so that it reports the error."""

    __slots__ = (
        "count",
        "edge",
        "failure",
        "height",
        "is_stopped",
        "label",
        "scheduled",
        "stream",
        "tracer",
        "watching",
        "wave",
    )
    _role = 1

    def __init__(self, edge: Edge) -> None:
        self.edge = edge
        self.label = f"{edge.name}.marginal"
        self.stream: Stream[Gaussian] = edge._propagator.stream(self.label)
        self.stream.stale = True
        self.stream.activate = self  # computes the marginal on demand (__call__)
        self.watching = False
        self.is_stopped = False
        self.tracer: Any = None
        self.failure: Exception | None = None
        self.height = 0
        self.scheduled = False
        self.wave = -1
        self.count = 0

    def __call__(self) -> None:
        """The ``activate`` hook of the marginal stream: watch the messages (the first time) or
        recompute now."""
        propagator = self.edge._propagator
        if not self.watching:
            self.watching = True
            with propagator.batch():  # one drain for both streams
                self.edge.forward._attach_engine(self, propagator.skipped)
                self.edge.backward._attach_engine(self, propagator.skipped)
        else:
            propagator.schedule_final(self)
            propagator.drain()

    def on_next(self, _message: Gaussian) -> None:
        if not self.is_stopped:
            self.edge._propagator.schedule_final(self)

    def on_error(self, error: Exception) -> None:
        if self.is_stopped:
            return
        self.is_stopped = True
        if self.failure is None:
            self.failure = error
        self.edge._propagator.schedule_final(self)

    def on_completed(self) -> None:
        self.is_stopped = True

    def run(self) -> None:
        stream = self.stream
        if not stream.begin_update(self.failure):
            return
        forward, backward = self.edge.forward.value, self.edge.backward.value
        if forward is None or backward is None:
            return
        try:
            marginal = forward * backward
        except Exception as exc:
            text = (
                f"marginal of edge {self.edge.name!r}: product of the forward and backward "
                f"messages failed: {type(exc).__name__}: {exc}"
            )
            self.edge._propagator.fail(stream, text, exc, node=None, edge=self.edge.name)
            return
        previous = stream.value
        if previous is not None and self.edge._same(marginal, previous):
            return
        if self.tracer is not None:
            self.tracer.message(self.edge.name, "marginal", "", marginal, wave=self.wave)
        stream.on_next(marginal)
