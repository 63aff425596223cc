"""The Bethe free energy of a factor graph as a stream (``graph.free_energy``).

Per wave, after the messages and the marginals settled (the propagator's last phase)::

    F = sum over nodes a of (U_a - H[q_a]) + sum over edges i of (deg_i - 1) H[q_i]

The terms come from the free-energy protocol declared on :class:`~rxspike.engine.node.Node`:
``energy_terms`` gives ``U_a - H[q_a]`` (pure rules in :mod:`rxspike.rules.energy`), and
``clamps``, ``sends_factor``/``energy_given``, ``lends_beliefs``/``energy_beliefs`` and
``energy_conditional`` say what a node lends to the exact cancellations below (the defaults lend
nothing). ``q_i = forward * backward`` is the edge marginal and ``deg_i`` counts the edge's
attached ends whose node takes part. Point-mass edges (observed data, known controls) are
clamped constants and have no entropy term; a flat source (a ``Data`` node with a missing
observation, a flat ``Prior``/``Evidence``) is a constant factor and drops out, as does the open
end of an edge. On a tree with exact messages ``F = -log Z``: for a state-space model,
``-log p(y_1:N)``.

One route assembles the sum (:class:`FreeEnergy`): the layout of a graph structure is a list of
chains and one :class:`_Sum` of the other nodes and edges; a chain is a term whose value is read
off one message when its identity holds in the wave, else the :class:`_Sum` of its own members.
On a filter slice the whole free energy is then ``-log N(y; C m + b, C V C^T + R)`` from the
transition's forward message ``N(m, V)``.

Cost: subscribing makes every message the terms read computed each wave (otherwise messages
nobody listens to stay stale): all of them except the observed data's forward messages and the
messages to sources whose neighbour lends its belief. Each read stream is watched (a message
schedules the task), except, on a graph without suppression, a source's message that its
belief-lending neighbour always relays to a watched stream. On top of that, one small dense
solve per stochastic node outside the chains, one entropy per remaining edge term and one
compiled predictive density per chain. A compiled wave (:mod:`rxspike.engine._plan`) whose
free energy is its chains' terms computes them as instructions of its program and emits the
sum itself; this task then runs only where a chain's test fails, the breakdown is observed or
an error is to be reported.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

from rxspike.engine.node import Pending
from rxspike.engine.stream import Stream, TaskObserver
from rxspike.errors import RuleError
from rxspike.rules.energy import (
    edge_entropy,
    is_density,
    moments_entropy,
    predictive,
    predictive_constants,
    product_entropy,
)

if TYPE_CHECKING:
    import numpy as np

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
    """Whether the edge's head is a node that ``clamps`` it (``Data``): the edge is observed (a
    point mass) or missing (the node is a constant factor), and has no entropy term either way."""
    head = edge.head
    return head is not None and head.node is not None and head.node.clamps


def _other_end(iface: Any) -> Any:
    """The other end (an interface, or None: open) of ``iface``'s edge."""
    edge = iface.edge
    return edge.head if iface is edge.tail else edge.tail


