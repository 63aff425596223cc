"""Products of Gaussian messages (the equality node's rule), chosen by the forms available:
see :mod:`rxspike.gaussian`. Every result is PSD by construction."""

from __future__ import annotations

import math

import numpy as np

from rxspike import _kernels as K
from rxspike.errors import MessageError
from rxspike.gaussian.forms import _FLAT, _POINT, _REGULAR, Gaussian
from rxspike.gaussian.slots import _apply
from rxspike.gaussian.validation import POINT_RTOL, PSD_TOL, _finite, _readonly
from rxspike.linalg import lapack, pd_inverse_or_none, psd_factor, rank_tol, scaled_eigh, symmetrize

__all__ = ["multiply"]


def multiply(a: Gaussian, b: Gaussian) -> Gaussian:
    """``a * b``: the product rules of :mod:`rxspike.gaussian` (the equality node's rule)."""
    if a._d != b._d:
        raise MessageError(f"cannot multiply Gaussians of dimensions {a._d} and {b._d}")
    if b._flag == _FLAT:
        return a
    if a._flag == _FLAT:
        return b
    if a._native_moments and b._native_moments:
        if a._kind() == b._kind() == _REGULAR:
            product = _product_moment_pair(a, b)
            if product is not None:
                return product
    elif K.ENABLED[0] and a._can is not False and b._can is not False:
        product = _apply(K.OP_PRODUCT, a, b, a._d)  # the compiled rule: every d
        if product is not None:
            return product
    if a._native_moments != b._native_moments:
        # a moment form times a canonical form: the square-root update where it loses less
        # (not once the moment form's canonical form was made: then natural parameters add)
        # (d = 1: the correlation's kappa is 1, the update never loses less)
        mom, can = (a, b) if a._native_moments else (b, a)
        if mom._Wa is None and a._d > 1 and mom._kind() != _POINT and can._kind() != _FLAT:
            product = _product_moments_canonical(mom, can)
            if product is not None:
                return product
    Wa, Wb = a._W, b._W
    if Wa is not None and Wb is not None:
        xa, xb = a._xi, b._xi
        assert xa is not None and xb is not None  # a stored precision comes with its xi
        return _checked_canonical(xa + xb, Wa + Wb, "product")
    ka, kb = a._kind(), b._kind()
    if ka == _FLAT:
        return b
    if kb == _FLAT:
        return a
    if ka == _POINT or kb == _POINT:
        if ka == _POINT and kb == _POINT:
            pa, pb = a.mean, b.mean
            tol = POINT_RTOL * np.maximum(np.abs(pa), np.abs(pb))
            if not (np.abs(pa - pb) <= tol).all():
                raise MessageError(
                    f"product of two different point masses {pa.tolist()} and "
                    f"{pb.tolist()} is zero everywhere"
                )
            return a
        point, other = (a, b) if ka == _POINT else (b, a)
        if other._V is not None and not other._canonical_ok():
            _check_in_support(point.mean, other)
        return point
    ca, cb = a._canonical_ok(), b._canonical_ok()
    if ca and cb:
        return _checked_canonical(a.xi + b.xi, a.precision + b.precision, "product")
    if not ca and not cb:
        return _product_degenerate_pair(a, b)
    deg, can = (a, b) if not ca else (b, a)
    return _product_degenerate_canonical(deg, can)


def _check_in_support(point: np.ndarray, msg: Gaussian) -> None:
    """MessageError unless ``point`` lies in the support ``m + range(V)`` of a degenerate
    (singular-covariance) message: outside it the product is zero everywhere."""
    V, m = msg._V, msg._m
    assert V is not None and m is not None  # a degenerate message: its moment form is stored
    scale, lam, U = scaled_eigh(V)
    null = U[:, lam <= rank_tol(msg._d) * max(float(lam[-1]), 0.0)]
    if null.size == 0:
        return
    r = (point - m) / scale
    reach = np.abs(null.T @ r).max()
    size = max(float(np.abs(point).max()), float(np.abs(m).max()), 1.0)
    if reach > 1e-9 * size:
        raise MessageError(
            f"product of the point mass {point.tolist()} with a degenerate message "
            f"(singular covariance) whose support does not contain it is zero everywhere "
            f"(off the support by {reach:.3g} in scaled units)"
        )


