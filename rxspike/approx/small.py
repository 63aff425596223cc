"""Compiled (numba) kernels of the unscented transform and the conditioning for small nodes.

For the few-dimensional nodes of an agent (e.g. ``d = 3`` stacked inputs, ``p = 2`` outputs for a
2-D state and a scalar control) numpy's per-call overhead (tens of small array operations per
pass) costs far more than the arithmetic. Nodes whose stacked input and output
dimensions are at most :data:`rxspike.approx.sqrt.SMALL` therefore run these kernels, one call per
step, when numba is importable and :data:`ENABLED` is true (set it to False to force the numpy path;
the tests compare both). They are the *same algorithms with the same operations* as the numpy code
in :mod:`rxspike.approx.sqrt`, :mod:`rxspike.approx.unscented` and
:mod:`rxspike.approx.conditioning` (scaled Cholesky of the correlation matrix with the
:data:`~rxspike.approx.sqrt.SINGULAR_TOL` pivot test, cancellation-free UT moments, modified
Gram-Schmidt of ``[I; H_k]``); only the order of a few sums differs from BLAS, so the two paths
agree to rounding, also at variances from 1e-12 to 1e12.

A kernel reports through its first result whether its fast case applies (a numerically PD
covariance / backward message); if not, the caller takes the numpy path, which also produces the
error messages. Compiled lazily on first use and cached on disk (:mod:`rxspike._jit`): the first
run after an install compiles (mostly the backward kernel; the compile time is reported by
``benchmarks/unscented.py``), later processes load the cached code.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from rxspike._jit import AVAILABLE as _NUMBA
from rxspike._jit import jit
from rxspike.approx.sqrt import SINGULAR_TOL

__all__ = [
    "AVAILABLE",
    "ENABLED",
    "backward_rooted",
    "frozen",
    "plain",
    "sigma_points",
    "small_inputs",
    "stack_sigma_points",
    "ut_moments",
]

AVAILABLE = _NUMBA
"""Whether numba could be imported."""

ENABLED = AVAILABLE
"""Use the compiled kernels for small nodes (read at call time)."""


_jit = jit


def plain(a: np.ndarray, dtype: type = np.float64) -> np.ndarray:
    """``a`` as a writable C-contiguous array of ``dtype`` (``a`` itself if it is one): the
    kernels are compiled for exactly this array type, so read-only or strided arguments do not
    trigger further compilations."""
    if a.dtype == dtype and a.flags.c_contiguous and a.flags.writeable:
        return a
    return np.array(a, dtype=dtype, order="C")


def frozen(a: np.ndarray) -> np.ndarray:
    """``a`` as a read-only C-contiguous float64 array: ``a`` itself if it is one (as the arrays
    of every :class:`~rxspike.gaussian.Gaussian` are), else a read-only view or copy. Arguments
    that usually come from messages are passed this way, so they need no copy and the kernels
    are compiled once (numba types read-only and writable arrays differently)."""
    if a.flags.writeable or not a.flags.c_contiguous or a.dtype != np.float64:
        a = np.ascontiguousarray(a, dtype=np.float64)
        a = a.view() if a.flags.writeable else a
        a.flags.writeable = False
    return a


def small_inputs(
    means: Sequence[object], covs: Sequence[object], max_dim: int
) -> tuple[tuple[int, ...], list[np.ndarray], list[np.ndarray]] | None:
    """Input sizes and the means ``(d_k,)`` and covariances ``(d_k, d_k)`` as :func:`frozen`
    arrays, if every input is such an ndarray and ``d = sum d_k <= max_dim``; ``None``
    otherwise (then :func:`rxspike.approx.base.stack_inputs` handles it and reports errors)."""
    if len(means) != len(covs) or not means:
        return None
    sizes: list[int] = []
    arrays: list[tuple[np.ndarray, np.ndarray]] = []
    for mu, cov in zip(means, covs, strict=True):
        if not (isinstance(mu, np.ndarray) and isinstance(cov, np.ndarray)):
            return None
        k = int(mu.shape[0]) if mu.ndim == 1 else 0
        if k == 0 or cov.shape != (k, k) or mu.dtype != np.float64 or cov.dtype != np.float64:
            return None
        sizes.append(k)
        arrays.append((mu, cov))
    if sum(sizes) > max_dim:
        return None
    return tuple(sizes), [frozen(mu) for mu, _ in arrays], [frozen(cov) for _, cov in arrays]


def stack_sigma_points(
    means: list[np.ndarray], covs: list[np.ndarray], sqrt_c: float
) -> tuple[bool, bool, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Stack inputs from :func:`small_inputs` and compute :func:`sigma_points`.

    Returns ``(finite, ok, m, V, s, L, L^-1, points)``: ``finite`` is False if an entry is NaN or
    inf (or the sum of the entries overflows; the numpy path then decides), ``ok`` as in
    :func:`sigma_points`."""
    if len(means) == 1:
        m, v = means[0].copy(), covs[0].copy()
    elif len(means) == 2:
        return _stack2_points(means[0], covs[0], means[1], covs[1], sqrt_c)
    else:
        m = np.concatenate(means)
        v = np.zeros((m.shape[0], m.shape[0]))
        start = 0
        for cov in covs:
            stop = start + cov.shape[0]
            v[start:stop, start:stop] = cov
            start = stop
    ok, s, low, inv, points = sigma_points(m, v, sqrt_c)
    return math.isfinite(float(m.sum()) + float(v.sum())), ok, m, v, s, low, inv, points


