"""The Bethe free energy of a factor graph as a stream (``graph.free_energy``).

Per wave, after the messages and the marginals settled (the propagator's last phase)::

    F = sum over nodes a of (U_a - H[q_a]) + sum over edges i of (deg_i - 1) H[q_i]

``U_a - H[q_a]`` comes from each node's :meth:`~rxspike.engine.node.Node.energy_terms` (pure
rules in :mod:`rxspike.rules.energy`), ``q_i = forward * backward`` is the edge marginal and
``deg_i`` counts the edge's attached ends whose node takes part. Point-mass edges (observed data,
known controls) are clamped constants and have no entropy term; a flat source (a ``Data`` node
with a missing observation, a flat ``Prior``/``Evidence``) is a constant factor and drops out, as
does the open end of an edge. On a tree with exact messages ``F = -log Z``: for a state-space
model, ``-log p(y_1:N)``.

Cost: subscribing makes every message of the graph computed each wave (otherwise messages
nobody listens to stay stale), plus one small dense solve per stochastic node and one entropy per
non-clamped edge of degree 2 or more.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

from rxspike.engine.node import Pending
from rxspike.engine.stream import Stream, TaskObserver
from rxspike.errors import RuleError
from rxspike.rules.energy import edge_entropy, product_entropy

if TYPE_CHECKING:
    from rxspike.engine.graph import FactorGraph

__all__ = ["FreeEnergyTerms"]


@dataclass(frozen=True)
class FreeEnergyTerms:
    """One wave's free energy with its per-node and per-edge parts (nats).

    Attributes:
        total: ``F``.
        nodes: Node name -> ``(U_a, H[q_a])`` for every node that takes part (flat sources are
            left out); the node's contribution is ``U_a - H[q_a]``.
        edges: Edge name -> ``(deg_i - 1, H[q_i])`` for every non-clamped edge with
            ``deg_i >= 2``; the edge's contribution is their product.
    """

    total: float
    nodes: dict[str, tuple[float, float]]
    edges: dict[str, tuple[int, float]]


def _clamped(edge: Any) -> bool:
    """Whether the edge's head is a ``Data`` node: the edge is observed (a point mass, clamped)
    or missing (the node is a constant factor), and has no entropy term either way."""
    head = edge.head
    return head is not None and getattr(head.node, "clamps", False)


def _free_edges(graph: FactorGraph) -> list[tuple[Any, int, int]]:
    """``(edge, id(tail node), id(head node))`` of every edge that is not clamped (observed or
    missing data has no entropy term); an open end has id 0 (never a present node)."""
    out = []
    for edge in graph.edges.values():
        if not _clamped(edge):
            tail, head = edge.tail, edge.head
            out.append(
                (edge, 0 if tail is None else id(tail.node), 0 if head is None else id(head.node))
            )
    return out


class FreeEnergy:
    """The task computing a graph's free energy (created by ``graph.free_energy``)."""

    __slots__ = (
        "count",
        "failure",
        "graph",
        "height",
        "label",
        "layout",
        "scheduled",
        "stream",
        "terms",
        "watched",
        "wave",
    )

    def __init__(self, graph: FactorGraph) -> None:
        self.graph = graph
        self.label = "free_energy"
        self.stream: Stream[float] = Stream("free_energy")
        self.terms: Stream[FreeEnergyTerms] = Stream("free_energy.terms")
        for stream in (self.stream, self.terms):
            stream.stale = True
            stream.activate = self._activate
        self.watched: dict[int, TaskObserver] = {}
        # (number of nodes, number of edges) -> the nodes, and the non-clamped edges with their
        # end nodes: nodes and edges are only ever added, and an end is attached only by adding
        # a node, so the counts identify the structure
        self.layout: tuple[tuple[int, int], list[Any], list[tuple[Any, int, int]]] | None = None
        self.failure: Exception | None = None
        self.height = 0
        self.scheduled = False
        self.wave = -1
        self.count = 0

    def _activate(self) -> None:
        propagator = self.graph._propagator
        with propagator.batch():
            self.watch_all()
            propagator.schedule_last(self)

    def watch_all(self) -> None:
        """Subscribe to every message stream of the graph not watched yet."""
        schedule = self.graph._propagator.schedule_last
        for edge in self.graph.edges.values():
            streams = [edge.backward]
            if not _clamped(edge):  # observed data: its forward message is never read
                streams.append(edge.forward)
            for stream in streams:
                if id(stream) not in self.watched:
                    watch = TaskObserver(self, stream, schedule)
                    self.watched[id(stream)] = watch
                    stream._attach(watch, False)

    def dispose(self) -> None:
        for watch in self.watched.values():
            watch.dispose()
        self.watched = {}
        for stream in (self.stream, self.terms):
            stream.on_completed()
            stream.dispose()

    def run(self) -> None:
        stream, terms = self.stream, self.terms
        if stream.is_stopped and terms.is_stopped:
            return
        if not stream.observers and not terms.observers:
            stream.stale = terms.stale = True
            stream.value = terms.value = None
            return
        if self.failure is not None:
            error = self.failure
            if not isinstance(error, RuleError):
                error = RuleError(f"free energy: {type(error).__name__}: {error}")
                error.__cause__ = self.failure
            stream.on_error(error)
            terms.on_error(error)
            return
        try:
            total, nodes, edges = self._compute(bool(terms.observers))
        except Exception as exc:
            stream.on_error(exc)
            terms.on_error(exc)
            return
        if total is None:
            return
        stream.on_next(total)
        if terms.observers:
            terms.on_next(FreeEnergyTerms(total, nodes, edges))

    def _compute(
        self, detail: bool
    ) -> tuple[float | None, dict[str, tuple[float, float]], dict[str, tuple[int, float]]]:
        graph = self.graph
        nodes: dict[str, tuple[float, float]] = {}
        edges: dict[str, tuple[int, float]] = {}
        present: set[int] = set()
        total = 0.0
        layout = self.layout
        key = (len(graph.nodes), len(graph.edges))
        if layout is None or layout[0] != key:
            layout = self.layout = (key, list(graph.nodes.values()), _free_edges(graph))
        node = None
        try:  # one handler for the loop (free in CPython 3.11 until something raises)
            for node in layout[1]:
                part = node.energy_terms()
                if part is not None:
                    present.add(id(node))
                    total += part[0] - part[1]
                    if detail:
                        nodes[node.name] = part
        except Pending:
            return None, nodes, edges
        except Exception as exc:
            error = RuleError(
                f"free energy of node {node.name!r} ({type(node).__name__}) failed: "  # type: ignore[union-attr]
                f"{type(exc).__name__}: {exc}"
            )
            error.__cause__ = exc
            raise error from exc
        wave = graph._propagator.wave
        for edge, tail, head in layout[2]:
            # an edge has two ends: deg_i - 1 is 1 when both nodes take part, else 0
            if tail not in present or head not in present:
                continue
            marginal = edge._marginal
            if marginal is not None and marginal.stream.observers and marginal.wave == wave:
                q = marginal.stream.value  # computed in this wave's marginal phase
            else:
                forward, backward = edge.forward.value, edge.backward.value
                if forward is None or backward is None:
                    return None, nodes, edges
                q = None
            try:
                entropy = product_entropy(forward, backward) if q is None else edge_entropy(q)
            except Exception as exc:
                error = RuleError(
                    f"free energy: entropy of edge {edge.name!r} failed: {type(exc).__name__}: "
                    f"{exc}"
                )
                error.__cause__ = exc
                raise error from exc
            if entropy is None:
                continue
            total += entropy
            if detail:
                edges[edge.name] = (1, entropy)
        if not math.isfinite(total):
            raise RuleError(f"free energy: the total is not finite ({total!r})")
        return total, nodes, edges