class _Sum:
    """The Bethe sum over some nodes and the edges among them, with the two cancellations of
    :class:`FreeEnergy` worked out once per structure (no edge of the set ends at a node
    outside it, except at the open ends and in ``Data``).

    Attributes:
        terms: ``(node, slot, ends)`` of every node but the reduced sources and the data.
            ``slot >= 0`` for a node that ``lends_beliefs`` (its belief's marginals kept in
            ``beliefs[slot]``), else -1. ``ends`` (None unless the node lends and has two
            interfaces): per interface, its edge if that edge has an entropy term, else None.
            When the node's belief has that variable as its only free one in a wave (the other
            clamped), the belief is the edge's marginal and its entropy cancels one unit of the
            edge's.
        sources: ``(source, edge, slot, index, id(other end node))`` of every node that
            ``sends_factor`` whose edge's other end is a node with two or more interfaces: its
            entropy cancels against its edge's. ``slot >= 0``: the edge marginal is
            ``beliefs[slot][index]``, from the other end's joint belief (the source's inbound
            message is then not needed); ``-1``: from the source's own ``energy_terms``.
        data: The nodes that ``clamps``: an observation's term is ``(0, 0)`` and a missing
            one's is None (a constant factor), so they add nothing and are only listed in the
            breakdown.
        edges: ``(edge, id(tail node), id(head node))`` of every other edge that is not clamped
            (an open end has id 0, never a present node).
        beliefs: One slot per lending node, rewritten each wave.
    """

    __slots__ = ("beliefs", "data", "edges", "sources", "terms")

    def __init__(
        self,
        nodes: list[Any],
        edges: list[Any],
        reduced: dict[int, tuple[Any, Any, Any]],
        skip: set[int],
    ) -> None:
        slots: dict[int, int] = {}
        for node in nodes:
            if id(node) not in reduced and node.lends_beliefs:
                slots[id(node)] = len(slots)
        self.beliefs: list[Any] = [None] * len(slots)
        self.sources: list[tuple[Any, Any, int, int, int]] = []
        self.terms: list[tuple[Any, int, Any]] = []
        self.data: list[Any] = []
        self.edges: list[tuple[Any, int, int]] = []
        entropic: set[int] = set()
        for edge in edges:
            if id(edge) not in skip and not _clamped(edge):
                entropic.add(id(edge))
                tail, head = edge.tail, edge.head
                self.edges.append(
                    (
                        edge,
                        0 if tail is None else id(tail.node),
                        0 if head is None else id(head.node),
                    )
                )
        for node in nodes:
            if id(node) in reduced:
                _, edge, other = reduced[id(node)]
                index = list(other.node._interfaces).index(other.name)
                slot = slots.get(id(other.node), -1)
                self.sources.append((node, edge, slot, index, id(other.node)))
            elif node.clamps:
                self.data.append(node)
            else:
                slot = slots.get(id(node), -1)
                ends = None
                if slot >= 0 and len(node._interfaces) == 2:
                    ends = [
                        iface.edge if id(iface.edge) in entropic else None
                        for iface in node._interfaces.values()
                    ]
                    if not any(ends):
                        ends = None
                self.terms.append((node, slot, ends))

    def total(
        self,
        detail: bool,
        nodes: dict[str, tuple[float, float]],
        edges: dict[str, tuple[int, float]],
        wave: int,
    ) -> float | None:
        """This wave's sum (nats; None while a message is missing), recording the breakdown in
        ``nodes`` and ``edges`` with ``detail``. A failing term raises RuleError naming its node
        or edge."""
        present: set[int] = set()
        cut: dict[int, int] = {}  # id(edge) -> units of its entropy cancelled this wave
        total = 0.0
        beliefs = self.beliefs
        node = None
        try:  # one handler for the loops (free in CPython 3.11 until something raises)
            for node, slot, ends in self.terms:
                if slot < 0:
                    part = node.energy_terms()
                    if part is None:
                        continue
                    U, H = part
                else:
                    U, H, lent = node.energy_beliefs()
                    beliefs[slot] = lent
                present.add(id(node))
                if detail:
                    nodes[node.name] = (U, H)
                if ends is not None and (lent[0] is None) != (lent[1] is None):
                    # one free variable: the belief is its edge's marginal, its entropy one
                    # unit of the edge's (if that edge has an entropy term)
                    edge = ends[0] if lent[1] is None else ends[1]
                    if edge is not None:
                        key = id(edge)
                        cut[key] = cut.get(key, 0) + 1
                        total += U
                        continue
                total += U - H
            if detail:
                for node in self.data:
                    part = node.energy_terms()
                    if part is not None:
                        nodes[node.name] = part
            for node, edge, slot, index, other in self.sources:
                if slot >= 0:
                    q = beliefs[slot][index]
                    U = node.energy_given(q)
                    if U is None:
                        continue
                    total += U  # - H[q_a] + H[q_i] = 0
                    if detail:
                        H = 0.0 if q is None else moments_entropy(q, "edge marginal")
                        nodes[node.name] = (U, H)
                        if q is not None:
                            edges[edge.name] = (1, H)
                    continue
                part = node.energy_terms()
                if part is None:
                    continue
                U, H = part
                cancels = other in present  # deg_i = 2: the edge's entropy is H[q_a]
                total += U if cancels else U - H
                if detail:
                    nodes[node.name] = (U, H)
                    if cancels and not node.message.is_point:
                        edges[edge.name] = (1, H)
        except Pending:
            return None
        except Exception as exc:
            assert node is not None  # raised in the loop over the nodes
            error = RuleError(
                f"free energy of node {node.name!r} ({type(node).__name__}) failed: "
                f"{type(exc).__name__}: {exc}"
            )
            error.__cause__ = exc
            raise error from exc
        for edge, tail, head in self.edges:
            # an edge has two ends: deg_i - 1 is 1 when both nodes take part, else 0; less the
            # units cancelled by nodes whose belief is this edge's marginal
            degree = 1 if tail in present and head in present else 0
            coefficient = degree - cut.get(id(edge), 0) if cut else degree
            if coefficient == 0 and not (detail and degree):
                continue
            marginal = edge._marginal
            if marginal is not None and marginal.stream.observers and marginal.wave == wave:
                q = marginal.stream.value  # computed in this wave's marginal phase
            else:
                forward, backward = edge.forward.value, edge.backward.value
                if forward is None or backward is None:
                    return None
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
            total += coefficient * entropy
            if detail and degree:
                edges[edge.name] = (degree, entropy)
        return total


