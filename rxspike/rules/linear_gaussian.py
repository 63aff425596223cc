"""Fused linear-Gaussian node ``f(out, in) = N(out; A in + b, Q)``, ``A`` ``(k, d)``, ``Q``
``(k, k)`` PSD, ``b`` ``(k,)``.

Forward: ``N(A m + b, A V A^T + Q)`` for an ``in`` message with moments. Without moments (flat,
partly flat or improper ``in``) and an invertible ``A``, the message is mapped exactly through
``A`` and convolved with ``Q`` in canonical form (``W (I + Q W)^-1``, no cancellation); with a
non-invertible ``A`` and PD ``Q``, the exact marginalisation in canonical form is used:
``P = W + A^T Q^-1 A``, ``W' = Q^-1 - Q^-1 A P^-1 A^T Q^-1``, ``xi' = Q^-1 A P^-1 xi + W' b``
(for a proper ``in``, ``W'`` is formed as ``R (I - K) R^T`` with ``Q^-1 = R R^T`` and the
eigenvalues of ``K = R^T A P^-1 A^T R`` clipped to ``[0, 1]``: PSD by construction).
For an improper ``in`` this is exact when ``P`` is PD (the integral over ``in`` converges), else
MessageError. For a proper partly flat ``in``, a singular ``P`` means some flat directions are
not seen by ``out``; they integrate to a constant and ``P^-1`` is taken on the range of ``P``.
A singular ``Q`` falls back to :func:`rxspike.rules.linear.forward` followed by
:func:`rxspike.rules.gaussian_node.forward`, which raise MessageError when the message is not
representable.

Backward: ``linear.backward(gaussian_node.backward(m_out, Q), A, b)``, i.e. add ``Q`` to the
``out`` message, then map it back in precision form (works for a point-mass ``out``).
"""

from __future__ import annotations

import numpy as np

from rxspike import _kernels as K
from rxspike._derived import Derived
from rxspike.errors import MessageError
from rxspike.gaussian import Gaussian
from rxspike.gaussian.slots import _apply
from rxspike.linalg import pd_inverse_or_none, psd_factor, symmetrize
from rxspike.rules import gaussian_node, linear

__all__ = ["backward", "forward"]

# frozen (read-only) (A, Q) -> (A^T Q^-1, A^T Q^-1 A) or None, kept while A and Q live: the
# backward message of a point-mass observation has a constant precision
_POINT = Derived()
_UNKNOWN = object()


def _range_inverse(P: np.ndarray, xi: np.ndarray) -> np.ndarray:
    """Pseudo-inverse of a singular PSD ``P`` on its range (eigenvalues > 1e-12 max).

    The null directions of ``P = W + A^T Q^-1 A`` are flat in ``in`` and unseen by ``out``; they
    integrate to a constant factor provided ``xi`` has no component there (MessageError if not).
    """
    lam, U = np.linalg.eigh(P)
    keep = lam > 1e-12 * max(float(lam[-1]), 0.0)
    if not keep.any():
        return np.zeros_like(P)
    null = U[:, ~keep]
    if np.abs(null.T @ xi).max(initial=0.0) > 1e-9 * max(float(np.abs(xi).max()), 1e-300):
        raise MessageError(
            "linear_gaussian.forward: the in message has a linear tilt along a flat direction "
            "that the node does not observe; the integral diverges"
        )
    Uk = U[:, keep]
    inverse: np.ndarray = (Uk / lam[keep]) @ Uk.T
    return inverse


class _Kernel:
    """A node's validated parameters packed for the kernels of :mod:`rxspike._kernels` (made
    once, by the node), for the interpreted rules and the compiled waves alike: the rules'
    regular cases run there, for every dimension.

    Attributes:
        forward, backward: ``(params, flags)`` of ``OP_LINEAR_FWD`` and ``OP_LG_BWD``: ``A``,
            ``b``, ``Q`` (and, for frozen ``A`` and a PD ``Q``, the point-mass factors
            ``A^T Q^-1`` and ``A^T Q^-1 A``) as one float64 array.
    """

    __slots__ = ("backward", "forward")

    def __init__(self, A: np.ndarray, b: np.ndarray | None, Q: np.ndarray) -> None:
        flags = K.HAS_Q | (K.HAS_B if b is not None else 0)
        self.forward = (K.pack(A, b, Q), flags)
        factors = None if A.flags.writeable or Q.flags.writeable else _point_factors(A, Q)
        if factors is None:
            self.backward = self.forward
        else:
            self.backward = (K.pack(A, b, Q, *factors), flags | K.HAS_POINT)


