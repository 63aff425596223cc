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

from rxspike._jit import jit
from rxspike.errors import MessageError
from rxspike.gaussian import Gaussian


def _floats(g: Gaussian, canonical: bool) -> tuple[float, float, float, float, float] | None:
    ok = g._canonical_ok() if canonical else g._moments_ok()
    if not ok:
        return None
    v, M = (g._xi, g._W) if canonical else (g._m, g._V)
    assert v is not None and M is not None
    (a, b), (_, c) = M.tolist()
    v0, v1 = v.tolist()
    return v0, v1, a, b, c


def _canonical_floats2(g: Gaussian) -> tuple[float, float, float, float, float] | None:
    return _floats(g, True)


def _moments_floats2(g: Gaussian) -> tuple[float, float, float, float, float] | None:
    return _floats(g, False)

__all__ = [
    "FactorPlan",
    "Moments",
    "density_energy",
    "density_factor2",
    "deterministic_linear",
    "edge_entropy",
    "equality",
    "factor_floats2",
    "factor_pair_floats2",
    "gaussian_entropy_precision",
    "gaussian_factor",
    "gaussian_factor_beliefs",
    "is_density",
    "logdet_pd",
    "moment_entropy",
    "moments_entropy",
    "predictive",
    "predictive_energy",
    "product_entropy",
]

_LOG_2PI = math.log(2.0 * math.pi)

Moments = tuple[float, float, float, float, float] | tuple[np.ndarray, np.ndarray]
"""A Gaussian belief in moment form: ``(m0, m1, v00, v01, v11)`` on Python floats for a 2-D
variable (the mean and the upper triangle of the covariance, as the 2-D fast paths read
messages), else ``(mean (d,), covariance (d, d))`` arrays."""

# Scaled Cholesky pivots below this (squared: 1e-7 on the diagonal of the factor of the
# correlation matrix) count as singular: the belief is not a normalisable Gaussian.
_PIVOT = 1e-14


@jit
def _factorise(P: np.ndarray) -> tuple[bool, float, np.ndarray]:
    """``(ok, log det P, P^-1)`` of a symmetric ``P`` by the Cholesky factor of the correlation
    matrix ``S P S`` (``S = diag(P)^-1/2``); ``ok`` is False unless ``P`` is numerically PD.

    Plain loops: compiled by numba (tiny matrices; numpy's per-call overhead would dominate),
    run as they are without it."""
    n = P.shape[0]
    s = np.empty(n)
    for i in range(n):
        if not P[i, i] > 0.0:
            return False, 0.0, P
        s[i] = 1.0 / math.sqrt(P[i, i])
    low = np.zeros((n, n))
    logdet = 0.0
    for j in range(n):
        acc = P[j, j] * s[j] * s[j]
        for k in range(j):
            acc -= low[j, k] * low[j, k]
        if not acc > _PIVOT:
            return False, 0.0, P
        low[j, j] = math.sqrt(acc)
        logdet += math.log(acc) - 2.0 * math.log(s[j])
        for i in range(j + 1, n):
            acc = P[i, j] * s[i] * s[j]
            for k in range(j):
                acc -= low[i, k] * low[j, k]
            low[i, j] = acc / low[j, j]
    linv = np.zeros((n, n))
    for i in range(n):
        linv[i, i] = 1.0 / low[i, i]
        for j in range(i):
            acc = 0.0
            for k in range(j, i):
                acc -= low[i, k] * linv[k, j]
            linv[i, j] = acc / low[i, i]
    inv = np.zeros((n, n))
    for i in range(n):
        for j in range(i + 1):
            acc = 0.0
            for k in range(i, n):
                acc += linv[k, i] * linv[k, j]
            inv[i, j] = acc * s[i] * s[j]
            inv[j, i] = inv[i, j]
    return True, logdet, inv