class _Chain:
    """A source ``f_s`` sending forward into ``a_1 -> ... -> a_k``, each a normalised density of
    its ``out`` given its ``in`` (``energy_conditional``), the last output observed by a node
    that ``clamps`` it, folded into one term (see :class:`FreeEnergy`): ``-log o_k(y)`` (``o_k``
    the last forward message) at an observation ``y``, ``0`` when it is missing.

    Attributes:
        sent, into, point: The streams of the source's message, of the last node's inbound
            message on ``in`` and of the data's message.
        constants: The last node's ``(A, b, Q)``, packed
            (:func:`~rxspike.rules.energy.predictive_constants`).
        members: The :class:`_Sum` of the chain's nodes and edges: its value when the identity
            does not hold in a wave, or when the breakdown is observed.
    """

    __slots__ = ("constants", "into", "members", "point", "sent")

    def __init__(
        self,
        edges: list[Any],
        last: Any,
        constants: tuple[np.ndarray, np.ndarray, np.ndarray],
        members: _Sum,
    ) -> None:
        interfaces = last._interfaces
        self.sent, self.into, self.point = (
            edges[0].forward,
            interfaces["in"].inbound,
            interfaces["out"].inbound,
        )
        self.constants = predictive_constants(*constants)
        self.members = members

    @staticmethod
    def find(source: Any, edge: Any) -> tuple[list[Any], list[Any], Any] | None:
        """``(nodes, edges, constants)`` of the chain from ``source`` on ``edge``: ``a_1 ...
        a_k`` with the source's edge, every ``a_j``'s output edge and ``a_k``'s constants, or
        None when the source is not the tail of ``edge`` or no such nodes lead to data."""
        tail = edge.tail
        if tail is None or tail.node is not source:
            return None
        nodes: list[Any] = []
        edges = [edge]
        end = edge.head
        while end is not None and end.name == "in":
            node = end.node
            if list(node._interfaces) != ["in", "out"] or not node.lends_beliefs:
                return None
            constants = node.energy_conditional()
            if constants is None:
                return None
            nodes.append(node)
            edge = node._interfaces["out"].edge
            edges.append(edge)
            end = edge.head
            if end is not None and end.node.clamps:
                nodes.append(end.node)
                return nodes, edges, constants
        return None

    def value(self) -> float | None:
        """``-log o_k(y)`` when the identity holds in this wave (the source is a normalisable
        density, :func:`~rxspike.rules.energy.predictive`'s tests pass), else None."""
        density, into, point = self.sent.value, self.into.value, self.point.value
        if density is None or into is None or point is None:
            return None
        if point.is_flat:  # missing: -log of a normalised density's integral
            return 0.0 if is_density(density) else None
        return predictive(into, point, self.constants, density)


