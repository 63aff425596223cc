"""The :class:`Node` base class: interfaces, dependencies and reactive wiring of a factor node.

Writing a node
--------------
A node is a factor with named *interfaces*, each attached to one end of an :class:`Edge`. The
rules (pure functions of Gaussian messages, in :mod:`rxspike.rules`) stay outside the node; the
node only declares how they are wired. In ``__init__`` a subclass:

1. calls ``super().__init__(name)``;
2. declares every interface with ``self.declare_interface(iface, edge, end)``, where ``end`` is
   ``TAIL`` (the edge's forward message leaves the node: an output) or ``HEAD`` (the forward
   message enters the node: an input). The inbound message of an interface is the edge's forward
   stream at a ``HEAD`` and its backward stream at a ``TAIL``; the outbound is the other one;
3. declares every outbound message with
   ``self.declare_outbound(iface, compute, depends=(...))``. ``compute`` is called with the
   latest inbound messages of the interfaces listed in ``depends``, positionally and in that
   order, and returns a :class:`~rxspike.gaussian.Gaussian` of the edge's dimension (or ``None``
   to emit nothing). ``depends=None`` (default) means all *other* interfaces in declaration order,
   so a message is never echoed back along its own edge. A rule may also depend on its own
   interface's inbound message (e.g. a linearised nonlinear node's backward message to its input
   needs that input's forward message): list it explicitly. ``depends=()`` declares a source,
   computed whenever :meth:`Node.invalidate` is called (see ``Prior`` and ``Data``).

Parameters a rule needs (matrices, covariances) are attributes of the node, bound in
``compute`` (``lambda m: linear.forward(m, self.A, self.b)``). Then ``graph.add(node)`` attaches
it: it checks the edge ends and dimensions (:class:`~rxspike.errors.GraphError` naming node and
edge), and subscribes to the inbound streams the declared outbounds depend on.

Reactive semantics
------------------
An arriving inbound message is stored and every outbound depending on it is scheduled once all
its dependencies have a message; the graph's propagator runs the computation later, in height
order (:mod:`rxspike.engine.propagation`). If ``compute`` raises, the outbound stream terminates
with a :class:`~rxspike.errors.RuleError` naming the node, the interface and the edge; an inbound
``on_error`` is forwarded (through the same trampoline) on every outbound that depends on it.
Outbounds nobody listens to are not computed (they go *stale* and are computed on demand when
something subscribes), nor are outbounds read only by such outbounds (see ``_listened``).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import TYPE_CHECKING, Any

from rxspike.engine.stream import DirectObserver
from rxspike.errors import GraphError

if TYPE_CHECKING:
    import numpy as np

    from rxspike.engine.edge import Edge
    from rxspike.engine.graph import FactorGraph
    from rxspike.engine.propagation import Propagator
    from rxspike.engine.stream import Stream
    from rxspike.gaussian import Gaussian

__all__ = ["HEAD", "TAIL", "Interface", "Node"]

TAIL = "tail"
"""The end of an edge where its forward message starts: a node's interface there sends the
edge's ``forward`` stream and receives its ``backward`` one."""
HEAD = "head"
"""The end of an edge where its forward message arrives: a node's interface there receives the
edge's ``forward`` stream and sends its ``backward`` one."""


