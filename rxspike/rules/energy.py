"""Pure free-energy rules: a node's average energy and the entropy of its local joint belief.

The Bethe free energy of a Forney-style factor graph (see ``docs/architecture.md``) is

    F = sum_a (U_a - H[q_a]) + sum_i (deg_i - 1) H[q_i],

with ``U_a = -E_{q_a}[log f_a]`` the *average energy* of node ``a``, ``q_a`` its local joint belief
(the normalised product of the factor ``f_a`` and its inbound messages) and ``q_i`` the marginal
of edge ``i``. Every function here returns ``(U_a, H[q_a])`` in nats for one node type, from the
node's inbound messages (:class:`~rxspike.gaussian.Gaussian`) and parameters; nothing here knows
about streams.

Conventions (the same as RxInfer's ``CountingReal`` bookkeeping of point masses):

* A point-mass inbound message clamps its variable: the variable is a constant, not a
  coordinate of ``q_a`` (no ``-inf`` entropy), and the factor is evaluated at the point.
* A factor whose every variable is clamped has ``U_a`` = minus its log density at the points
  (zero for deterministic factors, whose delta is cancelled by the point convention).
* Deterministic factors (``Linear``, ``Addition``, ``Equality``, nonlinear delta nodes) have no
  average energy: their delta cancels between ``U_a`` and ``H[q_a]``, which leaves ``-H`` of the
  belief on the free *input* coordinates (RxInfer's delta-node score). A deterministic node whose
  output is clamped while an input is free has no finite free energy (MessageError).
* Flat messages are ordinary canonical forms (zero precision); a local joint belief that is not
  a normalisable Gaussian (e.g. a flat prior on a variable nothing else constrains) has no
  finite free energy: MessageError. A degenerate (singular, non-zero covariance) inbound message
  has no canonical form and also raises MessageError.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from rxspike import _kernels as K
from rxspike.errors import MessageError
from rxspike.gaussian import Gaussian

__all__ = [
    "FactorPlan",
    "Moments",
    "density_energy",
    "deterministic_linear",
    "edge_entropy",
    "equality",
    "gaussian_entropy_precision",
    "gaussian_factor",
    "gaussian_factor_beliefs",
    "is_density",
    "logdet_pd",
    "moment_entropy",
    "moments_entropy",
    "predictive",
    "predictive_constants",
    "product_entropy",
]

_LOG_2PI = math.log(2.0 * math.pi)

Moments = tuple[np.ndarray, np.ndarray]
"""A Gaussian belief in moment form: ``(mean (d,), covariance (d, d))`` arrays."""

def _ro(a: np.ndarray) -> np.ndarray:
    """``a`` as a read-only C-contiguous float array (messages' arrays already are): the kernels
    then see one array type, so numba compiles each of them once."""
    if a.flags.writeable or not a.flags.c_contiguous or a.dtype != np.float64:
        a = np.array(a, dtype=np.float64, order="C")  # a copy: the caller's array is untouched
        a.setflags(write=False)
    return a


def is_density(message: Gaussian) -> bool:
    """Whether ``message`` is a normalisable density ``N(x; m, V)`` with a numerically positive
    definite covariance (the same pivot test as the free-energy rules), so that it is a factor
    with a finite free energy: False for flat, partly flat, improper, degenerate and point-mass
    messages."""
    if message.is_point or not (message.has_moments and message.has_canonical):
        return False
    P = message.precision
    return bool(K._scaled_cholesky(_ro(P), np.empty(P.shape))[0])


def logdet_pd(P: np.ndarray, what: str = "matrix") -> float:
    """``log det P`` of a positive definite ``P`` (MessageError if it is not)."""
    ok, logdet = K._scaled_cholesky(_ro(P), np.empty(P.shape))
    if not ok:
        raise MessageError(f"{what} is not positive definite (not a normalisable Gaussian)")
    return logdet


def gaussian_entropy_precision(P: np.ndarray, what: str = "belief") -> float:
    """Entropy (nats) of a Gaussian with precision ``P`` ``(n, n)``, PD (MessageError if not)."""
    n: int = P.shape[0]
    return 0.5 * (n * (1.0 + _LOG_2PI) - logdet_pd(P, f"{what} precision"))


def moment_entropy(V: np.ndarray, what: str = "belief") -> float:
    """Entropy (nats) of a Gaussian with covariance ``V`` ``(n, n)``, PD (MessageError if not)."""
    n: int = V.shape[0]
    return 0.5 * (n * (1.0 + _LOG_2PI) + logdet_pd(V, f"{what} covariance"))


def edge_entropy(marginal: Gaussian) -> float | None:
    """``H[q_i]`` of an edge marginal in nats; None for a point mass (a clamped variable).

    MessageError for a marginal that is flat, partly flat, improper or degenerate."""
    if marginal.is_point:
        return None
    if marginal.has_canonical:
        return gaussian_entropy_precision(marginal.precision, "edge marginal")
    raise MessageError(
        f"the edge marginal {marginal!r} is degenerate (singular covariance): its entropy is -inf"
    )


def product_entropy(forward: Gaussian, backward: Gaussian) -> float | None:
    """:func:`edge_entropy` of ``forward * backward``: from the sum of the two precisions when
    both messages have a canonical form (the entropy needs no mean), else of the product."""
    if forward.is_point or backward.is_point:
        return None
    if forward.has_canonical and backward.has_canonical:
        return gaussian_entropy_precision(forward.precision + backward.precision, "edge marginal")
    return edge_entropy(forward * backward)


def _canonical(message: Gaussian, what: str) -> tuple[np.ndarray, np.ndarray]:
    if not message.has_canonical:
        raise MessageError(
            f"{what}: the inbound message {message!r} is degenerate (a singular, non-zero "
            "covariance has no canonical form)"
        )
    return message.xi, message.precision


_EMPTY_W = _ro(np.zeros((0, 0)))
_EMPTY_XI = _ro(np.zeros(0))


class FactorPlan:
    """The constant part of :func:`gaussian_factor` for one node and one pattern of clamped
    variables: the residual's coefficients ``G`` of the free variables, ``K = G^T Q^-1 G``."""

    __slots__ = ("G", "K", "clamped", "coefficients")

    def __init__(
        self, coefficients: Sequence[np.ndarray], clamped: Sequence[bool], Lam: np.ndarray
    ) -> None:
        free = [G for G, point in zip(coefficients, clamped, strict=True) if not point]
        self.coefficients = list(coefficients)
        self.clamped = tuple(clamped)
        self.G = _ro(np.hstack(free) if free else np.zeros((Lam.shape[0], 0)))
        self.K = _ro(self.G.T @ Lam @ self.G)

    @classmethod
    def identity(cls, eye: np.ndarray, precision: np.ndarray) -> FactorPlan:
        """The plan of a free variable with residual ``x + c``: ``G = I``, ``K = precision``."""
        plan = object.__new__(cls)
        plan.coefficients, plan.clamped = [eye], (False,)
        plan.G, plan.K = _ro(eye), _ro(precision)
        return plan


def gaussian_factor(
    blocks: Sequence[tuple[Gaussian, np.ndarray]],
    offset: np.ndarray,
    precision: np.ndarray,
    logdet_cov: float,
    plan: FactorPlan | None = None,
) -> tuple[float, float]:
    """``(U, H)`` of a Gaussian factor ``f(z) = N(r; 0, Q)``, residual ``r = sum_j G_j z_j + c``.

    Args:
        blocks: ``(message_j, G_j)`` per variable (one or two): the inbound message on variable
            ``z_j`` (``(d_j,)``) and its ``(k, d_j)`` coefficient in the residual.
            ``N(y; A x + b, Q)`` is ``[(m_x, -A), (m_y, I)]`` with ``c = -b``; a prior
            ``N(x; m, V)`` is ``[(m_x, I)]`` with ``c = -m``.
        offset: ``c`` ``(k,)``.
        precision: ``Q^-1`` ``(k, k)`` (PD).
        logdet_cov: ``log det Q``.
        plan: :class:`FactorPlan` of these coefficients for the messages' pattern of point
            masses (made here if None; a node keeps its own to skip that work).

    The joint belief is ``q(z) ~ prod_j m_j(z_j) f(z)`` over the free (non-point) variables;
    ``U = (k log 2 pi + log det Q + E_q[r^T Q^-1 r]) / 2``. MessageError if ``q`` is not a
    normalisable Gaussian.
    """
    U, H, _ = gaussian_factor_beliefs(blocks, offset, precision, logdet_cov, plan)
    return U, H


def gaussian_factor_beliefs(
    blocks: Sequence[tuple[Gaussian, np.ndarray]],
    offset: np.ndarray,
    precision: np.ndarray,
    logdet_cov: float,
    plan: FactorPlan | None = None,
) -> tuple[float, float, list[Moments | None]]:
    """:func:`gaussian_factor` with the marginals of the joint belief ``q`` on each variable:
    ``(U, H, [q_j])``, ``q_j`` in moment form (:data:`Moments`; None for a clamped variable).

    For a node whose messages are exact (sum-product) rules, ``q_j`` is the marginal
    ``forward * backward`` of variable ``j``'s edge, computed from this node's inbound messages
    only."""
    c = offset
    free: list[Gaussian] = []
    clamped: list[bool] = []
    for message, G in blocks:
        point = message.is_point
        clamped.append(point)
        if point:
            c = c + G @ message.mean
        else:
            free.append(message)
    if plan is None or plan.clamped != tuple(clamped):
        plan = FactorPlan([G for _, G in blocks], clamped, precision)
    base = precision.shape[0] * _LOG_2PI + logdet_cov
    if not free:
        return 0.5 * (base + float(c @ precision @ c)), 0.0, [None] * len(blocks)
    for message in free:
        if not message.has_canonical:
            raise MessageError(
                f"Gaussian factor: the inbound message {message!r} is degenerate (a singular, "
                "non-zero covariance has no canonical form)"
            )
    a = free[0]
    Wb, xib = (free[1].precision, free[1].xi) if len(free) > 1 else (_EMPTY_W, _EMPTY_XI)
    ok, logdet, expected, mean, cov = K._factor_kernel(
        _ro(a.precision), _ro(a.xi), _ro(Wb), _ro(xib), plan.K, plan.G, _ro(c), _ro(precision)
    )
    if not ok:
        raise MessageError(
            "local joint belief precision is not positive definite (not a normalisable Gaussian)"
        )
    n = plan.K.shape[0]
    marginals: list[Moments | None] = []
    start = 0
    for message, point in zip([m for m, _ in blocks], clamped, strict=True):
        if point:
            marginals.append(None)
            continue
        stop = start + message.dim
        marginals.append((mean[start:stop], cov[start:stop, start:stop]))
        start = stop
    return 0.5 * (base + expected), 0.5 * (n * (1.0 + _LOG_2PI) - logdet), marginals


def density_energy(message: Gaussian, q: Moments) -> float:
    """``U = -E_q[log N(x; m, V)]`` (nats) of a density factor (a prior's message ``N(x; m, V)``)
    under a belief ``q`` on its variable given in moment form (:data:`Moments`): ``(d log 2 pi +
    log det V + tr(V^-1 Sigma) + (mu - m)^T V^-1 (mu - m)) / 2``.

    MessageError if the message is not a density with a PD covariance."""
    if not (message.has_moments and message.has_canonical):
        raise MessageError(
            f"the message {message!r} is not a density with a positive definite covariance; "
            "its free energy is undefined"
        )
    mean, cov = q
    W = message.precision
    e = mean - message.mean
    expected = float(np.sum(W * cov) + e @ W @ e)
    logdet_cov = -logdet_pd(W, "precision")
    return 0.5 * (message.dim * _LOG_2PI + logdet_cov + expected)


def moments_entropy(q: Moments, what: str = "belief") -> float:
    """Entropy (nats) of a belief in moment form (:data:`Moments`), PD (MessageError if not)."""
    return moment_entropy(q[1], what)


def deterministic_linear(
    inputs: Sequence[tuple[Gaussian, np.ndarray | None]],
    offset: np.ndarray | None,
    out: Gaussian,
) -> tuple[float, float]:
    """``(0, H)`` of ``delta(out - sum_j A_j in_j - b)``: ``H`` is the entropy of the belief on the
    free inputs, ``q(x) ~ prod_j m_j(x_j) m_out(sum_j A_j x_j + b)``.

    Args:
        inputs: ``(m_j, A_j)`` per input (``A_j`` ``(k, d_j)``; None: the identity).
        offset: ``b`` ``(k,)`` or None (the entropy does not depend on it).
        out: The inbound (backward) message on ``out``.
    """
    Ws, Gs = [], []
    for message, A in inputs:
        if not message.is_point:  # a clamped input only shifts the belief: no entropy change
            Ws.append(_canonical(message, "deterministic node")[1])
            Gs.append(np.eye(message.dim) if A is None else A)
    if not Gs:
        return 0.0, 0.0
    if out.is_point:
        raise MessageError(
            "the output of a deterministic node is clamped (a point mass) while an input is free: "
            "the free energy has no finite value"
        )
    _, Wo = _canonical(out, "deterministic node")
    G = Gs[0] if len(Gs) == 1 else np.hstack(Gs)
    WG = Wo @ G
    P = G.T @ WG
    sizes = [W.shape[0] for W in Ws]
    start = 0
    for W, size in zip(Ws, sizes, strict=True):
        P[start : start + size, start : start + size] += W
        start += size
    return 0.0, gaussian_entropy_precision(P, "deterministic node's input belief")


def equality(messages: Sequence[Gaussian]) -> tuple[float, float]:
    """``(0, H)`` of an equality node: ``H`` is the entropy of the product of all inbound messages
    (0 when the variable is clamped by a point mass)."""
    product = messages[0]
    for message in messages[1:]:
        product = product * message
    if product.is_point:
        return 0.0, 0.0
    _, W = _canonical(product, "equality node")
    return 0.0, gaussian_entropy_precision(W, "equality node's belief")


def predictive_constants(A: np.ndarray, b: np.ndarray, Q: np.ndarray) -> np.ndarray:
    """The constants of the factor ``N(out; A in + b, Q)`` packed once for :func:`predictive`:
    ``[k, d, A (k*d), b (k), Q (k*k)]`` as one read-only float64 array, from ``A`` ``(k, d)``,
    ``b`` ``(k,)`` (zeros without an offset) and ``Q`` ``(k, k)``."""
    k, d = A.shape
    packed = np.concatenate(
        (np.array([k, d], dtype=np.float64), np.ravel(A), np.ravel(b), np.ravel(Q))
    ).astype(np.float64)
    packed.setflags(write=False)
    return packed


def predictive(
    message: Gaussian,
    point: Gaussian,
    constants: np.ndarray,
    density: Gaussian | None = None,
) -> float | None:
    """``-log N(y; A m + b, A V A^T + Q)`` (nats): minus the log density, at the point ``y`` of
    the point mass ``point`` ``(k,)``, of the forward message of the factor ``N(out; A in + b,
    Q)`` whose input message is ``message = N(m, V)``, in one call of a compiled kernel for
    every dimension: ``constants`` the factor's ``(A, b, Q)`` packed by
    :func:`predictive_constants`. In the free energy this is ``U - H`` of a chain of normalised
    factors ending in an observed output (:mod:`rxspike.engine.free_energy`).

    None, for the caller to decide, when ``message`` has no moment form, ``point`` is not a
    point mass, ``A V A^T + Q`` fails the pivot test of the kernels' scaled Cholesky factor,
    or ``density`` (when given: the source that starts a chain) is not a density with a
    positive definite covariance and precision by that test.

    Messages that live in slots of arenas (:mod:`rxspike.gaussian.slots`: those the kernels
    make) are read from their slots, without making their arrays: the forms the slots hold
    (the density's precision, else its covariance; the message's moments)."""
    if not point.is_point:
        return None
    y = point._m
    assert y is not None  # a point mass has its moments
    if density is not None:
        source, arena = density._arena, message._arena
        if source is not None and arena is not None:
            value = K._predictive_slots(
                source, density._base, density._d, arena, message._base, y, constants
            )
            if value != K.NO_MOMENTS:
                return None if value != value else value  # NaN: a test failed
    if not message._moments_ok():
        return None
    source_array: np.ndarray | None
    if density is None:
        source_array, inverted = _NO_DENSITY, False
    elif density._can is True:
        source_array, inverted = density._W, False
    elif density._mom is True and not density.is_point:
        source_array, inverted = density._V, True
    else:
        return None
    m, V = message._m, message._V
    # the forms the flags above say are stored
    assert source_array is not None and m is not None and V is not None
    value = K._predictive(source_array, inverted, m, V, y, constants)
    return None if value != value else value  # NaN: a test failed


_NO_DENSITY = np.ones((1, 1))  # a PD precision: nothing to test