@jit
def _factor_kernel(
    Wa: np.ndarray,
    xia: np.ndarray,
    Wb: np.ndarray,
    xib: np.ndarray,
    K: np.ndarray,
    G: np.ndarray,
    c: np.ndarray,
    Lam: np.ndarray,
) -> tuple[bool, float, float, np.ndarray, np.ndarray]:
    """``(ok, log det P, E_q[r^T Lam r], mean, cov)`` for ``P = blkdiag(Wa, Wb) + K`` (``K = G^T
    Lam G``), ``h = (xia, xib) - G^T Lam c``, ``q = N(P^-1 h, P^-1)`` (its mean and covariance;
    empty arrays when not ok) and ``r = G z + c``."""
    n = K.shape[0]
    na = Wa.shape[0]
    k = c.shape[0]
    P = K.copy()
    for i in range(na):
        for j in range(na):
            P[i, j] += Wa[i, j]
    for i in range(n - na):
        for j in range(n - na):
            P[na + i, na + j] += Wb[i, j]
    ok, logdet, cov = _factorise(P)
    if not ok:
        return False, 0.0, 0.0, np.zeros(0), np.zeros((0, 0))
    lc = np.zeros(k)
    for i in range(k):
        for j in range(k):
            lc[i] += Lam[i, j] * c[j]
    h = np.zeros(n)
    for i in range(n):
        h[i] = xia[i] if i < na else xib[i - na]
        for j in range(k):
            h[i] -= G[j, i] * lc[j]
    mu = np.zeros(n)
    trace = 0.0
    for i in range(n):
        for j in range(n):
            mu[i] += cov[i, j] * h[j]
            trace += K[i, j] * cov[i, j]
    e = c.copy()
    for i in range(k):
        for j in range(n):
            e[i] += G[i, j] * mu[j]
    quad = 0.0
    for i in range(k):
        for j in range(k):
            quad += e[i] * Lam[i, j] * e[j]
    return True, logdet, trace + quad, mu, cov


def _ro(a: np.ndarray) -> np.ndarray:
    """``a`` as a read-only C-contiguous float array (messages' arrays already are): the kernels
    then see one array type, so numba compiles each of them once."""
    if a.flags.writeable or not a.flags.c_contiguous or a.dtype != np.float64:
        a = np.array(a, dtype=np.float64, order="C")  # a copy: the caller's array is untouched
        a.setflags(write=False)
    return a


def _factorise2(p: float, q: float, r: float) -> tuple[float, float, float, float] | None:
    """:func:`_factorise` of ``[[p, q], [q, r]]`` on Python floats (the benchmarked ``n = 2``
    fast path, same pivot test): ``(log det P, inverse's (i00, i01, i11))``, or None if ``P`` is
    not numerically PD. The scaled factor's pivots are ``1`` and ``1 - q^2 / (p r)``."""
    if not (p > 0.0 and r > 0.0):
        return None
    acc = 1.0 - (q / p) * (q / r)
    if not acc > _PIVOT:
        return None
    det = (p * r) * acc
    if 1e-300 < det < 1e300:  # one logarithm where the product cannot under- or overflow
        return math.log(det), r / det, -q / det, p / det
    return math.log(p) + math.log(r) + math.log(acc), r / det, -q / det, p / det


def _pd2(p: float, q: float, r: float) -> bool:
    """Whether ``[[p, q], [q, r]]`` passes :func:`_factorise2`'s test (no logarithm taken)."""
    return p > 0.0 and r > 0.0 and 1.0 - (q / p) * (q / r) > _PIVOT


def is_density(message: Gaussian) -> bool:
    """Whether ``message`` is a normalisable density ``N(x; m, V)`` with a numerically positive
    definite covariance (the same pivot test as the free-energy rules), so that it is a factor
    with a finite free energy: False for flat, partly flat, improper, degenerate and point-mass
    messages. 2-D messages are tested on Python floats (:func:`_canonical_floats2`)."""
    if message._d == 2:
        form = _canonical_floats2(message)
        return form is not None and _pd2(form[2], form[3], form[4])
    if message.is_point or not (message.has_moments and message.has_canonical):
        return False
    return bool(_factorise(_ro(message.precision))[0])


