"""Small, numerically careful linear-algebra helpers for symmetric (semi-)definite matrices.

Covariances and precisions in rxspike span variances from about 1e-12 to 1e12, often inside one
matrix. A plain factorisation of ``[[1e12, 1e-1], [1e-1, 1e-12]]`` hides a tiny correlation
structure under round-off of the large entry. Every factorisation here therefore works on the
*diagonally scaled* matrix ``C = S^-1 A S^-1`` with ``S = diag(sqrt(diag(A)))``: ``C`` has a unit
diagonal, so its eigenvalues lie in ``[0, n]`` and its conditioning measures correlation, not
units.

Rank decision (rank-revealing, from the information actually present): a symmetric PSD
``(n, n)`` matrix is *numerically singular* when the smallest eigenvalue of ``C`` is at most
``rank_tol(n) = RANK_RTOL * n`` times its largest eigenvalue, with ``RANK_RTOL = 4 eps``
(``eps = 2.2e-16``). Below that level the eigenvalue is indistinguishable from the rounding of
the entries of ``A`` itself, so no inverse exists in floating point. Above it the matrix is
inverted (through the Cholesky factor of ``C``, with the eigen-decomposition deciding where
that cannot, or a closed form for ``n <= 2``) and the inverse carries a relative error of about
``n kappa eps``, ``kappa = cond(C)``. A matrix with a zero or negative diagonal entry is
singular.

Shapes: square matrices are ``(n, n)`` float arrays; vectors are ``(n,)``.
"""

from __future__ import annotations

import functools
import math
from typing import Any

import numpy as np
from numpy.typing import NDArray

from rxspike.errors import MessageError

__all__ = [
    "RANK_RTOL",
    "as_covariance",
    "as_matrix",
    "as_vector",
    "check_symmetric_psd",
    "inverse2",
    "lapack",
    "pd_inverse_or_none",
    "psd_factor",
    "rank_tol",
    "scaled_eigh",
    "scaled_min_eigenvalue",
    "symmetrize",
]

EPS = float(np.finfo(float).eps)


@functools.cache
def lapack(name: str) -> Any:
    """The LAPACK routine ``name`` (e.g. ``"dpotrf"``) of :mod:`scipy.linalg.lapack`, imported
    on first use (so that importing rxspike's engine does not load scipy)."""
    from scipy.linalg import lapack as routines

    return getattr(routines, name)


RANK_RTOL = 4.0 * EPS
"""Relative eigenvalue threshold per dimension of the rank decision (the module docstring):
``4 eps``; :func:`rank_tol` gives it for an ``(n, n)`` matrix."""


def rank_tol(n: int) -> float:
    """Relative eigenvalue threshold ``RANK_RTOL * n`` below which an ``(n, n)`` diagonally
    scaled matrix counts as singular (see the module docstring)."""
    return RANK_RTOL * n


def symmetrize(a: NDArray[np.float64]) -> NDArray[np.float64]:
    """Return ``(A + A^T) / 2`` as a new float array (a ``(1, 1)`` matrix is returned as is).

    Computed as ``A / 2 + A^T / 2``, which cannot overflow for finite ``A``."""
    if a.shape[0] == 1:
        return a
    out: NDArray[np.float64] = a * 0.5 + a.T * 0.5
    return out


def _scales(a: NDArray[np.float64]) -> NDArray[np.float64]:
    """Square roots of ``|diag(A)|``; zero diagonal entries get the largest scale (or 1)."""
    s = np.sqrt(np.abs(np.diagonal(a)))
    if 0.0 in s:
        top = s.max()
        s = np.where(s > 0.0, s, top if top > 0.0 else 1.0)
    return s


def scaled_min_eigenvalue(a: np.ndarray) -> float:
    """Smallest eigenvalue of the diagonally scaled matrix ``S^-1 A S^-1`` (``S`` as above).

    The sign is the sign of the smallest eigenvalue of ``A`` (congruence); the magnitude is
    relative (a unit-diagonal PSD matrix has eigenvalues in ``[0, n]``). Uses ``eigvalsh``.
    """
    if a.shape[0] == 1:
        v = float(a[0, 0])
        return 0.0 if v == 0.0 else math.copysign(1.0, v)
    s = _scales(a)
    c = (a / s[:, None]) / s[None, :]
    return float(np.linalg.eigvalsh(c)[0])


