"""Fused linear-Gaussian node ``f(out, in) = N(out; A in + b, Q)``, ``A`` ``(k, d)``, ``Q``
``(k, k)`` PSD, ``b`` ``(k,)``.

Forward: ``N(A m + b, A V A^T + Q)`` for an ``in`` message with moments. Without moments (flat,
partly flat or improper ``in``) and PD ``Q``, the exact marginalisation in canonical form is used:
``P = W + A^T Q^-1 A``, ``W' = Q^-1 - Q^-1 A P^-1 A^T Q^-1``, ``xi' = Q^-1 A P^-1 xi + W' b``.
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

from rxspike.errors import MessageError
from rxspike.gaussian import Gaussian
from rxspike.linalg import pd_inverse_or_none, symmetrize
from rxspike.rules import gaussian_node, linear

__all__ = ["backward", "forward"]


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
    return (Uk / lam[keep]) @ Uk.T


def forward(m_in: Gaussian, A: np.ndarray, b: np.ndarray | None, Q: np.ndarray) -> Gaussian:
    """Message toward ``out`` (see module docstring)."""
    linear.check_shape(A, m_in.dim, 1, "forward")
    if m_in.has_moments:
        m = A @ m_in.mean
        if b is not None:
            m = m + b
        return Gaussian.from_moments(m, A @ m_in.cov @ A.T + Q, validate=False)
    Q_inv = pd_inverse_or_none(Q)
    if Q_inv is None:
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
    W = Q_inv - G @ QiA.T
    xi = G @ m_in.xi
    if b is not None:
        xi = xi + W @ b
    return Gaussian.from_canonical(xi, W, validate=False)


def backward(m_out: Gaussian, A: np.ndarray, b: np.ndarray | None, Q: np.ndarray) -> Gaussian:
    """Message toward ``in``: ``linear.backward(gaussian_node.backward(m_out, Q), A, b)``."""
    return linear.backward(gaussian_node.backward(m_out, Q), A, b)
