"""Small, numerically careful linear-algebra helpers for symmetric (semi-)definite matrices.

Covariances and precisions in rxspike span variances from about 1e-12 to 1e12, often inside one
matrix. A plain Cholesky factorisation of ``diag(1e-12, 1e12)`` works, but a matrix such as
``[[1e12, 1e-1], [1e-1, 1e-12]]`` hides a tiny correlation structure under round-off of the large
entry. Every factorisation here therefore works on the *diagonally scaled* matrix
``C = S^-1 A S^-1`` with ``S = diag(sqrt(diag(A)))``: ``C`` has a unit diagonal, so its
eigenvalues lie in ``[0, n]`` and its conditioning measures correlation, not units.

Tolerances (module constants, all dimensionless because they act on ``C``):

- ``SINGULAR_TOL = 1e-12``: a positive-definite matrix whose scaled Cholesky pivot
  ``min_i L_ii^2`` is below this is treated as numerically singular (no inverse is formed:
  the inverse would carry fewer than ~4 correct digits).
- ``JITTER_LEVELS``: relative diagonal jitters tried by :func:`safe_cholesky` (only) before it gives
  up.

Shapes: square matrices are ``(n, n)`` float arrays; vectors are ``(n,)``.
"""

from __future__ import annotations

import math

import numpy as np

from rxspike.errors import MessageError

__all__ = [
    "JITTER_LEVELS",
    "SINGULAR_TOL",
    "as_covariance",
    "as_matrix",
    "as_vector",
    "check_symmetric_psd",
    "inverse2",
    "pd_inverse_or_none",
    "psd_inverse",
    "safe_cholesky",
    "sandwich2",
    "scaled_min_eigenvalue",
    "solve_psd",
    "symmetrize",
]

SINGULAR_TOL = 1e-12
JITTER_LEVELS = (1e-14, 1e-12, 1e-10, 1e-8)


def symmetrize(a: np.ndarray) -> np.ndarray:
    """Return ``(A + A^T) / 2`` as a new float array (a ``(1, 1)`` matrix is returned as is)."""
    if a.shape[0] == 1:
        return a
    return (a + a.T) * 0.5


def _scales(a: np.ndarray) -> np.ndarray:
    """Square roots of ``|diag(A)|``; zero diagonal entries get the largest scale (or 1)."""
    s = np.sqrt(np.abs(np.diagonal(a)))
    if not s.all():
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
    c = a / np.multiply.outer(s, s)
    return float(np.linalg.eigvalsh(c)[0])


