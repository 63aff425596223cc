"""Input checks of the Gaussian constructors: shapes, finiteness, symmetry, PSD-ness
(:mod:`rxspike.gaussian`, its "Input contract"), and the fast checks of unvalidated arrays."""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from rxspike.errors import MessageError
from rxspike.linalg import check_symmetric_psd, symmetrize

__all__ = ["POINT_RTOL", "PSD_TOL", "SYMMETRY_RTOL"]

SYMMETRY_RTOL = 1e-9
"""Validation's symmetry tolerance: ``|A_ij - A_ji| <= SYMMETRY_RTOL sqrt(|A_ii A_jj|)``
(``SYMMETRY_RTOL max|A|`` where a diagonal entry is zero)."""
PSD_TOL = 1e-9
"""Validation's and ``is_proper``'s PSD tolerance: the smallest eigenvalue of the diagonally
scaled matrix must be at least ``-PSD_TOL``."""
POINT_RTOL = 1e-9
"""Two point masses are equal (their product exists) when their locations agree within this
relative tolerance, per entry."""


def _readonly(a: np.ndarray) -> np.ndarray:
    a.setflags(write=False)
    return a


def _nonzero(a: np.ndarray) -> bool:
    """``a.any()`` (NaN counts as nonzero); Python floats for up to 4 entries."""
    if a.size <= 4:
        return any(a.ravel().tolist())
    return bool(a.any())


def _finite(a: np.ndarray) -> bool:
    """True if every entry is finite (one reduction; NaN/inf propagate through the sum)."""
    if math.isfinite(float(np.add.reduce(a, axis=None))):
        return True
    return bool(np.isfinite(a).all())  # the sum may overflow for huge finite entries


def _fast_matrix(a: np.ndarray, what: str) -> np.ndarray:
    """Symmetrise ``a`` and check it is finite; cheap for the hot path (no copies if symmetric).

    Sizes 1 and 2 are handled with Python floats.
    """
    n = a.shape[0]
    if n == 1:
        if not math.isfinite(a[0, 0]):
            raise MessageError(f"{what} is not finite (NaN or inf)")
        return a
    if n == 2:
        (p, q), (r, s) = a.tolist()
        if not math.isfinite(p + q + r + s):
            raise MessageError(f"{what} is not finite (NaN or inf)")
        if q == r:
            return a
        o = 0.5 * (q + r)
        return np.array([[p, o], [o, s]])
    out = symmetrize(a)
    if not _finite(out):
        raise MessageError(f"{what} is not finite (NaN or inf)")
    return out


def _fast_vector(v: np.ndarray, what: str) -> np.ndarray:
    if not math.isfinite(sum(v.tolist()) if v.shape[0] <= 8 else float(np.add.reduce(v))):
        if not np.isfinite(v).all():
            raise MessageError(f"{what} is not finite (NaN or inf)")
    return v


def _as_float_array(x: Any, what: str) -> np.ndarray:
    """``x`` as a new float array; MessageError naming ``what`` for complex, ragged or
    non-numeric input (an imaginary part is never dropped silently)."""
    if type(x) is np.ndarray and x.dtype.kind == "f":
        return np.array(x, dtype=float)
    try:
        raw = np.asarray(x)
    except (TypeError, ValueError):
        raise MessageError(f"{what} is not a numeric array (ragged or non-numeric input)") from None
    if raw.dtype.kind == "c":
        raise MessageError(f"{what} is complex; Gaussian messages are real")
    if raw.dtype.kind not in "fiub":
        raise MessageError(f"{what} is not numeric (dtype {raw.dtype})")
    return raw.astype(float)


def _as_vec(x: Any, what: str) -> np.ndarray:
    arr = _as_float_array(x, what)
    if arr.ndim == 0:
        arr = arr.reshape(1)
    if arr.ndim != 1:
        raise MessageError(f"{what} must be a scalar or a 1-D array, got shape {arr.shape}")
    if arr.shape[0] == 0:
        raise MessageError(f"{what} is empty (dimension 0)")
    return arr


def _as_mat(x: Any, dim: int, what: str) -> np.ndarray:
    arr = _as_float_array(x, what)
    if arr.ndim == 0 and dim == 1:
        arr = arr.reshape(1, 1)
    if arr.shape != (dim, dim):
        hint = " (pass np.diag(v) for a diagonal matrix)" if arr.ndim == 1 else ""
        raise MessageError(
            f"{what} has shape {arr.shape}, expected ({dim}, {dim}) to match the "
            f"{dim}-dimensional mean{hint}"
        )
    return arr


def _check_finite(arr: np.ndarray, what: str) -> None:
    bad = ~np.isfinite(arr)
    if bad.any():
        idx = tuple(int(i) for i in np.argwhere(bad)[0])
        raise MessageError(f"{what} is not finite: entry {list(idx)} = {arr[idx]}")


def _check_sym_psd(arr: np.ndarray, what: str, *, psd: bool) -> np.ndarray:
    return check_symmetric_psd(arr, what, sym_tol=SYMMETRY_RTOL, psd_tol=PSD_TOL, psd=psd)