def forward(
    m_in: Gaussian,
    A: np.ndarray,
    b: np.ndarray | None,
    Q: np.ndarray,
    packed: _Kernel | None = None,
) -> Gaussian:
    """Message toward ``out`` (see module docstring). ``packed``: the node's :class:`_Kernel`,
    whose compiled rule makes the regular cases (the numpy rules below decide the others)."""
    if packed is not None and K.ENABLED[0] and A.shape[1] == m_in._d:
        params, flags = packed.forward
        message = _apply(K.OP_LINEAR_FWD, m_in, None, A.shape[0], params, 0, flags)
        if message is not None:
            return message
    linear.check_shape(A, m_in.dim, 1, "forward")
    if m_in.has_moments:
        m = A @ m_in.mean
        if b is not None:
            m = m + b
        return Gaussian.from_moments(m, A @ m_in.cov @ A.T + Q, validate=False)
    Q_inv = pd_inverse_or_none(Q)
    if Q_inv is None or linear.invertible_inverse(A) is not None:
        # invertible A: map the canonical form exactly (A^-T W A^-1), then convolve with Q in
        # the subtraction-free form W (I + Q W)^-1, which keeps tiny precisions next to a tiny Q
        return gaussian_node.forward(linear.forward(m_in, A, b), Q)
    QiA = Q_inv @ A
    P = symmetrize(m_in.precision + A.T @ QiA)
    P_inv = pd_inverse_or_none(P)
    if P_inv is None:
        if not m_in.is_proper:
            raise MessageError(
                "linear_gaussian.forward: the in message is improper and W + A^T Q^-1 A is not "
                "positive definite; the integral over in diverges"
            )
        P_inv = _range_inverse(P, m_in.xi)
    G = QiA @ P_inv
    if m_in.is_proper:
        # W' = Q^-1 - Q^-1 A P^-1 A^T Q^-1 = R (I - K) R^T with Q^-1 = R R^T, B = R^T A and
        # K = B P^-1 B^T, whose eigenvalues lie in [0, 1]: clipping them there keeps W' PSD by
        # construction (the subtraction is done on eigenvalues, not on matrix entries)
        R = psd_factor(Q_inv)
        B = R.T @ A
        kap, Z = np.linalg.eigh(symmetrize(B @ P_inv @ B.T))
        RZ = R @ Z
        W = symmetrize((RZ * (1.0 - np.clip(kap, 0.0, 1.0))) @ RZ.T)
    else:
        W = Q_inv - G @ QiA.T
    xi = G @ m_in.xi
    if b is not None:
        xi = xi + W @ b
    return Gaussian.from_canonical(xi, W, validate=False)


def backward(
    m_out: Gaussian,
    A: np.ndarray,
    b: np.ndarray | None,
    Q: np.ndarray,
    packed: _Kernel | None = None,
) -> Gaussian:
    """Message toward ``in``: ``linear.backward(gaussian_node.backward(m_out, Q), A, b)``.

    For a point-mass ``out`` at ``y`` and PD ``Q`` this is ``(A^T Q^-1 (y - b), A^T Q^-1 A)``;
    with frozen (read-only) ``A`` and ``Q`` (node parameters) ``A^T Q^-1`` and the precision are
    computed once and shared by all such messages. ``packed``: as in :func:`forward`.
    """
    if packed is not None and K.ENABLED[0] and A.shape[0] == m_out._d:
        params, flags = packed.backward
        message = _apply(K.OP_LG_BWD, m_out, None, A.shape[1], params, 0, flags)
        if message is not None:
            return message
    if m_out.is_point and not (A.flags.writeable or Q.flags.writeable):
        k = m_out.dim
        if A.ndim == 2 and A.shape[0] == k and Q.shape == (k, k):
            entry = _point_factors(A, Q)
            if entry is not None:
                H, W = entry
                y = m_out.mean if b is None else m_out.mean - b
                return Gaussian.from_canonical(H @ y, W, validate=False)
    return linear.backward(gaussian_node.backward(m_out, Q), A, b)


def _point_factors(A: np.ndarray, Q: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
    """``(A^T Q^-1, A^T Q^-1 A)`` of frozen ``A`` and ``Q``, made once while they live; None if
    ``Q`` is not safely PD."""
    entry: tuple[np.ndarray, np.ndarray] | None = _POINT.get(A, Q, _UNKNOWN)
    if entry is not _UNKNOWN:
        return entry
    entry = None
    Q_inv = pd_inverse_or_none(symmetrize(Q))
    if Q_inv is not None:
        H = A.T @ Q_inv
        B = psd_factor(Q_inv).T @ A
        W = symmetrize(B.T @ B)  # A^T Q^-1 A, PSD by construction
        if np.isfinite(H).all() and np.isfinite(W).all():
            H.setflags(write=False)
            W.setflags(write=False)
            entry = (H, W)
    _POINT.put(entry, A, Q)
    return entry
