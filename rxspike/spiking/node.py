"""The spiking transition node: a reactive ``Nonlinear`` node whose function is spiking.

The node subscribes to the forward messages on its inputs (``s_{t-1}``, ``u_t``) and to the
backward message on its output (``s_t``); whenever they change it evaluates the spiking function
at all sigma points of the unscented transform in one batched call (one run of the event-driven
simulator for all points) and emits the forward message on ``s_t`` and the backward messages on
``s_{t-1}`` and ``u_t`` from that one batch of evaluations.

Spikes are events on a stream: :attr:`SpikingNode.spikes` is a reactivex observable of
:class:`Spikes` batches, one per population and sigma point that fired in an evaluation. It
emits only when neurons fired, and nothing is assembled while no one subscribes (the node tests
for observers before building a batch). A :class:`rxspike.tracing.Tracer` attached to the node
(or to its graph, or to an agent) records the spikes by subscribing to this stream.

Every evaluation also counts, per population, the sigma points whose input was clipped to the
population's domain (:attr:`SpikingNode.clipped`, :attr:`SpikingNode.last_clipped`).
"""

from __future__ import annotations

import itertools
import time
from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from reactivex import Observable
from reactivex.abc import DisposableBase
from reactivex.subject import Subject

from rxspike.approx import Unscented
from rxspike.approx.base import Approximation
from rxspike.engine.edge import Edge
from rxspike.engine.nonlinear_node import Nonlinear
from rxspike.spiking.counts import OperationCounts
from rxspike.spiking.function import Evaluation, SpikingFunction

__all__ = ["Spikes", "SpikingNode", "spiking_node"]

_EVALUATION_IDS = itertools.count()  # process-wide: ids stay unique across nodes and graphs


@dataclass(frozen=True, eq=False)
class Spikes:
    """The spikes of one population at one sigma point of one evaluation.

    Attributes:
        node: Name of the node that evaluated.
        population: ``"<term>[<piece>]"`` (an input population) or ``"output"`` (the network
            form's output population).
        neurons: Neuron indices, int64 ``(k,)``, ``k >= 1``, sorted by neuron then time.
        times: Spike times (s from the start of the evaluation's run), float64 ``(k,)``.
        evaluation: Process-wide id of the batched evaluation (one per simulator run).
        point: Index of the sigma point (row of the evaluated batch).
    """

    node: str
    population: str
    neurons: np.ndarray
    times: np.ndarray
    evaluation: int
    point: int

    def __len__(self) -> int:
        return int(self.neurons.size)


class _Evaluator:
    """The batched ``f`` the Nonlinear node calls: evaluates the spiking function, counts the
    clipped inputs and emits the spikes (only when someone listens)."""

    batched = True

    def __init__(self, node: SpikingNode, function: SpikingFunction) -> None:
        self.node = node
        self.function = function
        self.__name__ = function.name

    def __call__(self, *inputs: np.ndarray) -> np.ndarray:
        points = self.function.stack_inputs(*inputs)
        start = time.process_time()
        ev = self.function.evaluate(points)
        cpu = time.process_time() - start
        self.node.operations += OperationCounts.of(self.function, ev, cpu)
        self.node._record(ev)
        return ev.values