def scaled_eigh(a: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(s, lam, U)`` with ``A = diag(s) U diag(lam) U^T diag(s)`` for a symmetric ``(n, n)``
    matrix: ``s = sqrt(|diag A|)`` (a zero diagonal entry gets the largest scale), ``lam``
    ascending eigenvalues of the scaled matrix ``C`` (``(n,)``), ``U`` orthonormal ``(n, n)``."""
    s = _scales(a)
    c = (a / s[:, None]) / s[None, :]
    lam, u = np.linalg.eigh(c)
    return s, lam, u


def psd_factor(a: np.ndarray) -> np.ndarray:
    """A square root ``F`` ``(n, n)`` with ``A = F F^T`` for a symmetric PSD matrix, from
    :func:`scaled_eigh` (``F = diag(s) U diag(sqrt(max(lam, 0)))``). Works for singular ``A``
    (the product ``F F^T`` is PSD by construction); tiny negative eigenvalues from rounding are
    clipped to zero, and a zero diagonal entry (whose row is zero in a PSD matrix) gives an
    exactly zero row of ``F``."""
    diag = np.diagonal(a)
    if 0.0 in diag:  # a zero variance has a zero row: keep it exactly zero in F
        keep = diag != 0.0
        out = np.zeros_like(a)
        if keep.any():
            out[np.ix_(keep, keep)] = psd_factor(a[np.ix_(keep, keep)])
        return out
    s = np.sqrt(np.abs(diag))
    lam, u = np.linalg.eigh(a / np.multiply.outer(s, s))
    lam[lam < 0.0] = 0.0
    u *= np.sqrt(lam)
    u *= s[:, None]
    return u


def inverse2(p: float, q: float, r: float) -> tuple[float, float, float] | None:
    """Inverse ``(w00, w01, w11)`` of the symmetric 2x2 matrix ``[[p, q], [q, r]]`` on Python
    floats, through its correlation form ``[[1, rho], [rho, 1]]`` (so diagonals spanning
    1e-12..1e12 stay accurate). None when it is numerically singular (``1 - rho^2 <=
    4 rank_tol(2)``: near singularity, where ``1 + |rho| = 2``, this is the ratio of the scaled
    eigenvalues ``(1 - |rho|) / (1 + |rho|) <= rank_tol(2)``, see the module docstring), not
    PD, or the inverse overflows. :func:`pd_inverse_or_none` uses it for ``n = 2``."""
    if not (p > 0.0 and r > 0.0):
        return None
    spr = math.sqrt(p) * math.sqrt(r)
    rho = q / spr
    den = (1.0 - rho) * (1.0 + rho)  # = (1 - |rho|)(1 + |rho|), the scaled eigenvalues' product
    if not den > _TOL2X4:
        return None
    off = -(rho / spr) / den
    w00, w11 = 1.0 / (p * den), 1.0 / (r * den)
    if not math.isfinite(w00 + w11 + off):
        return None
    return w00, off, w11


_TOL2X4 = 4.0 * rank_tol(2)  # 1 - rho^2 <= 4 rank_tol(2): lam_min / lam_max <= rank_tol(2)


def pd_inverse_or_none(a: np.ndarray) -> np.ndarray | None:
    """Inverse of a symmetric positive-definite ``(n, n)`` matrix, or ``None``.

    ``None`` means the matrix is numerically singular or indefinite (smallest scaled eigenvalue
    at most ``rank_tol(n)`` times the largest, see the module docstring), or the inverse
    overflows. The result is exactly symmetric. ``n = 1`` and ``n = 2`` use closed forms (same
    decision); larger sizes the Cholesky factor ``L`` of the scaled matrix ``C``, ``C^-1 = L^-T
    L^-1``, when ``||C^-1||_F`` bounds the decision clear of the threshold, else (Cholesky
    failed, or near the threshold) the eigen-decomposition of ``C``.
    """
    n = a.shape[0]
    if n == 1:
        v = float(a[0, 0])
        if not v > 0.0:
            return None
        inv = 1.0 / v
        if not math.isfinite(inv):
            return None
        return np.array([[inv]])
    if n == 2:
        (p, q), (_, r) = a.tolist()
        inv2 = inverse2(p, q, r)
        if inv2 is None:
            return None
        w00, off, w11 = inv2
        return np.array([[w00, off], [off, w11]])
    d = np.diagonal(a)
    if not (d > 0.0).all():
        return None
    s = np.sqrt(d)
    c = (a / s[:, None]) / s[None, :]
    factor, info = lapack("dpotrf")(c, lower=1, clean=1)
    if info == 0:
        factor_inv, info = lapack("dtrtri")(factor, lower=1)
    if info == 0:
        inv = factor_inv.T @ factor_inv  # C^-1 = L^-T L^-1, PSD by construction
        # 1 / lambda_min(C) <= ||C^-1||_F and lambda_max(C) <= n: not singular for sure
        if n * rank_tol(n) * float(np.linalg.norm(inv)) < 1.0:
            out = symmetrize((inv / s[:, None]) / s[None, :])
            return out if np.isfinite(out).all() else None
    # Cholesky failed or the bound cannot tell: the eigenvalues decide
    s, lam, u = scaled_eigh(a)
    if not lam[0] > rank_tol(n) * lam[-1]:
        return None
    out = symmetrize((((u / lam) @ u.T) / s[:, None]) / s[None, :])
    if not np.isfinite(out).all():
        return None
    return out


def as_matrix(a: object, name: str, *, shape: tuple[int, int] | None = None) -> np.ndarray:
    """Coerce a parameter to a finite 2-D float array (a scalar becomes ``(1, 1)``).

    Raises :class:`MessageError` naming the parameter ``name`` on a wrong shape or NaN/inf.
    """
    arr = np.array(a, dtype=float)
    if arr.ndim == 0:
        arr = arr.reshape(1, 1)
    if arr.ndim != 2:
        raise MessageError(f"parameter {name!r} must be a 2-D matrix, got shape {arr.shape}")
    if shape is not None and arr.shape != shape:
        raise MessageError(f"parameter {name!r} has shape {arr.shape}, expected {shape}")
    if not np.isfinite(arr).all():
        raise MessageError(f"parameter {name!r} contains NaN or inf")
    return arr


def as_vector(v: object, name: str, *, dim: int | None = None) -> np.ndarray:
    """Coerce a parameter to a finite 1-D float array (a scalar becomes ``(1,)``)."""
    arr = np.array(v, dtype=float)
    if arr.ndim == 0:
        arr = arr.reshape(1)
    if arr.ndim != 1:
        raise MessageError(f"parameter {name!r} must be a 1-D vector, got shape {arr.shape}")
    if dim is not None and arr.shape != (dim,):
        raise MessageError(f"parameter {name!r} has shape {arr.shape}, expected ({dim},)")
    if not np.isfinite(arr).all():
        raise MessageError(f"parameter {name!r} contains NaN or inf")
    return arr


def as_covariance(a: object, name: str, *, dim: int | None = None, tol: float = 1e-9) -> np.ndarray:
    """Coerce a covariance parameter: finite, square ``(dim, dim)``, symmetric, PSD.

    Symmetry tolerance: ``max|A - A^T| <= tol * max|A|``; PSD tolerance: smallest diagonally
    scaled eigenvalue ``>= -tol``. The returned matrix is symmetrised. Raises
    :class:`MessageError` naming ``name`` and the failed check.
    """
    arr = as_matrix(a, name, shape=None if dim is None else (dim, dim))
    if arr.shape[0] != arr.shape[1]:
        raise MessageError(f"parameter {name!r} must be square, got shape {arr.shape}")
    return check_symmetric_psd(arr, f"parameter {name!r}", sym_tol=tol, psd_tol=tol)


def check_symmetric_psd(
    arr: np.ndarray, what: str, *, sym_tol: float, psd_tol: float, psd: bool = True
) -> np.ndarray:
    """Check a square matrix and return it symmetrised; MessageError naming ``what`` otherwise.

    Symmetric: ``|A_ij - A_ji| <= sym_tol * sqrt(|A_ii A_jj|)`` (relative to the entries' own
    scale, so an asymmetry inside a 1e-12 block is seen next to a 1e12 variance), or
    ``<= sym_tol * max|A|`` where a diagonal entry is zero. PSD (if ``psd``): no negative
    diagonal entry, a zero diagonal entry has an exactly zero row (Cauchy-Schwarz), and the
    smallest eigenvalue of the diagonally scaled matrix is ``>= -psd_tol``.
    """
    diff = np.abs(arr - arr.T)
    top = float(np.abs(arr).max())
    root = np.sqrt(np.abs(np.diagonal(arr)))
    scale = np.outer(root, root)
    bound = np.where(scale > 0.0, sym_tol * scale, sym_tol * top)
    if (diff > bound).any():
        ratio = np.divide(diff, bound, out=np.where(diff > 0.0, np.inf, 0.0), where=bound > 0.0)
        i, j = (int(k) for k in np.unravel_index(np.argmax(ratio), diff.shape))
        raise MessageError(
            f"{what} is not symmetric: max |A - A^T| relative to its tolerance is at "
            f"[{i}, {j}]: {diff[i, j]:.3g} (tolerance {sym_tol:g} * sqrt(|A[{i}, {i}] "
            f"A[{j}, {j}]|) = {bound[i, j]:.3g})"
        )
    arr = symmetrize(arr)
    if not psd:
        return arr
    neg = np.flatnonzero(np.diagonal(arr) < 0.0)
    if neg.size:
        i = int(neg[0])
        raise MessageError(
            f"{what} is not positive semi-definite: diagonal entry [{i}, {i}] = {arr[i, i]:.3g} < 0"
        )
    zero = np.flatnonzero(np.diagonal(arr) == 0.0)
    for row in zero:
        nonzero = np.flatnonzero(arr[row])
        if nonzero.size:
            j = int(nonzero[0])
            raise MessageError(
                f"{what} is not positive semi-definite: diagonal entry [{row}, {row}] is 0 but "
                f"[{row}, {j}] = {arr[row, j]:.3g} (a zero variance needs a zero row)"
            )
    lam = scaled_min_eigenvalue(arr)
    if lam < -psd_tol:
        raise MessageError(
            f"{what} is not positive semi-definite: smallest eigenvalue of the diagonally "
            f"scaled matrix is {lam:.3g} (tolerance {-psd_tol:g})"
        )
    return arr
