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

import numpy as np

from rxspike import _kernels as K
from rxspike.errors import MessageError
from rxspike.gaussian import PSD_TOL, Gaussian
from rxspike.gaussian.slots import _apply
from rxspike.linalg import scaled_eigh, symmetrize

__all__ = ["backward", "convolve", "forward"]


def convolve(
    msg: Gaussian,
    cov: np.ndarray,
    shift: np.ndarray | None = None,
    packed: np.ndarray | None = None,
) -> Gaussian:
    """Message of ``y = x + e + shift`` with ``x ~ msg`` and independent ``e ~ N(0, cov)``.

    ``cov`` is ``(d, d)`` PSD, ``shift`` ``(d,)`` or None. The message's native form is used
    (:attr:`~rxspike.gaussian.Gaussian.native_form`), so a canonical message is never inverted
    here: a nearly singular precision stays in precision form. Moment form: ``N(m + shift,
    V + cov)``. Canonical form of a proper message, in square-root form: ``W = F F^T``
    (as :func:`rxspike.linalg.psd_factor`),
    ``M = I + F^T cov F = Z diag(mu) Z^T`` (every ``mu`` is at least 1), ``G = F Z``,
    ``W' = G diag(1 / mu) G^T`` (PSD by construction),
    ``xi' = (I + W cov)^-1 xi = xi - W' cov xi``. A flat
    message stays flat. An improper ``msg`` is accepted when the convolution integral converges
    (every eigenvalue of ``I + W cov`` positive; the result, ``(I + W cov)^-1 (W, xi)``, may be
    improper); otherwise MessageError. ``packed``: ``cov`` as the contiguous float64 array of
    a node (made once), whose compiled rule (:mod:`rxspike._kernels`) makes the square-root
    convolution of a proper canonical form without ``shift``.
    """
    d = msg.dim
    if cov.shape != (d, d):
        raise MessageError(f"noise covariance has shape {cov.shape}, expected ({d}, {d})")
    if msg.native_form == "moments":  # one addition: no kernel call pays for itself
        m = msg.mean if shift is None else msg.mean + shift
        return Gaussian.from_moments(m, msg.cov + cov, validate=False)
    if msg.is_flat:
        return msg
    if packed is not None and shift is None and K.ENABLED[0]:
        message = _apply(K.OP_CONVOLVE, msg, None, d, packed)
        if message is not None:
            return message
    xi, W = msg.xi, msg.precision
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


def forward(m_in: Gaussian, Sigma: np.ndarray, packed: np.ndarray | None = None) -> Gaussian:
    """Message toward ``out``: the inbound ``in`` message with ``Sigma`` added (see module);
    ``packed`` as in :func:`convolve`."""
    return convolve(m_in, Sigma, packed=packed)


def backward(m_out: Gaussian, Sigma: np.ndarray, packed: np.ndarray | None = None) -> Gaussian:
    """Message toward ``in``: the inbound ``out`` message with ``Sigma`` added.

    Works for a point-mass ``out`` (gives ``N(y, Sigma)``) and for a partly flat ``out``
    (singular precision) without inverting it. ``packed`` as in :func:`convolve`.
    """
    return convolve(m_out, Sigma, packed=packed)
