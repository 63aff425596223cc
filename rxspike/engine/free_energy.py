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

Three exact cancellations keep equal terms of opposite sign from being computed (see
:class:`FreeEnergy`): a one-interface source's entropy against its edge's; the entropy of a
linear-Gaussian node's belief on its only free variable (the other one clamped, as in a Kalman
update) against one unit of that edge's; and a *chain*, a source followed by normalised
conditional densities (``N(out; A in + b, Q)``, ``Q`` PD), whose terms and inner entropies sum to
one term read off the chain's last forward message: on a filter slice the whole free energy is
``-log N(y; C m + b, C V C^T + R)`` from the transition's forward message ``N(m, V)``. A
source's edge marginal is read from the neighbouring linear-Gaussian node's joint belief, so the
message to the source is not needed.

Cost: subscribing makes every message the terms read computed each wave (otherwise messages
nobody listens to stay stale): all of them except the observed data's forward messages and the
messages to sources whose neighbour lends its belief. Each read stream is watched (a message
schedules the task), except, on a graph without suppression, a source's message that its
linear-Gaussian neighbour always relays to a watched stream. On top of that, one small dense
solve per stochastic node outside the chains, one entropy per remaining edge term and one
density per chain.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

from rxspike.engine.node import Pending
from rxspike.engine.stream import Stream, TaskObserver
from rxspike.errors import MessageError, RuleError
from rxspike.rules.energy import (
    Moments,
    density_energy,
    edge_entropy,
    is_density,
    moments_entropy,
    predictive,
    product_entropy,
)

if TYPE_CHECKING:
    from rxspike.engine.graph import FactorGraph

__all__ = ["FreeEnergyTerms"]

_INF = math.inf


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


