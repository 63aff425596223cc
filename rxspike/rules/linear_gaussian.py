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

import math
from typing import NamedTuple

import numpy as np

from rxspike._derived import Derived
from rxspike.errors import MessageError
from rxspike.gaussian import PSD_TOL, Gaussian, _canonical_floats2, _moments_floats2
from rxspike.linalg import inverse2, pd_inverse_or_none, psd_factor, sandwich2, symmetrize
from rxspike.rules import gaussian_node, linear

__all__ = ["Plan2", "backward", "forward", "plan2"]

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


class Plan2(NamedTuple):
    """Python floats of 2x2 parameters ``A``, ``b``, ``Q`` for the ``d = 2`` paths of the rules
    (:func:`plan2`; a node makes its plan once, from its validated parameters).

    Attributes:
        A, Q: The matrices as nested tuples of floats; ``b``: a pair, or None.
        factors: For frozen (read-only) parameters and a safely PD ``Q``: ``L`` of ``Q = L L^T``,
            ``L^-1 A`` and ``L^-1 b`` (see :func:`_noise_factors2`), else None.
        H, W: For frozen ``A`` and ``Q`` and a PD ``Q``: ``A^T Q^-1`` (nested floats) and the
            upper triangle of ``A^T Q^-1 A`` (PSD by construction), the precision of every
            point-mass backward message, else None.
    """

    A: tuple[tuple[float, float], tuple[float, float]]
    b: tuple[float, float] | None
    Q: tuple[tuple[float, float], tuple[float, float]]
    factors: tuple[float, ...] | None
    H: tuple[tuple[float, float], tuple[float, float]] | None
    W: tuple[float, float, float] | None


def plan2(A: np.ndarray, b: np.ndarray | None, Q: np.ndarray) -> Plan2 | None:
    """The :class:`Plan2` of ``(2, 2)`` ``A`` and ``Q`` (``b`` ``(2,)`` or None); None for other
    shapes. Without the factors (a ``Q`` that is not safely PD, or writable arrays) the rules use
    the square-root convolution or the general numpy path."""
    if A.shape != (2, 2) or Q.shape != (2, 2):
        return None
    frozen = not (A.flags.writeable or Q.flags.writeable)
    factors = None
    if frozen and not (b is not None and b.flags.writeable):
        factors = _noise_factors2(A, Q, b)
    H = W = None
    if frozen:
        entry = _point_factors(A, Q)
        if entry is not None:
            (h00, h01), (h10, h11) = entry[0].tolist()
            (w00, w01), (_, w11) = entry[1].tolist()
            H, W = ((h00, h01), (h10, h11)), (w00, w01, w11)
    (a00, a01), (a10, a11) = A.tolist()
    (q00, q01), (q10, q11) = Q.tolist()
    offset = None if b is None else (float(b[0]), float(b[1]))
    return Plan2(((a00, a01), (a10, a11)), offset, ((q00, q01), (q10, q11)), factors, H, W)


