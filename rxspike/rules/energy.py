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

from rxspike.errors import MessageError
from rxspike.gaussian import Gaussian

__all__ = [
    "deterministic_linear",
    "edge_entropy",
    "equality",
    "gaussian_entropy_precision",
    "gaussian_factor",
    "moment_entropy",
]

_LOG_2PI = math.log(2.0 * math.pi)


def _logdet_pd(P: np.ndarray, what: str) -> tuple[float, np.ndarray]:
    """``(log det P, P^-1)`` of a positive definite ``P`` (diagonally scaled Cholesky)."""
    d = np.diagonal(P)
    if not (d > 0.0).all():
        raise MessageError(f"{what} is not positive definite (not a normalisable Gaussian)")
    s = 1.0 / np.sqrt(d)
    try:
        low = np.linalg.cholesky(P * s[:, None] * s[None, :])
    except np.linalg.LinAlgError:
        raise MessageError(
            f"{what} is not positive definite (not a normalisable Gaussian)"
        ) from None
    diag = np.diagonal(low)
    if diag.min() < 1e-7:
        raise MessageError(f"{what} is singular (not a normalisable Gaussian)")
    linv = np.linalg.inv(low)
    inv = (linv.T @ linv) * s[:, None] * s[None, :]
    return 2.0 * float(np.log(diag).sum() - np.log(s).sum()), inv


def gaussian_entropy_precision(P: np.ndarray, what: str = "belief") -> float:
    """Entropy (nats) of a Gaussian with precision ``P`` ``(n, n)``, PD (MessageError if not)."""
    n = P.shape[0]
    logdet, _ = _logdet_pd(P, f"{what} precision")
    return 0.5 * (n * (1.0 + _LOG_2PI) - logdet)


def moment_entropy(V: np.ndarray, what: str = "belief") -> float:
    """Entropy (nats) of a Gaussian with covariance ``V`` ``(n, n)``, PD (MessageError if not)."""
    n = V.shape[0]
    logdet, _ = _logdet_pd(V, f"{what} covariance")
    return 0.5 * (n * (1.0 + _LOG_2PI) + logdet)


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


def _canonical(message: Gaussian, what: str) -> tuple[np.ndarray, np.ndarray]:
    if not message.has_canonical:
        raise MessageError(
            f"{what}: the inbound message {message!r} is degenerate (a singular, non-zero "
            "covariance has no canonical form)"
        )
    return message.xi, message.precision


def gaussian_factor(
    blocks: Sequence[tuple[Gaussian, np.ndarray]],
    offset: np.ndarray,
    precision: np.ndarray,
    logdet_cov: float,
) -> tuple[float, float]:
    """``(U, H)`` of a Gaussian factor ``f(z) = N(r; 0, Q)``, residual ``r = sum_j G_j z_j + c``.

    Args:
        blocks: ``(message_j, G_j)`` per variable: the inbound message on variable ``z_j``
            (``(d_j,)``) and its ``(k, d_j)`` coefficient in the residual. ``N(y; A x + b, Q)``
            is ``[(m_x, -A), (m_y, I)]`` with ``c = -b``; a prior ``N(x; m, V)`` is
            ``[(m_x, I)]`` with ``c = -m``.
        offset: ``c`` ``(k,)``.
        precision: ``Q^-1`` ``(k, k)`` (PD).
        logdet_cov: ``log det Q``.

    The joint belief is ``q(z) ~ prod_j m_j(z_j) f(z)`` over the free (non-point) variables;
    ``U = (k log 2 pi + log det Q + E_q[r^T Q^-1 r]) / 2``. MessageError if ``q`` is not a
    normalisable Gaussian.
    """
    k = precision.shape[0]
    c = np.array(offset, dtype=float)
    xis, Ws, Gs = [], [], []
    for message, G in blocks:
        if message.is_point:
            c = c + G @ message.mean
        else:
            xi, W = _canonical(message, "Gaussian factor")
            xis.append(xi)
            Ws.append(W)
            Gs.append(G)
    base = k * _LOG_2PI + logdet_cov
    if not Gs:
        return 0.5 * (base + float(c @ precision @ c)), 0.0
    G = Gs[0] if len(Gs) == 1 else np.hstack(Gs)
    LG = precision @ G
    K = G.T @ LG
    if len(Ws) == 1:
        P = Ws[0] + K
        h = xis[0] - LG.T @ c
    else:
        n0 = Ws[0].shape[0]
        P = K.copy()
        P[:n0, :n0] += Ws[0]
        P[n0:, n0:] += Ws[1]
        h = np.concatenate(xis) - LG.T @ c
    n = P.shape[0]
    logdet, cov = _logdet_pd(P, "local joint belief")
    mu = cov @ h
    e = G @ mu + c
    energy = 0.5 * (base + float(np.sum(K * cov)) + float(e @ precision @ e))
    return energy, 0.5 * (n * (1.0 + _LOG_2PI) - logdet)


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