class _Layout:
    """What one graph structure asks of the free energy, worked out once per structure.

    Attributes:
        key: ``(graph._version, graph.suppress)``: the graph counts its structural changes
            (edges and nodes are only ever added, and an end is attached only by adding a
            node), so the count identifies the structure (``suppress`` decides which streams
            need a watch).
        terms: ``(node, slot, ends)`` of every node but the reduced sources. ``slot >= 0`` for a
            node that lends its belief marginals (``energy_beliefs``, kept in
            ``beliefs[slot]``), else -1. ``ends`` (None unless the node lends and has two
            interfaces): per interface, its edge if that edge has an entropy term, else None.
            When the node's belief has that variable as its only free one in a wave (the other
            clamped), the belief is the edge's marginal and its entropy cancels one unit of the
            edge's.
        sources: ``(source, edge, slot, index, id(other end node))`` of every single-interface
            source (``energy_given``) whose edge's other end is a node with two or more
            interfaces: its entropy cancels against its edge's (see :class:`FreeEnergy`).
            ``slot >= 0``: the edge marginal is ``beliefs[slot][index]``, from the other end's
            joint belief (the source's inbound message is then not needed); ``-1``: from the
            source's own ``energy_terms`` (``forward * backward``).
        data: The ``Data`` nodes (``clamps``): an observation's term is ``(0, 0)`` and a missing
            one's is None (a constant factor), so they add nothing and are only listed in the
            breakdown.
        edges: ``(edge, id(tail node), id(head node))`` of every other edge that is not clamped
            (an open end has id 0, never a present node).
        streams: The message streams the terms read, less those of sources whose every message
            is relayed to a watched stream in the same wave (:func:`_relayed`).
        beliefs: One slot per lending node, rewritten each wave.
        chains: The chains folded (:class:`_Chain`; empty unless built with ``chains``). A chain
            ending in data is in ``terms`` (``slot = -1``); one ending at a lending node is in
            ``sources``, with that node's slot.
        fast: The same graph's layout with its chains folded (None when it has none): the sum
            used unless the breakdown is observed or a chain falls back.
        observed: With ``chains``: the chains when every term is a chain ending in data (a
            filter slice), else None. On the graph's own layout: the same list when each of
            them is 2-D (:meth:`FreeEnergy.run` adds them in its own frame), else None.
    """

    __slots__ = (
        "beliefs",
        "chains",
        "data",
        "edges",
        "fast",
        "key",
        "observed",
        "sources",
        "streams",
        "terms",
    )

    def __init__(self, graph: FactorGraph, chains: bool = False) -> None:
        self.key = (graph._version, graph.suppress)
        reduced: dict[int, tuple[Any, Any, Any]] = {}  # id(source) -> (source, edge, other end)
        for node in graph.nodes.values():
            interfaces = node._interfaces
            if len(interfaces) != 1 or not callable(getattr(node, "energy_given", None)):
                continue
            (iface,) = interfaces.values()
            edge = iface.edge
            other = edge.head if iface is edge.tail else edge.tail
            owner = None if other is None else other.node
            if other is not None and owner is not None and len(owner._interfaces) >= 2:
                reduced[id(node)] = (node, edge, other)
        found: list[_Chain] = []
        folded: set[int] = set()  # ids of the nodes and edges of the chains
        if chains:
            for source, edge, _ in list(reduced.values()):
                chain = _Chain.find(source, edge)
                if chain is not None:
                    found.append(chain)
                    del reduced[id(source)]
                    folded.update(id(item) for item in (source, *chain.nodes, *chain.edges))
        slots: dict[int, int] = {}
        for node in graph.nodes.values():
            if id(node) not in reduced and id(node) not in folded and _lends(node):
                slots[id(node)] = len(slots)
        self.beliefs: list[Any] = [None] * len(slots)
        self.sources: list[tuple[Any, Any, int, int, int]] = []
        borrowed: set[int] = set()  # ids of the streams no term reads
        for node, edge, other in reduced.values():
            slot = slots.get(id(other.node), -1)
            index = list(other.node._interfaces).index(other.name)
            self.sources.append((node, edge, slot, index, id(other.node)))
            if slot >= 0:
                borrowed.add(id(other.outbound))  # the source's inbound message
        self.terms: list[tuple[Any, int, Any]] = []
        for chain in found:
            if chain.data is not None:  # ends in an observation: a term of its own
                self.terms.append((chain, -1, None))
                continue
            end = chain.edges[-1].head  # a lending node: its belief gives the edge marginal
            index = list(end.node._interfaces).index(end.name)
            self.sources.append((chain, chain.edges[-1], slots[id(end.node)], index, 0))
        skip = {id(edge) for _, edge, _ in reduced.values()} | folded
        self.edges: list[tuple[Any, int, int]] = []
        self.streams: list[Any] = []
        entropic: set[int] = set()
        for edge in graph.edges.values():
            clamped = _clamped(edge)
            if not clamped and id(edge) not in skip:
                entropic.add(id(edge))
                tail, head = edge.tail, edge.head
                self.edges.append(
                    (
                        edge,
                        0 if tail is None else id(tail.node),
                        0 if head is None else id(head.node),
                    )
                )
            # observed data: its forward message is never read
            for stream in (edge.backward,) if clamped else (edge.backward, edge.forward):
                if id(stream) not in borrowed:
                    self.streams.append(stream)
        if not graph.suppress:
            relayed = _relayed(graph, self.streams)
            self.streams = [stream for stream in self.streams if id(stream) not in relayed]
        self.data: list[Any] = []
        for node in graph.nodes.values():
            if id(node) in reduced or id(node) in folded:
                continue
            if getattr(node, "clamps", False):
                self.data.append(node)
                continue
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
        self.chains = found
        # the chains, when each ends in data and nothing else has a term (a filter slice)
        self.observed: list[_Chain] | None = None
        if found and not self.sources and not self.edges:
            if all(isinstance(node, _Chain) for node, _, _ in self.terms):
                self.observed = [chain for chain, _, _ in self.terms]
        self.fast: _Layout | None = None
        if not chains and any(_Chain.find(node, edge) for node, edge, _ in reduced.values()):
            fast = _Layout(graph, True)  # the same sum with the chains folded (see FreeEnergy)
            if fast.chains:
                self.fast = fast
                if fast.observed is not None and all(c.constants for c in fast.observed):
                    self.observed = fast.observed  # FreeEnergy.run sums them in its frame


