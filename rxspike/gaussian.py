"""The Gaussian message type used on every edge of an rxspike factor graph.

A :class:`Gaussian` is an immutable multivariate Gaussian function of ``x`` (shape ``(d,)``; a
scalar variable has ``d = 1``). It stores the *moment form* (mean ``m`` ``(d,)``, covariance ``V``
``(d, d)``), the *canonical form* (weighted mean ``xi = W m`` ``(d,)``, precision ``W``
``(d, d)``), or both; the missing form is computed on first use (through the Cholesky factor of
the diagonally scaled matrix, its eigen-decomposition where that cannot decide the rank, or a
2x2 closed form, symmetrised) and cached. ``native_form`` tells which form the message was built
in.

Which forms exist
    * ``Gaussian.point(v)``: a point mass (zero covariance). No canonical form.
    * a moment form with singular covariance: a degenerate Gaussian. No canonical form.
    * ``Gaussian.flat(d)``: zero precision, the identity of the product. No moment form.
    * a canonical form with singular PSD precision: *partly flat*. No moment form.
    * a canonical form with a negative precision eigenvalue: *improper*. No moment form.
    Asking for a form that does not exist raises :class:`~rxspike.errors.MessageError`;
    ``has_moments`` / ``has_canonical`` tell without raising. "Singular" is decided from the
    information present (rank-revealing): a ``(d, d)`` matrix whose diagonally scaled smallest
    eigenvalue is at most :func:`rxspike.linalg.rank_tol` ``(d) = 4 d eps`` times the largest
    cannot be told from a singular one in float64 and is never inverted; above it the inverse
    carries a relative error of about ``d kappa eps``.

Improper-message policy
    * Division ``a / b`` is exact in canonical form (``xi_a - xi_b``, ``W_a - W_b``) and may be
      improper (a negative precision eigenvalue), as in sum-product backward rules that divide a
      marginal by a forward message. No check or projection is applied.
    * ``is_proper`` exposes it (no precision eigenvalue below ``-PSD_TOL`` after diagonal scaling;
      flat, point and moment-form messages are proper); ``is_normalizable`` tells whether the
      message is a probability distribution (a moment form exists).
    * ``project_proper()`` is the *explicit* projection: negative precision eigenvalues are clipped
      to zero (those directions become flat).
    * The product of an improper message with anything is allowed (natural parameters add) and is
      not checked. The result is checked only when a moment form is requested (``mean``, ``cov``,
      ``sample``, ``logpdf``...): then :class:`MessageError` if it is not normalisable.

Product rules (``a * b`` = equality-node rule), chosen by the forms available:
    flat * x = x; point * x = the point (two different points: MessageError); a message built in
    moment form ``(m1, V1)`` (its canonical form not made yet) times one built in canonical form
    ``(xi2, W2)``, PSD, uses the square-root update of :func:`_product_moments_canonical`, in
    moment form, when converting ``V1`` would lose more (a nearly singular ``V1``: the Kalman
    filter's update with almost no process noise) and for every singular ``V1``; otherwise, if
    both messages have a canonical form, natural parameters add (two regular moment forms also
    get their moments at once, the mean anchored per component at the more precise factor's
    mean, :func:`_product_moment_pair`); a degenerate moment form times
    an improper canonical one uses the square-root Kalman form ``V = F (I + F^T W2 F)^-1 F^T``
    (``V1 = F F^T``); two degenerate moment forms use a joint diagonalisation of ``V1`` and
    ``V2`` whitened by ``V1 + V2``. Every result is PSD by construction; a result that overflows
    float64 raises MessageError.

Input contract (every constructor): complex, ragged or non-numeric input and wrong shapes (a 1-D
covariance included; a scalar is accepted for ``d = 1``) raise MessageError. Validation
(``validate=True``, the default): finite values; symmetric within
``|A_ij - A_ji| <= SYMMETRY_RTOL sqrt(|A_ii A_jj|)`` (``SYMMETRY_RTOL max|A|`` where a diagonal
entry is zero); PSD: a zero variance has a zero row and the smallest eigenvalue of the
diagonally scaled ``A`` is ``>= -PSD_TOL`` (``eigvalsh``). Each failure
raises MessageError naming the check. ``validate=False`` (for rules whose inputs are already
valid) only symmetrises and checks finiteness with one reduction; it takes ownership of the
arrays passed in (they are made read-only, not copied).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from rxspike import _kernels as K
from rxspike._derived import SHARED_DIM
from rxspike.errors import MessageError
from rxspike.linalg import (
    check_symmetric_psd,
    lapack,
    pd_inverse_or_none,
    psd_factor,
    rank_tol,
    scaled_eigh,
    scaled_min_eigenvalue,
    symmetrize,
)

__all__ = [
    "POINT_RTOL",
    "PSD_TOL",
    "SYMMETRY_RTOL",
    "Gaussian",
]

SYMMETRY_RTOL = 1e-9
"""Validation's symmetry tolerance: ``|A_ij - A_ji| <= SYMMETRY_RTOL sqrt(|A_ii A_jj|)``
(``SYMMETRY_RTOL max|A|`` where a diagonal entry is zero)."""
PSD_TOL = 1e-9
"""Validation's and ``is_proper``'s PSD tolerance: the smallest eigenvalue of the diagonally
scaled matrix must be at least ``-PSD_TOL``."""
POINT_RTOL = 1e-9
"""Two point masses are equal (their product exists) when their locations agree within this
relative tolerance, per entry."""

_LOG_2PI = math.log(2.0 * math.pi)

# read-only zero covariances of point masses, shared by dimension (arrays are immutable) up to
# SHARED_DIM (at most ~0.7 MB in all; a larger point mass gets its own)
_ZEROS: dict[int, np.ndarray] = {}

# _flag values
_REGULAR, _POINT, _FLAT = 0, 1, 2


def _readonly(a: np.ndarray) -> np.ndarray:
    a.setflags(write=False)  # twice as fast as ``a.flags.writeable = False``
    return a


class _Pending:
    """The value of a form's array slots before their views of the message's slot are made;
    one instance, kept by ``copy`` and ``pickle`` (which look it up by name)."""

    __slots__ = ()

    def __reduce__(self) -> str:
        return "_PENDING"


_PENDING: Any = _Pending()


def _inverse_apply(mat: np.ndarray, vec: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
    """``(A^-1, A^-1 v)`` for a symmetric PD ``A`` (``pd_inverse_or_none`` semantics), read-only.

    ``A^-1 v`` is summed term by term for ``d = 2`` (a BLAS product, which may fuse the
    multiply-adds, rounds differently, and the terms cancel when ``A`` is nearly singular)."""
    inv = pd_inverse_or_none(mat)
    if inv is None:
        return None
    if mat.shape[0] == 2:
        (w00, w01), (_, w11) = inv.tolist()
        v0, v1 = vec.tolist()
        return _readonly(inv), _readonly(np.array([w00 * v0 + w01 * v1, w01 * v0 + w11 * v1]))
    return _readonly(inv), _readonly(inv @ vec)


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

    Sizes 1 and 2 are handled with Python floats, which is several times faster than numpy
    calls on tiny arrays.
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


def _close(
    a_loc: np.ndarray,
    a_mat: np.ndarray,
    b_loc: np.ndarray,
    b_mat: np.ndarray,
    rtol: float,
    atol: float,
) -> bool:
    if a_loc.shape[0] <= 2:  # Python floats, locations first (early exit)
        return _close_small(
            a_loc.tolist(), a_mat.tolist(), b_loc.tolist(), b_mat.tolist(), rtol, atol
        )
    s = np.sqrt(np.maximum(np.abs(np.diagonal(a_mat)), np.abs(np.diagonal(b_mat))))
    loc_scale = np.maximum(np.abs(a_loc), np.abs(b_loc)) + s
    if not (np.abs(a_loc - b_loc) <= atol + rtol * loc_scale).all():
        return False
    return bool((np.abs(a_mat - b_mat) <= atol + rtol * np.multiply.outer(s, s)).all())


def _close_small(
    a_loc: list[float],
    a_mat: list[list[float]],
    b_loc: list[float],
    b_mat: list[list[float]],
    rtol: float,
    atol: float,
) -> bool:
    """:func:`_close` on Python floats (dimensions 1 and 2), unrolled; same comparisons."""
    if len(a_loc) == 1:
        x, y = a_loc[0], b_loc[0]
        p, q = a_mat[0][0], b_mat[0][0]
        s0 = math.sqrt(max(abs(p), abs(q)))
        return abs(x - y) <= atol + rtol * (max(abs(x), abs(y)) + s0) and abs(
            p - q
        ) <= atol + rtol * (s0 * s0)
    x0, x1 = a_loc
    y0, y1 = b_loc
    (p00, p01), (p10, p11) = a_mat
    (q00, q01), (q10, q11) = b_mat
    s0 = math.sqrt(max(abs(p00), abs(q00)))
    s1 = math.sqrt(max(abs(p11), abs(q11)))
    if not (
        abs(x0 - y0) <= atol + rtol * (max(abs(x0), abs(y0)) + s0)
        and abs(x1 - y1) <= atol + rtol * (max(abs(x1), abs(y1)) + s1)
    ):
        return False
    off = atol + rtol * (s0 * s1)
    return (
        abs(p00 - q00) <= atol + rtol * (s0 * s0)
        and abs(p01 - q01) <= off
        and abs(p10 - q10) <= off
        and abs(p11 - q11) <= atol + rtol * (s1 * s1)
    )


class Gaussian:
    """An immutable multivariate Gaussian message (moment and/or canonical form).

    ``Gaussian(mean, cov)`` is ``Gaussian.from_moments(mean, cov)``: ``mean`` is a scalar or
    ``(d,)``, ``cov`` a scalar (``d = 1``) or ``(d, d)``. A singular (even zero) covariance is
    allowed. See the module docstring for forms, products and the improper-message policy.
    """

    __slots__ = (
        "_L",
        "_Va",
        "_Wa",
        "_arena",
        "_base",
        "_can",
        "_d",
        "_flag",
        "_ma",
        "_mom",
        "_native_moments",
        "_proper",
        "_xia",
    )

    # The stored forms' arrays: ``_m``, ``_V`` (moments) and ``_xi``, ``_W`` (canonical), each
    # None when that form is not stored. A message made by a kernel (:func:`_view`) lives in a
    # slot of a read-only arena (``_arena``, at ``_base``; None otherwise): its stored forms'
    # slots hold ``_PENDING`` until their views of the arena are made, on first use.
    _d: int
    _ma: Any
    _Va: Any
    _xia: Any
    _Wa: Any
    _mom: bool | None
    _can: bool | None
    _flag: int | None
    _proper: bool | None
    _L: np.ndarray | None
    _arena: np.ndarray | None
    _base: int
    _native_moments: bool

    @property
    def _m(self) -> np.ndarray | None:
        m: np.ndarray | None = self._ma
        if m is _PENDING:
            m = self._moment_arrays()
        return m

    @_m.setter
    def _m(self, value: np.ndarray | None) -> None:
        self._ma = value

    @property
    def _V(self) -> np.ndarray | None:
        V: np.ndarray | None = self._Va
        if V is _PENDING:
            self._moment_arrays()
            V = self._Va
        return V

    @_V.setter
    def _V(self, value: np.ndarray | None) -> None:
        self._Va = value

    @property
    def _xi(self) -> np.ndarray | None:
        xi: np.ndarray | None = self._xia
        if xi is _PENDING:
            xi = self._canonical_arrays()
        return xi

    @_xi.setter
    def _xi(self, value: np.ndarray | None) -> None:
        self._xia = value

    @property
    def _W(self) -> np.ndarray | None:
        W: np.ndarray | None = self._Wa
        if W is _PENDING:
            self._canonical_arrays()
            W = self._Wa
        return W

    @_W.setter
    def _W(self, value: np.ndarray | None) -> None:
        self._Wa = value

    def _moment_arrays(self) -> np.ndarray:
        """Make the pending moment views of the message's slot; return the mean."""
        arena, start, d = self._arena, self._base + 4, self._d
        assert arena is not None  # a pending form is stored in the arena
        m = self._ma = arena[start : start + d]
        self._Va = arena[start + d : start + d + d * d].reshape(d, d)
        return m

    def _canonical_arrays(self) -> np.ndarray:
        """Make the pending canonical views of the message's slot; return xi."""
        arena, d = self._arena, self._d
        assert arena is not None  # a pending form is stored in the arena
        start = self._base + 4 + d + d * d
        xi = self._xia = arena[start : start + d]
        self._Wa = arena[start + d : start + d + d * d].reshape(d, d)
        return xi

    def __init__(self, mean: Any, cov: Any, *, validate: bool = True) -> None:
        m, V = self._prep_moments(mean, cov, validate)
        self._set(len(m), m, V, None, None, None)

    # ------------------------------------------------------------------ construction
    @staticmethod
    def _prep_moments(mean: Any, cov: Any, validate: bool) -> tuple[np.ndarray, np.ndarray]:
        if not validate and type(mean) is np.ndarray and type(cov) is np.ndarray:
            if mean.ndim == 1 and cov.shape == (mean.shape[0], mean.shape[0]):
                V = _fast_matrix(cov, "covariance")
                return _readonly(_fast_vector(mean, "mean")), _readonly(V)
        m = _as_vec(mean, "mean")
        V = _as_mat(cov, m.shape[0], "covariance")
        _check_finite(m, "mean")
        _check_finite(V, "covariance")
        if validate:
            V = _check_sym_psd(V, "covariance", psd=True)
        else:
            V = symmetrize(V)
        return _readonly(m), _readonly(V)

    @staticmethod
    def _prep_canonical(
        xi: Any, precision: Any, validate: bool, allow_improper: bool
    ) -> tuple[np.ndarray, np.ndarray]:
        if not validate and type(xi) is np.ndarray and type(precision) is np.ndarray:
            if xi.ndim == 1 and precision.shape == (xi.shape[0], xi.shape[0]):
                W = _fast_matrix(precision, "precision")
                return _readonly(_fast_vector(xi, "weighted mean xi")), _readonly(W)
        x = _as_vec(xi, "weighted mean xi")
        W = _as_mat(precision, x.shape[0], "precision")
        _check_finite(x, "weighted mean xi")
        _check_finite(W, "precision")
        if validate:
            W = _check_sym_psd(W, "precision", psd=not allow_improper)
        else:
            W = symmetrize(W)
        return _readonly(x), _readonly(W)

    def _set(
        self,
        d: int,
        m: np.ndarray | None,
        V: np.ndarray | None,
        xi: np.ndarray | None,
        W: np.ndarray | None,
        flag: int | None,
    ) -> None:
        self._d = d
        self._ma = m
        self._Va = V
        self._xia = xi
        self._Wa = W
        self._mom = True if V is not None else None
        self._can = True if W is not None else None
        self._native_moments = V is not None
        self._flag = flag
        self._proper = True if V is not None else None
        self._L = None
        self._arena = None

    @classmethod
    def _raw_moments(cls, m: np.ndarray, V: np.ndarray, flag: int | None = None) -> Gaussian:
        g = object.__new__(cls)
        g._set(m.shape[0], _readonly(m), _readonly(V), None, None, flag)
        return g

    @classmethod
    def _raw_canonical(cls, xi: np.ndarray, W: np.ndarray) -> Gaussian:
        g = object.__new__(cls)
        g._set(xi.shape[0], None, None, _readonly(xi), _readonly(W), None)
        return g

    @classmethod
    def from_moments(cls, mean: Any, cov: Any, *, validate: bool = True) -> Gaussian:
        """Gaussian with mean ``(d,)`` and covariance ``(d, d)`` (scalars allowed for ``d = 1``).

        A singular or zero covariance is allowed (degenerate message / point mass).
        """
        m, V = cls._prep_moments(mean, cov, validate)
        g = object.__new__(cls)
        g._set(m.shape[0], m, V, None, None, None)
        return g

    @classmethod
    def from_canonical(
        cls, xi: Any, precision: Any, *, allow_improper: bool = False, validate: bool = True
    ) -> Gaussian:
        """Gaussian ``exp(-x^T W x / 2 + xi^T x)`` from weighted mean ``xi`` ``(d,)`` and
        precision ``W`` ``(d, d)``.

        A singular PSD precision is allowed (partly flat message). With ``allow_improper=True``
        negative precision eigenvalues are accepted (e.g. results of division); otherwise
        validation rejects them.
        """
        x, W = cls._prep_canonical(xi, precision, validate, allow_improper)
        g = object.__new__(cls)
        g._set(x.shape[0], None, None, x, W, None)
        return g

    @classmethod
    def flat(cls, dim: int) -> Gaussian:
        """The flat (uninformative) message of dimension ``dim``: zero precision and xi."""
        if not isinstance(dim, (int, np.integer)) or dim < 1:
            raise MessageError(f"flat message dimension must be a positive integer, got {dim!r}")
        d = int(dim)
        g = object.__new__(cls)
        g._set(d, None, None, _readonly(np.zeros(d)), _readonly(np.zeros((d, d))), _FLAT)
        g._mom = False
        g._proper = True
        return g

    @classmethod
    def point(cls, value: Any, *, validate: bool = True) -> Gaussian:
        """Point mass at ``value`` (scalar or ``(d,)``): zero covariance (observed data)."""
        if validate or type(value) is not np.ndarray or value.ndim != 1:
            m = _as_vec(value, "point value")
            _check_finite(m, "point value")
        else:
            m = _fast_vector(value, "point value")
        d = m.shape[0]
        zeros = _ZEROS.get(d)
        if zeros is None:
            zeros = _readonly(np.zeros((d, d)))
            if d <= SHARED_DIM:
                _ZEROS[d] = zeros
        m.setflags(write=False)
        g = object.__new__(cls)  # the slots of ``_set``, assigned here (one push per wave)
        g._d, g._ma, g._Va, g._xia, g._Wa, g._L = d, m, zeros, None, None, None
        g._arena = None
        g._mom, g._can, g._native_moments, g._flag, g._proper = True, False, True, _POINT, True
        return g

    # ------------------------------------------------------------------ form conversion
    def _moments_ok(self) -> bool:
        """Make sure the moment form is cached if it exists; return whether it exists."""
        if self._mom is not None:
            return self._mom
        W, xi = self._W, self._xi
        assert W is not None and xi is not None  # moments not made yet: the canonical form is
        res = _inverse_apply(W, xi)
        if res is None:
            self._mom = False
            return False
        self._V, self._m = res
        self._mom = True
        return True

    def _canonical_ok(self) -> bool:
        """Make sure the canonical form is cached if it exists; return whether it exists."""
        if self._can is not None:
            return self._can
        V, m = self._V, self._m
        assert V is not None and m is not None  # canonical form not made yet: the moments are
        res = _inverse_apply(V, m)
        if res is None:
            self._can = False
            return False
        self._W, self._xi = res
        self._can = True
        return True

    def _no_moments_error(self, what: str) -> MessageError:
        if self.is_flat:
            why = "the message is flat (zero precision)"
        elif not self.is_proper:
            why = (
                "the message is improper (its precision has a negative eigenvalue; "
                "use project_proper() to clip it)"
            )
        else:
            why = "the precision is singular (the message is partly flat)"
        return MessageError(f"{what} does not exist: {why}")

    def _no_canonical_error(self, what: str) -> MessageError:
        why = "it is a point mass" if self.is_point else "its covariance is singular"
        return MessageError(f"{what} does not exist: {why} (the precision would be infinite)")

    # ------------------------------------------------------------------ properties
    @property
    def dim(self) -> int:
        """Dimension ``d`` of the variable."""
        return self._d

    @property
    def mean(self) -> np.ndarray:
        """Mean ``(d,)`` (read-only). MessageError if flat, partly flat or improper."""
        if self._mom is not True and not self._moments_ok():
            raise self._no_moments_error("mean")
        # ``_m`` inlined (the rules read it per message): the form exists, so it is stored
        m: np.ndarray = self._ma
        if m is _PENDING:
            m = self._moment_arrays()
        return m

    @property
    def cov(self) -> np.ndarray:
        """Covariance ``(d, d)`` (read-only). MessageError if flat, partly flat or improper."""
        if self._mom is not True and not self._moments_ok():
            raise self._no_moments_error("covariance")
        V: np.ndarray = self._Va  # ``_V`` inlined, as in ``mean``
        if V is _PENDING:
            self._moment_arrays()
            V = self._Va
        return V

    @property
    def var(self) -> np.ndarray:
        """Marginal variances, the diagonal of ``cov`` ``(d,)``."""
        return np.diagonal(self.cov)

    @property
    def xi(self) -> np.ndarray:
        """Weighted mean ``W m`` ``(d,)`` (read-only). MessageError for singular covariance."""
        if self._can is not True and not self._canonical_ok():
            raise self._no_canonical_error("weighted mean xi")
        xi: np.ndarray = self._xia  # ``_xi`` inlined, as in ``mean``
        if xi is _PENDING:
            xi = self._canonical_arrays()
        return xi

    @property
    def precision(self) -> np.ndarray:
        """Precision ``W = V^-1`` ``(d, d)`` (read-only). MessageError for singular covariance."""
        if self._can is not True and not self._canonical_ok():
            raise self._no_canonical_error("precision")
        W: np.ndarray = self._Wa  # ``_W`` inlined, as in ``mean``
        if W is _PENDING:
            self._canonical_arrays()
            W = self._Wa
        return W

    @property
    def native_form(self) -> str:
        """``"moments"`` if the message was built in moment form (mean and covariance given,
        including point masses, and products by the square-root update), else ``"canonical"``
        (flat, partly flat, improper messages and results of products and divisions in natural
        parameters). The other form, when asked for, is derived by inversion and carries a
        relative error of about ``d kappa eps``; rules that can work in either form use the
        native one, so that a chain of rules does not convert back and forth."""
        return "moments" if self._native_moments else "canonical"

    @property
    def has_moments(self) -> bool:
        """Whether the moment form exists (computes and caches it if needed)."""
        return self._mom is True or self._moments_ok()

    @property
    def has_canonical(self) -> bool:
        """Whether the canonical form exists (computes and caches it if needed)."""
        return self._can is True or self._canonical_ok()

    def _kind(self) -> int:
        if self._flag is None:
            if self._Wa is not None and self._Va is None:
                W, xi = self._W, self._xi
                assert W is not None and xi is not None  # the stored canonical form
                self._flag = _FLAT if not (_nonzero(W) or _nonzero(xi)) else _REGULAR
            elif self._Va is not None and self._Wa is None:
                V = self._V
                assert V is not None  # the stored moment form
                self._flag = _REGULAR if _nonzero(V) else _POINT
            else:
                self._flag = _REGULAR
        return self._flag

    @property
    def is_point(self) -> bool:
        """True for a point mass (moment form with zero covariance)."""
        flag = self._flag
        return (self._kind() if flag is None else flag) == _POINT

    @property
    def is_flat(self) -> bool:
        """True for the flat message (zero precision and zero weighted mean)."""
        flag = self._flag
        return (self._kind() if flag is None else flag) == _FLAT

    @property
    def is_proper(self) -> bool:
        """No negative precision eigenvalue (diag-scaled eigenvalue ``>= -PSD_TOL``).

        Moment-form, point and flat messages are proper; partly flat messages are proper.
        """
        if self._proper is None:
            # no moment form stored: the canonical one is
            self._proper = self._mom is True or scaled_min_eigenvalue(self.precision) >= -PSD_TOL
        return self._proper

    @property
    def is_normalizable(self) -> bool:
        """True if the message is a probability distribution: a moment form exists (a PD
        precision, or a given covariance, possibly singular)."""
        return self.has_moments

    # ------------------------------------------------------------------ algebra
    def __mul__(self, other: object) -> Gaussian:
        if not isinstance(other, Gaussian):
            return NotImplemented
        a, b = self, other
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

    def __truediv__(self, other: object) -> Gaussian:
        if not isinstance(other, Gaussian):
            return NotImplemented
        a, b = self, other
        if a._d != b._d:
            raise MessageError(f"cannot divide Gaussians of dimensions {a._d} and {b._d}")
        if b._flag == _FLAT:
            return a
        if not (a._W is not None and b._W is not None):
            if b.is_point:
                raise MessageError("cannot divide by a point mass (its precision is infinite)")
            if b.is_flat or a.is_point:
                return a
            if not a._canonical_ok():
                raise MessageError(
                    "division needs the canonical form of the numerator, but its covariance "
                    "is singular"
                )
            if not b._canonical_ok():
                raise MessageError(
                    "division needs the canonical form of the denominator, but its covariance "
                    "is singular"
                )
        # stored matrices are exactly symmetric, so their sum/difference is too
        return _checked_canonical(a.xi - b.xi, a.precision - b.precision, "division")

    def project_proper(self) -> Gaussian:
        """Nearest proper message: negative precision eigenvalues are clipped to zero.

        Returns ``self`` if already proper. The clipped directions become flat: the precision is
        ``U diag(max(lam, 0)) U^T`` and ``xi`` is projected onto the kept eigenvectors.
        """
        if self.is_proper:
            return self
        lam, U = np.linalg.eigh(self.precision)  # improper: the canonical form is stored
        keep = lam > 0.0
        Uk = U[:, keep]
        W = symmetrize((Uk * lam[keep]) @ Uk.T)
        xi = Uk @ (Uk.T @ self.xi)
        g = Gaussian._raw_canonical(xi, W)
        g._proper = True
        return g

    # ------------------------------------------------------------------ densities
    def _require_pd(self, what: str) -> None:
        if not self.has_moments:
            raise self._no_moments_error(what)
        if not self.has_canonical:
            raise MessageError(
                f"{what} is undefined: the covariance is singular (degenerate Gaussian has no "
                f"density)"
            )

    def logdet_cov(self) -> float:
        """``log det V``; ``-inf`` for a singular covariance; MessageError without moments."""
        if not self.has_moments:
            raise self._no_moments_error("log-determinant of the covariance")
        if self._d == 1:
            v = float(self.cov[0, 0])
            return math.log(v) if v > 0.0 else -math.inf
        if not self.has_canonical:
            return -math.inf
        s, lam, _ = scaled_eigh(self.cov)
        return 2.0 * float(np.log(s).sum()) + float(np.log(lam).sum())

    def entropy(self) -> float:
        """Differential entropy in nats; ``-inf`` for a point mass or singular covariance.

        MessageError for flat, partly flat or improper messages.
        """
        return 0.5 * (self._d * (1.0 + _LOG_2PI) + self.logdet_cov())

    def logpdf(self, x: Any) -> float | np.ndarray:
        """Log density at ``x`` of shape ``(d,)`` (returns a float) or ``(n, d)`` (returns
        ``(n,)``); a scalar is accepted when ``d = 1``. MessageError if the density does not exist
        (flat, partly flat, improper, point mass or singular covariance)."""
        self._require_pd("logpdf")
        arr = np.asarray(x, dtype=float)
        if arr.ndim == 0 and self._d == 1:
            arr = arr.reshape(1)
        if arr.ndim not in (1, 2) or arr.shape[-1] != self._d:
            raise MessageError(
                f"logpdf: x has shape {arr.shape}, expected ({self._d},) or (n, {self._d})"
            )
        r = arr - self.mean
        W = self.precision
        quad = np.einsum("...i,ij,...j->...", r, W, r)
        out = -0.5 * (quad + self._d * _LOG_2PI + self.logdet_cov())
        return float(out) if arr.ndim == 1 else out

    def sample(
        self, rng: np.random.Generator | int, size: int | tuple[int, ...] | None = None
    ) -> np.ndarray:
        """Draw samples: shape ``(d,)`` if ``size`` is None, else ``(*size, d)``.

        ``rng`` is a ``numpy.random.Generator`` or an integer seed. Degenerate covariances are
        sampled through an eigen-factor (samples stay in the support). MessageError if no moment
        form exists.
        """
        if not self.has_moments:
            raise self._no_moments_error("sampling")
        gen = rng if isinstance(rng, np.random.Generator) else np.random.default_rng(rng)
        L = self._L
        if L is None:
            L = self._L = _readonly(psd_factor(self.cov))
        shape: tuple[int, ...]
        if size is None:
            shape = ()
        elif isinstance(size, (int, np.integer)):
            shape = (int(size),)
        else:
            shape = tuple(size)
        z = gen.standard_normal((*shape, self._d))
        samples: np.ndarray = self.mean + z @ L.T
        return samples

    # ------------------------------------------------------------------ comparison / repr
    def allclose(self, other: Gaussian, rtol: float = 1e-9, atol: float = 0.0) -> bool:
        """Whether two messages agree within tolerance, in a form both have.

        Compared in canonical form if both have it cached, else in moment form if both have it,
        else in whichever form both can produce (False if none). Mean entries are compared with
        scale ``max(|m1_i|, |m2_i|) + s_i`` and matrix entries with scale ``s_i s_j``, where ``s``
        is the larger of the two square-rooted diagonals: ``|a - b| <= atol + rtol * scale``.
        """
        if self is other:
            return True
        if not isinstance(other, Gaussian) or self._d != other._d:
            return False
        a, b = self, other
        if a._W is not None and b._W is not None:
            return _close(a.xi, a.precision, b.xi, b.precision, rtol, atol)
        if a._V is not None and b._V is not None:
            return _close(a.mean, a.cov, b.mean, b.cov, rtol, atol)
        if a.has_canonical and b.has_canonical:
            return _close(a.xi, a.precision, b.xi, b.precision, rtol, atol)
        if a.has_moments and b.has_moments:
            return _close(a.mean, a.cov, b.mean, b.cov, rtol, atol)
        return False

    def __repr__(self) -> str:
        kind = self._kind()
        if kind == _FLAT:
            return f"Gaussian.flat({self._d})"
        if kind == _POINT:
            return f"Gaussian.point({self.mean.tolist()})"
        if self._V is not None:
            return f"Gaussian(mean={self.mean.tolist()}, cov={self.cov.tolist()})"
        return (
            f"Gaussian.from_canonical(xi={self.xi.tolist()}, precision={self.precision.tolist()})"
        )