def forward(
    m_in: Gaussian,
    A: np.ndarray,
    b: np.ndarray | None,
    Q: np.ndarray,
    plan: Plan2 | None = None,
) -> Gaussian:
    """Message toward ``out`` (see module docstring). ``plan``: the :func:`plan2` of ``A``,
    ``b``, ``Q`` if the caller keeps one (a node does), else it is made here when ``d = 2``."""
    if m_in._d == 2:
        if plan is None:
            plan = plan2(A, b, Q)
        if plan is not None:
            moments = _moments_floats2(m_in)
            if moments is not None:  # Python floats: ~5x fewer numpy calls
                m0, m1, v00, v01, v11 = moments
                (a00, a01), (a10, a11) = plan.A
                # linalg.sandwich2 written out: this is the filter's per-step rule, and the call
                # with its argument tuple costs about 2% of a 2-D filter step (benchmarks/lgssm.py)
                p00, p01 = a00 * v00 + a01 * v01, a00 * v01 + a01 * v11
                p10, p11 = a10 * v00 + a11 * v01, a10 * v01 + a11 * v11
                (q00, q01), (q10, q11) = plan.Q
                y0, y1 = a00 * m0 + a01 * m1, a10 * m0 + a11 * m1
                offset = plan.b
                if offset is not None:
                    y0, y1 = y0 + offset[0], y1 + offset[1]
                return Gaussian._from_floats2(
                    (y0, y1),
                    (
                        p00 * a00 + p01 * a01 + q00,
                        p00 * a10 + p01 * a11 + 0.5 * (q01 + q10),
                        p10 * a10 + p11 * a11 + q11,
                    ),
                    canonical=False,
                )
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
    plan: Plan2 | None = None,
) -> Gaussian:
    """Message toward ``in``: ``linear.backward(gaussian_node.backward(m_out, Q), A, b)``.

    For a point-mass ``out`` at ``y`` and PD ``Q`` this is ``(A^T Q^-1 (y - b), A^T Q^-1 A)``;
    with frozen (read-only) ``A`` and ``Q`` (node parameters) ``A^T Q^-1`` and the precision are
    computed once and shared by all such messages. ``plan``: as in :func:`forward`.
    """
    if m_out._d == 2:
        if plan is None:
            plan = plan2(A, b, Q)
        if plan is not None:
            message = _backward2(m_out, plan)
            if message is not None:
                return message
    if m_out.is_point and not (A.flags.writeable or Q.flags.writeable):
        k = m_out.dim
        if A.ndim == 2 and A.shape[0] == k and Q.shape == (k, k):
            entry = _point_factors(A, Q)
            if entry is not None:
                H, W = entry  # (the 2x2 case is the plan's, above)
                y = m_out.mean if b is None else m_out.mean - b
                return Gaussian.from_canonical(H @ y, W, validate=False)
    return linear.backward(gaussian_node.backward(m_out, Q), A, b)


def _backward2(m_out: Gaussian, plan: Plan2) -> Gaussian | None:
    """The ``d = 2`` backward message on Python floats, or None (the general rules decide).

    A canonical ``out`` (the smoother's backward pass) goes through the factor of a frozen PD
    ``Q`` (a flat ``out`` gives the flat message), else through the square-root convolution of
    :mod:`gaussian_node`; a point-mass ``out`` (an observation) through ``A^T Q^-1``."""
    if m_out._Wa is not None and not m_out._native_moments:  # a stored canonical form
        factors = plan.factors
        if factors is not None:
            message = _backward_factored2(m_out, factors)
            if message is not None:
                return message
        if m_out.is_flat:
            return None
        floats = _canonical_floats2(m_out)
        assert floats is not None  # the stored canonical form
        x0, x1, w00, w01, w11 = floats
        small = gaussian_node.convolve_floats2([x0, x1], [[w00, w01], [w01, w11]], plan.Q, None)
        if small is None:
            return None
        (x0, x1), (w00, w01, w11) = small
        if plan.b is not None:
            b0, b1 = plan.b
            x0, x1 = x0 - (w00 * b0 + w01 * b1), x1 - (w01 * b0 + w11 * b1)
        (a00, a01), (a10, a11) = plan.A
        return Gaussian._from_floats2(
            (a00 * x0 + a10 * x1, a01 * x0 + a11 * x1),
            sandwich2(((a00, a10), (a01, a11)), (w00, w01, w11)),  # A^T W A
            canonical=True,
        )
    H = plan.H
    if H is not None and m_out.is_point:
        W = plan.W
        assert W is not None  # made with H
        floats = m_out._m2
        y0, y1 = (floats[0], floats[1]) if floats is not None else m_out._ma.tolist()
        if plan.b is not None:
            y0, y1 = y0 - plan.b[0], y1 - plan.b[1]
        (h00, h01), (h10, h11) = H
        return Gaussian._from_floats2((h00 * y0 + h01 * y1, h10 * y0 + h11 * y1), W, canonical=True)
    return None