def _scaled_cholesky(a: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
    """``(s, L)`` with ``A = diag(s) L L^T diag(s)``, or ``None`` if ``A`` is not safely PD."""
    d = np.diagonal(a)
    if not (d > 0.0).all():
        return None
    s = np.sqrt(d)
    c = a / np.multiply.outer(s, s)
    try:
        low = np.linalg.cholesky(c)
    except np.linalg.LinAlgError:
        return None
    if float(np.diagonal(low).min()) ** 2 < SINGULAR_TOL:
        return None
    return s, low


def inverse2(p: float, q: float, r: float) -> tuple[float, float, float] | None:
    """Inverse ``(w00, w01, w11)`` of the symmetric 2x2 matrix ``[[p, q], [q, r]]`` on Python
    floats, through its correlation form (so diagonals spanning 1e-12..1e12 stay accurate);
    None when it is not numerically positive definite (correlation ``1 - rho^2`` below
    :data:`SINGULAR_TOL`) or the inverse overflows."""
    if not (p > 0.0 and r > 0.0):
        return None
    sp, sr = math.sqrt(p), math.sqrt(r)
    rho = q / (sp * sr)
    den = 1.0 - rho * rho
    if den < SINGULAR_TOL:
        return None
    off = -rho / (sp * sr * den)
    w00, w11 = 1.0 / (p * den), 1.0 / (r * den)
    if not math.isfinite(w00 + w11 + off):
        return None
    return w00, off, w11


def pd_inverse_or_none(a: np.ndarray) -> np.ndarray | None:
    """Inverse of a symmetric positive-definite ``(n, n)`` matrix, or ``None``.

    ``None`` means the matrix is singular, indefinite, or numerically singular (scaled Cholesky
    pivot below :data:`SINGULAR_TOL`). The result is exactly symmetric. Sizes 1 and 2 use closed
    forms on the scaled matrix (same accuracy as Cholesky, far less call overhead).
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
        inv = inverse2(p, q, r)
        if inv is None:
            return None
        w00, off, w11 = inv
        return np.array([[w00, off], [off, w11]])
    fac = _scaled_cholesky(a)
    if fac is None:
        return None
    s, low = fac
    linv = np.linalg.inv(low)
    cinv = linv.T @ linv
    out = symmetrize(cinv / np.multiply.outer(s, s))
    if not np.isfinite(out).all():
        return None
    return out


def psd_inverse(a: np.ndarray, *, what: str = "matrix") -> np.ndarray:
    """Inverse of a symmetric positive-definite matrix via scaled Cholesky.

    Raises :class:`MessageError` naming ``what`` if the matrix is singular or indefinite
    (no pseudo-inverse is substituted silently).
    """
    arr = np.asarray(a, dtype=float)
    inv = pd_inverse_or_none(arr)
    if inv is None:
        raise MessageError(
            f"{what} is not invertible: it is singular, indefinite or numerically singular "
            f"(diagonally scaled Cholesky pivot below {SINGULAR_TOL:g})"
        )
    return inv


def solve_psd(a: np.ndarray, b: np.ndarray, *, what: str = "matrix") -> np.ndarray:
    """Solve ``A x = b`` for symmetric positive-definite ``A`` ``(n, n)``; ``b`` is ``(n,)`` or
    ``(n, k)``. Raises :class:`MessageError` naming ``what`` if ``A`` is not safely PD."""
    arr = np.asarray(a, dtype=float)
    fac = _scaled_cholesky(arr)
    if fac is None:
        raise MessageError(f"{what} is not positive definite; cannot solve")
    s, low = fac
    rhs = np.asarray(b, dtype=float)
    sb = rhs / s if rhs.ndim == 1 else rhs / s[:, None]
    y = np.linalg.solve(low, sb)
    z = np.linalg.solve(low.T, y)
    return z / s if rhs.ndim == 1 else z / s[:, None]


def safe_cholesky(a: np.ndarray, *, what: str = "matrix") -> np.ndarray:
    """Lower-triangular ``L`` with ``A ~= L L^T`` for a symmetric PSD ``(n, n)`` matrix.

    The factorisation is done on the diagonally scaled matrix, so diagonals spanning 1e-12..1e12
    factor without loss. If the plain factorisation fails (singular PSD matrix), relative jitters
    from :data:`JITTER_LEVELS` are added to the scaled diagonal in turn (a zero diagonal entry is
    scaled by the largest variance, so its jitter is relative to that). If all fail, raises
    :class:`MessageError` naming ``what`` and its smallest scaled eigenvalue.
    """
    arr = symmetrize(np.asarray(a, dtype=float))
    if arr.ndim != 2 or arr.shape[0] != arr.shape[1]:
        raise MessageError(f"{what} must be a square matrix, got shape {arr.shape}")
    if not np.isfinite(arr).all():
        raise MessageError(f"{what} contains NaN or inf")
    s = _scales(arr)
    c = arr / np.multiply.outer(s, s)
    eye = np.eye(arr.shape[0])
    for jitter in (0.0, *JITTER_LEVELS):
        try:
            low = np.linalg.cholesky(c + jitter * eye if jitter else c)
        except np.linalg.LinAlgError:
            continue
        return low * s[:, None]
    lam = scaled_min_eigenvalue(arr)
    raise MessageError(
        f"{what} is not positive semi-definite: Cholesky failed even with relative jitter "
        f"{JITTER_LEVELS[-1]:g} (smallest diagonally scaled eigenvalue {lam:.3g})"
    )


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
            f"{what} is not positive semi-definite: diagonal entry [{i}, {i}] = "
            f"{arr[i, i]:.3g} < 0"
        )
    zero = np.flatnonzero(np.diagonal(arr) == 0.0)
    for i in zero:
        nonzero = np.flatnonzero(arr[i])
        if nonzero.size:
            j = int(nonzero[0])
            raise MessageError(
                f"{what} is not positive semi-definite: diagonal entry [{i}, {i}] is 0 but "
                f"[{i}, {j}] = {arr[i, j]:.3g} (a zero variance needs a zero row)"
            )
    lam = scaled_min_eigenvalue(arr)
    if lam < -psd_tol:
        raise MessageError(
            f"{what} is not positive semi-definite: smallest eigenvalue of the diagonally "
            f"scaled matrix is {lam:.3g} (tolerance {-psd_tol:g})"
        )
    return arr


def sandwich2(a: list[list[float]], v: list[list[float]]) -> tuple[float, float, float]:
    """Upper triangle ``(s00, s01, s11)`` of ``A V A^T`` for ``(2, 2)`` nested lists ``A``, ``V``
    (``V`` symmetric), on Python floats: the result is exactly symmetric."""
    (a00, a01), (a10, a11) = a
    (v00, v01), (_, v11) = v
    p00, p01 = a00 * v00 + a01 * v01, a00 * v01 + a01 * v11
    p10, p11 = a10 * v00 + a11 * v01, a10 * v01 + a11 * v11
    return p00 * a00 + p01 * a01, p00 * a10 + p01 * a11, p10 * a10 + p11 * a11