class _Fallback(Exception):
    """A chain's identity does not hold in this wave (a flat, point-mass or improper source, a
    deterministic node): the free energy is assembled without the chains."""


class _Chain:
    """A source ``f_s`` sending forward into ``a_1 -> ... -> a_k``, each a normalised density of
    its ``out`` given its ``in`` (``N(out; A in + b, Q)``, ``Q`` PD), folded into one term (see
    :class:`FreeEnergy`): its ``U - H`` is ``-E_q[log o_k]`` (``o_k`` the last forward message,
    ``q`` the belief of the lending node at the end), or ``-log o_k(y)`` when the last output is
    observed at ``y`` (0 when it is missing).

    Attributes:
        source, nodes: ``f_s`` and ``a_1 ... a_k``.
        edges: The source's edge and every ``a_j``'s output edge (the last one ends at the data,
            or at the lending node whose belief gives ``q``).
        data: The ``Data`` node observing the last output, or None.
        name: For error messages (a chain never reports one: it falls back).
    """

    __slots__ = (
        "constants",
        "data",
        "edges",
        "into",
        "name",
        "nodes",
        "normalised",
        "point",
        "sent",
        "source",
    )

    def __init__(self, source: Any, nodes: list[Any], edges: list[Any], data: Any) -> None:
        self.source, self.nodes, self.edges, self.data = source, nodes, edges, data
        self.name = " -> ".join([source.name, *[node.name for node in nodes]])
        self.normalised = False
        last = nodes[-1]._interfaces
        # the source's message as sent, the last node's inbound messages, and (ending in data)
        # the last node's constants for predictive
        self.sent, self.into, self.point = edges[0].forward, last["in"].inbound, last["out"].inbound
        self.constants = nodes[-1].constants() if data is not None else None

    @classmethod
    def find(cls, source: Any, edge: Any) -> _Chain | None:
        """The chain from ``source`` (on ``edge``), or None when the source is not the tail of
        ``edge`` or no normalised-density node follows it."""
        tail = edge.tail
        if tail is None or tail.node is not source:
            return None
        nodes: list[Any] = []
        edges = [edge]
        end = edge.head
        while end is not None and end.name == "in" and _conditional(end.node):
            nodes.append(end.node)
            edge = end.node._interfaces["out"].edge
            edges.append(edge)
            end = edge.head
            if end is not None and getattr(end.node, "clamps", False):
                return cls(source, nodes, edges, end.node)
        if end is None or not _lends(end.node):  # the last node's belief gives q instead
            if nodes:
                nodes.pop()
                edges.pop()
        return cls(source, nodes, edges, None) if nodes else None

    def _check(self) -> None:
        """Raise _Fallback unless the identity holds: the source is a normalisable density and
        every node's ``Q`` is positive definite."""
        message = self.source.message
        if message is None or not is_density(message):
            raise _Fallback
        if not self.normalised:
            try:
                normalised = all([node.normalised() for node in self.nodes])
            except MessageError:
                raise _Fallback from None
            if not normalised:
                raise _Fallback
            self.normalised = True  # parameters are fixed once a node is built

    def energy_given(self, q: Moments | None) -> float:
        """``-E_q[log o_k]``: ``q`` the end node's belief on the last edge."""
        self._check()
        forward = self.edges[-1].forward.value
        if forward is None or q is None:
            raise _Fallback
        try:
            return density_energy(forward, q)
        except MessageError:
            raise _Fallback from None

    def energy_terms(self) -> tuple[float, float]:
        """``(-log o_k(y), 0)`` for an observation ``y``, ``(0, 0)`` when it is missing."""
        return self.observed(), 0.0

    def observed(self) -> float:
        """``-log o_k(y)`` (``o_k`` from the last node's inbound message on ``in``), 0 when the
        observation is missing; Pending before the first one."""
        if not self.normalised:
            self._check()
        message = self.source.message
        if message is None or not is_density(message):
            raise _Fallback
        last = self.nodes[-1]
        point = last.latest("out")  # the data's message
        if point.is_flat:
            return 0.0
        if not point.is_point:
            raise _Fallback
        try:
            energy: float = last.energy_at(last.latest("in"), point)
            return energy
        except MessageError:
            raise _Fallback from None