def _noise_factors2(
    A: np.ndarray, Q: np.ndarray, b: np.ndarray | None
) -> tuple[float, ...] | None:
    """``(l00, l10, l11, f00, f01, f10, f11, g0, g1)`` of frozen 2x2 ``A``, PD ``Q`` and
    ``b``: ``Q = L L^T`` (Cholesky), ``F = L^-1 A``, ``g = L^-1 b`` (zero without ``b``), on
    Python floats (no LAPACK call, whose thread pool would wake up); None if ``Q`` is not safely
    PD (:func:`~rxspike.linalg.inverse2`'s test; the square-root convolution is used then)."""
    factors: tuple[float, ...] | None = None
    (q00, q01), (q10, q11) = Q.tolist()
    q01 = 0.5 * (q01 + q10)
    if inverse2(q00, q01, q11) is not None:  # PD: q00, q11 > 0 and 1 - rho^2 safely > 0
        rho = (q01 / math.sqrt(q00)) / math.sqrt(q11)
        l00 = math.sqrt(q00)
        l10 = q01 / l00
        l11 = math.sqrt(q11) * math.sqrt((1.0 - rho) * (1.0 + rho))  # no cancellation
        (a00, a01), (a10, a11) = A.tolist()
        b0, b1 = (0.0, 0.0) if b is None else b.tolist()
        f00, f01, g0 = a00 / l00, a01 / l00, b0 / l00  # forward substitution: L^-1 [A, b]
        f10, f11, g1 = (a10 - l10 * f00) / l11, (a11 - l10 * f01) / l11, (b1 - l10 * g0) / l11
        values = (l00, l10, l11, f00, f01, f10, f11, g0, g1)
        if math.isfinite(sum(values)):
            factors = values
    return factors


def _backward_factored2(m_out: Gaussian, factors: tuple[float, ...]) -> Gaussian | None:
    """The 2-D backward message through ``Q = L L^T``: with ``B = L^T W L`` (PSD),
    ``(I + B)^-1 = adj(I + B) / d`` and ``B (I + B)^-1 = (B + det(B) I) / d``, ``d = 1 + tr B +
    det B >= 1`` (Cayley-Hamilton), so ``W' = F^T (B + det(B) I) F / d`` is PSD by construction
    (no subtraction of matrices) and ``xi' = F^T (adj(I + B) L^T xi - (B + det(B) I) g) / d``.
    None for an improper ``out`` (``B`` not PSD): the square-root path decides."""
    l00, l10, l11, f00, f01, f10, f11, g0, g1 = factors
    floats = _canonical_floats2(m_out)
    assert floats is not None  # the stored canonical form
    x0, x1, w00, w01, w11 = floats
    t00, t01 = w00 * l00 + w01 * l10, w01 * l11  # W L
    t10, t11 = w01 * l00 + w11 * l10, w11 * l11
    b00, b01, b11 = l00 * t00 + l10 * t10, l00 * t01 + l10 * t11, l11 * t11
    det = b00 * b11 - b01 * b01
    if not (b00 >= 0.0 and b11 >= 0.0 and det >= -PSD_TOL * b00 * b11):
        return None
    det = max(det, 0.0)
    d = 1.0 + b00 + b11 + det
    z0, z1 = l00 * x0 + l10 * x1, l11 * x1  # L^T xi
    y0, y1 = (1.0 + b11) * z0 - b01 * z1, (1.0 + b00) * z1 - b01 * z0
    s00, s01, s11 = (b00 + det) / d, b01 / d, (b11 + det) / d
    p00, p01 = f00 * s00 + f10 * s01, f00 * s01 + f10 * s11  # F^T X
    p10, p11 = f01 * s00 + f11 * s01, f01 * s01 + f11 * s11
    return Gaussian._from_floats2(
        (
            (f00 * y0 + f10 * y1) / d - (p00 * g0 + p01 * g1),
            (f01 * y0 + f11 * y1) / d - (p10 * g0 + p11 * g1),
        ),
        (p00 * f00 + p01 * f10, p00 * f01 + p01 * f11, p10 * f01 + p11 * f11),
        canonical=True,
    )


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
