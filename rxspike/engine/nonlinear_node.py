"""The nonlinear (delta) node ``out = f(in_0, ..., in_{k-1})`` in the reactive engine.

The rules live in :mod:`rxspike.rules.nonlinear` (on top of the sigma points, linearisation and
conditioning of :mod:`rxspike.approx`); this module only wires them to streams and keeps the
node's own state (its counters and the cached joint statistics), ReactiveMP style:

* ``out`` (forward) depends on the forward messages of all inputs: the approximation's joint
  statistics of (inputs, output) are computed from them, *once*, and kept;
* ``in_i`` (backward), without an inverse, depends on all input messages (including ``in_i``'s
  own: the joint is conditioned on the output's backward message, then the input's marginal is
  divided by its forward message) and on ``out``'s backward message. It reuses the kept joint
  statistics while the input messages are the same objects that produced them, so ``f`` is
  evaluated once per wave for the forward and all backward messages (an expensive ``f``, such
  as a spiking network, runs once per message), and not at all in a wave where only ``out``'s
  backward message changed. The backward messages of all inputs are computed together and kept;
* ``in_i`` with ``inverse[i]`` given depends on ``out`` and the other inputs only (not on its own
  forward message, which may then be flat): the output's backward message, jointly with the
  other inputs' forward messages, is pushed through the inverse (RxInfer's ``inverse=``).

Improper messages: a backward message can be improper (negative precision in some direction,
from the division); it is sent as it is, exactly, unless the approximation was created with
``project_improper=True``. :attr:`Nonlinear.improper_count` (a counter of the node, not of the
shared approximation) counts them. A flat backward message
on ``out`` gives flat backward messages to the inputs (without evaluating ``f``).

Errors: ``f`` (or an inverse) that raises, returns NaN/inf, or returns a shape other than the
output edge's dimension, and an input forward message without a moment form (flat or improper:
it cannot be pushed through ``f``), make the rule fail; the engine sends a
:class:`~rxspike.errors.RuleError` naming the node and the edge through ``on_error`` of the
outbound streams, with the :class:`~rxspike.errors.MessageError` of :mod:`rxspike.approx` as
its ``__cause__``. A failing evaluation is also kept, so a bad ``f`` is called once per wave.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np

from rxspike.approx import Unscented
from rxspike.approx.base import Approximation, JointStatistics, function_name
from rxspike.engine.edge import Edge
from rxspike.engine.node import HEAD, TAIL, Node
from rxspike.errors import GraphError, MessageError
from rxspike.gaussian import Gaussian
from rxspike.rules import nonlinear

__all__ = ["Nonlinear"]


class Nonlinear(Node):
    """Deterministic nonlinear factor ``delta(out - f(in_0, ..., in_{k-1}))``.

    Args:
        name: Node name (used in every error message).
        inputs: Input edges, attached as heads; interfaces ``in0, in1, ...``.
        out: Output edge, attached as tail; interface ``out``.
        f: ``f(x_0, ..., x_{k-1}) -> y`` on arrays of shapes ``(d_i,)`` returning ``(out.dim,)``;
            or, when ``f.batched`` is true (see :func:`rxspike.approx.batched`), on arrays of
            shapes ``(n, d_i)`` returning ``(n, out.dim)``: all sigma points in one call.
        method: The approximation, :class:`~rxspike.approx.Unscented` (default, ``alpha = 1``)
            or :class:`~rxspike.approx.Linearization`.
        inverse: Optional inverse per input (a sequence with ``None`` for inputs without one):
            ``inverse[i](y, x_others...) -> x_i`` with the other inputs in interface order,
            same calling protocol as ``f``.

    Attributes:
        evaluations: Number of evaluations of the approximation on ``f`` (one evaluation is one
            call of a batched ``f``, or ``2d + 1`` calls of a per-point ``f`` for the UT).
        improper_count: Number of improper backward messages this node has produced.
    """

    def __init__(
        self,
        name: str,
        inputs: Sequence[Edge],
        out: Edge,
        f: Callable[..., np.ndarray],
        method: Approximation | None = None,
        inverse: Sequence[Callable[..., np.ndarray] | None] | None = None,
    ) -> None:
        super().__init__(name)
        inputs = list(inputs)
        if not inputs:
            raise GraphError(f"Nonlinear {name!r}: needs at least one input edge")
        if not callable(f):
            raise GraphError(f"Nonlinear {name!r}: f must be callable, got {type(f).__name__}")
        if method is not None and not isinstance(method, Approximation):
            raise GraphError(
                f"Nonlinear {name!r}: method must be an rxspike.approx.Approximation "
                f"(Unscented or Linearization), got {type(method).__name__}"
            )
        if inverse is not None and len(inverse) != len(inputs):
            raise GraphError(
                f"Nonlinear {name!r}: {len(inverse)} inverses given for {len(inputs)} inputs"
            )
        for i, inv in enumerate(inverse or ()):
            if inv is not None and not callable(inv):
                raise GraphError(f"Nonlinear {name!r}: inverse[{i}] must be callable or None")
        self.f = f
        self.method = method if method is not None else Unscented()
        self.inverse = list(inverse) if inverse is not None else [None] * len(inputs)
        self.evaluations = 0
        self.improper_count = 0
        self._dims = [edge.dim for edge in inputs]
        self._out_dim = out.dim
        # latest evaluation: the input messages it was made from, and its result or failure
        self._stats_inputs: tuple[Gaussian, ...] = ()
        self._stats: JointStatistics | None = None
        self._stats_error: Exception | None = None
        self._stats_wave = -1  # the wave of the latest evaluation (a failure is kept for it only)
        self._backward: tuple[Gaussian, ...] = ()
        self._backward_key: tuple[object, ...] = ()

        names = [f"in{i}" for i in range(len(inputs))]
        for iface, edge in zip(names, inputs, strict=True):
            self.declare_interface(iface, edge, HEAD)
        self.declare_interface("out", out, TAIL)
        self.declare_outbound("out", self._forward, depends=names)
        for i, iface in enumerate(names):
            if self.inverse[i] is None:
                self.declare_outbound(iface, self._backward_rule(i), depends=[*names, "out"])
            else:
                others = [n for n in names if n != iface]
                self.declare_outbound(iface, self._inverse_rule(i), depends=["out", *others])

    def _statistics(self, messages: tuple[Gaussian, ...]) -> JointStatistics:
        """Joint statistics for these input messages; ``f`` is evaluated only for new ones."""
        cached = self._stats_inputs
        wave = -1 if self.graph is None else self.graph._propagator.wave
        if (
            len(cached) != len(messages)
            or any(a is not b for a, b in zip(cached, messages, strict=True))
            or (self._stats_error is not None and self._stats_wave != wave)
        ):
            # a failure is not reused by a later wave: f may fail transiently (the rollback
            # error policy retries it when the same messages come again)
            self._stats, self._stats_error = None, None
            self._stats_inputs = messages
            self._stats_wave = wave
            self.evaluations += 1
            try:
                stats = nonlinear.statistics(self.method, self.f, messages, self._out_dim)
            except Exception as exc:
                self._stats_error = exc
            else:
                self._stats = stats
        if self._stats_error is not None:
            raise self._stats_error
        assert self._stats is not None
        return self._stats

    def _forward(self, *messages: Gaussian) -> Gaussian:
        return nonlinear.forward(self._statistics(messages))

    def _backward_rule(self, index: int) -> Callable[..., Gaussian]:
        def rule(*messages: Gaussian) -> Gaussian:
            *inputs, out_backward = messages
            if out_backward.is_flat:
                return Gaussian.flat(self._dims[index])
            stats = self._statistics(tuple(inputs))
            key = (stats, out_backward)
            if len(self._backward_key) != 2 or any(
                a is not b for a, b in zip(self._backward_key, key, strict=True)
            ):
                self._backward, improper = nonlinear.backward(self.method, stats, out_backward)
                self.improper_count += improper
                self._backward_key = key
            return self._backward[index]

        return rule

    def _inverse_rule(self, index: int) -> Callable[..., Gaussian]:
        inverse = self.inverse[index]
        assert inverse is not None
        dim = self._dims[index]

        def rule(out_backward: Gaussian, *others: Gaussian) -> Gaussian:
            if out_backward.is_flat:
                return Gaussian.flat(dim)
            message = nonlinear.inverse(self.method, inverse, out_backward, others)
            if message.dim != dim:
                raise MessageError(
                    f"inverse {function_name(inverse)!r} returned outputs of dimension "
                    f"{message.dim}, but input edge in{index} has dimension {dim}"
                )
            return message

        return rule

    def energy_terms(self) -> tuple[float, float]:
        """``(0, H)``: minus the entropy of the belief on the free inputs, from the same joint
        statistics as the messages (an approximation; see
        :func:`rxspike.rules.nonlinear.energy`). Reuses the cached evaluation of ``f``."""
        inputs = tuple(self.latest(f"in{i}") for i in range(len(self._dims)))
        return nonlinear.energy(self._statistics(inputs), inputs, self.latest("out"))
