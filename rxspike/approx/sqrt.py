"""Square roots of covariances whose variances span many orders of magnitude."""

from __future__ import annotations

import math

import numpy as np

from rxspike.errors import MessageError

__all__ = ["PSD_TOL", "SINGULAR_TOL", "SMALL", "cholesky_small", "scaled_sqrt", "sqrt_lists"]

SMALL = 4
"""Matrices up to this size are factorised in plain Python (numpy's per-call overhead of a
``linalg`` call dominates at these sizes), and nodes whose stacked input and output
dimensions are at most this run the compiled kernels of :mod:`rxspike.approx.small` (read at
call time)."""

PSD_TOL = 1e-9
"""Smallest eigenvalue of the diagonally scaled (unit-diagonal) covariance below ``-PSD_TOL``
means the covariance is not PSD; eigenvalues in ``[-PSD_TOL, 1e-12]`` count as zero."""


SINGULAR_TOL = 1e-12
"""A scaled Cholesky pivot ``L_ii^2`` below this marks the covariance as numerically singular."""


def cholesky_small(a: list[list[float]]) -> tuple[list[list[float]], list[list[float]]] | None:
    """Cholesky ``L`` and ``L^-1`` of a small unit-diagonal (correlation) matrix given as lists,
    or ``None`` if a squared pivot falls below :data:`SINGULAR_TOL` (numerically singular or
    indefinite)."""
    n = len(a)
    low = [[0.0] * n for _ in range(n)]
    inv = [[0.0] * n for _ in range(n)]
    for i in range(n):
        row = low[i]
        for j in range(i + 1):
            other = low[j]
            acc = a[i][j]
            for k in range(j):
                acc -= row[k] * other[k]
            if i == j:
                if not acc >= SINGULAR_TOL:
                    return None
                row[i] = math.sqrt(acc)
            else:
                row[j] = acc / other[j]
    for i in range(n):
        row, out = low[i], inv[i]
        out[i] = 1.0 / row[i]
        for j in range(i):
            acc = 0.0
            for k in range(j, i):
                acc -= row[k] * inv[k][j]
            out[j] = acc * out[i]
    return low, inv


def sqrt_lists(
    rows: list[list[float]],
) -> tuple[list[float], list[list[float]], list[list[float]]] | None:
    """The regular case of :func:`scaled_sqrt` for a small covariance given as lists.

    Returns ``(s, L, L^-1)`` with ``V = diag(s) L L^T diag(s)`` (``L`` lower triangular; for a
    diagonal ``V`` one identity list is returned as both ``L`` and ``L^-1``), or ``None`` if
    ``V`` is not numerically positive definite (a zero, negative or NaN variance, or a squared
    scaled pivot below :data:`SINGULAR_TOL`): then :func:`scaled_sqrt` decides.
    """
    d = len(rows)
    sd = [math.sqrt(rows[i][i]) if rows[i][i] > 0.0 else 0.0 for i in range(d)]
    if not all(sd):
        return None
    if not any(rows[i][j] for i in range(d) for j in range(i)):  # diagonal
        eye = [[1.0 if i == j else 0.0 for j in range(d)] for i in range(d)]
        return sd, eye, eye
    fac = cholesky_small([[rows[i][j] / (sd[i] * sd[j]) for j in range(d)] for i in range(d)])
    if fac is None:
        return None
    return sd, fac[0], fac[1]


def scaled_sqrt(
    cov: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, bool]:
    """Square root of a PSD covariance that is safe for diagonals spanning 1e-12..1e12.

    Factorises the correlation matrix ``R = S^-1 V S^-1`` (``S = diag(sqrt(diag V))``), whose
    unit diagonal makes its conditioning a matter of correlation, not units, by Cholesky; if that
    fails (singular ``R``) by a symmetric eigen-decomposition with zero eigenvalues kept exactly
    (no jitter, so a point-mass direction gets exactly no spread). Zero-variance coordinates get
    zero scale.

    Args:
        cov: ``(d, d)`` symmetric PSD covariance.

    Returns:
        ``(s, root, root_inv_t, s_inv, regular)`` with ``V = diag(s) root root^T diag(s)``;
        ``root_inv_t`` is ``root^-T`` (pseudo-inverse on a singular ``R``) and ``s_inv`` is
        ``1/s`` with zeros for zero scales (``diag(s_inv) root_inv_t`` is the pseudo-inverse of
        ``(diag(s) root)^T``); ``regular`` is True if ``V`` is numerically positive
        definite (all ``s > 0``, Cholesky succeeded with pivots ``>= SINGULAR_TOL``), and then
        ``root`` is lower triangular.

    Raises:
        MessageError: a negative diagonal entry, a nonzero covariance of a zero-variance
            coordinate, or a smallest scaled eigenvalue below ``-PSD_TOL``.
    """
    d = cov.shape[0]
    if d <= SMALL:
        fast = sqrt_lists(cov.tolist())
        if fast is not None:
            s = np.array(fast[0])
            if fast[1] is fast[2]:  # diagonal
                eye = np.eye(d)
                return s, eye, eye, 1.0 / s, True
            return s, np.array(fast[1]), np.array(fast[2]).T, 1.0 / s, True
    diag = np.diagonal(cov)
    if (diag < 0.0).any():
        i = int(np.flatnonzero(diag < 0.0)[0])
        raise MessageError(f"covariance has a negative variance {diag[i]:.3g} at [{i}, {i}]")
    s = np.sqrt(diag)
    if s.all():
        s_inv = 1.0 / s
        corr = cov * s_inv[:, None] * s_inv[None, :]
    else:
        zero = s == 0.0
        if (cov[zero] != 0.0).any():
            raise MessageError(
                "covariance is not positive semi-definite: a coordinate with zero variance "
                "has nonzero covariance with another"
            )
        s_inv = np.where(zero, 0.0, 1.0 / np.where(zero, 1.0, s))
        corr = cov * s_inv[:, None] * s_inv[None, :]
        corr[zero, zero] = 1.0
    try:
        root = np.linalg.cholesky(corr)
        regular = bool(s.all()) and float(np.diagonal(root).min()) ** 2 >= SINGULAR_TOL
        return s, root, np.linalg.inv(root).T, s_inv, regular
    except np.linalg.LinAlgError:
        pass
    lam, vecs = np.linalg.eigh((corr + corr.T) * 0.5)
    if lam[0] < -PSD_TOL:
        raise MessageError(
            f"covariance is not positive semi-definite: smallest eigenvalue of the "
            f"diagonally scaled matrix is {lam[0]:.3g} (tolerance {-PSD_TOL:g})"
        )
    r = np.sqrt(np.clip(lam, 0.0, None))
    r_inv = np.where(lam > 1e-12, 1.0 / np.where(lam > 1e-12, r, 1.0), 0.0)
    return s, vecs * r, vecs * r_inv, s_inv, False