def _relayed(graph: FactorGraph, streams: list[Any]) -> set[int]:
    """The ids of the source streams (a ``Prior``'s, an ``Evidence``'s or a ``Data`` node's
    message: an outbound with no dependencies) in ``streams`` that need no watch, on a graph
    that does not suppress unchanged emissions: the source's neighbour is a ``LinearGaussian`` or
    ``GaussianNode``, whose rule on its other interface depends only on the source's message and
    always emits (a message or an error), and that outbound is in ``streams``. Every message of
    the source then makes a watched stream emit in the same wave, which schedules the free
    energy; the source's own stream keeps a single observer (its neighbour)."""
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
        edge = iface.edge
        other = edge.head if iface is edge.tail else edge.tail
        owner = None if other is None else other.node
        if owner is None or not callable(getattr(owner, "energy_at", None)):
            continue
        relays = [i for i in owner._interfaces.values() if i is not other]
        if len(relays) == 1 and id(relays[0].outbound) in watched:
            relayed.add(id(iface.outbound))
    return relayed


def _conditional(node: Any) -> bool:
    """Whether ``node`` may be folded into a chain: a lending node with interfaces ``in`` and
    ``out`` whose factor can be a normalised density of ``out`` given ``in`` (``energy_at``)."""
    return (
        callable(getattr(node, "energy_at", None))
        and _lends(node)
        and list(node._interfaces) == ["in", "out"]
    )