class Interface(DirectObserver):
    """One edge end of a node: the observer of its inbound stream and, when the node declares an
    outbound message there, the engine task computing it (one object per end, so that a slice of
    a long chain costs as few objects as possible).

    Attributes:
        node: The owning node (None once the graph is disposed).
        name: Interface name, unique within the node (``"in"``, ``"out"``...).
        edge: The attached edge.
        end: ``TAIL`` or ``HEAD``.
        message: Latest inbound message (``None`` before the first one).
        compute: The rule of the outbound message (None: the interface sends nothing).
        deps: The interfaces whose inbound messages the rule reads, in its argument order.
    """

    __slots__ = (
        "compute",
        "count",
        "dependents",
        "deps",
        "dim",
        "edge",
        "end",
        "failure",
        "height",
        "is_stopped",
        "label",
        "message",
        "name",
        "node",
        "pending",
        "propagator",
        "ready",
        "same",
        "schedule",
        "scheduled",
        "source",
        "stream",
        "tracer",
        "wave",
    )
    _role = 2

    def __init__(self, node: Node, name: str, edge: Edge, end: str) -> None:
        self.node: Node | None = node
        self.name = name
        self.edge = edge
        self.end = end
        if end == HEAD:
            self.source, self.stream = edge.forward, edge.backward
        else:
            self.source, self.stream = edge.backward, edge.forward
        self.message: Gaussian | None = None
        self.dependents: list[Interface] = []
        self.schedule: Callable[[Any], None] = _unattached
        self.is_stopped = False
        # the outbound task (see Node.declare_outbound and the propagator's Task protocol)
        self.compute: Callable[..., Gaussian | None] | None = None
        self.deps: tuple[Interface, ...] = ()
        self.pending = 0
        self.dim = edge.dim
        self.label = self.stream.name
        self.failure: Exception | None = None
        self.ready = False
        self.same: Callable[[Any, Any], bool] = _never_same
        self.height = 0
        self.scheduled = False
        self.tracer: Any = None
        self.wave = -1
        self.count = 0
        self.propagator: Propagator | None = None

    @property
    def inbound(self) -> Stream[Gaussian]:
        """The stream of messages arriving at this interface."""
        return self.source

    @property
    def outbound(self) -> Stream[Gaussian]:
        """The stream of messages this interface sends."""
        return self.stream

    # ------------------------------------------------------------------ the inbound observer
    def on_next(self, message: Gaussian) -> None:
        if self.is_stopped:
            return
        self.message = message
        for task in self.dependents:
            if task.ready or task.check_ready():
                if _wanted(task):
                    self.schedule(task)
                else:  # what ``task.run`` would do, without a trip through the propagator
                    stream = task.stream
                    stream.stale = True
                    stream.value = None
                    propagator = task.propagator
                    assert propagator is not None  # set when the node was added
                    propagator.skipped = True

    def on_error(self, error: Exception) -> None:
        if self.is_stopped:
            return
        self.is_stopped = True
        for task in self.dependents:
            if task.failure is None:
                task.failure = error
            self.schedule(task)

    def on_completed(self) -> None:
        """Completion only happens on disposal: the interface stops."""
        self.is_stopped = True

    # ------------------------------------------------------------------ the outbound task
    def __call__(self) -> None:
        """The ``activate`` hook of the outbound stream (set by ``graph.add``): a stale or empty
        stream got an observer, so compute it now (once its dependencies have messages)."""
        propagator = self.propagator
        assert propagator is not None
        for dep in self.deps:
            inbound = dep.source
            if inbound.stale and inbound.activate is not None:
                # skipped because this outbound was its only reader (see _listened): schedule
                # them first, so that one drain computes them and then this one
                with propagator.hold():
                    for other in self.deps:
                        stale = other.source
                        if stale.stale and stale.activate is not None:
                            stale.stale = False
                            stale.activate()
                break
        if self.ready or self.check_ready():
            propagator.schedule(self)
        propagator.drain()

    def depend_on(self, deps: tuple[Interface, ...]) -> None:
        """Compute from the inbound messages of ``deps`` (set once, when the node is attached)."""
        self.deps = deps
        for dep in deps:
            dep.dependents.append(self)

    def check_ready(self) -> bool:
        for dep in self.deps:
            if dep.message is None:
                self.ready = False
                return False
        self.ready = True
        return True

    def run(self) -> None:
        stream = self.stream
        # the common case inline (listened to, not terminated, no failure): one call saved
        if not stream.observers or stream.is_stopped or self.failure is not None:
            if not stream.begin_update(self.failure):
                if stream.stale:
                    propagator = self.propagator
                    assert propagator is not None  # set when the node was added
                    propagator.skipped = True
                return
        deps = self.deps
        try:
            compute = self.compute
            assert compute is not None  # only an outbound task (with a rule) is run
            if len(deps) == 1:  # most rules have one input: no argument list to build
                message = compute(deps[0].message)
            else:
                message = compute(*[dep.message for dep in deps])
            if message is not None and message._d != self.dim:
                raise ValueError(f"rule returned dimension {message.dim}, edge has {self.dim}")
        except Exception as exc:
            node = self.node
            name = node.name if node is not None else "?"
            text = (
                f"node {name!r}: rule for outbound interface {self.name!r} (edge "
                f"{self.edge.name!r}, {stream.name.rsplit('.', 1)[1]} message) failed: "
                f"{type(exc).__name__}: {exc}"
            )
            assert self.propagator is not None
            self.propagator.fail(stream, text, exc, node=name, edge=self.edge.name)
            return
        if message is None:
            return
        previous = stream.value
        if previous is not None and self.same(message, previous):
            return
        if self.tracer is not None:
            node = self.node
            assert node is not None  # a live graph's interface
            self.tracer.message(
                self.edge.name,
                "backward" if self.end == HEAD else "forward",
                node.name,
                message,
                wave=self.wave,
            )
        stream.on_next(message)