def logdet_pd(P: np.ndarray, what: str = "matrix") -> float:
    """``log det P`` of a positive definite ``P`` (MessageError if it is not)."""
    if P.shape == (2, 2):
        (p, q), (q2, r) = P.tolist()
        small = _factorise2(p, 0.5 * (q + q2), r)
        if small is None:
            raise MessageError(f"{what} is not positive definite (not a normalisable Gaussian)")
        return small[0]
    ok, logdet, _ = _factorise(_ro(P))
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
    if marginal._d == 2:  # Python floats, no arrays built
        form = _canonical_floats2(marginal)
        if form is not None:
            small = _factorise2(form[2], form[3], form[4])
            if small is not None:
                return 0.5 * (2.0 * (1.0 + _LOG_2PI) - small[0])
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
    if forward._d == 2:  # Python floats, no arrays built
        fa, fb = _canonical_floats2(forward), _canonical_floats2(backward)
        if fa is not None and fb is not None:
            small = _factorise2(fa[2] + fb[2], fa[3] + fb[3], fa[4] + fb[4])
            if small is not None:
                return 0.5 * (2.0 * (1.0 + _LOG_2PI) - small[0])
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
    if len(free) == 1 and precision.shape == (2, 2) and plan.K.shape == (2, 2):
        small = _factor2(free[0], plan.G, plan.K, c, precision)
        if small is not None:
            U, H = 0.5 * (base + small[1]), 0.5 * (2.0 * (1.0 + _LOG_2PI) - small[0])
            return U, H, [None if point else small[2] for point in clamped]
    a = free[0]
    Wb, xib = (free[1].precision, free[1].xi) if len(free) > 1 else (_EMPTY_W, _EMPTY_XI)
    ok, logdet, expected, mean, cov = _factor_kernel(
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


def _factor2(
    message: Gaussian, G: np.ndarray, K: np.ndarray, c: np.ndarray, Lam: np.ndarray
) -> tuple[float, float, Moments] | None:
    """:func:`_factor_kernel` for one free 2-D variable and a 2-D residual, on Python floats (the
    benchmarked fast path; the numpy/numba kernel is the reference): ``(log det P, E_q[r^T Lam
    r], q)`` (``q`` the belief in moment form, :data:`Moments`), or None if ``P`` is not
    numerically PD (the kernel then raises)."""
    return factor_floats2(message, G.tolist(), K.tolist(), c.tolist(), Lam.tolist())


def factor_floats2(
    message: Gaussian,
    G: list[list[float]],
    K: list[list[float]],
    c: list[float],
    Lam: list[list[float]],
) -> tuple[float, float, Moments] | None:
    """:func:`_factor2` with the factor's constants as nested lists (a node keeps them); the
    message's canonical form is read on Python floats (:func:`_canonical_floats2`, no arrays are
    built). None also when the message has no canonical form."""
    form = _canonical_floats2(message)
    if form is None:
        return None
    x0, x1, w00, w01, w11 = form
    (k00, k01), (k10, k11) = K
    small = _factorise2(w00 + k00, w01 + 0.5 * (k01 + k10), w11 + k11)
    if small is None:
        return None
    logdet, s00, s01, s11 = small
    (l00, l01), (l10, l11) = Lam
    (g00, g01), (g10, g11) = G
    c0, c1 = c
    lc0, lc1 = l00 * c0 + l01 * c1, l10 * c0 + l11 * c1
    h0, h1 = x0 - (g00 * lc0 + g10 * lc1), x1 - (g01 * lc0 + g11 * lc1)
    mu0, mu1 = s00 * h0 + s01 * h1, s01 * h0 + s11 * h1
    trace = k00 * s00 + (k01 + k10) * s01 + k11 * s11
    e0, e1 = c0 + g00 * mu0 + g01 * mu1, c1 + g10 * mu0 + g11 * mu1
    quad = e0 * (l00 * e0 + l01 * e1) + e1 * (l10 * e0 + l11 * e1)
    return logdet, trace + quad, (mu0, mu1, s00, s01, s11)


def factor_pair_floats2(
    first: Gaussian,
    second: Gaussian,
    G: list[list[float]],
    K: list[list[float]],
    c: list[float],
    Lam: list[list[float]],
) -> tuple[float, float, Moments, Moments] | None:
    """:func:`_factor_kernel` for two free 2-D variables (``z = (first, second)``) and a 2-D
    residual ``r = G z + c`` on Python floats, by blocks (the benchmarked fast path of a
    transition ``N(x'; A x + b, Q)``; the numpy/numba kernel is the reference): ``(log det P,
    E_q[r^T Lam r], q_first, q_second)`` (the belief's marginals on the two variables in
    moment form, :data:`Moments`), or None when a message has no canonical form or a block pivot
    fails the kernel's test (the kernel then decides).

    ``P = [[M, N], [N^T, R]]`` (``M = W_1 + K_11``, ``N = K_12``, ``R = W_2 + K_22``) is factored
    as ``M`` and its Schur complement ``S = R - N^T M^-1 N``: ``log det P = log det M + log det
    S``, ``P^-1 = [[M^-1 + U S^-1 U^T, -U S^-1], [., S^-1]]`` with ``U = M^-1 N``. ``G``
    ``(2, 4)``, ``K = G^T Lam G`` ``(4, 4)``, ``c`` ``(2,)``, ``Lam`` ``(2, 2)`` as nested lists.
    """
    fa = _canonical_floats2(first)
    if fa is None:
        return None
    fb = _canonical_floats2(second)
    if fb is None:
        return None
    xa0, xa1, a00, a01, a11 = fa
    xb0, xb1, b00, b01, b11 = fb
    (k00, k01, n00, n01), (k10, k11, n10, n11), (_, _, r00, r01), (_, _, r10, r11) = K
    m = _factorise2(a00 + k00, a01 + 0.5 * (k01 + k10), a11 + k11)
    if m is None:
        return None
    logdet_m, i00, i01, i11 = m
    u00, u01 = i00 * n00 + i01 * n10, i00 * n01 + i01 * n11  # U = M^-1 N
    u10, u11 = i01 * n00 + i11 * n10, i01 * n01 + i11 * n11
    schur = _factorise2(
        b00 + r00 - (n00 * u00 + n10 * u10),
        b01 + 0.5 * (r01 + r10) - (n00 * u01 + n10 * u11),
        b11 + r11 - (n01 * u01 + n11 * u11),
    )
    if schur is None:
        return None
    logdet_s, j00, j01, j11 = schur
    (l00, l01), (l10, l11) = Lam
    (g00, g01, g02, g03), (g10, g11, g12, g13) = G
    c0, c1 = c
    lc0, lc1 = l00 * c0 + l01 * c1, l10 * c0 + l11 * c1
    h0, h1 = xa0 - (g00 * lc0 + g10 * lc1), xa1 - (g01 * lc0 + g11 * lc1)
    h2, h3 = xb0 - (g02 * lc0 + g12 * lc1), xb1 - (g03 * lc0 + g13 * lc1)
    # P mu = h: y = M^-1 h_1, S mu_2 = h_2 - N^T y, mu_1 = y - U mu_2
    y0, y1 = i00 * h0 + i01 * h1, i01 * h0 + i11 * h1
    t0, t1 = h2 - (n00 * y0 + n10 * y1), h3 - (n01 * y0 + n11 * y1)
    mu2, mu3 = j00 * t0 + j01 * t1, j01 * t0 + j11 * t1
    mu0, mu1 = y0 - (u00 * mu2 + u01 * mu3), y1 - (u10 * mu2 + u11 * mu3)
    v00, v01 = u00 * j00 + u01 * j01, u00 * j01 + u01 * j11  # U S^-1 (= -P^-1 off-block)
    v10, v11 = u10 * j00 + u11 * j01, u10 * j01 + u11 * j11
    c00 = i00 + v00 * u00 + v01 * u01  # the first block of P^-1: M^-1 + U S^-1 U^T
    c01 = i01 + v00 * u10 + v01 * u11
    c11 = i11 + v10 * u10 + v11 * u11
    trace = (
        k00 * c00
        + (k01 + k10) * c01
        + k11 * c11
        - 2.0 * (n00 * v00 + n01 * v01 + n10 * v10 + n11 * v11)
        + r00 * j00
        + (r01 + r10) * j01
        + r11 * j11
    )
    e0 = c0 + g00 * mu0 + g01 * mu1 + g02 * mu2 + g03 * mu3
    e1 = c1 + g10 * mu0 + g11 * mu1 + g12 * mu2 + g13 * mu3
    quad = e0 * (l00 * e0 + l01 * e1) + e1 * (l10 * e0 + l11 * e1)
    q_first, q_second = (mu0, mu1, c00, c01, c11), (mu2, mu3, j00, j01, j11)
    return logdet_m + logdet_s, trace + quad, q_first, q_second


def _density2(message: Gaussian) -> tuple[float, float, float, float, float, float] | None:
    """``(m0, m1, w00, w01, w11, log det W)`` of a 2-D density factor ``N(x; m, V)``
    (``W = V^-1``) on Python floats (:func:`_canonical_floats2`, no arrays are built): ``m`` is
    the known mean, or ``V xi`` from the factorisation of ``W``. None when the message has no
    canonical form or ``W`` fails the kernel's pivot test."""
    form = _canonical_floats2(message)
    if form is None:
        return None
    x0, x1, w00, w01, w11 = form
    prior = _factorise2(w00, w01, w11)
    if prior is None:
        return None
    logdet, v00, v01, v11 = prior
    if message._m is not None:
        moments = _moments_floats2(message)
        assert moments is not None  # a stored moment form or its floats
        m0, m1 = moments[:2]
    else:
        m0, m1 = v00 * x0 + v01 * x1, v01 * x0 + v11 * x1
    return m0, m1, w00, w01, w11, logdet


def _density_energy2(
    density: tuple[float, float, float, float, float, float],
    q: tuple[float, float, float, float, float],
) -> float:
    """``U = -E_q[log N(x; m, V)]`` on Python floats: ``density`` from :func:`_density2`, ``q``
    the belief ``(mu0, mu1, s00, s01, s11)``."""
    m0, m1, w00, w01, w11, logdet_w = density
    mu0, mu1, s00, s01, s11 = q
    e0, e1 = mu0 - m0, mu1 - m1
    expected = w00 * s00 + 2.0 * w01 * s01 + w11 * s11
    expected += e0 * (w00 * e0 + w01 * e1) + e1 * (w01 * e0 + w11 * e1)
    return 0.5 * (2.0 * _LOG_2PI - logdet_w + expected)


def density_factor2(message: Gaussian, other: Gaussian) -> tuple[float, float] | None:
    """:func:`gaussian_factor` of a 2-D density factor ``N(x; m, V)`` (a prior) whose edge's
    other message ``other`` has a canonical form, on Python floats (the benchmarked fast path;
    ``gaussian_factor`` with ``G = I``, ``c = -m``, ``Q^-1 = V^-1`` is the reference): ``(U, H)``,
    or None when the numpy path must decide (it raises for a non-PD precision or belief).

    Both messages are read on Python floats (:func:`_canonical_floats2`, no arrays are built);
    ``m`` is the known mean, or ``V xi`` from the factorisation of ``V^-1``."""
    density = _density2(message)
    if density is None:
        return None
    m0, m1, w00, w01, w11, _ = density
    form = _canonical_floats2(other)
    if form is None:
        return None
    y0, y1, o00, o01, o11 = form
    joint = _factorise2(w00 + o00, w01 + o01, w11 + o11)
    if joint is None:
        return None
    logdet, s00, s01, s11 = joint
    h0, h1 = y0 + w00 * m0 + w01 * m1, y1 + w01 * m0 + w11 * m1
    q = (s00 * h0 + s01 * h1, s01 * h0 + s11 * h1, s00, s01, s11)
    return _density_energy2(density, q), 0.5 * (2.0 * (1.0 + _LOG_2PI) - logdet)


def density_energy(message: Gaussian, q: Moments) -> float:
    """``U = -E_q[log N(x; m, V)]`` (nats) of a density factor (a prior's message ``N(x; m, V)``)
    under a belief ``q`` on its variable given in moment form (:data:`Moments`): ``(d log 2 pi +
    log det V + tr(V^-1 Sigma) + (mu - m)^T V^-1 (mu - m)) / 2``.

    MessageError if the message is not a density with a PD covariance."""
    if len(q) == 5 and message._d == 2:  # Python floats, no arrays built
        density = _density2(message)
        if density is not None:
            return _density_energy2(density, q)
    if not (message.has_moments and message.has_canonical):
        raise MessageError(
            f"the message {message!r} is not a density with a positive definite covariance; "
            "its free energy is undefined"
        )
    mean, cov = _moment_arrays(q)
    W = message.precision
    e = mean - message.mean
    expected = float(np.sum(W * cov) + e @ W @ e)
    logdet_cov = -logdet_pd(W, "precision")
    return 0.5 * (message.dim * _LOG_2PI + logdet_cov + expected)


def _moment_arrays(q: Moments) -> tuple[np.ndarray, np.ndarray]:
    if len(q) == 5:
        m0, m1, v00, v01, v11 = q
        return np.array([m0, m1]), np.array([[v00, v01], [v01, v11]])
    return q


def moments_entropy(q: Moments, what: str = "belief") -> float:
    """Entropy (nats) of a belief in moment form (:data:`Moments`), PD (MessageError if not)."""
    if len(q) == 5:
        small = _factorise2(q[2], q[3], q[4])
        if small is not None:
            return 0.5 * (2.0 * (1.0 + _LOG_2PI) + small[0])
    return moment_entropy(_moment_arrays(q)[1], what)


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


def predictive(
    message: Gaussian,
    point: Gaussian,
    constants: tuple[np.ndarray, np.ndarray, np.ndarray],
    density: Gaussian | None = None,
) -> float | None:
    """:func:`predictive_energy` of ``message`` at the point mass ``point`` in one call of a
    compiled kernel, for every dimension: ``constants`` the factor's ``(A, b, Q)`` as arrays
    (``A`` ``(k, d)``, ``b`` ``(k,)``, zeros without an offset, ``Q`` ``(k, k)``).

    None, for the caller to decide, when ``message`` has no stored moment form, ``point`` is
    not a point mass, ``A V A^T + Q`` fails the pivot test of :func:`_factorise`, or
    ``density`` (when given: the source that starts a chain, :mod:`rxspike.engine.free_energy`)
    is not a density with a positive definite covariance and precision by that test."""
    if message._mom is not True or not point.is_point:
        return None
    source: np.ndarray | None
    if density is None:
        source, inverted = _NO_DENSITY, False
    elif density._can is True:
        source, inverted = density._W, False
    elif density._mom is True and not density.is_point:
        source, inverted = density._V, True
    else:
        return None
    A, b, Q = constants
    m, V, y = message._m, message._V, point._m
    # the forms the flags above say are stored
    assert source is not None and m is not None and V is not None and y is not None
    value = _predictive(source, inverted, m, V, y, A, b, Q)
    return None if value != value else value  # NaN: a test failed


_NO_DENSITY = np.ones((1, 1))  # a PD precision: nothing to test


@jit(nogil=False)
def _predictive(
    source: np.ndarray,
    inverted: bool,
    m: np.ndarray,
    V: np.ndarray,
    y: np.ndarray,
    A: np.ndarray,
    b: np.ndarray,
    Q: np.ndarray,
) -> float:
    """``-log N(y; A m + b, S)``, ``S = A V A^T + Q`` (the kernel of :func:`predictive`): NaN
    when ``S`` or the source fails :func:`_factorise`'s pivot test (``source`` the source's
    precision, or with ``inverted`` its covariance, whose inverse must pass it too)."""
    ok, _, inv = _factorise(source)
    if not ok:
        return math.nan
    if inverted and not _factorise(inv)[0]:
        return math.nan
    k, d = A.shape
    r = y - b
    S = Q.copy()
    for i in range(k):
        acc = 0.0
        for j in range(d):
            acc += A[i, j] * m[j]
        r[i] -= acc
    AV = np.zeros((k, d))
    for i in range(k):
        for j in range(d):
            acc = 0.0
            for t in range(d):
                acc += A[i, t] * V[t, j]
            AV[i, j] = acc
    for i in range(k):
        for j in range(k):
            acc = 0.0
            for t in range(d):
                acc += AV[i, t] * A[j, t]
            S[i, j] += acc
    for i in range(k):
        for j in range(i):
            S[i, j] = S[j, i] = 0.5 * (S[i, j] + S[j, i])
    ok, logdet, inv = _factorise(S)
    if not ok:
        return math.nan
    quad = 0.0
    for i in range(k):
        for j in range(k):
            quad += r[i] * inv[i, j] * r[j]
    energy: float = 0.5 * (k * _LOG_2PI + logdet + quad)
    return energy


def predictive_energy(
    message: Gaussian,
    y: np.ndarray,
    A: np.ndarray | None,
    b: np.ndarray | None,
    Q: np.ndarray,
) -> float:
    """``-log N(y; A m + b, A V A^T + Q)`` (nats): minus the log density, at a point ``y``
    ``(k,)``, of the forward message of the factor ``N(out; A in + b, Q)`` whose input
    message is the density ``message = N(m, V)`` (``A`` None: the identity; ``b`` None: zero).

    In the free energy this is ``U - H`` of a chain of normalised factors ending in an observed
    output (:mod:`rxspike.engine.free_energy`). ``A V A^T + Q`` is factorised by the Cholesky
    kernel (no LAPACK call); MessageError if the message has no moment form or that matrix is
    not numerically positive definite."""
    if not message.has_moments:
        raise MessageError(f"the message {message!r} has no moment form")
    m, V = message.mean, message.cov
    S = (V if A is None else A @ V @ A.T) + Q
    r = y - (m if A is None else A @ m)
    if b is not None:
        r = r - b
    ok, logdet, inv = _factorise(_ro(0.5 * (S + S.T)))
    if not ok:
        raise MessageError(
            "the predictive covariance A V A^T + Q is not positive definite (not a normalisable "
            "Gaussian)"
        )
    k: int = y.shape[0]
    return 0.5 * (k * _LOG_2PI + logdet + float(r @ inv @ r))
