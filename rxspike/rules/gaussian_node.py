"""Gaussian node ``f(out, in) = N(out; in, Sigma)`` with a fixed covariance ``Sigma`` ``(d, d)``.

The node is symmetric in ``out`` and ``in``, so both rules add the noise covariance to the
inbound message (a convolution). They never invert a possibly singular matrix:

- moment form (including point masses and singular covariances): ``N(m, V + Sigma)``;
- canonical form without moments (flat, partly flat, improper):
  ``W' = (I + W Sigma)^-1 W``, ``xi' = (I + W Sigma)^-1 xi`` (``I + W Sigma`` is invertible for
  PSD ``W`` and ``Sigma``).

``Sigma`` must already be a valid PSD matrix (see :func:`rxspike.linalg.as_covariance`); it may be
singular (zero noise).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from rxspike.errors import MessageError
from rxspike.gaussian import PSD_TOL, Gaussian
from rxspike.linalg import scaled_eigh, symmetrize

__all__ = ["backward", "convolve", "forward"]


def convolve(msg: Gaussian, cov: np.ndarray, shift: np.ndarray | None = None) -> Gaussian:
    """Message of ``y = x + e + shift`` with ``x ~ msg`` and independent ``e ~ N(0, cov)``.

    ``cov`` is ``(d, d)`` PSD, ``shift`` ``(d,)`` or None. The message's native form is used
    (:attr:`~rxspike.gaussian.Gaussian.native_form`), so a canonical message is never inverted
    here: a nearly singular precision stays in precision form. Moment form: ``N(m + shift,
    V + cov)``. Canonical form of a proper message, in square-root form: ``W = F F^T``
    (as :func:`rxspike.linalg.psd_factor`; ``d = 2`` in closed form on Python floats),
    ``M = I + F^T cov F = Z diag(mu) Z^T`` (every ``mu`` is at least 1), ``G = F Z``,
    ``W' = G diag(1 / mu) G^T`` (PSD by construction),
    ``xi' = (I + W cov)^-1 xi = xi - W' cov xi``. A flat
    message stays flat. An improper ``msg`` is accepted when the convolution integral converges
    (every eigenvalue of ``I + W cov`` positive; the result, ``(I + W cov)^-1 (W, xi)``, may be
    improper); otherwise MessageError.
    """
    d = msg.dim
    if cov.shape != (d, d):
        raise MessageError(f"noise covariance has shape {cov.shape}, expected ({d}, {d})")
    if msg.native_form == "moments":
        m = msg.mean if shift is None else msg.mean + shift
        return Gaussian.from_moments(m, msg.cov + cov, validate=False)
    if msg.is_flat:
        return msg
    xi, W = msg.xi, msg.precision
    if d == 2:
        out = _convolve_proper2(xi.tolist(), W.tolist(), cov.tolist(), shift)
        if out is not None:
            return out
    s, lam, U = scaled_eigh(W)
    if lam[0] >= -PSD_TOL:  # proper (the definition of Gaussian.is_proper)
        F = (U * np.sqrt(np.maximum(lam, 0.0))) * s[:, None]
        mu, Z = np.linalg.eigh(F.T @ cov @ F + np.eye(d))
        G = F @ Z
        W_out = symmetrize((G / mu) @ G.T)
        xi_out = xi - W_out @ (cov @ xi)
    else:
        M = np.eye(d) + W @ cov
        if not (np.linalg.eigvals(M).real > 0.0).all():
            raise MessageError(
                "cannot add noise to an improper message: the convolution integral diverges "
                "(I + W Sigma has a non-positive eigenvalue)"
            )
        rhs = np.empty((d, d + 1))
        rhs[:, :d] = W
        rhs[:, d] = xi
        sol = np.linalg.solve(M, rhs)
        W_out = symmetrize(sol[:, :d])
        xi_out = sol[:, d]
    if shift is not None:
        xi_out = xi_out + W_out @ shift
    return Gaussian.from_canonical(xi_out, W_out, validate=False)


_H = math.sqrt(0.5)


def _convolve_proper2(
    xi: list[float], W: list[list[float]], cov: list[list[float]], shift: np.ndarray | None
) -> Gaussian | None:
    """:func:`convolve_floats2` as a message (None: not proper)."""
    out = convolve_floats2(xi, W, cov, shift)
    if out is None:
        return None
    return Gaussian._from_floats2(out[0], out[1], canonical=True)


def convolve_floats2(
    xi: Sequence[float],
    W: Sequence[Sequence[float]],
    cov: Sequence[Sequence[float]],
    shift: np.ndarray | None,
) -> tuple[tuple[float, float], tuple[float, float, float]] | None:
    """The square-root canonical convolution of :func:`convolve` for ``d = 2`` on Python floats
    (the benchmarked fast path, same formula as the numpy reference); None if the message is
    not proper (then the numpy path decides). Returns ``xi'`` and the upper triangle of ``W'``.

    The scaled precision ``[[1, rho], [rho, 1]]`` has the exact eigenvectors
    ``(1, +-1) / sqrt(2)`` with eigenvalues ``1 +- rho``, so ``F`` is closed-form;
    ``M = I + F^T cov F`` has eigenvalues at least 1 and ``adj(M) = L L^T`` (2x2 Cholesky,
    ``det M = m00 m11 - m01^2`` computed as ``1 + tr P + det P`` with ``P = M - I``), so
    ``W' = (F L) (F L)^T / det M`` is PSD by construction.
    """
    (w00, w01), (_, w11) = W
    if not (w00 >= 0.0 and w11 >= 0.0):
        return None
    s0, s1 = math.sqrt(w00), math.sqrt(w11)
    rho = (w01 / s0) / s1 if s0 > 0.0 and s1 > 0.0 else 0.0
    if abs(rho) > 1.0 + PSD_TOL:
        return None
    a, b = math.sqrt(max(1.0 + rho, 0.0) * 0.5), math.sqrt(max(1.0 - rho, 0.0) * 0.5)
    f00, f01, f10, f11 = s0 * a, s0 * b, s1 * a, -s1 * b
    (c00, c01), (c10, c11) = cov
    c01 = 0.5 * (c01 + c10)
    # P = F^T cov F (PSD), M = I + P
    t00, t01 = c00 * f00 + c01 * f10, c00 * f01 + c01 * f11
    t10, t11 = c01 * f00 + c11 * f10, c01 * f01 + c11 * f11
    p00 = f00 * t00 + f10 * t10
    p01 = f00 * t01 + f10 * t11
    p11 = f01 * t01 + f11 * t11
    det_f = f00 * f11 - f01 * f10  # = -s0 s1 sqrt(1 - rho^2), no cancellation
    det_p = det_f * det_f * (c00 * c11 - c01 * c01)
    det_m = 1.0 + p00 + p11 + max(det_p, 0.0)
    m11 = 1.0 + p11
    # adj(M) = [[m11, -p01], [-p01, 1 + p00]] = L L^T
    l00 = math.sqrt(m11)
    l10 = -p01 / l00
    l11 = math.sqrt(det_m / m11)
    k00, k01 = f00 * l00 + f01 * l10, f01 * l11
    k10, k11 = f10 * l00 + f11 * l10, f11 * l11
    v00 = (k00 * k00 + k01 * k01) / det_m
    v01 = (k00 * k10 + k01 * k11) / det_m
    v11 = (k10 * k10 + k11 * k11) / det_m
    x0, x1 = xi
    y0, y1 = c00 * x0 + c01 * x1, c01 * x0 + c11 * x1
    z0, z1 = x0 - (v00 * y0 + v01 * y1), x1 - (v01 * y0 + v11 * y1)
    if shift is not None:
        h0, h1 = shift.tolist()
        z0, z1 = z0 + v00 * h0 + v01 * h1, z1 + v01 * h0 + v11 * h1
    return (z0, z1), (v00, v01, v11)


def forward(m_in: Gaussian, Sigma: np.ndarray) -> Gaussian:
    """Message toward ``out``: the inbound ``in`` message with ``Sigma`` added (see module)."""
    return convolve(m_in, Sigma)


def backward(m_out: Gaussian, Sigma: np.ndarray) -> Gaussian:
    """Message toward ``in``: the inbound ``out`` message with ``Sigma`` added.

    Works for a point-mass ``out`` (gives ``N(y, Sigma)``) and for a partly flat ``out``
    (singular precision) without inverting it.
    """
    return convolve(m_out, Sigma)