class _Layout:
    """What one graph structure asks of the free energy, worked out once per structure.

    Attributes:
        key: ``(graph._version, graph.suppress)``: the graph counts its structural changes
            (edges and nodes are only ever added, and an end is attached only by adding a
            node), so the count identifies the structure (``suppress`` decides which streams
            need a watch).
        chains: The chains folded (:class:`_Chain`).
        rest: The :class:`_Sum` of every node and edge outside the chains (None when there is
            none: a filter slice is one chain).
        streams: The message streams the terms read, less those of sources whose every message
            is relayed to a watched stream in the same wave (:func:`_relayed`).
    """

    __slots__ = ("chains", "key", "rest", "streams")

    def __init__(self, graph: FactorGraph) -> None:
        self.key = (graph._version, graph.suppress)
        reduced: dict[int, tuple[Any, Any, Any]] = {}  # id(source) -> (source, edge, other end)
        for node in graph.nodes.values():
            interfaces = node._interfaces
            if len(interfaces) != 1 or not node.sends_factor:
                continue
            (iface,) = interfaces.values()
            other = _other_end(iface)
            owner = None if other is None else other.node
            if owner is not None and len(owner._interfaces) >= 2:
                reduced[id(node)] = (node, iface.edge, other)
        skip = {id(edge) for _, edge, _ in reduced.values()}
        self.chains: list[_Chain] = []
        folded: set[int] = set()  # ids of the nodes and edges of the chains
        for source, edge, _ in reduced.values():
            found = _Chain.find(source, edge)
            if found is not None:
                nodes, edges, constants = found
                members = _Sum([source, *nodes], edges, reduced, skip)
                self.chains.append(_Chain(edges, nodes[-2], constants, members))
                folded.update(id(item) for item in (source, *nodes, *edges))
        rest = _Sum(
            [node for node in graph.nodes.values() if id(node) not in folded],
            [edge for edge in graph.edges.values() if id(edge) not in folded],
            reduced,
            skip,
        )
        self.rest = rest if rest.terms or rest.sources or rest.edges or rest.data else None
        # the messages to sources whose neighbour lends its belief: no term reads them
        borrowed = {
            id(other.outbound) for _, _, other in reduced.values() if other.node.lends_beliefs
        }
        self.streams: list[Any] = []
        for edge in graph.edges.values():
            # observed data: its forward message is never read
            for stream in (edge.backward,) if _clamped(edge) else (edge.backward, edge.forward):
                if id(stream) not in borrowed:
                    self.streams.append(stream)
        if not graph.suppress:
            relayed = _relayed(graph, self.streams)
            self.streams = [stream for stream in self.streams if id(stream) not in relayed]


