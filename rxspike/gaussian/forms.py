"""The :class:`Gaussian` message: its two forms, their conversions, its densities.

See :mod:`rxspike.gaussian` for the forms, the products and the improper-message policy.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from rxspike import _kernels as K
from rxspike._derived import SHARED_DIM
from rxspike.errors import MessageError
from rxspike.gaussian.validation import (
    PSD_TOL,
    _as_mat,
    _as_vec,
    _check_finite,
    _check_sym_psd,
    _fast_matrix,
    _fast_vector,
    _nonzero,
    _readonly,
)
from rxspike.linalg import (
    pd_inverse_or_none,
    psd_factor,
    scaled_eigh,
    scaled_min_eigenvalue,
    symmetrize,
)

__all__ = ["Gaussian"]

_LOG_2PI = math.log(2.0 * math.pi)

# read-only zero covariances of point masses, shared by dimension (arrays are immutable) up to
# SHARED_DIM (at most ~0.7 MB in all; a larger point mass gets its own)
_ZEROS: dict[int, np.ndarray] = {}

# _flag values
_REGULAR, _POINT, _FLAT = 0, 1, 2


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
        return cls._raw_point(m)

    @classmethod
    def _raw_point(cls, m: np.ndarray) -> Gaussian:
        """Point mass at a finite float ``(d,)`` array, taken over (made read-only)."""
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
        if self._arena is not None and K.ENABLED[0]:  # made in the slot's copy, by the kernel
            made = _slots._convert(self, K.MOM)
            if made is not None:
                return made
        W, xi = self._W, self._xi
        assert W is not None and xi is not None  # moments not made yet: the canonical form is
        res = _inverse_apply(W, xi)
        if res is None:
            self._mom = False
            return False
        self._V, self._m = res
        self._mom = True
        self._arena = None  # its slot lacks the new form: a kernel writes it into a new one
        return True

    def _canonical_ok(self) -> bool:
        """Make sure the canonical form is cached if it exists; return whether it exists."""
        if self._can is not None:
            return self._can
        if self._arena is not None and K.ENABLED[0]:  # (as in _moments_ok)
            made = _slots._convert(self, K.CAN)
            if made is not None:
                return made
        V, m = self._V, self._m
        assert V is not None and m is not None  # canonical form not made yet: the moments are
        res = _inverse_apply(V, m)
        if res is None:
            self._can = False
            return False
        self._W, self._xi = res
        self._can = True
        self._arena = None  # (as in _moments_ok)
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
        return _products.multiply(self, other)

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
        return _products._checked_canonical(a.xi - b.xi, a.precision - b.precision, "division")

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
        slots_a, slots_b = a._arena, b._arena
        if slots_a is not None and slots_b is not None and K.ENABLED[0]:
            # both in slots: the form compared below, if both slots hold it, by one kernel call
            d, ia, ib = a._d, a._base, b._base
            shift = 0
            if a._can is True and b._can is True:
                if slots_a[ia + 2] == 1.0 and slots_b[ib + 2] == 1.0:
                    shift = 4 + d + d * d
            elif a._mom is True and b._mom is True:
                if slots_a[ia + 1] == 1.0 and slots_b[ib + 1] == 1.0:
                    shift = 4
            if shift:
                return bool(K.close(slots_a, ia + shift, slots_b, ib + shift, d, rtol, atol))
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


# (at the end: products and slots make Gaussians)
from rxspike.gaussian import products as _products  # noqa: E402
from rxspike.gaussian import slots as _slots  # noqa: E402
