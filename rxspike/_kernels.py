"""The message rules of the built-in linear nodes as numba kernels over one float64 arena.

A compiled wave (:mod:`rxspike.engine._plan`) runs a flat program of these rules in one call.
Every message lives in a *slot* of the arena: a header of four floats and the two forms,
``[kind, mom, can, native, m (d), V (d*d), xi (d), W (d*d)]``:

- ``kind``: 0 regular, 1 point mass, 2 flat (the :class:`~rxspike.gaussian.Gaussian` flags);
- ``mom`` / ``can``: 1 when the moment / canonical form is stored, 0 when it is not made yet,
  -1 when it is known not to exist;
- ``native``: 1 when the message was built in moment form.

Each rule is the regular case of the interpreted rule of the same node (the same formulas and
the same choices of form, so that a compiled wave and an interpreted one agree to rounding):
a rule that meets a case it does not handle (a degenerate form, an improper message, a
conversion that is not safely positive definite, an overflow) defers (returns False) without
raising, and the wave is run by the interpreted propagator instead, from the unchanged state
(the arena is scratch until the whole program has succeeded). Conversions between forms write
the new form into the input's slot, as the interpreted path caches it on the message.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from rxspike._jit import AVAILABLE, jit

_F64 = NDArray[np.float64]
"""A float64 array: the arena, the parameters and the views of a slot."""

ENABLED = [AVAILABLE]
"""``ENABLED[0]``: whether the rules of the built-in linear nodes and the message product run
these kernels (numba is needed): in compiled waves and, one rule per call, in interpreted ones.
Set it to False for the numpy rules everywhere."""

# header fields
KIND, MOM, CAN, NAT = 0, 1, 2, 3
REGULAR, POINT, FLAT = 0, 1, 2

# opcodes: (op, out, a, b, d_a, d_out, params, flags)
OP_LINEAR_FWD = 1  # LinearGaussian / Linear forward: A m + b, A V A^T (+ Q)
OP_CONVOLVE = 2  # GaussianNode (either direction): native moments + Sigma
OP_LG_BWD = 3  # LinearGaussian backward
OP_LINEAR_BWD = 4  # Linear backward: A^T W A, A^T (xi - W b)
OP_PRODUCT = 5  # Equality node, marginal: a * b
OP_ADD = 6  # Addition: p + q (flags & NEGATE: p - q)
# A chain's free-energy term -log N(y; A m + b, A V A^T + Q) into the float at ``out``: ``a``
# the message N(m, V), ``b`` the chain's source density (dimension ``d_a``), ``flags`` the
# slot of the point mass y (dimension ``d_out``); NaN or -inf where the free energy is decided
# interpreted (see _predictive_slots)
OP_PREDICTIVE = 7

HAS_B, HAS_Q, HAS_POINT, NEGATE = 1, 2, 4, 8

_RANK_RTOL = 4.0 * np.finfo(np.float64).eps
_TOL2X4 = 4.0 * _RANK_RTOL * 2
_PSD_TOL = 1e-9  # rxspike.gaussian.PSD_TOL
_LOG_2PI = math.log(2.0 * math.pi)


def pack(*arrays: np.ndarray | None) -> _F64:
    """A node's parameters as one contiguous, read-only float64 array (None: absent), in the
    order its kernel reads them."""
    parts = [np.ravel(arr).astype(np.float64) for arr in arrays if arr is not None]
    packed = np.concatenate(parts) if parts else np.zeros(1)
    packed.setflags(write=False)
    return packed


def slot_size(d: int) -> int:
    """Floats of one message slot of dimension ``d``."""
    return 4 + 2 * d + 2 * d * d


@jit(nogil=False)
def _m(arena: _F64, base: int, d: int) -> _F64:
    return arena[base + 4 : base + 4 + d]


@jit(nogil=False)
def _V(arena: _F64, base: int, d: int) -> _F64:
    start = base + 4 + d
    return arena[start : start + d * d].reshape((d, d))


@jit(nogil=False)
def _xi(arena: _F64, base: int, d: int) -> _F64:
    start = base + 4 + d + d * d
    return arena[start : start + d]


@jit(nogil=False)
def _W(arena: _F64, base: int, d: int) -> _F64:
    start = base + 4 + 2 * d + d * d
    return arena[start : start + d * d].reshape((d, d))


@jit(nogil=False)
def _nonzero(a: _F64) -> bool:
    """Whether a vector has a nonzero (or NaN) entry."""
    for i in range(a.shape[0]):
        if a[i] != 0.0:
            return True
    return False


@jit(nogil=False)
def _finite(a: _F64) -> np.bool_:
    return np.isfinite(np.sum(a)) or np.all(np.isfinite(a))


_LOOPS = 24
"""Inner dimension up to which :func:`_mm` and :func:`_mv` run their own loops (no BLAS call,
whose overhead dominates small products); larger products call BLAS."""


@jit(nogil=False)
def _mm(a: _F64, b: _F64) -> _F64:
    """``a @ b`` (any layouts, transposes included)."""
    n, k = a.shape
    m = b.shape[1]
    if k > _LOOPS:
        return np.ascontiguousarray(a) @ np.ascontiguousarray(b)
    out = np.zeros((n, m))
    for i in range(n):
        for p in range(k):
            x = a[i, p]
            for j in range(m):
                out[i, j] += x * b[p, j]
    return out


@jit(nogil=False)
def _mv(a: _F64, x: _F64) -> _F64:
    """``a @ x`` (any layout)."""
    n, k = a.shape
    if k > _LOOPS:
        return np.ascontiguousarray(a) @ np.ascontiguousarray(x)
    out = np.empty(n)
    for i in range(n):
        acc = 0.0
        for p in range(k):
            acc += a[i, p] * x[p]
        out[i] = acc
    return out


@jit(nogil=False)
def _lower_solve_t(R: _F64, F: _F64) -> _F64:
    """``F R^-T`` for a lower-triangular ``R`` (rows of ``F`` by forward substitution)."""
    n, k = F.shape
    out = np.empty((n, k))
    for i in range(n):
        for j in range(k):
            t = F[i, j]
            for p in range(j):
                t -= R[j, p] * out[i, p]
            out[i, j] = t / R[j, j]
    return out


@jit(nogil=False)
def _symmetrize(a: _F64, out: _F64) -> None:
    """``out = A / 2 + A^T / 2`` (``(1, 1)``: a copy), as :func:`rxspike.linalg.symmetrize`."""
    n = a.shape[0]
    if n == 1:
        out[0, 0] = a[0, 0]
        return
    for i in range(n):
        for j in range(n):
            out[i, j] = a[i, j] * 0.5 + a[j, i] * 0.5


@jit(nogil=False)
def _cholesky(a: _F64, out: _F64) -> bool:
    """Lower Cholesky factor of a symmetric ``a`` into ``out``; False if not positive definite."""
    n = a.shape[0]
    out[:, :] = 0.0
    for j in range(n):
        s = a[j, j]
        for k in range(j):
            s -= out[j, k] * out[j, k]
        if not s > 0.0:
            return False
        out[j, j] = np.sqrt(s)
        for i in range(j + 1, n):
            t = a[i, j]
            for k in range(j):
                t -= out[i, k] * out[j, k]
            out[i, j] = t / out[j, j]
    return True


@jit(nogil=False)
def _gram_inverse(L: _F64, out: _F64) -> float:
    """``out = L^-T L^-1``, the inverse of ``L L^T``, for a lower triangular ``L`` ``(n, n)``
    (its strict upper triangle is not read), by forward substitution; returns the squared
    Frobenius norm of ``out``."""
    n = L.shape[0]
    Li = np.zeros((n, n))
    for j in range(n):
        Li[j, j] = 1.0 / L[j, j]
        for i in range(j + 1, n):
            t = 0.0
            for k in range(j, i):
                t -= L[i, k] * Li[k, j]
            Li[i, j] = t / L[i, i]
    norm2 = 0.0
    for i in range(n):  # (Li is lower triangular)
        for j in range(i, n):
            t = 0.0
            for k in range(j, n):
                t += Li[k, i] * Li[k, j]
            out[i, j] = out[j, i] = t
            norm2 += t * t if i == j else 2.0 * t * t
    return norm2


@jit(nogil=False)
def _pd_inverse(a: _F64, out: _F64) -> int:
    """:func:`rxspike.linalg.pd_inverse_or_none` into ``out``: 1 done, 0 where it returns None
    (the same decisions: closed forms for ``n <= 2``, else the Cholesky factor of the scaled
    matrix when its bound decides, else the eigen-decomposition; an inverse that overflows is
    none)."""
    n = a.shape[0]
    if n == 1:
        v = a[0, 0]
        if not v > 0.0:
            return 0
        out[0, 0] = 1.0 / v
        return 1 if np.isfinite(out[0, 0]) else 0
    if n == 2:  # the closed form of rxspike.linalg.inverse2
        p, q, r = a[0, 0], a[0, 1], a[1, 1]
        if not (p > 0.0 and r > 0.0):
            return 0
        spr = np.sqrt(p) * np.sqrt(r)
        rho = q / spr
        den = (1.0 - rho) * (1.0 + rho)
        if not den > _TOL2X4:
            return 0
        off = -(rho / spr) / den
        w00, w11 = 1.0 / (p * den), 1.0 / (r * den)
        if not np.isfinite(w00 + w11 + off):
            return 0
        out[0, 0], out[0, 1], out[1, 0], out[1, 1] = w00, off, off, w11
        return 1
    s = np.empty(n)
    for i in range(n):
        if not a[i, i] > 0.0:
            return 0
        s[i] = np.sqrt(a[i, i])
    c = np.empty((n, n))
    for i in range(n):
        for j in range(n):
            c[i, j] = (a[i, j] / s[i]) / s[j]
    L = np.empty((n, n))
    inv = np.empty((n, n))
    decided = False
    if _cholesky(c, L):
        norm2 = _gram_inverse(L, inv)  # C^-1
        # 1 / lambda_min(C) <= ||C^-1||_F and lambda_max(C) <= n: not singular for sure
        decided = n * (_RANK_RTOL * n) * np.sqrt(norm2) < 1.0
    if not decided:  # the eigenvalues decide
        lam, u = np.linalg.eigh(c)
        if not lam[0] > (_RANK_RTOL * n) * lam[-1]:
            return 0
        for j in range(n):
            L[:, j] = u[:, j] / lam[j]
        inv = _mm(L, u.T)
    for i in range(n):
        for j in range(n):
            c[i, j] = (inv[i, j] / s[i]) / s[j]
    _symmetrize(c, out)
    return 1 if _finite(out) else 0


@jit(nogil=False)
def _ensure(arena: _F64, base: int, d: int, want: int) -> int:
    """The form ``want`` (``MOM`` or ``CAN``) of a slot (``Gaussian._moments_ok``,
    ``_canonical_ok``), made from the other form if not stored (each is the other's inverse:
    ``W = V^-1, xi = W m`` and ``V = W^-1, m = V xi``): 1 it exists, 0 it does not, -1 it
    cannot be decided here."""
    flag = arena[base + want]
    if flag == 1.0:
        return 1
    if flag == -1.0:
        return 0
    have = CAN if want == MOM else MOM
    if arena[base + have] != 1.0:
        return -1
    if want == CAN:
        vec, mat = _m(arena, base, d), _V(arena, base, d)
        out_vec, out_mat = _xi(arena, base, d), _W(arena, base, d)
    else:
        vec, mat = _xi(arena, base, d), _W(arena, base, d)
        out_vec, out_mat = _m(arena, base, d), _V(arena, base, d)
    done = _pd_inverse(mat, out_mat)
    if done == 1:
        out_vec[:] = _mv(out_mat, vec)
        arena[base + want] = 1.0
    elif done == 0:
        arena[base + want] = -1.0
    return done


@jit(nogil=False)
def _set_moments(arena: _F64, base: int, d: int, m: _F64, V: _F64) -> bool:
    """Store a new moment-form message (``Gaussian.from_moments(..., validate=False)``: the
    covariance symmetrised); False if it is not finite."""
    if not (_finite(m) and _finite(V)):
        return False
    _m(arena, base, d)[:] = m
    out = _V(arena, base, d)
    _symmetrize(V, out)
    arena[base + KIND] = REGULAR if _nonzero(out.ravel()) else POINT
    arena[base + MOM], arena[base + CAN], arena[base + NAT] = 1.0, 0.0, 1.0
    if arena[base + KIND] == POINT:
        arena[base + CAN] = -1.0
    return True


@jit(nogil=False)
def _set_canonical(arena: _F64, base: int, d: int, xi: _F64, W: _F64) -> bool:
    """Store a new canonical-form message (``Gaussian.from_canonical(..., validate=False)``)."""
    if not (_finite(xi) and _finite(W)):
        return False
    _xi(arena, base, d)[:] = xi
    out = _W(arena, base, d)
    _symmetrize(W, out)
    flat = not (_nonzero(out.ravel()) or _nonzero(xi))
    arena[base + KIND] = FLAT if flat else REGULAR
    arena[base + MOM], arena[base + CAN], arena[base + NAT] = 0.0, 1.0, 0.0
    if flat:
        arena[base + MOM] = -1.0
    return True


@jit(nogil=False)
def _set_flat(arena: _F64, base: int, d: int) -> None:
    _xi(arena, base, d)[:] = 0.0
    _W(arena, base, d)[:, :] = 0.0
    arena[base + KIND], arena[base + MOM] = FLAT, -1.0
    arena[base + CAN], arena[base + NAT] = 1.0, 0.0


@jit(nogil=False)
def _copy(arena: _F64, src: int, dst: int, d: int) -> None:
    n = 4 + 2 * d + 2 * d * d
    arena[dst : dst + n] = arena[src : src + n]


@jit(nogil=False)
def _linear_forward(
    arena: _F64, out: int, a: int, d: int, k: int, params: _F64, p: int, flags: int
) -> bool:
    """``N(A m + b, A V A^T + Q)`` of an ``in`` message with moments (LinearGaussian, Linear)."""
    if _ensure(arena, a, d, MOM) != 1:
        return False
    A = params[p : p + k * d].reshape((k, d))
    p += k * d
    m = _mv(A, _m(arena, a, d))
    if flags & HAS_B:
        m = m + params[p : p + k]
        p += k
    V = _mm(_mm(A, _V(arena, a, d)), A.T)
    if flags & HAS_Q:
        V = V + params[p : p + k * k].reshape((k, k))
    return _set_moments(arena, out, k, m, V)


@jit(nogil=False)
def _convolve_canonical(
    arena: _F64, out: int, xi: _F64, W: _F64, cov: _F64, shift: _F64, has_shift: bool
) -> bool:
    """The square-root canonical convolution of ``rules.gaussian_node.convolve`` for a proper
    ``(xi, W)``: ``W = F F^T`` (Cholesky, else the scaled eigen-decomposition of a singular
    ``W``), ``M = I + F^T cov F = R R^T`` (Cholesky: its eigenvalues are at least 1),
    ``W' = G G^T`` with ``G = F R^-T`` (PSD by construction), ``xi' = xi - W' cov xi``
    (``+ W' shift``); False for an improper ``W``."""
    d = W.shape[0]
    F = np.empty((d, d))
    if not _cholesky(W, F):
        s = np.empty(d)
        top = 0.0
        for i in range(d):
            s[i] = np.sqrt(abs(W[i, i]))
            top = max(top, s[i])
        for i in range(d):
            if s[i] == 0.0:
                s[i] = top if top > 0.0 else 1.0
        c = np.empty((d, d))
        for i in range(d):
            for j in range(d):
                c[i, j] = (W[i, j] / s[i]) / s[j]
        lam, U = np.linalg.eigh(c)
        if not lam[0] >= -_PSD_TOL:
            return False
        for i in range(d):
            for j in range(d):
                F[i, j] = U[i, j] * np.sqrt(max(lam[j], 0.0)) * s[i]
    M = _mm(_mm(F.T, cov), F)
    for i in range(d):
        M[i, i] += 1.0
    R = np.empty((d, d))
    if not _cholesky(M, R):
        return False
    G = _lower_solve_t(R, F)
    Wn = np.empty((d, d))
    _symmetrize(_mm(G, G.T), Wn)
    xn = xi - _mv(Wn, _mv(cov, xi))
    if has_shift:
        xn = xn + _mv(Wn, shift)
    return _set_canonical(arena, out, d, xn, Wn)


@jit(nogil=False)
def _convolve(arena: _F64, out: int, a: int, d: int, cov: _F64) -> bool:
    """``rules.gaussian_node.convolve``: ``N(m, V + cov)`` of a native moment form, the flat
    message itself, or the square-root canonical convolution of a proper canonical form."""
    if arena[a + NAT] != 1.0:
        if arena[a + KIND] == FLAT:
            _copy(arena, a, out, d)
            return True
        xi = _xi(arena, a, d)
        return _convolve_canonical(arena, out, xi, _W(arena, a, d), cov, xi, False)
    return _set_moments(arena, out, d, _m(arena, a, d).copy(), _V(arena, a, d) + cov)


@jit(nogil=False)
def _map_back(arena: _F64, out: int, a: int, k: int, d: int, A: _F64, b: _F64, has_b: int) -> bool:
    """``rules.linear.backward`` of a canonical slot: ``A^T W A``, ``A^T (xi - W b)``."""
    if _ensure(arena, a, k, CAN) != 1:
        return False
    W = _W(arena, a, k)
    xi = _xi(arena, a, k).copy()
    if has_b:
        xi = xi - _mv(W, b)
    return _set_canonical(arena, out, d, _mv(A.T, xi), _mm(A.T, _mm(W, A)))


@jit(nogil=False)
def _lg_backward(
    arena: _F64, out: int, a: int, k: int, d: int, params: _F64, p: int, flags: int, tmp: int
) -> bool:
    """``rules.linear_gaussian.backward``: a point mass through the node's ``(A^T Q^-1,
    A^T Q^-1 A)`` when it has them, else the noise added (``tmp``: scratch slot) and the
    message mapped back."""
    A = params[p : p + k * d].reshape((k, d))
    p += k * d
    b = params[p : p + k]
    if flags & HAS_B:
        p += k
    Q = params[p : p + k * k].reshape((k, k))
    p += k * k
    kind = arena[a + KIND]
    if flags & HAS_POINT and kind == POINT:
        H = params[p : p + d * k].reshape((d, k))
        Wc = params[p + d * k : p + d * k + d * d].reshape((d, d))
        y = _m(arena, a, k).copy()
        if flags & HAS_B:
            y = y - b
        return _set_canonical(arena, out, d, _mv(H, y), Wc)
    if arena[a + NAT] != 1.0 and kind == FLAT:
        _set_flat(arena, out, d)
        return True
    if not _convolve(arena, tmp, a, k, Q):
        return False
    return _map_back(arena, out, tmp, k, d, A, b, flags & HAS_B)


@jit(nogil=False)
def _psd_factor(W: _F64) -> tuple[bool, _F64]:
    """``gaussian.products._psd_factor_or_none``: ``L`` with ``W = L L^T``, its Cholesky
    factor, or for a singular ``W`` the pivoted Cholesky factor of its diagonally scaled form
    (``rank`` columns, LAPACK's ``dpstrf`` with its default tolerance); ``(False, ...)`` for a
    ``W`` that is not PSD (that factor misses it by more than ``n PSD_TOL`` in scaled units)."""
    n = W.shape[0]
    L = np.empty((n, n))
    if _cholesky(W, L):
        return True, L
    s = np.empty(n)
    top = 0.0
    for i in range(n):
        if not (W[i, i] >= 0.0 and np.isfinite(W[i, i])):
            return False, L
        s[i] = np.sqrt(W[i, i]) if W[i, i] > 0.0 else 1.0
    C = np.empty((n, n))
    for i in range(n):
        for j in range(n):
            C[i, j] = (W[i, j] / s[i]) / s[j]
        top = max(top, C[i, i])
    tol = n * np.finfo(np.float64).eps * top
    perm = np.arange(n)
    F = np.zeros((n, n))
    rank = n
    for j in range(n):
        best, pick = -1.0, j
        for i in range(j, n):
            acc = C[perm[i], perm[i]]
            for k in range(j):
                acc -= F[i, k] * F[i, k]
            if acc > best:
                best, pick = acc, i
        if not best > tol:
            rank = j
            break
        perm[j], perm[pick] = perm[pick], perm[j]
        for k in range(j):
            F[j, k], F[pick, k] = F[pick, k], F[j, k]
        F[j, j] = np.sqrt(best)
        for i in range(j + 1, n):
            acc = C[perm[i], perm[j]]
            for k in range(j):
                acc -= F[i, k] * F[j, k]
            F[i, j] = acc / F[j, j]
    if rank == 0:
        return False, L
    out = np.zeros((n, rank))
    for i in range(n):
        for k in range(rank):
            out[perm[i], k] = F[i, k]
    err = 0.0
    for i in range(n):
        for j in range(n):
            acc = 0.0
            for k in range(rank):
                acc += out[i, k] * out[j, k]
            err = max(err, abs(C[i, j] - acc))
    if err > n * _PSD_TOL:
        return False, L
    for i in range(n):
        for k in range(rank):
            out[i, k] *= s[i]
    return True, out


@jit(nogil=False)
def _product_sqrt(arena: _F64, out: int, mom: int, can: int, d: int) -> int:
    """The square-root update of ``gaussian.products._product_moments_canonical``: 1 done, 0 natural
    parameters add instead, -1 defer. ``V = F F^T``, ``W = L L^T``, ``B = F^T L``;
    ``I + B B^T = R R^T`` (Cholesky) and ``V' = X X^T`` with ``X = F R^-T`` (the numpy rule's
    singular value decomposition of ``B`` gives the same ``V'``)."""
    V = _V(arena, mom, d)
    W = _W(arena, can, d)
    F = np.empty((d, d))
    if not _cholesky(V, F):
        return -1  # a singular V: the eigen-factor (interpreted)
    kappa = 0.0
    for i in range(d):
        kappa = max(kappa, V[i, i] / (F[i, i] * F[i, i]))
    if not kappa > 1.0 + np.sum(W * V):
        return 0
    ok, L = _psd_factor(W)
    if not ok:
        return 0
    B = _mm(F.T, L)
    M = _mm(B, B.T)  # I + F^T W F = R R^T: eigenvalues at least 1
    for i in range(d):
        M[i, i] += 1.0
    R = np.empty((d, d))
    if not _cholesky(M, R):
        return -1
    X = _lower_solve_t(R, F)  # V' = F M^-1 F^T = X X^T
    Vn = np.empty((d, d))
    _symmetrize(_mm(X, X.T), Vn)
    m = _m(arena, mom, d)
    mn = m + _mv(Vn, _xi(arena, can, d) - _mv(W, m))
    return 1 if _set_moments(arena, out, d, mn, Vn) else -1


@jit(nogil=False)
def _product(arena: _F64, out: int, a: int, b: int, d: int) -> bool:
    """``Gaussian.__mul__`` for flat factors, point masses against a canonical form, a moment
    form against a canonical form, two canonical forms and two moment forms (whose moments are
    made at once, :func:`_moment_pair_moments`)."""
    ka, kb = arena[a + KIND], arena[b + KIND]
    if kb == FLAT:
        _copy(arena, a, out, d)
        return True
    if ka == FLAT:
        _copy(arena, b, out, d)
        return True
    if arena[a + NAT] != arena[b + NAT]:
        mom, can = (a, b) if arena[a + NAT] == 1.0 else (b, a)
        usable = arena[mom + KIND] != POINT and arena[can + KIND] != FLAT
        if arena[mom + CAN] == 0.0 and d > 1 and usable:
            done = _product_sqrt(arena, out, mom, can, d)
            if done == 1:
                return True
            if done == -1:
                return False
    if ka == POINT or kb == POINT:
        if ka == POINT and kb == POINT:
            return False
        point, other = (a, b) if ka == POINT else (b, a)
        if arena[other + MOM] == 1.0 and _ensure(arena, other, d, CAN) != 1:
            return False  # the support check of a degenerate message (interpreted)
        _copy(arena, point, out, d)
        return True
    if _ensure(arena, a, d, CAN) != 1 or _ensure(arena, b, d, CAN) != 1:
        return False
    Wa, Wb = _W(arena, a, d), _W(arena, b, d)
    if not _set_canonical(arena, out, d, _xi(arena, a, d) + _xi(arena, b, d), Wa + Wb):
        return False
    if arena[a + NAT] == 1.0 and arena[b + NAT] == 1.0 and ka == REGULAR and kb == REGULAR:
        _moment_pair_moments(arena, out, a, b, d)
    return True


@jit(nogil=False)
def _moment_pair_moments(arena: _F64, out: int, a: int, b: int, d: int) -> None:
    """The moments of the product ``out`` of two regular moment forms, made at once as
    ``gaussian.products._product_moment_pair`` makes them (the mean anchored, per component, at the
    mean of the factor with the smaller variance: ``gaussian.products._anchor``)."""
    V = _V(arena, out, d)
    if _pd_inverse(_W(arena, out, d), V) == 0:
        arena[out + MOM] = -1.0
        return
    ma, mb, Va, Vb = _m(arena, a, d), _m(arena, b, d), _V(arena, a, d), _V(arena, b, d)
    m0 = np.empty(d)
    for i in range(d):
        if Va[i, i] < Vb[i, i]:
            m0[i] = ma[i]
        elif Vb[i, i] < Va[i, i]:
            m0[i] = mb[i]
        else:
            m0[i] = min(ma[i], mb[i])
    m = m0 + _mv(V, _mv(_W(arena, a, d), ma - m0) + _mv(_W(arena, b, d), mb - m0))
    if _finite(m):  # else (a difference of the means overflows) made from xi when asked
        _m(arena, out, d)[:] = m
        arena[out + MOM] = 1.0


@jit(nogil=False)
def _add(arena: _F64, out: int, p: int, q: int, d: int, negate: int) -> bool:
    """``rules.addition``: the message of ``p + q`` (``negate``: ``p - q``): ``N(m_p + m_q,
    V_p + V_q)``, or a canonical operand shifted and convolved by the other's moments."""
    if arena[p + KIND] == FLAT or arena[q + KIND] == FLAT:
        _set_flat(arena, out, d)
        return True
    if negate:  # _negate(q) first: its moments (its canonical negation is left interpreted)
        if _ensure(arena, q, d, MOM) != 1:
            return False
        mq = -_m(arena, q, d)
    else:
        mq = _m(arena, q, d).copy()  # (read again below where q's moments are made there)
    has_p = _ensure(arena, p, d, MOM)
    if has_p == -1:
        return False
    if has_p == 1:
        if negate or arena[q + NAT] == 1.0:
            V = _V(arena, q, d) + _V(arena, p, d)
            return _set_moments(arena, out, d, mq + _m(arena, p, d), V)
        return _convolve_canonical(
            arena, out, _xi(arena, q, d), _W(arena, q, d), _V(arena, p, d), _m(arena, p, d), True
        )
    if not negate:
        if _ensure(arena, q, d, MOM) != 1:
            return False
        mq = _m(arena, q, d).copy()  # (q's moments may have been made just now)
    return _convolve_canonical(
        arena, out, _xi(arena, p, d), _W(arena, p, d), _V(arena, q, d), mq, True
    )


# ---------------------------------------------------------------- free energy
NO_MOMENTS = -math.inf  # (from _predictive_slots) the message's slot holds no moments

# Scaled Cholesky pivots below this (squared: 1e-7 on the diagonal of the factor of the
# correlation matrix) count as singular: the belief is not a normalisable Gaussian.
_PIVOT = 1e-14


@jit
def _scaled_cholesky(P: np.ndarray, low: np.ndarray) -> tuple[bool, float]:
    """``(ok, log det P)`` of a symmetric ``P`` ``(n, n)``, with the lower Cholesky factor of its
    correlation matrix ``S P S`` (``S = diag(P)^-1/2``) written into the lower triangle of
    ``low`` (which may be ``P`` itself: each entry is read before it is overwritten); ``ok`` is
    False unless ``P`` is numerically PD (a scaled pivot of at most :data:`_PIVOT`)."""
    n = P.shape[0]
    for i in range(n):
        if not P[i, i] > 0.0:
            return False, 0.0
    logdet = 0.0
    for j in range(n):
        sj = 1.0 / math.sqrt(P[j, j])
        acc = P[j, j] * sj * sj
        for k in range(j):
            acc -= low[j, k] * low[j, k]
        if not acc > _PIVOT:
            return False, 0.0
        low[j, j] = math.sqrt(acc)
        logdet += math.log(acc) - 2.0 * math.log(sj)
        for i in range(j + 1, n):
            acc = P[i, j] * (1.0 / math.sqrt(P[i, i])) * sj
            for k in range(j):
                acc -= low[i, k] * low[j, k]
            low[i, j] = acc / low[j, j]
    return True, logdet


@jit
def _factorise(P: np.ndarray) -> tuple[bool, float, np.ndarray]:
    """``(ok, log det P, P^-1)`` of a symmetric ``P`` by :func:`_scaled_cholesky`; ``ok`` is
    False unless ``P`` is numerically PD.

    Plain loops: compiled by numba (tiny matrices; numpy's per-call overhead would dominate),
    run as they are without it."""
    n = P.shape[0]
    low = np.zeros((n, n))
    ok, logdet = _scaled_cholesky(P, low)
    if not ok:
        return False, 0.0, P
    inv = np.empty((n, n))
    _gram_inverse(low, inv)  # the correlation matrix's inverse, scaled back below
    for i in range(n):
        for j in range(i + 1):
            inv[i, j] = inv[i, j] / math.sqrt(P[i, i]) / math.sqrt(P[j, j])
            inv[j, i] = inv[i, j]
    return True, logdet, inv


@jit
def _factor_kernel(
    Wa: np.ndarray,
    xia: np.ndarray,
    Wb: np.ndarray,
    xib: np.ndarray,
    K: np.ndarray,
    G: np.ndarray,
    c: np.ndarray,
    Lam: np.ndarray,
) -> tuple[bool, float, float, np.ndarray, np.ndarray]:
    """``(ok, log det P, E_q[r^T Lam r], mean, cov)`` for ``P = blkdiag(Wa, Wb) + K`` (``K = G^T
    Lam G``), ``h = (xia, xib) - G^T Lam c``, ``q = N(P^-1 h, P^-1)`` (its mean and covariance;
    empty arrays when not ok) and ``r = G z + c``."""
    n = K.shape[0]
    na = Wa.shape[0]
    k = c.shape[0]
    P = K.copy()
    for i in range(na):
        for j in range(na):
            P[i, j] += Wa[i, j]
    for i in range(n - na):
        for j in range(n - na):
            P[na + i, na + j] += Wb[i, j]
    ok, logdet, cov = _factorise(P)
    if not ok:
        return False, 0.0, 0.0, np.zeros(0), np.zeros((0, 0))
    lc = np.zeros(k)
    for i in range(k):
        for j in range(k):
            lc[i] += Lam[i, j] * c[j]
    h = np.zeros(n)
    for i in range(n):
        h[i] = xia[i] if i < na else xib[i - na]
        for j in range(k):
            h[i] -= G[j, i] * lc[j]
    mu = np.zeros(n)
    trace = 0.0
    for i in range(n):
        for j in range(n):
            mu[i] += cov[i, j] * h[j]
            trace += K[i, j] * cov[i, j]
    e = c.copy()
    for i in range(k):
        for j in range(n):
            e[i] += G[i, j] * mu[j]
    quad = 0.0
    for i in range(k):
        for j in range(k):
            quad += e[i] * Lam[i, j] * e[j]
    return True, logdet, trace + quad, mu, cov


@jit(nogil=False)
def _predictive_slots(
    source: np.ndarray,
    s: int,
    n: int,
    arena: np.ndarray,
    t: int,
    y: np.ndarray,
    constants: np.ndarray,
) -> float:
    """:func:`_predictive` on the density in the slot at ``s`` of ``source`` (dimension ``n``)
    and the message in the slot at ``t`` of ``arena`` (the layout of :mod:`rxspike._kernels`:
    ``[kind, mom, can, native, m, V, xi, W]``): the density's precision if its slot holds it,
    else its covariance (NaN for a point mass), and the message's moments; ``-inf`` when the
    message's slot holds no moments (the caller then reads the message's arrays)."""
    d = int(constants[1])
    if arena[t + 1] != 1.0:
        return NO_MOMENTS
    if source[s + 2] == 1.0:
        start = s + 4 + 2 * n + n * n
        inverted = False
    elif source[s + 1] == 1.0 and source[s] != 1.0:  # moments, not a point mass
        start = s + 4 + n
        inverted = True
    else:
        return math.nan
    density = source[start : start + n * n].reshape((n, n))
    m = arena[t + 4 : t + 4 + d]
    V = arena[t + 4 + d : t + 4 + d + d * d].reshape((d, d))
    return _predictive(density, inverted, m, V, y, constants)


@jit(nogil=False)
def _predictive(
    source: np.ndarray,
    inverted: bool,
    m: np.ndarray,
    V: np.ndarray,
    y: np.ndarray,
    constants: np.ndarray,
) -> float:
    """``-log N(y; A m + b, S)``, ``S = A V A^T + Q`` (the kernel of
    :func:`rxspike.rules.energy.predictive`, ``constants`` packed by its
    ``predictive_constants``): NaN when ``S`` or the source fails :func:`_scaled_cholesky`'s
    pivot test (``source`` the source's precision, or with ``inverted`` its covariance, whose
    inverse must pass it too). One small scratch array is allocated: the factors are made in it
    and no inverse is formed."""
    k = int(constants[0])
    d = int(constants[1])
    A = constants[2 : 2 + k * d].reshape((k, d))
    b = constants[2 + k * d : 2 + k * d + k]
    Q = constants[2 + k * d + k : 2 + k * d + k + k * k].reshape((k, k))
    n = source.shape[0]
    scratch = np.empty(max(n * n, d) + k * k + k)
    if inverted:
        ok, _, inv = _factorise(source)
        if not ok or not _scaled_cholesky(inv, scratch[: n * n].reshape((n, n)))[0]:
            return math.nan
    elif not _scaled_cholesky(source, scratch[: n * n].reshape((n, n)))[0]:
        return math.nan
    # the lower triangle of S = A V A^T + Q (symmetrised), column by column from w = V A_j^T,
    # and the residual r = y - A m - b
    w = scratch[:d]  # (the source's factor is no longer needed)
    S = scratch[-k * k - k : -k].reshape((k, k))
    z = scratch[-k:]
    for j in range(k):
        for t in range(d):
            acc = 0.0
            for u in range(d):
                acc += V[t, u] * A[j, u]
            w[t] = acc
        for i in range(j, k):
            acc = 0.5 * (Q[i, j] + Q[j, i])
            for t in range(d):
                acc += A[i, t] * w[t]
            S[i, j] = acc
    for i in range(k):
        acc = y[i] - b[i]
        for j in range(d):
            acc -= A[i, j] * m[j]
        if not S[i, i] > 0.0:
            return math.nan
        z[i] = acc / math.sqrt(S[i, i])  # scaled as S's correlation matrix
    ok, logdet = _scaled_cholesky(S, S)
    if not ok:
        return math.nan
    quad = 0.0  # r^T S^-1 r = |L^-1 z|^2 (forward substitution in place)
    for i in range(k):
        acc = z[i]
        for j in range(i):
            acc -= S[i, j] * z[j]
        z[i] = acc / S[i, i]
        quad += z[i] * z[i]
    energy: float = 0.5 * (k * _LOG_2PI + logdet + quad)
    return energy


@jit(nogil=False)
def step(
    op: int, out: int, a: int, b: int, da: int, dout: int, p: int, flags: int,
    arena: _F64, params: _F64,
) -> bool:
    """Run one instruction ``(op, out, a, b, da, dout, p, flags)`` on ``arena``: the rule
    ``op`` from the slots at ``a`` (and ``b``: the second factor, or the scratch slot of
    ``OP_LG_BWD``; its dimension is ``da``) into the slot at ``out`` (dimension ``dout``), with
    the node's parameters at ``params[p:]``; False where it defers."""
    if op == OP_LINEAR_FWD:
        return _linear_forward(arena, out, a, da, dout, params, p, flags)
    if op == OP_CONVOLVE:
        return _convolve(arena, out, a, da, params[p : p + da * da].reshape((da, da)))
    if op == OP_LG_BWD:
        return _lg_backward(arena, out, a, da, dout, params, p, flags, b)
    if op == OP_LINEAR_BWD:
        A = params[p : p + da * dout].reshape((da, dout))
        b_out = params[p + da * dout : p + da * dout + da]
        return _map_back(arena, out, a, da, dout, A, b_out, flags & HAS_B)
    if op == OP_PRODUCT:
        return _product(arena, out, a, b, da)
    if op == OP_ADD:
        return _add(arena, out, a, b, da, flags & NEGATE)
    if op == OP_PREDICTIVE:
        if arena[flags + KIND] != POINT:
            arena[out] = np.nan
        else:
            y = arena[flags + 4 : flags + 4 + dout]
            arena[out] = _predictive_slots(arena, b, da, arena, a, y, params[p:])
        return True
    return False


@jit(nogil=False)
def apply(
    op: int, arena: _F64, a_src: _F64, a_base: int, b_src: _F64, b_base: int, da: int,
    dout: int, p: int, flags: int, params: _F64,
) -> bool:
    """One rule outside a compiled wave, into ``arena`` (``2 slot_size(da) + slot_size(dout)``
    floats): a copy of the slot at ``a_base`` of ``a_src``, one of the slot at ``b_base`` of
    ``b_src`` (an empty source: that slot of ``arena`` is written already, or is the scratch
    of ``OP_LG_BWD``), and the result of :func:`step` at ``2 slot_size(da)``; False where the
    rule defers."""
    size = 4 + 2 * da + 2 * da * da
    if a_src.shape[0]:
        arena[:size] = a_src[a_base : a_base + size]
    if b_src.shape[0]:
        arena[size : 2 * size] = b_src[b_base : b_base + size]
    return step(op, 2 * size, 0, size, da, dout, p, flags, arena, params)


@jit(nogil=False)
def convert(out: _F64, src: _F64, base: int, d: int, want: int) -> int:
    """The slot at ``base`` of ``src`` copied into ``out`` with its form ``want`` made there
    (:func:`_ensure`: 1 made or stored, 0 it does not exist, -1 numpy decides)."""
    out[: 4 + 2 * d + 2 * d * d] = src[base : base + 4 + 2 * d + 2 * d * d]
    return _ensure(out, 0, d, want)


@jit(nogil=False)
def close(a: _F64, ia: int, b: _F64, ib: int, d: int, rtol: float, atol: float) -> bool:
    """``Gaussian.allclose`` of one form stored in two slots (the vector at ``a[ia:]`` and its
    matrix after it, and the same in ``b``): ``|x - y| <= atol + rtol * scale`` entrywise,
    with scale ``max(|x_i|, |y_i|) + s_i`` for the vectors and ``s_i s_j`` for the matrices,
    ``s`` the square roots of the larger diagonal entries."""
    s = np.empty(d)
    for i in range(d):
        k = d + i * d + i
        s[i] = np.sqrt(max(abs(a[ia + k]), abs(b[ib + k])))
    for i in range(d):
        x, y = a[ia + i], b[ib + i]
        if not abs(x - y) <= atol + rtol * (max(abs(x), abs(y)) + s[i]):
            return False
    for i in range(d):
        for j in range(d):
            k = d + i * d + j
            if not abs(a[ia + k] - b[ib + k]) <= atol + rtol * (s[i] * s[j]):
                return False
    return True


@jit(nogil=False)
def run(program: NDArray[np.int64], arena: _F64, params: _F64) -> int:
    """Run the ``(n, 8)`` int64 ``program`` (one :func:`step` per row) on ``arena``; the index
    + 1 of the first instruction that defers, or 0 when every one succeeded."""
    for i in range(program.shape[0]):
        op, out, a, b, da, dout, p, flags = program[i]
        if not step(op, out, a, b, da, dout, p, flags, arena, params):
            return i + 1
    return 0