@_jit
def sigma_points(  # pragma: no cover - jitted
    m: np.ndarray, v: np.ndarray, sqrt_c: float
) -> tuple[bool, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Scaled Cholesky ``V = diag(s) L L^T diag(s)`` and the ``(2d+1, d)`` sigma points.

    ``m`` ``(d,)``, ``v`` ``(d, d)`` (lower triangle read). Returns ``(ok, s, L, L^-1, points)``;
    ``ok`` is False (and the rest meaningless) unless ``V`` is numerically PD, exactly when
    :func:`rxspike.approx.sqrt.scaled_sqrt` reports ``regular`` on its small path.
    """
    d = m.shape[0]
    s = np.zeros(d)
    low = np.zeros((d, d))
    inv = np.zeros((d, d))
    points = np.empty((2 * d + 1, d))
    for i in range(d):
        if not v[i, i] > 0.0:
            return False, s, low, inv, points
        s[i] = math.sqrt(v[i, i])
    diagonal = True
    for i in range(d):
        for j in range(i):
            if v[i, j] != 0.0:
                diagonal = False
    if diagonal:
        for i in range(d):
            low[i, i] = 1.0
            inv[i, i] = 1.0
    else:
        for i in range(d):
            for j in range(i + 1):
                acc = v[i, j] / (s[i] * s[j])
                for k in range(j):
                    acc -= low[i, k] * low[j, k]
                if i == j:
                    if not acc >= SINGULAR_TOL:
                        return False, s, low, inv, points
                    low[i, i] = math.sqrt(acc)
                else:
                    low[i, j] = acc / low[j, j]
        for i in range(d):
            inv[i, i] = 1.0 / low[i, i]
            for j in range(i):
                acc = 0.0
                for k in range(j, i):
                    acc -= low[i, k] * inv[k, j]
                inv[i, j] = acc * inv[i, i]
    for i in range(d):
        points[0, i] = m[i]
    for j in range(d):
        for i in range(d):
            off = low[i, j] * s[i] * sqrt_c
            points[1 + j, i] = m[i] + off
            points[1 + d + j, i] = m[i] - off
    return True, s, low, inv, points


@_jit
def _stack2_points(  # pragma: no cover - jitted
    m0: np.ndarray, v0: np.ndarray, m1: np.ndarray, v1: np.ndarray, sqrt_c: float
) -> tuple[bool, bool, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """:func:`stack_sigma_points` for two inputs in one compiled call."""
    d0 = m0.shape[0]
    d = d0 + m1.shape[0]
    m = np.empty(d)
    v = np.zeros((d, d))
    total = 0.0
    for i in range(d0):
        m[i] = m0[i]
        for j in range(d0):
            v[i, j] = v0[i, j]
            total += v0[i, j]
    for i in range(d - d0):
        m[d0 + i] = m1[i]
        for j in range(d - d0):
            v[d0 + i, d0 + j] = v1[i, j]
            total += v1[i, j]
    for i in range(d):
        total += m[i]
    ok, s, low, inv, points = sigma_points(m, v, sqrt_c)
    return math.isfinite(total), ok, m, v, s, low, inv, points


@_jit
def ut_moments(  # pragma: no cover - jitted
    values: np.ndarray, s: np.ndarray, low: np.ndarray, inv: np.ndarray, c: float, wc0: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """UT moments (formulas of :mod:`rxspike.approx.unscented`) from the ``(2d+1, p)`` values,
    for ``V = diag(s) L L^T diag(s)``, ``inv = L^-1``: ``(mean_out, cov_out, cross, slope,
    factors)`` of shapes ``(p,), (p, p), (d, p), (p, d), (2d+1, p)``."""
    d = s.shape[0]
    p = values.shape[1]
    w = 0.5 / c
    d_scale = w * math.sqrt(c)
    sym_scale = math.sqrt(0.5 * w)
    res_scale = math.sqrt(abs(wc0))
    mean_out = np.empty(p)
    factors = np.empty((2 * d + 1, p))
    for a in range(p):
        y0 = values[0, a]
        total = 0.0
        for j in range(d):
            total += values[1 + j, a] + values[1 + d + j, a] - 2.0 * y0
        dy0 = -w * total
        mean_out[a] = y0 - dy0
        for j in range(d):
            plus, minus = values[1 + j, a], values[1 + d + j, a]
            factors[j, a] = (plus - minus) * d_scale
            factors[d + j, a] = (plus + minus - 2.0 * y0 + 2.0 * dy0) * sym_scale
        factors[2 * d, a] = dy0 * res_scale
    last = -1.0 if wc0 < 0.0 else 1.0
    cov_out = np.empty((p, p))
    for a in range(p):
        for b in range(a, p):
            acc = 0.0
            for i in range(2 * d):
                acc += factors[i, a] * factors[i, b]
            acc += last * factors[2 * d, a] * factors[2 * d, b]
            cov_out[a, b] = acc
            cov_out[b, a] = acc
    cross = np.empty((d, p))
    slope = np.empty((p, d))
    for i in range(d):
        for a in range(p):
            acc = 0.0
            acc_inv = 0.0
            for j in range(d):
                acc += low[i, j] * factors[j, a]
                acc_inv += inv[j, i] * factors[j, a]
            cross[i, a] = s[i] * acc
            slope[a, i] = (1.0 / s[i]) * acc_inv
    return mean_out, cov_out, cross, slope, factors


@_jit
def backward_rooted(  # pragma: no cover - jitted
    factors: np.ndarray,
    slope: np.ndarray,
    mean_in: np.ndarray,
    mean_out: np.ndarray,
    ends: np.ndarray,
    canonical: bool,
    vec: np.ndarray,
    mat: np.ndarray,
) -> tuple[bool, np.ndarray, np.ndarray]:
    """Square-root path of :func:`rxspike.approx.conditioning.backward_messages` for
    all-positive factor signs and a numerically PD ``mat``: the backward precision ``W_b``
    (``canonical``, ``vec = xi_b``) or covariance ``V_b`` (``vec = m_b``).

    ``G^T G = W_b`` (``T^T`` or ``T^-1`` from the scaled Cholesky ``T T^T`` of ``mat``); per
    input k (coordinates ``ends[k-1]:ends[k]``), ``R_k`` from modified Gram-Schmidt of
    ``[I; F_k G^T]``, ``K_k = R_k^-T G``, ``W_k = (K_k A_k)^T (K_k A_k)``,
    ``xi_k = (K_k A_k)^T R_k^-T G (m_b - b_k)``. Factor row ``i < d`` belongs to the input of
    coordinate ``i``, rows ``i >= d`` to the residual (the owners of both methods). Returns
    ``(ok, xi (d,), W (d, d))`` with the ``W_k`` on the diagonal blocks of ``W`` (zero
    elsewhere); ``ok`` is False if ``mat`` is singular (then the numpy path handles it).
    """
    p = mean_out.shape[0]
    d = mean_in.shape[0]
    r = factors.shape[0]
    xi = np.zeros(d)
    w_full = np.zeros((d, d))
    ok, s, low, inv, _ = sigma_points(np.zeros(p), mat.copy(), 1.0)  # one specialisation
    if not ok:
        return False, xi, w_full
    g = np.empty((p, p))
    t_inv = np.empty((p, p))
    for i in range(p):
        for j in range(p):
            t_inv[i, j] = inv[i, j] * (1.0 / s[j])
    for i in range(p):
        for j in range(p):
            g[i, j] = low[j, i] * s[j] if canonical else t_inv[i, j]
    g_target = np.zeros(p)
    for i in range(p):
        for j in range(p):
            g_target[i] += t_inv[i, j] * vec[j]
    q = np.zeros((p + r, p))
    rr = np.zeros((p, p))
    r_it = np.zeros((p, p))
    unit = np.empty(p + r)
    start = 0
    for k in range(ends.shape[0]):
        stop = ends[k]
        # stack [I; H_k], H_k = F_k G^T over the factor rows not owned by input k
        q[:] = 0.0
        for a in range(p):
            q[a, a] = 1.0
        for i in range(r):
            if i < start or i >= stop:  # rows owned by input k are left out of Q_k
                for a in range(p):
                    acc = 0.0
                    for b in range(p):
                        acc += factors[i, b] * g[a, b]
                    q[p + i, a] = acc
        rr[:] = 0.0
        for j in range(p):  # modified Gram-Schmidt over the p columns
            norm = 0.0
            for i in range(p + r):
                norm += q[i, j] * q[i, j]
            norm = math.sqrt(norm)
            rr[j, j] = norm
            scale = norm if norm > 0.0 else 1.0
            for i in range(p + r):
                unit[i] = q[i, j] / scale
            for col in range(j + 1, p):
                proj = 0.0
                for i in range(p + r):
                    proj += unit[i] * q[i, col]
                rr[j, col] = proj
                for i in range(p + r):
                    q[i, col] -= unit[i] * proj
        r_it[:] = 0.0  # R^-T: forward substitution on the lower-triangular R^T
        if p == 2:
            r_it[0, 0] = 1.0 / rr[0, 0]
            r_it[1, 0] = -rr[0, 1] / (rr[0, 0] * rr[1, 1])
            r_it[1, 1] = 1.0 / rr[1, 1]
        else:
            for i in range(p):
                r_it[i, i] = 1.0 / rr[i, i]
                for j in range(i):
                    acc = 0.0
                    for m in range(j, i):
                        acc += rr[m, i] * r_it[m, j]
                    r_it[i, j] = -acc / rr[i, i]
        k_mat = np.zeros((p, p))
        for a in range(p):
            for b in range(p):
                for m in range(a + 1):  # R^-T is lower triangular
                    k_mat[a, b] += r_it[a, m] * g[m, b]
        target = g_target.copy()
        for a in range(p):
            offset = mean_out[a]  # b_k = m_y - A_k m_k
            for j in range(start, stop):
                offset -= slope[a, j] * mean_in[j]
            for b in range(p):
                target[b] -= g[b, a] * offset
        t_vec = np.zeros(p)
        for a in range(p):
            for m in range(a + 1):
                t_vec[a] += r_it[a, m] * target[m]
        ka = np.zeros((p, stop - start))  # K_k A_k
        for a in range(p):
            for j in range(start, stop):
                for b in range(p):
                    ka[a, j - start] += k_mat[a, b] * slope[b, j]
        for i in range(start, stop):
            acc = 0.0
            for a in range(p):
                acc += ka[a, i - start] * t_vec[a]
            xi[i] = acc
            for j in range(start, i + 1):
                acc = 0.0
                for a in range(p):
                    acc += ka[a, i - start] * ka[a, j - start]
                w_full[i, j] = acc
                w_full[j, i] = acc
        start = stop
    return True, xi, w_full