def _load(arena: np.ndarray, base: int, g: Gaussian) -> None:
    """Write ``g``'s stored forms and flags into the slot at ``base`` of ``arena`` (the layout
    of :mod:`rxspike._kernels`); a message that lives in a slot is copied as one block."""
    d = g._d
    src = g._arena
    if src is not None:
        n = 4 + 2 * d + 2 * d * d
        start = g._base
        arena[base : base + n] = src[start : start + n]
        return
    flag = g._flag
    start = base + 4
    if flag == _POINT and g._Va is not None and g._mom is True:  # observed data: zero V
        arena[base : base + 4] = _POINT_HEADER
        arena[start : start + d] = g._m
        arena[start + d : start + d + d * d] = 0.0
        return
    arena[base] = g._kind() if flag is None else flag
    V = g._Va
    if V is not None:
        arena[start : start + d] = g._ma
        arena[start + d : start + d + d * d] = V.ravel()
        arena[base + 1] = 1.0
    else:
        arena[base + 1] = -1.0 if g._mom is False else 0.0
    start += d + d * d
    W = g._Wa
    if W is not None:
        arena[start : start + d] = g._xia
        arena[start + d : start + d + d * d] = W.ravel()
        arena[base + 2] = 1.0
    else:
        arena[base + 2] = -1.0 if g._can is False else 0.0
    arena[base + 3] = 1.0 if g._native_moments else 0.0