def _wanted(task: Interface) -> bool:
    """Whether a ready outbound ``task`` must run now (else its stream is left stale): its
    stream has an observer that is not a node interface (usually a marginal or a user,
    attached after the nodes, so the last one is tested first), has terminated, the task
    must report a failure, or the stream is :func:`_listened` to. The compiled waves'
    scheduler (:mod:`rxspike.engine._plan`) asks the same question."""
    stream = task.stream
    observers = stream.observers
    return bool(
        (observers and type(observers[-1]) is not Interface)
        or stream.is_stopped
        or task.failure is not None
        or _listened(stream)
    )


def _listened(stream: Stream[Gaussian]) -> bool:
    """Whether a message on ``stream`` would be used now: it has an observer that is not a node
    interface (a marginal, the free energy, a user), or an interface with an outbound that has
    observers (or must run to report an error). A stream read only by outbounds nobody listens
    to is skipped like an unobserved one (one level up: the message into a node whose outputs
    nobody reads) and computed on demand when one of them gets an observer."""
    for observer in stream.observers:
        if type(observer) is not Interface:
            return True
        for task in observer.dependents:
            out = task.stream
            if out.observers or out.is_stopped or task.failure is not None:
                return True
    return False


class Pending(GraphError):
    """An inbound message the free energy needs has not arrived yet (nothing is emitted)."""


def _never_same(_a: Any, _b: Any) -> bool:
    return False


def _unattached(_task: Any) -> None:
    raise GraphError("node is not attached to a graph (call graph.add(node) first)")