def _relayed(graph: FactorGraph, streams: list[Any]) -> set[int]:
    """The ids of the source streams (a ``Prior``'s, an ``Evidence``'s or a ``Data`` node's
    message: an outbound with no dependencies) in ``streams`` that need no watch, on a graph
    that does not suppress unchanged emissions: the source's neighbour ``lends_beliefs`` (its
    rules always emit, a message or an error), has one other interface, and that interface's
    outbound is in ``streams``. Every message of the source then makes a watched stream emit in
    the same wave, which schedules the free energy; the source's own stream keeps a single
    observer (its neighbour)."""
    watched = {id(stream) for stream in streams}
    relayed: set[int] = set()
    for node in graph.nodes.values():
        interfaces = node._interfaces
        if len(interfaces) != 1:
            continue
        (iface,) = interfaces.values()
        task = node._outbounds.get(iface.name)
        if task is None or task.deps:  # not a source
            continue
        other = _other_end(iface)
        owner = None if other is None else other.node
        if owner is None or not owner.lends_beliefs:
            continue
        relays = [i for i in owner._interfaces.values() if i is not other]
        if len(relays) == 1 and id(relays[0].outbound) in watched:
            relayed.add(id(iface.outbound))
    return relayed


class _EnergyWatch(TaskObserver):
    """A :class:`TaskObserver` that schedules the free energy only if it is not pending yet:
    every message stream of the graph is watched, and all but the first message of a wave
    find it scheduled (one call saved per message)."""

    __slots__ = ()

    def on_next(self, _value: Any) -> None:
        if not self.owner.scheduled and not self.is_stopped:
            self.schedule(self.owner)