def _view(arena: np.ndarray, base: int, d: int) -> Gaussian:
    """The message in the slot at ``base`` of the read-only ``arena``; its forms' arrays are
    views of the slot, made on first use."""
    kind, mom, can, native = arena[base : base + 4].tolist()
    g = object.__new__(Gaussian)
    g._d, g._L, g._arena, g._base = d, None, arena, base
    if mom == 1.0:
        g._ma = g._Va = _PENDING
        g._mom = g._proper = True
    else:
        g._ma = g._Va = None
        g._mom = None if mom == 0.0 else False
        g._proper = True if kind != _REGULAR else None
    if can == 1.0:
        g._xia = g._Wa = _PENDING
        g._can = True
    else:
        g._xia = g._Wa = None
        g._can = None if can == 0.0 else False
    g._native_moments = native == 1.0
    g._flag = int(kind)
    return g


_POINT_HEADER = (float(_POINT), 1.0, -1.0, 1.0)  # a point mass's slot header (kind, forms)
_NONE = np.zeros(0)
_NONE.setflags(write=False)
_NO_PARAMS = np.zeros(1)
_NO_PARAMS.setflags(write=False)


def _slot(g: Gaussian) -> np.ndarray:
    """The read-only arena that holds ``g`` at ``g._base``: its own slot, made and kept on
    first use for a message that has none (a kernel reads messages from slots)."""
    arena = g._arena
    if arena is None:
        arena = np.empty(4 + 2 * g._d + 2 * g._d * g._d)
        _load(arena, 0, g)
        arena.setflags(write=False)
        g._arena, g._base = arena, 0
    return arena


def _apply(
    op: int,
    a: Gaussian,
    b: Gaussian | None,
    d_out: int,
    params: np.ndarray = _NO_PARAMS,
    p: int = 0,
    flags: int = 0,
) -> Gaussian | None:
    """The kernel rule ``op`` of :mod:`rxspike._kernels` on the message ``a`` (and ``b``: the
    product's or the sum's second message), with a node's read-only parameters ``params[p:]``
    (:func:`rxspike._kernels.apply`): the message of dimension ``d_out`` it makes, or None
    where the kernel defers (the numpy rule decides). The result lives in a slot of a new,
    read-only arena: its arrays are views of it."""
    d = a._d
    size = 4 + 2 * d + 2 * d * d
    arena = np.empty(2 * size + 4 + 2 * d_out + 2 * d_out * d_out)
    if b is None:
        done = K.apply(op, arena, _slot(a), a._base, _NONE, 0, d, d_out, p, flags, params)
    else:
        done = K.apply(op, arena, _slot(a), a._base, _slot(b), b._base, d, d_out, p, flags, params)
    if not done:
        return None
    arena.setflags(write=False)
    return _view(arena, 2 * size, d_out)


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
    along a common direction).
    """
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