def _checked_canonical(xi: np.ndarray, W: np.ndarray, what: str) -> Gaussian:
    """Canonical result of a product or division; MessageError if it overflowed."""
    # one sum on Python floats (NaN and inf propagate through it); if it is not finite, the
    # exact test (the sum itself may overflow for huge finite entries)
    ok = math.isfinite(sum(W.ravel().tolist()) + sum(xi.tolist())) if xi.shape[0] <= 4 else False
    if not ok and not (np.isfinite(W).all() and np.isfinite(xi).all()):
        raise MessageError(
            f"{what} overflows: the natural parameters (precision or weighted mean) are not "
            f"finite in float64"
        )
    return Gaussian._raw_canonical(xi, W)


def _checked_moments(m: np.ndarray, V: np.ndarray, what: str) -> Gaussian:
    if not (_finite(V) and _finite(m)):
        raise MessageError(f"{what} overflows: the mean or covariance is not finite in float64")
    return Gaussian._raw_moments(m, V)


def _product_moment_pair(a: Gaussian, b: Gaussian) -> Gaussian | None:
    """``a * b`` of two regular moment forms: the natural parameters add, and the moments are
    made at once, the mean anchored at ``m_0``, per component the mean of the factor with
    the smaller variance there: ``m = m_0 + V (W_a (m_a - m_0) + W_b (m_b - m_0))``. Then
    each factor's weighted mean enters only where it is the less precise one, and the mean
    keeps its accuracy when the components' scales differ by orders of magnitude;
    ``V (xi_a + xi_b)`` loses about the ratio of the largest to the smallest standard
    deviation. Where a difference of the means overflows, the moments are left to be made
    from ``xi`` when asked. None when a factor has no canonical form (the general rules
    decide)."""
    if not (a._canonical_ok() and b._canonical_ok()):
        return None
    Wa, Wb, xa, xb = a._W, b._W, a._xi, b._xi
    assert Wa is not None and Wb is not None and xa is not None and xb is not None  # made
    product = _checked_canonical(xa + xb, Wa + Wb, "product")
    W = product._W
    assert W is not None  # stored
    V = pd_inverse_or_none(W)
    if V is None:  # the sum is singular: no moment form
        product._mom = False
        return product
    ma, mb, Va, Vb = a._m, b._m, a._V, b._V
    assert ma is not None and mb is not None and Va is not None and Vb is not None  # moments
    m0 = _anchor(ma, mb, np.diagonal(Va), np.diagonal(Vb))
    with np.errstate(over="ignore", invalid="ignore"):
        m = m0 + V @ (Wa @ (ma - m0) + Wb @ (mb - m0))
        finite = _finite(m)
    if finite:  # else (a difference of the means overflows) made from xi when asked
        product._V, product._m, product._mom = _readonly(V), _readonly(m), True
    return product


def _anchor(ma: np.ndarray, mb: np.ndarray, va: np.ndarray, vb: np.ndarray) -> np.ndarray:
    """Per component, the mean of the factor with the smaller variance (``va``, ``vb``: the
    variances ``(d,)``); the smaller mean where they tie, so that ``a * b`` and ``b * a``
    are the same to the last bit."""
    tied = np.minimum(ma, mb)
    return np.where(va < vb, ma, np.where(vb < va, mb, tied))