class Node:
    """Base class of factor nodes (see the module docstring for how to write a subclass).

    Args:
        name: Node name, unique within its graph; used in every error message.
    """

    def __init__(self, name: str) -> None:
        if not isinstance(name, str) or not name:
            raise GraphError(f"node name must be a non-empty string, got {name!r}")
        self.name = name
        self.graph: FactorGraph | None = None
        self._interfaces: dict[str, Interface] = {}
        self._outbounds: dict[str, Interface] = {}
        self._depends: dict[str, tuple[str, ...] | None] = {}

    def __repr__(self) -> str:
        return f"{type(self).__name__}({self.name!r})"

    @property
    def interfaces(self) -> dict[str, Interface]:
        """Interfaces by name, in declaration order."""
        return dict(self._interfaces)

    def declare_interface(
        self, name: str, edge: Edge, end: str, dim: int | None = None
    ) -> Interface:
        """Declare interface ``name`` attached to ``end`` (``TAIL`` or ``HEAD``) of ``edge``.

        ``dim``, when given, is the dimension the node's parameters imply; a different
        ``edge.dim`` raises GraphError naming the node and the edge.
        """
        if dim is not None and dim != edge.dim:
            raise GraphError(
                f"node {self.name!r}: interface {name!r} needs dimension {dim}, "
                f"but edge {edge.name!r} has dimension {edge.dim}"
            )
        if self.graph is not None:
            raise GraphError(f"node {self.name!r}: cannot declare interfaces after graph.add")
        if end not in (TAIL, HEAD):
            raise GraphError(f"node {self.name!r}: interface {name!r} end must be 'tail' or 'head'")
        if name in self._interfaces:
            raise GraphError(f"node {self.name!r}: interface {name!r} declared twice")
        for other in self._interfaces.values():
            if other.edge is edge and other.end == end:
                raise GraphError(
                    f"node {self.name!r}: the {end} of edge {edge.name!r} is attached twice "
                    f"(interfaces {other.name!r} and {name!r})"
                )
        iface = Interface(self, name, edge, end)
        self._interfaces[name] = iface
        return iface

    def declare_outbound(
        self,
        name: str,
        compute: Callable[..., Gaussian | None],
        depends: Sequence[str] | None = None,
    ) -> None:
        """Declare the outbound message of interface ``name``.

        Args:
            name: A declared interface.
            compute: ``compute(*messages) -> Gaussian | None``, called with the inbound messages
                of ``depends`` in that order.
            depends: Interfaces it needs (``None``: all others; ``()``: a source).
        """
        if self.graph is not None:
            raise GraphError(f"node {self.name!r}: cannot declare outbounds after graph.add")
        if name not in self._interfaces:
            raise GraphError(f"node {self.name!r}: outbound {name!r} is not a declared interface")
        if name in self._outbounds:
            raise GraphError(f"node {self.name!r}: outbound {name!r} declared twice")
        iface = self._interfaces[name]
        iface.compute = compute
        self._outbounds[name] = iface
        self._depends[name] = None if depends is None else tuple(depends)

    def set_tracer(self, tracer: Any) -> None:
        """Record every message this node emits into ``tracer`` (a
        :class:`rxspike.tracing.Tracer`; None: stop). Off (None) costs one attribute test per
        emission."""
        for task in self._outbounds.values():
            task.tracer = tracer
        if self.graph is not None:
            self.graph._propagator.observed += 1

    def inbound(self, name: str) -> Gaussian | None:
        """Latest inbound message at interface ``name`` (``None`` before the first)."""
        return self._interfaces[name].message

    # ------------------------------------------------------------------ free energy
    # The protocol ``graph.free_energy`` reads (:mod:`rxspike.engine.free_energy`): every node
    # taking part implements energy_terms; the other members declare what a node lends to
    # exact cancellations of the sum, and their defaults lend nothing.

    clamps: bool = False
    """Whether the node observes its edge (``Data``): the edge is a clamped constant (an
    observation) or the node a constant factor (a missing one), never an entropy term."""

    sends_factor: bool = False
    """Whether the node has one interface and sends its factor as its message (``Prior``,
    ``Evidence``): its local belief is then its edge's marginal, and :meth:`energy_given` gives
    its average energy under that marginal."""

    @property
    def lends_beliefs(self) -> bool:
        """Whether :meth:`energy_beliefs` gives the marginals of the node's local joint belief
        and they equal its edges' marginals ``forward * backward``: its rules are exact
        sum-product messages that always emit (``LinearGaussian``, ``GaussianNode`` with
        ``Q != 0``). Default False."""
        return False

    def energy_terms(self) -> tuple[float, float] | None:
        """``(U_a, H[q_a])``: the node's average energy and the entropy of its local joint belief
        (nats), from the latest inbound messages on its edges (see :mod:`rxspike.rules.energy`);
        ``None`` when the factor is constant (a flat source) and drops out of the free energy.

        Used by ``graph.free_energy``. A node type without free-energy rules raises GraphError;
        a subclass implements this to take part in the free energy, reading its inbound
        messages with :meth:`latest`."""
        raise GraphError(
            f"node {self.name!r}: {type(self).__name__} defines no free-energy rule "
            "(implement energy_terms)"
        )

    def energy_given(self, q: tuple[np.ndarray, np.ndarray] | None) -> float | None:
        """``U_a`` (nats) of a node that :attr:`sends_factor`, under its edge's marginal ``q``
        (``(mean (d,), cov (d, d))``; None: the edge is clamped); None for a constant factor.
        The default raises GraphError naming the node (a node declaring ``sends_factor``
        implements it)."""
        raise GraphError(
            f"node {self.name!r}: {type(self).__name__} declares sends_factor but defines no "
            "energy_given"
        )

    def energy_beliefs(
        self,
    ) -> tuple[float, float, list[tuple[np.ndarray, np.ndarray] | None]]:
        """``(U_a, H[q_a], [q_j])`` of a node that :attr:`lends_beliefs`: :meth:`energy_terms`
        and the marginal of its local joint belief on each interface's variable, in
        declaration order (``(mean, cov)``; None where a point mass clamps it). The default
        raises GraphError naming the node."""
        raise GraphError(
            f"node {self.name!r}: {type(self).__name__} lends beliefs but defines no "
            "energy_beliefs"
        )

    def energy_conditional(self) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
        """``(A, b, Q)`` (``(k, d)``, ``(k,)``, ``(k, k)`` arrays) when the node lends its
        beliefs, has the interfaces ``in`` and ``out`` only, and its factor is the normalised
        density ``N(out; A in + b, Q)`` (``Q`` positive definite) of ``out`` given ``in``: the
        free energy may then fold it into a chain from a source. Default None (not one)."""
        return None

    def latest(self, name: str) -> Gaussian:
        """The latest message on the inbound stream of interface ``name``, for
        :meth:`energy_terms`: when there is none yet it raises ``Pending``, and the free energy
        waits for the message instead of failing."""
        message = self._interfaces[name].inbound.value
        if message is None:
            raise Pending(f"node {self.name!r}: no inbound message on {name!r} yet")
        return message

    def invalidate(self, name: str) -> None:
        """Schedule outbound ``name`` for recomputation and propagate (unless in a batch).

        Sources call this after changing the value their ``compute`` returns.
        """
        graph = self.graph
        if graph is not None and graph._disposed:
            graph._check_alive()  # raises GraphError
        task = self._outbounds[name]
        if graph is None:
            return
        if task.ready or task.check_ready():
            graph._schedule(task)
        graph._propagator.drain()

    def _resolve(self) -> None:
        """Resolve the dependency lists (called by ``graph.add``)."""
        interfaces = self._interfaces
        for name, task in self._outbounds.items():
            depends = self._depends[name]
            if depends is None:
                deps = tuple([iface for other, iface in interfaces.items() if other != name])
            else:
                for dep in depends:
                    if dep not in interfaces:
                        raise GraphError(
                            f"node {self.name!r}: outbound {name!r} depends on unknown "
                            f"interface {dep!r}"
                        )
                deps = tuple([interfaces[dep] for dep in depends])
            task.depend_on(deps)

