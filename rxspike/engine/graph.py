"""The :class:`FactorGraph`: owns edges, nodes and the propagator of one model."""

from __future__ import annotations

from contextlib import AbstractContextManager
from typing import Any, TypeVar

from rxspike.engine._plan import Planner
from rxspike.engine.edge import Edge
from rxspike.engine.free_energy import FreeEnergy, FreeEnergyTerms
from rxspike.engine.node import TAIL, Interface, Node
from rxspike.engine.propagation import ERROR_POLICIES, Propagator, compute_heights
from rxspike.engine.stream import Stream
from rxspike.errors import GraphError
from rxspike.gaussian import Gaussian

__all__ = ["FactorGraph"]

_N = TypeVar("_N", bound=Node)


class FactorGraph:
    """A Forney-style factor graph with reactive, glitch-free message propagation.

    Args:
        rtol: Relative tolerance of emission suppression: a computed message (or marginal) that
            is ``allclose(previous, rtol, atol)`` to the previous one on its stream is not
            emitted, so nothing downstream recomputes. This also ends loopy iterations.
        atol: Absolute tolerance of suppression (in the units of the message's parameters).
        max_iterations: Per-wave budget of computations of one stream; on a tree every stream
            is computed at most once per wave, so this only bounds loopy graphs.
        suppress: Whether to suppress unchanged emissions (the comparison costs about as much
            as a cheap rule). Turn it off only for tree-shaped graphs whose every wave brings
            new data (e.g. a filter time slice); loopy graphs need it to stop iterating.
        errors: What a failing rule does. ``"terminate"`` (default, Rx semantics): the failing
            message's stream ends with a :class:`~rxspike.errors.RuleError` naming the node and
            edge, and so does every stream computed from it. ``"rollback"``: the wave is
            undone instead; none of its messages or marginals is emitted, the last settled
            ones stay in force, and a :class:`~rxspike.errors.WaveError` naming the node, edge
            and wave is emitted on :attr:`errors` once the wave has ended. The next push
            recomputes as usual. Under this policy user observers receive each wave's settled
            values when the wave has succeeded, after the engine's own observers; a free
            energy that is undefined in one wave is reported on :attr:`errors` and not emitted
            for that wave.

    Attributes:
        edges: Edges by name.
        nodes: Nodes by name.
        is_loopy: Whether the message-dependency graph has directed cycles (set at a wave).
    """

    def __init__(
        self,
        *,
        rtol: float = 1e-10,
        atol: float = 0.0,
        max_iterations: int = 1000,
        suppress: bool = True,
        errors: str = "terminate",
    ) -> None:
        if errors not in ERROR_POLICIES:
            raise GraphError(f"errors must be one of {ERROR_POLICIES}, got {errors!r}")
        if not (rtol >= 0 and atol >= 0):
            raise GraphError(f"rtol and atol must be >= 0, got rtol={rtol!r}, atol={atol!r}")
        if int(max_iterations) < 1:
            raise GraphError(f"max_iterations must be >= 1, got {max_iterations!r}")
        self.rtol = float(rtol)
        self.atol = float(atol)
        self.suppress = bool(suppress)
        self.edges: dict[str, Edge] = {}
        self.nodes: dict[str, Node] = {}
        self.is_loopy = False
        self._tasks: list[Interface] = []
        self._new_edges: list[Edge] = []  # edges created since the last wave (open-end check)
        self._version = 0  # counts the structure's changes (edges and nodes added)
        self.error_policy = errors
        self._errors: Stream[Exception] = Stream("errors")
        self._propagator = Propagator(
            int(max_iterations), self._prepare, rollback=errors == "rollback",
            report=self._errors.on_next,
        )
        if errors != "rollback":
            self._propagator.planner = Planner(self)
        self._disposed = False
        self._tracer: Any = None
        self._free_energy: FreeEnergy | None = None
        # one bound method each, shared by every edge, interface and task (fewer objects)
        self._same_method = self._same
        self._schedule = self._propagator.schedule

    def __repr__(self) -> str:
        return f"FactorGraph({len(self.nodes)} nodes, {len(self.edges)} edges)"

    @property
    def exhausted(self) -> list[str]:
        """Streams that hit the iteration budget in the last wave."""
        return list(self._propagator.exhausted)

    @property
    def errors(self) -> Stream[Exception]:
        """Stream of the errors of failed waves under the ``"rollback"`` policy
        (:class:`~rxspike.errors.WaveError`, or the error of an undefined free energy), one per
        failed wave, emitted after the wave; not replayed to later subscribers."""
        return self._errors

    @property
    def free_energy(self) -> Stream[float]:
        """Replay-latest stream of the Bethe free energy (nats), one float per wave after the
        marginals settled (see :mod:`rxspike.engine.free_energy`).

        Subscribing makes every message of the graph computed from then on (the free energy
        needs all of them). A node or edge whose free energy is undefined ends the stream with a
        RuleError naming it, through ``on_error``."""
        return self._free_energy_task().stream

    @property
    def free_energy_terms(self) -> Stream[FreeEnergyTerms]:
        """Like :attr:`free_energy`, emitting the per-node and per-edge breakdown
        (:class:`~rxspike.engine.free_energy.FreeEnergyTerms`)."""
        return self._free_energy_task().terms

    def _free_energy_task(self) -> FreeEnergy:
        if self._free_energy is None:
            self._free_energy = FreeEnergy(self)
            if self._disposed:
                self._free_energy.dispose()
        return self._free_energy

    def edge(self, name: str, dim: int) -> Edge:
        """Create an edge (a variable) of dimension ``dim``."""
        self._check_alive()
        if not isinstance(name, str) or not name:
            raise GraphError(f"edge name must be a non-empty string, got {name!r}")
        if name in self.edges:
            raise GraphError(f"edge {name!r} already exists")
        if isinstance(dim, bool) or int(dim) != dim or dim < 1:
            raise GraphError(f"edge {name!r}: dim must be a positive integer, got {dim!r}")
        edge = Edge(name, int(dim), self._propagator, self._same_method)
        self.edges[name] = edge
        self._edges_added([edge])
        return edge

    def _edges_added(self, edges: list[Edge]) -> None:
        self._version += 1
        self._new_edges.extend(edges)
        if self._tracer is not None:
            for edge in edges:
                edge.set_tracer(self._tracer)
        if self._free_energy is not None and self._free_energy.watched:
            self._free_energy.watch_all()
        self._propagator.structure_changed = True

    def add(self, node: _N) -> _N:
        """Attach ``node`` to its edges, subscribe it to its inbound streams and return it."""
        self._check_alive()
        if not isinstance(node, Node):
            raise GraphError(f"graph.add expects a Node, got {type(node).__name__}")
        if node.graph is not None:
            raise GraphError(f"node {node.name!r} already belongs to a graph")
        if node.name in self.nodes:
            raise GraphError(f"node name {node.name!r} already used in this graph")
        ifaces = list(node._interfaces.values())
        edges = self.edges
        for iface in ifaces:
            edge = iface.edge
            # the checks of _check_end, inline (graph.add runs ~4 times per chain slice)
            if (
                edges.get(edge.name) is not edge
                or (edge.tail if iface.end == TAIL else edge.head) is not None
            ):
                self._check_end(node, edge, iface.end)
        node._resolve()
        self._wire([node])
        return node

    def _wire(self, nodes: list[Node]) -> None:
        """Attach nodes whose edge ends and dependencies are known to be valid, one after the
        other: set the edge ends, register their tasks and subscribe their interfaces to their
        inbound streams (:meth:`add`, after its checks, and :meth:`SliceTemplate.stamp
        <rxspike.engine.template.SliceTemplate.stamp>` into a traced graph, whose template
        passed them, for the nodes of one slice at once; an untraced one runs these steps
        unrolled)."""
        schedule, same, propagator = self._schedule, self._same_method, self._propagator
        registry, tracer, all_tasks = self.nodes, self._tracer, self._tasks
        self._version += len(nodes)
        propagator.structure_changed = True
        propagator._batch_depth += 1  # propagator.hold(), without the context manager's calls
        try:
            for node in nodes:
                node.graph = self
                registry[node.name] = node
                if tracer is not None:
                    node.set_tracer(tracer)
                tasks = node._outbounds.values()
                for task in tasks:
                    task.same = same
                    task.propagator = propagator
                    stream = task.stream
                    stream.producer = task
                    stream.activate = task  # computes the stale stream on demand
                all_tasks.extend(tasks)
                for iface in node._interfaces.values():
                    iface.schedule = schedule
                    if iface.end == TAIL:
                        iface.edge.tail = iface
                    else:
                        iface.edge.head = iface
                    if iface.dependents:  # a DirectObserver, attached as it is (no wrapper)
                        # checked per interface: attaching one may replay a message whose
                        # consumer is then skipped, and the next ones must see that
                        iface.source._attach_engine(iface, propagator.skipped)
                for task in tasks:
                    if not task.deps:
                        schedule(task)
        finally:
            propagator._batch_depth -= 1

    def batch(self) -> AbstractContextManager[None]:
        """Defer propagation until the block exits, so several pushes form one wave.

        Use as ``with graph.batch():``; the wave runs when the block exits without an exception
        (GraphError here if the graph was disposed)."""
        self._check_alive()
        return self._propagator.batch()

    def set_tracer(self, tracer: Any) -> None:
        """Record every message emission and every marginal of this graph into ``tracer`` (a
        :class:`rxspike.tracing.Tracer`; None: stop), including nodes and edges added later.
        Tracing off costs one attribute test per emission."""
        self._tracer = tracer
        self._propagator.observed += 1  # (a traced wave is interpreted)
        for node in self.nodes.values():
            node.set_tracer(tracer)
        for edge in self.edges.values():
            edge.set_tracer(tracer)

    def dispose(self) -> None:
        """Unsubscribe every node, complete every stream, drop pending work and release the
        graph's objects.

        Afterwards nothing is emitted; pushes and new edges/nodes raise GraphError; subscribing
        to a stream of the graph completes immediately. The graph forgets its nodes and edges
        (``nodes`` and ``edges`` are empty) and cuts the references between its nodes,
        interfaces, tasks, edges and streams that form reference cycles (an edge's ``tail`` and
        ``head`` and an interface's ``node`` become None; a node keeps its name, parameters
        and interfaces, an interface its edge), so that reference counting frees them at once
        instead of leaving cyclic garbage for Python's collector.
        """
        if self._disposed:
            return
        self._disposed = True
        self._propagator.clear()
        self._propagator.planner = None
        self._errors._close()
        if self._free_energy is not None:
            self._free_energy.dispose()
        edges = self.edges
        self.edges, self.nodes, self._tasks, self._new_edges = {}, {}, [], []
        # completing a stream stops its observers: the node interfaces, the marginals' watches
        # (their on_completed only sets is_stopped) and the user's subscriptions
        for edge in edges.values():
            edge.forward._close()
            edge.backward._close()
            marginal = edge._marginal
            if marginal is not None:
                marginal.stream._close()
                del marginal.edge  # marginal <-> edge
            # every interface is one end of one edge
            for iface in (edge.tail, edge.head):
                if iface is not None:
                    iface.node = None  # interface <-> node
                    iface.compute = None  # interface -> a rule bound to the node
                    iface.dependents.clear()  # interface <-> interface
                    iface.deps = ()
            edge.tail = edge.head = None  # edge <-> interface

    @property
    def disposed(self) -> bool:
        """Whether :meth:`dispose` was called."""
        return self._disposed

    def _check_alive(self) -> None:
        if self._disposed:
            raise GraphError("the factor graph was disposed")

    def _check_end(self, node: Node, edge: Edge, end: str) -> None:
        if self.edges.get(edge.name) is not edge:
            raise GraphError(f"node {node.name!r}: edge {edge.name!r} belongs to another graph")
        attached = edge.tail if end == TAIL else edge.head
        if attached is not None:
            owner = attached.node
            assert owner is not None  # an interface of this live graph
            raise GraphError(
                f"node {node.name!r}: the {end} of edge {edge.name!r} is already attached to "
                f"node {owner.name!r}"
            )

    def _same(self, new: Any, previous: Any) -> bool:
        if new is previous:
            return True
        return self.suppress and bool(new.allclose(previous, rtol=self.rtol, atol=self.atol))

    def _prepare(self) -> None:
        """Recompute heights; emit flat messages on open ends and on streams closing cycles."""
        back = compute_heights(self._tasks)
        self.is_loopy = self.is_loopy or bool(back)
        for stream in back:  # loopy BP starts the messages that close cycles from flat
            if stream.value is None:
                stream.on_next(Gaussian.flat(stream.producer.dim))
        # an end is open if no node was attached by its first wave: only new edges are checked
        new, self._new_edges = self._new_edges, []
        for edge in new:
            if edge.tail is None:
                edge.forward.on_next(Gaussian.flat(edge.dim))
            if edge.head is None:
                edge.backward.on_next(Gaussian.flat(edge.dim))