class FreeEnergy:
    """The task computing a graph's free energy (created by ``graph.free_energy``).

    Assembly: ``F = sum_a (U_a - H[q_a]) + sum_i (deg_i - 1) H[q_i]``, with three exact
    cancellations, each lent by the nodes' free-energy protocol. A source that ``sends_factor``
    (``Prior``, ``Evidence``: one interface) has the local belief ``q_a ~ f_a * (inbound
    message)``, and its outbound message *is* ``f_a``, so ``q_a`` is the edge marginal ``q_i``:
    when the edge's other end is a node with two or more interfaces (``deg_i = 2``), ``-H[q_a]``
    and ``+(deg_i - 1) H[q_i]`` are equal and opposite, and neither is computed. The source adds
    its ``U_a = -E_{q_i}[log f_a]`` only (``energy_given``). If that other node
    ``lends_beliefs`` (``LinearGaussian``, ``GaussianNode``: exact rules, so its joint belief's
    marginal on the edge is ``forward * backward``), ``q_i`` is read from its joint belief
    (``energy_beliefs``), which its own term factorises anyway, and the source's inbound message
    is not watched (nothing computes it unless something else listens).

    The second: a lending node whose belief has one free variable in a wave (its other inbound
    message a point mass, e.g. an observed output) has that edge's marginal as its belief (exact
    messages), so its ``-H[q_a]`` cancels one unit of the edge's ``(deg_i - 1) H[q_i]``; it adds
    ``U_a`` only, and the edge's coefficient is lowered.

    The third folds a chain (:class:`_Chain`): a source ``s`` that sends the density ``f_s``
    forward into a lending node ``a`` whose factor ``f_a = N(out; A in + b, Q)`` (``Q`` PD,
    ``energy_conditional``) is a normalised density of ``out`` given ``in``. With exact
    messages, ``q_a = f_a f_s n / Z_a`` (``n`` the inbound message on ``out``), and ``a``'s
    forward message ``o = int f_a f_s d in`` is a normalised density with ``Z_a = int o n``.
    Then ``U_s + U_a - H[q_a] + H[q_out] = -E_{q_out}[log o]``: the pair is one source on
    ``out`` whose factor is ``o``. It folds again into the next such node, and ends in a node
    that ``clamps`` the last output: an observation ``y`` adds ``-log Z = -log o_k(y)``
    (:func:`~rxspike.rules.energy.predictive`: for a filter slice, ``-log N(y; C m + b, C V C^T
    + R)``, ``N(m, V)`` the transition's forward message); a missing one adds ``-log int o_k =
    0``. Each wave the chain checks that the identity holds (the source is a normalisable
    density); where it does not (a flat, point-mass or improper source), or when the breakdown
    is observed, the chain's term is the sum of its members' terms. The forward messages are
    read as they stand on their streams, like the marginals: the graph's rules computed them
    from the current inbound messages (equal to the rule's output up to the suppression
    tolerance of a graph that suppresses unchanged emissions).

    All three are identities, not approximations: the value is the same Bethe sum. The breakdown
    (``free_energy_terms``) lists every term as if nothing cancelled: ``(U_a, H[q_a])`` per node
    (``H[q_a] = H[q_i]`` for a source) and ``(deg_i - 1, H[q_i])`` per edge, computed only when
    it has an observer.
    """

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
        self.layout: _Layout | None = None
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

    def _layout(self) -> _Layout:
        graph = self.graph
        layout = self.layout
        if layout is None or layout.key != (graph._version, graph.suppress):
            layout = self.layout = _Layout(graph)
            if self.watched:  # watching: the new structure may read a stream not watched yet
                scheduled, self.scheduled = self.scheduled, True  # a replay must not rerun it
                try:
                    self.watch_all()
                finally:
                    self.scheduled = scheduled
        return layout

    def watch_all(self) -> None:
        """Subscribe to every message stream the terms read, not watched yet."""
        schedule = self.graph._propagator.schedule_last
        for stream in self._layout().streams:
            if id(stream) not in self.watched:
                watch = _EnergyWatch(self, stream, schedule)
                self.watched[id(stream)] = watch
                stream._attach(watch, False)

    def dispose(self) -> None:
        for watch in self.watched.values():
            watch.dispose()
        self.watched = {}
        for stream in (self.stream, self.terms):
            stream.on_completed()
            stream.dispose()

    def emit_compiled(self, total: float, layout: _Layout) -> bool:
        """Emit ``total``, the sum of the chains of ``layout`` that a compiled wave computed
        (:mod:`rxspike.engine._plan`), as :meth:`run` would; False, with nothing emitted,
        where :meth:`run` must decide: the breakdown is observed, nobody listens, an error is
        to be reported, or the structure is no longer ``layout``'s."""
        graph = self.graph
        stream = self.stream
        if (
            self.failure is not None
            or self.terms.observers
            or not stream.observers
            or layout is not self.layout
            or layout.key != (graph._version, graph.suppress)
        ):
            return False
        self.wave = graph._propagator.wave
        stream.on_next(total)
        return True

    def run(self) -> None:
        stream, terms = self.stream, self.terms
        detail = bool(terms.observers)  # the breakdown is observed
        if not (detail or stream.observers):  # (a stopped stream has no observers)
            if not (stream.is_stopped and terms.is_stopped):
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
        # the sum (nothing while a message is missing): each chain's identity, or its
        # members' sum, and the rest's sum; with ``detail`` every member's term, into
        # ``nodes`` and ``edges``
        nodes: dict[str, tuple[float, float]] = {}
        edges: dict[str, tuple[int, float]] = {}
        graph = self.graph
        total = 0.0
        try:
            layout = self.layout
            if layout is None or layout.key != (graph._version, graph.suppress):
                layout = self._layout()
            for chain in layout.chains:
                value = None if detail else chain.value()
                if value is None:
                    value = chain.members.total(detail, nodes, edges, graph._propagator.wave)
                    if value is None:
                        return
                total += value
            rest = layout.rest
            if rest is not None:
                value = rest.total(detail, nodes, edges, graph._propagator.wave)
                if value is None:
                    return
                total += value
            if not math.isfinite(total):
                raise RuleError(f"free energy: the total is not finite ({total!r})")
        except Exception as exc:
            propagator = graph._propagator
            if propagator.journal is not None:  # rollback policy: nothing for this wave
                propagator.report(exc)
                return
            stream.on_error(exc)
            terms.on_error(exc)
            return
        stream.on_next(total)
        if detail:
            terms.on_next(FreeEnergyTerms(total, nodes, edges))
