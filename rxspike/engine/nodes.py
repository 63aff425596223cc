"""Concrete factor nodes: reactive wiring of the pure rules in :mod:`rxspike.rules`.

Edge ends: an *input* interface is attached as the edge's head, an *output* as its tail, so the
forward direction of every edge follows the generative direction (prior -> transition ->
observation -> data).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any, TypeGuard

import numpy as np

from rxspike import _kernels as K
from rxspike._derived import SHARED_DIM, Derived
from rxspike.engine.edge import Edge
from rxspike.engine.node import HEAD, TAIL, Node
from rxspike.errors import GraphError, MessageError
from rxspike.gaussian import Gaussian
from rxspike.linalg import as_covariance, as_matrix, as_vector
from rxspike.rules import addition, energy, equality, gaussian_node, linear, linear_gaussian

__all__ = [
    "Addition",
    "Data",
    "Equality",
    "Evidence",
    "GaussianNode",
    "Linear",
    "LinearGaussian",
    "Prior",
]


# Parameter arrays validated by a node are frozen (read-only) and remembered (as long as they
# live), so that passing a node's validated parameter (``node.A``, ``node.Q``...) to another node
# skips re-validation.
_VALIDATED = Derived()


def _known(value: Any, kind: str) -> TypeGuard[np.ndarray]:
    """Whether ``value`` is a frozen array validated as ``kind`` (``"matrix"``, ...)."""
    if type(value) is not np.ndarray or value.flags.writeable:
        return False
    known: str | None = _VALIDATED.get(value)
    return known == kind


def _frozen(arr: np.ndarray, kind: str) -> np.ndarray:
    arr.flags.writeable = False
    _VALIDATED.put(kind, arr)
    return arr


def _matrix(node: str, what: str, value: Any, out: Edge, inp: Edge) -> np.ndarray:
    """Coerce a ``(out.dim, inp.dim)`` parameter; GraphError naming the edges on a mismatch."""
    arr = value if _known(value, "matrix") else as_matrix(value, f"{node}.{what}")
    if arr.shape != (out.dim, inp.dim):
        raise GraphError(
            f"node {node!r}: {what} has shape {arr.shape}, but edges {out.name!r} (dim "
            f"{out.dim}) and {inp.name!r} (dim {inp.dim}) need ({out.dim}, {inp.dim})"
        )
    return arr if arr is value else _frozen(arr, "matrix")


def _covariance(node: str, what: str, value: Any, edge: Edge) -> np.ndarray:
    if _known(value, "covariance"):
        arr = value
    else:
        arr = as_matrix(value, f"{node}.{what}")
    if arr.shape != (edge.dim, edge.dim):
        raise GraphError(
            f"node {node!r}: {what} has shape {arr.shape}, but edge {edge.name!r} has "
            f"dimension {edge.dim}"
        )
    if arr is not value:  # not validated yet
        arr = _frozen(as_covariance(arr, f"{node}.{what}"), "covariance")
    return arr


def _offset(node: str, value: Any, edge: Edge) -> np.ndarray | None:
    if value is None:
        return None
    arr = value if _known(value, "vector") else as_vector(value, f"{node}.b")
    if arr.shape != (edge.dim,):
        raise GraphError(
            f"node {node!r}: b has shape {arr.shape}, but edge {edge.name!r} has dimension "
            f"{edge.dim}"
        )
    return arr if arr is value else _frozen(arr, "vector")


_FLATS: dict[int, Gaussian] = {}


class _NoiseEnergy:
    """``(Q^-1, log det Q)`` of a frozen noise covariance, computed on first use (free energy).

    ``Q = 0`` makes the factor deterministic (``precision`` is None); a singular non-zero ``Q``
    has no finite free energy (MessageError naming the node)."""

    __slots__ = ("deterministic", "logdet", "precision")

    def __init__(self, node: str, Q: np.ndarray) -> None:
        self.precision: np.ndarray | None = None
        self.logdet = 0.0
        self.deterministic = not Q.any()
        if self.deterministic:
            return
        sign, logdet = np.linalg.slogdet(Q)
        scale = np.sqrt(np.diagonal(Q))
        if sign <= 0 or not (scale > 0).all() or np.linalg.cond(Q / np.outer(scale, scale)) > 1e12:
            raise MessageError(
                f"node {node!r}: free energy of a Gaussian factor needs a positive definite "
                "noise covariance (or exactly zero: deterministic)"
            )
        precision = np.linalg.inv(Q)
        self.precision = 0.5 * (precision + precision.T)
        self.precision.setflags(write=False)  # shared by the nodes with this Q
        self.logdet = float(logdet)


def _flat(dim: int) -> Gaussian:
    """The flat message of dimension ``dim``, shared up to ``SHARED_DIM`` (Gaussians are
    immutable; the table stays below a megabyte)."""
    flat = _FLATS.get(dim)
    if flat is None:
        flat = Gaussian.flat(dim)
        if dim <= SHARED_DIM:
            _FLATS[dim] = flat
    return flat


class _Settable(Node):
    """A source that sends a settable Gaussian message on its only interface ``iface``."""

    sends_factor = True

    def __init__(self, name: str, edge: Edge, end: str, message: Gaussian | None) -> None:
        super().__init__(name)
        self._iface = "out" if end == TAIL else "in"
        self.declare_interface(self._iface, edge, end)
        self.declare_outbound(self._iface, self._current, depends=())
        self._dim = edge.dim
        self._message: Gaussian | None = None
        self._energy_cache: tuple[Gaussian, np.ndarray, float] | None = None
        self._eye: np.ndarray | None = None
        if message is not None:
            self._message = self._checked(message)

    @property
    def message(self) -> Gaussian | None:
        """The current message."""
        return self._message

    def _checked(self, message: Gaussian) -> Gaussian:
        kind = type(self).__name__
        if not isinstance(message, Gaussian):
            raise MessageError(
                f"{kind} {self.name!r}: expected a Gaussian, got {type(message).__name__}"
            )
        if message.dim != self._dim:
            edge = self._interfaces[self._iface].edge.name
            raise MessageError(
                f"{kind} {self.name!r}: message has dimension {message.dim}, "
                f"edge {edge!r} has dimension {self._dim}"
            )
        return message

    def _current(self) -> Gaussian | None:
        return self._message

    def energy_terms(self) -> tuple[float, float] | None:
        """The message as a factor ``N(x; m, V)`` (normalised), with the edge's other message.

        A flat (or unset) message is a constant factor: None. A point mass clamps the edge:
        ``(0, 0)``. A message that is not a normalisable density with a PD covariance (partly
        flat, improper, degenerate) raises MessageError."""
        message = self._message
        if message is None or message.is_flat:
            return None
        if message.is_point:
            return 0.0, 0.0
        other = self.latest(self._iface)
        if not (message.has_moments and message.has_canonical):
            raise MessageError(
                f"{type(self).__name__} {self.name!r}: the message {message!r} is not a density "
                "with a positive definite covariance; its free energy is undefined"
            )
        W = message.precision
        cached = self._energy_cache
        if cached is None or cached[0] is not message:
            logdet_cov = -energy.logdet_pd(W, f"{type(self).__name__} {self.name!r} precision")
            offset = -message.mean
            offset.setflags(write=False)
            cached = self._energy_cache = (message, offset, logdet_cov)
        eye = self._eye
        if eye is None:
            eye = self._eye = np.eye(self._dim)
        plan = None if other.is_point else energy.FactorPlan.identity(eye, W)
        return energy.gaussian_factor([(other, eye)], cached[1], W, cached[2], plan)

    def energy_given(self, q: energy.Moments | None) -> float | None:
        """``U_a`` of the message as a factor under ``q``, the marginal of its edge in moment form
        (None when the edge is clamped): what the free energy needs once the node's entropy has
        cancelled against the edge's (:mod:`rxspike.engine.free_energy`). A flat (or unset)
        message is a constant factor: None; a point mass: ``0``. A message that is not a density
        with a PD covariance raises MessageError."""
        message = self._message
        if message is None or message.is_flat:
            return None
        if message.is_point:
            return 0.0
        if q is None:
            raise MessageError(
                f"{type(self).__name__} {self.name!r}: no belief on its edge (clamped by a "
                "point mass the node did not send)"
            )
        try:
            return energy.density_energy(message, q)
        except MessageError as exc:
            raise MessageError(f"{type(self).__name__} {self.name!r}: {exc}") from None

    def push(self, message: Gaussian) -> None:
        """Set the message (MessageError, raised here, for a wrong type or dimension) and
        propagate (one wave unless inside ``graph.batch()``)."""
        message = self._checked(message)
        if self.graph is not None:
            self.graph._propagator.remember(self, "_message")
        self._message = message
        self.invalidate(self._iface)


class Prior(_Settable):
    """A settable source: sends ``message`` forward on ``out`` (the node is the edge's tail).

    ``prior.push(message)`` replaces the message and propagates (one wave unless inside
    ``graph.batch()``). Before the first message nothing is sent.
    """

    def __init__(self, name: str, out: Edge, message: Gaussian | None = None) -> None:
        super().__init__(name, out, TAIL, message)


class Evidence(_Settable):
    """A settable Gaussian factor at the head of ``inp``: sends ``message`` backward on it.

    The counterpart of :class:`Prior` at the other end of an edge: a factor ``N(x | m, V)`` on a
    variable, such as the goal prior ``p'(y_k)`` on a future observation in active inference.
    ``evidence.push(message)`` replaces it and propagates; a flat message removes the factor.
    """

    def __init__(self, name: str, inp: Edge, message: Gaussian | None = None) -> None:
        super().__init__(name, inp, HEAD, message)


class Data(Node):
    """Observed data: sends a point mass backward on ``inp`` (the node is the edge's head).

    ``data.push(value)`` sends ``Gaussian.point(value)``; ``data.push(None)`` sends the flat
    message, so a missing observation leaves the rest of the graph unconstrained (skipped).
    ``value`` is a scalar (for a 1-D edge) or an array of shape ``(dim,)``. Bad data (wrong shape,
    NaN or inf) raises :class:`~rxspike.errors.MessageError` naming the node at the push, and
    nothing is emitted.

    In the free energy the edge is clamped (an observation) or the node drops out (missing).
    """

    clamps = True
    """The edge is observed: the free energy never reads its forward message."""

    def __init__(self, name: str, inp: Edge, value: Any = None) -> None:
        super().__init__(name)
        self.declare_interface("in", inp, HEAD)
        self.declare_outbound("in", self._current, depends=())
        self._dim = inp.dim
        self._flat = _flat(inp.dim)
        self._message: Gaussian | None = None
        if value is not None:
            self._message = self._as_message(value)

    def _as_message(self, value: Any) -> Gaussian:
        if value is None:
            return self._flat
        try:
            arr = np.array(value, dtype=float)
        except (TypeError, ValueError) as exc:
            raise MessageError(f"Data {self.name!r}: observation is not numeric: {exc}") from None
        if arr.ndim == 0:
            arr = arr.reshape(1)
        if arr.shape != (self._dim,):
            raise MessageError(
                f"Data {self.name!r}: observation has shape {np.shape(value)}, expected "
                f"({self._dim},) for edge {self._interfaces['in'].edge.name!r}"
            )
        if not math.isfinite(sum(arr.tolist())) and not np.isfinite(arr).all():
            raise MessageError(
                f"Data {self.name!r}: observation {arr.tolist()} is not finite (NaN or inf); "
                "push None for a missing observation"
            )
        return Gaussian._raw_point(arr)

    def _current(self) -> Gaussian | None:
        return self._message

    def energy_terms(self) -> tuple[float, float] | None:
        """An observation clamps its edge: ``(0, 0)``; a missing one is a constant factor: None."""
        message = self._message
        if message is None or message is self._flat:
            return None
        return 0.0, 0.0

    def push(self, value: Any) -> None:
        """Observe ``value`` (``None``: missing, sends the flat message) and propagate."""
        message = self._as_message(value)
        if self.graph is not None:
            self.graph._propagator.remember(self, "_message")
        self._message = message
        self.invalidate("in")


class Equality(Node):
    """Equality (branching) node ``delta(x_1 - x_2) ... delta(x_1 - x_n)``, n >= 2.

    ``inputs`` are attached as heads (the edges point into the node), ``outputs`` as tails. The
    outbound message on each interface is the product of the inbound messages on all others.
    Interfaces are named ``in0, in1, ...`` and ``out0, out1, ...``.
    """

    def __init__(self, name: str, inputs: Sequence[Edge], outputs: Sequence[Edge]) -> None:
        super().__init__(name)
        edges = [*inputs, *outputs]
        if len(edges) < 2:
            raise GraphError(f"Equality {name!r}: needs at least 2 edges, got {len(edges)}")
        dim = edges[0].dim
        for i, edge in enumerate(inputs):
            self.declare_interface(f"in{i}", edge, HEAD, dim)
        for i, edge in enumerate(outputs):
            self.declare_interface(f"out{i}", edge, TAIL, dim)
        for iface in self._interfaces:
            self.declare_outbound(iface, equality.outbound)

    def energy_terms(self) -> tuple[float, float]:
        """``(0, H)``: minus the entropy of the shared variable's belief."""
        return energy.equality([self.latest(name) for name in self._interfaces])


class _NoiseFactor(Node):
    """Base of the nodes whose factor is ``N(out; A in + b, Q)`` (:class:`GaussianNode`: ``A =
    I``, ``b = 0``): their free-energy terms and the beliefs they lend (:func:`_noise_terms`),
    with the constants each node makes once."""

    def _init_energy(self) -> None:
        self._noise: _NoiseEnergy | None = None
        self._plans: dict[tuple[bool, bool], energy.FactorPlan] = {}
        self._offset: np.ndarray | None = None

    def _factor(self) -> tuple[np.ndarray, np.ndarray | None, np.ndarray | None]:
        """``(Q, A, b)`` of the factor (``A``, ``b`` None: the identity, no offset)."""
        raise NotImplementedError

    def energy_terms(self) -> tuple[float, float]:
        """``(U, H)`` of the factor with the inbound messages (``Q = 0``: deterministic)."""
        U, H, _ = _noise_terms(self, *self._factor())
        return U, H

    @property
    def lends_beliefs(self) -> bool:
        """Whether :meth:`energy_beliefs` gives the edge marginals (not for ``Q = 0``)."""
        return bool(self._factor()[0].any())

    def energy_beliefs(self) -> tuple[float, float, list[energy.Moments | None]]:
        """``(U, H, [q_in, q_out])``: :meth:`energy_terms` and the marginals of the local joint
        belief (moment form; None where clamped). The messages are exact, so ``q_in``, ``q_out``
        equal the marginals of the edges (``forward * backward``)."""
        return _noise_terms(self, *self._factor())

    def energy_conditional(self) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
        """``(A, b, Q)`` of the factor as arrays (``A = I``, ``b = 0`` where the node has none)
        when ``Q`` is positive definite: the factor is then a normalised density of ``out`` given
        ``in``, which the free energy may fold into a chain from a source
        (:mod:`rxspike.engine.free_energy`). None for ``Q = 0`` (deterministic) and for a
        singular non-zero ``Q`` (whose :meth:`energy_terms` raises MessageError)."""
        Q, A, b = self._factor()
        try:
            if _noise_of(self, Q).precision is None:
                return None
        except MessageError:
            return None
        k = Q.shape[0]
        return (
            np.eye(k) if A is None else np.ascontiguousarray(A),
            np.zeros(k) if b is None else np.ascontiguousarray(b),
            np.ascontiguousarray(Q),
        )


class GaussianNode(_NoiseFactor):
    """``out ~ N(in, cov)``: additive Gaussian noise of covariance ``cov`` ``(d, d)``."""

    def __init__(self, name: str, inp: Edge, out: Edge, cov: Any) -> None:
        super().__init__(name)
        self.cov = _covariance(name, "cov", cov, inp)
        self._kernel = K.pack(self.cov)  # the compiled rule's parameters
        self._init_energy()
        self.declare_interface("in", inp, HEAD)
        self.declare_interface("out", out, TAIL, inp.dim)
        self.declare_outbound("out", self._forward)
        self.declare_outbound("in", self._backward)

    def _forward(self, m: Gaussian) -> Gaussian:
        return gaussian_node.forward(m, self.cov, self._kernel)

    def _backward(self, m: Gaussian) -> Gaussian:
        return gaussian_node.backward(m, self.cov, self._kernel)

    def _factor(self) -> tuple[np.ndarray, None, None]:
        return self.cov, None, None


class Linear(Node):
    """``out = A in + b``: deterministic linear map, ``A`` ``(d_out, d_in)``, ``b`` ``(d_out,)``."""

    def __init__(self, name: str, inp: Edge, out: Edge, A: Any, b: Any = None) -> None:
        super().__init__(name)
        self.A = _matrix(name, "A", A, out, inp)
        self.b = _offset(name, b, out)
        self._kernel = linear._kernel(self.A, self.b)
        self.declare_interface("in", inp, HEAD)
        self.declare_interface("out", out, TAIL)
        self.declare_outbound("out", self._forward)
        self.declare_outbound("in", self._backward)

    def _forward(self, m: Gaussian) -> Gaussian:
        return linear.forward(m, self.A, self.b, self._kernel)

    def _backward(self, m: Gaussian) -> Gaussian:
        return linear.backward(m, self.A, self.b, self._kernel)

    def energy_terms(self) -> tuple[float, float]:
        """``(0, H)``: minus the entropy of the belief on ``in`` (deterministic node)."""
        return energy.deterministic_linear(
            [(self.latest("in"), self.A)], self.b, self.latest("out")
        )


class LinearGaussian(_NoiseFactor):
    """``out ~ N(A in + b, Q)`` (fused linear map and Gaussian noise).

    ``A`` ``(d_out, d_in)``, ``Q`` ``(d_out, d_out)`` PSD, ``b`` ``(d_out,)`` or None.
    """

    def __init__(self, name: str, inp: Edge, out: Edge, A: Any, Q: Any, b: Any = None) -> None:
        super().__init__(name)
        self.A = _matrix(name, "A", A, out, inp)
        self.Q = _covariance(name, "Q", Q, out)
        self.b = _offset(name, b, out)
        self._kernel = linear_gaussian._Kernel(self.A, self.b, self.Q)
        self._init_energy()
        self.declare_interface("in", inp, HEAD)
        self.declare_interface("out", out, TAIL)
        self.declare_outbound("out", self._forward)
        self.declare_outbound("in", self._backward)

    def _forward(self, m: Gaussian) -> Gaussian:
        return linear_gaussian.forward(m, self.A, self.b, self.Q, self._kernel)

    def _backward(self, m: Gaussian) -> Gaussian:
        return linear_gaussian.backward(m, self.A, self.b, self.Q, self._kernel)

    def _factor(self) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
        return self.Q, self.A, self.b


class Addition(Node):
    """``out = in1 + in2`` (all three edges of the same dimension)."""

    def __init__(self, name: str, in1: Edge, in2: Edge, out: Edge) -> None:
        super().__init__(name)
        self.declare_interface("in1", in1, HEAD)
        self.declare_interface("in2", in2, HEAD, in1.dim)
        self.declare_interface("out", out, TAIL, in1.dim)
        self.declare_outbound("out", addition.out, depends=("in1", "in2"))
        self.declare_outbound("in1", addition.in1, depends=("out", "in2"))
        self.declare_outbound("in2", addition.in2, depends=("out", "in1"))

    def energy_terms(self) -> tuple[float, float]:
        """``(0, H)``: minus the entropy of the joint belief on ``(in1, in2)``."""
        return energy.deterministic_linear(
            [(self.latest("in1"), None), (self.latest("in2"), None)], None, self.latest("out")
        )


# frozen Q -> its free-energy constants, shared by the nodes (and template copies) with that Q
_NOISE = Derived()


def _noise_of(node: Any, Q: np.ndarray) -> _NoiseEnergy:
    """The node's ``(Q^-1, log det Q)``, shared by the nodes with the same frozen ``Q``."""
    noise: _NoiseEnergy | None = node._noise
    if noise is None:
        frozen = not Q.flags.writeable  # validated parameters cannot change
        noise = _NOISE.get(Q) if frozen else None
        if noise is None:
            noise = _NoiseEnergy(node.name, Q)
            if frozen:
                _NOISE.put(noise, Q)
        node._noise = noise
    return noise


def _noise_terms(
    node: Any, Q: np.ndarray, A: np.ndarray | None, b: np.ndarray | None
) -> tuple[float, float, list[energy.Moments | None]]:
    """Free-energy terms of ``N(out; A in + b, Q)`` (``A`` None: the identity) at ``node``, and
    the joint belief's marginals on ``(in, out)`` (None: clamped, or a deterministic node)."""
    noise = _noise_of(node, Q)
    m_in, m_out = node.latest("in"), node.latest("out")
    if noise.precision is None:
        U, H = energy.deterministic_linear([(m_in, A)], b, m_out)
        return U, H, [None, None]
    pattern = (m_in.is_point, m_out.is_point)
    plan = node._plans.get(pattern)
    if plan is None:
        k = Q.shape[0]
        coefficients = [-np.eye(k) if A is None else -A, np.eye(k)]
        plan = node._plans[pattern] = energy.FactorPlan(coefficients, pattern, noise.precision)
    blocks = [(m_in, plan.coefficients[0]), (m_out, plan.coefficients[1])]
    return energy.gaussian_factor_beliefs(
        blocks, _energy_offset(node, Q, b), noise.precision, noise.logdet, plan
    )


def _energy_offset(node: Any, Q: np.ndarray, b: np.ndarray | None) -> np.ndarray:
    """``c = -b`` (zeros without ``b``) of ``N(out; A in + b, Q)``, made once per node."""
    offset: np.ndarray | None = node._offset
    if offset is None:
        offset = node._offset = np.zeros(Q.shape[0]) if b is None else -b
    return offset