class SpikingNode(Nonlinear):
    """A :class:`~rxspike.engine.nonlinear_node.Nonlinear` node evaluated by spiking neurons.

    Attributes:
        function: The :class:`~rxspike.spiking.SpikingFunction`.
        spikes: Observable of :class:`Spikes` (see the module docstring).
        clipped: Per population, the clipped inputs summed over all evaluations.
        last_clipped: Per population, the clipped inputs of the latest evaluation.
        spike_count: Spikes of all populations over all evaluations (counted whether or not
            anyone subscribes to :attr:`spikes`; no batch is built for it).
        evaluations: Batched evaluations so far (one simulator run each).
        operations: :class:`~rxspike.spiking.counts.OperationCounts` summed over all
            evaluations (what a neuromorphic chip would pay for them).
    """

    def __init__(
        self,
        name: str,
        inputs: Sequence[Edge],
        out: Edge,
        function: SpikingFunction,
        method: Approximation | None = None,
    ) -> None:
        if not isinstance(function, SpikingFunction):
            raise TypeError(
                f"SpikingNode {name!r}: function must be a SpikingFunction, got "
                f"{type(function).__name__}"
            )
        super().__init__(name, inputs, out, _Evaluator(self, function), method or Unscented())
        self.function = function
        self._subject: Subject[Spikes] = Subject()
        self.clipped: Counter[str] = Counter(dict.fromkeys(function.population_names(), 0))
        self.last_clipped: dict[str, int] = {}
        self.spike_count = 0
        self.operations = OperationCounts()
        self._tracer_subscription: DisposableBase | None = None
        self._clip_tracer: Any = None

    @property
    def spikes(self) -> Observable[Spikes]:
        """The spike batches of every evaluation of this node (hot: no replay)."""
        return self._subject

    def _record(self, ev: Evaluation) -> None:
        self.last_clipped = dict(ev.clipped)
        self.clipped.update(ev.clipped)
        self.spike_count += sum(pop.trains.n_spikes for pop in ev.spikes)
        tracer = self._clip_tracer
        if not self._subject.observers and tracer is None:
            return  # nobody listens: no batch is built
        evaluation = next(_EVALUATION_IDS)
        if tracer is not None and any(ev.clipped.values()):
            tracer.clips(self.name, ev.clipped, evaluation=evaluation)
        for pop in ev.spikes:
            trains = pop.trains
            counts = trains.counts
            per_point = counts.sum(axis=1)
            neuron = np.repeat(np.tile(np.arange(trains.n_neurons), trains.batch), counts.ravel())
            bounds = np.concatenate(([0], np.cumsum(per_point)))
            for b in np.flatnonzero(per_point):
                lo, hi = bounds[b], bounds[b + 1]
                self._subject.on_next(
                    Spikes(
                        self.name,
                        pop.population,
                        neuron[lo:hi],
                        trains.times[lo:hi],
                        evaluation,
                        int(b),
                    )
                )

    def set_function(self, function: SpikingFunction) -> None:
        """Evaluate ``function`` from the next evaluation on: the same populations with other
        decoders (e.g. adapted online by :class:`rxspike.learning.OnlineTransition`); the node,
        its graph and its subscribers stay as they are.

        Raises:
            TypeError: ``function`` is not a SpikingFunction with the same populations.
        """
        if not isinstance(function, SpikingFunction) or (
            function.population_names() != self.function.population_names()
        ):
            raise TypeError(
                f"SpikingNode {self.name!r}: set_function needs a SpikingFunction with the "
                f"populations {self.function.population_names()}"
            )
        self.function = function
        evaluator = self.f
        assert isinstance(evaluator, _Evaluator)  # set by __init__
        evaluator.function = function

    def set_tracer(self, tracer: Any) -> None:
        """Record this node's messages, its spikes (by subscribing to :attr:`spikes`) and its
        clip counts per evaluation (``tracer.clips``) into ``tracer`` (None: stop and
        unsubscribe)."""
        super().set_tracer(tracer)
        if self._tracer_subscription is not None:
            self._tracer_subscription.dispose()
            self._tracer_subscription = None
        self._clip_tracer = tracer
        if tracer is not None:
            self._tracer_subscription = self._subject.subscribe(
                lambda b: tracer.spikes(
                    b.population, b.neurons, b.times, batch=b.point, evaluation=b.evaluation
                )
            )



def spiking_node(
    name: str,
    inputs: Sequence[Edge],
    out: Edge,
    function: SpikingFunction,
    method: Approximation | None = None,
) -> SpikingNode:
    """A :class:`SpikingNode` (see the module docstring).

    Args:
        name: Node name.
        inputs: Input edges in the function's input order (for a transition: ``s`` then ``u``).
        out: Output edge.
        function: A built spiking function (:func:`~rxspike.spiking.build_spiking_function`;
            an application's instance of it, e.g. the paper's transition).
        method: The approximation; default ``Unscented()`` (alpha = 1).

    Add it to a graph with ``graph.add(...)``; ``node.evaluations`` counts simulator runs,
    ``node.spikes`` streams the spikes, ``node.clipped`` counts the clipped inputs.
    """
    return SpikingNode(name, inputs, out, function, method)