def _lends(node: Any) -> bool:
    """Whether ``node`` gives its joint belief's marginals (``energy_beliefs``): exact
    sum-product messages, so each equals its edge's ``forward * backward``."""
    return bool(getattr(node, "lends_beliefs", False)) and callable(
        getattr(node, "energy_beliefs", None)
    )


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
    cancellations. A source with one interface (``Prior``, ``Evidence``: ``energy_given``) has the
    local belief ``q_a ~ f_a * (inbound message)``, and its outbound message *is* ``f_a``, so
    ``q_a`` is the edge marginal ``q_i``: when the edge's other end is a node with two or more
    interfaces (``deg_i = 2``), ``-H[q_a]`` and ``+(deg_i - 1) H[q_i]`` are equal and opposite,
    and neither is computed. The source adds its ``U_a = -E_{q_i}[log f_a]`` only. If that other
    node lends its belief marginals (``LinearGaussian``, ``GaussianNode``: exact rules, so its
    joint belief's marginal on the edge is ``forward * backward``), ``q_i`` is read from its
    joint belief, which its own term factorises anyway, and the source's inbound message is not
    watched (nothing computes it unless something else listens).

    The second: a lending node whose belief has one free variable in a wave (its other inbound
    message a point mass, e.g. an observed output) has that edge's marginal as its belief (exact
    messages), so its ``-H[q_a]`` cancels one unit of the edge's ``(deg_i - 1) H[q_i]``; it adds
    ``U_a`` only, and the edge's coefficient is lowered (to 0 on a chain: no entropy computed).

    The third folds a chain (:class:`_Chain`): a source ``s`` that sends the density ``f_s``
    forward into a node ``a`` whose factor ``f_a = N(out; A in + b, Q)`` (``Q`` PD) is a
    normalised density of ``out`` given ``in``. With exact messages, ``q_a = f_a f_s n / Z_a``
    (``n`` the inbound message on ``out``), and ``a``'s forward message ``o = int f_a f_s d in``
    is a normalised density with ``Z_a = int o n``. Then ``U_s + U_a - H[q_a] = -log Z_a +
    E_q[log n]`` and, with the entropy of ``q_out = o n / Z_a``, ``U_s + U_a - H[q_a] +
    H[q_out] = -E_{q_out}[log o]``: the pair is one source on ``out`` whose factor is ``o``. It
    folds again into the next such node, and ends (a) at a node that lends its belief, which
    gives ``q_out`` (the chain adds ``-E_{q_out}[log o_k]``, :func:`density_energy`, and the
    end's own term is computed as usual) or (b) in ``Data``: an observation ``y`` clamps
    ``out`` (no entropy), and the chain adds ``-log Z = -log o_k(y)`` (``energy_at``: for a
    filter slice, ``-log N(y; C m + b, C V C^T + R)``, ``N(m, V)`` the transition's forward
    message); a missing one adds ``-log int o_k = 0``. Each wave the chain checks that the
    identity holds: the source is a normalisable density (a flat, point-mass or improper source
    falls back to the sum without chains) and every ``Q`` is positive definite. The forward
    messages are read as they stand on their streams, like the marginals: the graph's rules
    computed them from the current inbound messages (equal to the rule's output up to the
    suppression tolerance of a graph that suppresses unchanged emissions).

    All three are identities, not approximations: the value is the same Bethe sum. The breakdown
    (``free_energy_terms``) lists every term as if nothing cancelled: ``(U_a, H[q_a])`` per node
    (``H[q_a] = H[q_i]`` for a source) and ``(deg_i - 1, H[q_i])`` per edge, computed only when
    it has an observer (then without the chains: every node's own term).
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

    def run(self) -> None:
        stream, terms = self.stream, self.terms
        layout, graph = self.layout, self.graph
        if (
            layout is not None
            and (observed := layout.observed) is not None
            and stream.observers
            and not terms.observers
            and self.failure is None
            and layout.key == (graph._version, graph.suppress)
        ):
            # the sum is chains ending in data (a filter slice): 2-D ones in one call each, in
            # this frame; anything else (None) is left to _compute
            summed = 0.0
            for chain in observed:
                density, into, point = chain.sent.value, chain.into.value, chain.point.value
                if density is None or into is None or point is None or not chain.normalised:
                    break
                constants = chain.constants
                assert constants is not None  # observed chains have their constants
                value = predictive(into, point, constants, density)
                if value is None:
                    break
                summed += value
            else:  # every chain summed
                if -_INF < summed < _INF:  # finite (not NaN, not inf)
                    stream.on_next(summed)
                    return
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
            propagator = graph._propagator
            if propagator.journal is not None:  # rollback policy: nothing for this wave
                propagator.report(exc)
                return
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
        layout = self._layout()
        fast = layout.fast
        if fast is not None and not detail:
            try:
                if fast.observed is None:
                    return self._assemble(fast, False)
                total = 0.0  # every term is a chain ending in data
                for chain in fast.observed:
                    total += chain.observed()
                if math.isfinite(total):
                    return total, {}, {}
            except _Fallback:
                pass
            except Pending:
                return None, {}, {}
        return self._assemble(layout, detail)

    def _assemble(
        self, layout: _Layout, detail: bool
    ) -> tuple[float | None, dict[str, tuple[float, float]], dict[str, tuple[int, float]]]:
        graph = self.graph
        nodes: dict[str, tuple[float, float]] = {}
        edges: dict[str, tuple[int, float]] = {}
        present: set[int] = set()
        cut: dict[int, int] = {}  # id(edge) -> units of its entropy cancelled this wave
        total = 0.0
        beliefs = layout.beliefs
        wave = graph._propagator.wave
        node = None
        try:  # one handler for the loops (free in CPython 3.11 until something raises)
            for node, slot, ends in layout.terms:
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
                for node in layout.data:
                    part = node.energy_terms()
                    if part is not None:
                        nodes[node.name] = part
            for node, edge, slot, index, other in layout.sources:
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
            return None, nodes, edges
        except _Fallback:
            raise
        except Exception as exc:
            assert node is not None  # raised in the loop over the nodes
            error = RuleError(
                f"free energy of node {node.name!r} ({type(node).__name__}) failed: "
                f"{type(exc).__name__}: {exc}"
            )
            error.__cause__ = exc
            raise error from exc
        for edge, tail, head in layout.edges:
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
            total += coefficient * entropy
            if detail and degree:
                edges[edge.name] = (degree, entropy)
        if not math.isfinite(total):
            raise RuleError(f"free energy: the total is not finite ({total!r})")
        return total, nodes, edges