def _product_moments_canonical(mom: Gaussian, can: Gaussian) -> Gaussian | None:
    """``mom * can`` for a moment form ``(m, V)`` and a canonical form ``(xi, W)`` by the
    square-root update, when that loses less than the conversion of ``V`` to canonical form;
    None otherwise, or for a ``W`` that is not PSD (the caller adds natural parameters then).

    The update: ``V = F F^T`` (Cholesky; the eigen-factor of :func:`psd_factor` for a singular
    ``V``), ``W = L L^T`` (Cholesky, or pivoted Cholesky, :func:`_psd_factor_or_none`), the
    singular value decomposition ``F^T L = U diag(s) Z^T``; then ``V' = (V^-1 + W)^-1 =
    F (I + F^T W F)^-1 F^T = X X^T`` with ``X = F U diag(1 / sqrt(1 + s^2))`` (padded with ones
    where ``L`` has fewer columns), PSD by construction, and ``m' = m + V' (xi - W m)``. ``V``
    is never inverted.

    Which form loses less: converting ``V`` costs about ``kappa eps`` (``kappa``: the
    condition of its correlation matrix, estimated by the largest ``V_ii / F_ii^2``, the
    variance of a component over its variance given the preceding ones); the update's rounding
    grows with the information the canonical factor adds, ``tr(W V) = tr(F^T W F)``. The update
    is used when ``kappa > 1 + tr(W V)``: a nearly singular ``V`` (a filter with almost no
    process noise) updated by a comparatively weak observation, and every singular ``V``.
    """
    V, m = mom._V, mom._m
    W, xi = can._W, can._xi
    assert V is not None and m is not None and W is not None and xi is not None  # both stored
    F, info = lapack("dpotrf")(V, lower=1, clean=1)
    if info == 0:
        pivots = np.diagonal(F)
        kappa = float((np.diagonal(V) / (pivots * pivots)).max())
        if not kappa > 1.0 + float(np.vdot(W, V)):
            return None
    else:  # singular (or numerically indefinite by rounding)
        F = psd_factor(V)
    L = _psd_factor_or_none(W)
    if L is None:
        return None
    U, sv, _, info = lapack("dgesdd")(F.T @ L)
    if info != 0:
        return None
    X = F @ U
    X[:, : sv.shape[0]] /= np.sqrt(1.0 + sv * sv)
    V_new = symmetrize(X @ X.T)
    m_new = m + V_new @ (xi - W @ m)
    return _checked_moments(m_new, V_new, "product")


def _psd_factor_or_none(W: np.ndarray) -> np.ndarray | None:
    """``L`` with ``W = L L^T`` for a PSD ``W``: its Cholesky factor, or for a singular ``W`` the
    pivoted Cholesky factor of its diagonally scaled form (``rank`` columns); None when ``W``
    is not PSD (that factor misses it by more than ``d PSD_TOL`` in scaled units)."""
    L, info = lapack("dpotrf")(W, lower=1, clean=1)
    if info == 0:
        chol: np.ndarray = L
        return chol
    diag = np.diagonal(W)
    if not (diag >= 0.0).all() or not np.isfinite(W).all():
        return None
    s = np.sqrt(diag)
    s[s == 0.0] = 1.0
    C = (W / s[:, None]) / s[None, :]
    c, piv, rank, info = lapack("dpstrf")(C, lower=1)
    if info < 0 or rank == 0:
        return None
    factor = np.empty((W.shape[0], rank))
    factor[piv - 1] = np.tril(c)[:, :rank]  # C = P L L^T P^T
    if np.abs(C - factor @ factor.T).max(initial=0.0) > W.shape[0] * PSD_TOL:
        return None
    scaled: np.ndarray = factor * s[:, None]
    return scaled


def _product_degenerate_canonical(deg: Gaussian, can: Gaussian) -> Gaussian:
    """Product of a moment-form message with singular covariance and a canonical-form message.

    Square-root Kalman form: ``V1 = F F^T`` (eigen-factor, any rank), ``M = I + F^T W2 F``,
    ``M = R R^T`` (Cholesky), ``H = R^-1 F^T``; then ``V = H^T H`` (PSD by construction) and
    ``m = m1 + H^T H (xi2 - W2 m1)``. No singular matrix is inverted: for a PSD ``W2`` every
    eigenvalue of ``M`` is at least 1. MessageError if ``M`` is not positive definite (the
    canonical factor is improper on the support of the degenerate one).
    """
    m1, V1 = deg.mean, deg.cov
    xi2, W2 = can.xi, can.precision
    F = psd_factor(V1)
    M = F.T @ W2 @ F
    M = symmetrize(M) + np.eye(deg._d)
    try:
        R = np.linalg.cholesky(M)
    except np.linalg.LinAlgError:
        raise MessageError(
            "product is not normalisable: the improper factor has a negative precision "
            "direction on the support of the degenerate factor"
        ) from None
    H = _solve_lower(R, F.T)
    V = H.T @ H
    m = m1 + H.T @ (H @ (xi2 - W2 @ m1))
    return _checked_moments(m, symmetrize(V), "product")


def _solve_lower(R: np.ndarray, B: np.ndarray) -> np.ndarray:
    """``R^-1 B`` for a lower-triangular ``R``."""
    from scipy.linalg import solve_triangular  # (scipy loads on first use)

    solution: np.ndarray = solve_triangular(R, B, lower=True, check_finite=False)
    return solution


def _product_degenerate_pair(a: Gaussian, b: Gaussian) -> Gaussian:
    """Product of two moment-form messages (at least one with singular covariance).

    Joint diagonalisation, symmetric in ``a`` and ``b``: ``S = V1 + V2 = L L^T`` (eigen-factor),
    whitened ``A = L^-1 V1 L^-T`` and ``B = L^-1 V2 L^-T`` (``A + B = I``) share the eigenvectors
    ``Q`` of ``A - B``; with ``a_i = q_i^T A q_i``, ``b_i = q_i^T B q_i`` (clipped at 0) the
    product is ``V = T diag(a_i b_i / (a_i + b_i)) T^T``, ``m = T (b_i y1_i + a_i y2_i) /
    (a_i + b_i)``, ``T = L Q``, ``yk = T^-1 mk``: PSD by construction, no subtraction of
    covariances. Needs ``S`` numerically PD, else MessageError (both messages are deterministic
    along a common direction). The pair is put in one order first (by the bytes of the
    covariances, then of the means), so ``a * b`` and ``b * a`` are the same to the last bit.
    """
    if (b.cov.tobytes(), b.mean.tobytes()) < (a.cov.tobytes(), a.mean.tobytes()):
        a, b = b, a
    V1, V2 = a.cov, b.cov
    S = V1 + V2
    s, lam, U = scaled_eigh(S)
    if not lam[0] > rank_tol(a._d) * lam[-1]:
        raise MessageError(
            "product of two degenerate Gaussians that are deterministic along a common "
            "direction (V1 + V2 is singular) is not supported"
        )
    root = np.sqrt(lam)
    Linv = (U.T / root[:, None]) / s[None, :]  # L^-1 with L = diag(s) U diag(root)
    Aw = symmetrize(Linv @ V1 @ Linv.T)
    Bw = symmetrize(Linv @ V2 @ Linv.T)
    _, Q = np.linalg.eigh(Aw - Bw)
    wa = np.maximum(np.einsum("ij,ik,kj->j", Q, Aw, Q), 0.0)
    wb = np.maximum(np.einsum("ij,ik,kj->j", Q, Bw, Q), 0.0)
    tot = wa + wb
    T = (U * root) * s[:, None] @ Q
    Tinv = Q.T @ Linv
    y1, y2 = Tinv @ a.mean, Tinv @ b.mean
    V = (T * (wa * wb / tot)) @ T.T
    m = T @ ((wb * y1 + wa * y2) / tot)
    return _checked_moments(m, symmetrize(V), "product")
