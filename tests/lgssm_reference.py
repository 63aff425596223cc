"""Extended-precision Kalman filter and RTS smoother: the oracle of test_smoother_precision.py.

``longdouble`` (80-bit x87 on x86-64: 64-bit mantissa, eps 1.1e-19) with a hand-written
Gauss-Jordan inverse, since numpy.linalg has no extended-precision routines. Checked against an
mpmath (40-digit) implementation of the same recursions on short chains. Model:
``x_t ~ N(A x_{t-1}, Q)``, ``y_t ~ N(C x_t, R)``, ``x_0 ~ N(m0, V0)``; ``ys[t]`` is ``None`` for a
missing observation; results are the filtered and smoothed ``(mean, cov)`` of ``x_1..x_N``.
"""

from __future__ import annotations

from typing import Any

import mpmath
import numpy as np

LD = np.longdouble


def _inv(a: np.ndarray) -> np.ndarray:
    """Gauss-Jordan inverse with partial pivoting, in the dtype of ``a``."""
    n = a.shape[0]
    aug = np.concatenate([a.copy(), np.eye(n, dtype=a.dtype)], axis=1)
    for k in range(n):
        p = k + int(np.argmax(np.abs(aug[k:, k])))
        if p != k:
            aug[[k, p]] = aug[[p, k]]
        aug[k] = aug[k] / aug[k, k]
        col = aug[:, k].copy()
        col[k] = 0
        aug -= np.outer(col, aug[k])
    return aug[:, n:]


def _sym(a: Any) -> Any:
    return (a + a.T) / 2


def kalman_rts(
    A: np.ndarray,
    Q: np.ndarray,
    C: np.ndarray,
    R: np.ndarray,
    m0: np.ndarray,
    V0: np.ndarray,
    ys: list[np.ndarray | None],
    *,
    dtype: Any = LD,
) -> tuple[list[tuple[np.ndarray, np.ndarray]], list[tuple[np.ndarray, np.ndarray]]]:
    """Filtered and smoothed ``[(mean (d,), cov (d, d))]`` for ``t = 1..N`` (see module)."""
    A, Q, C, R = (np.asarray(x, dtype=dtype) for x in (A, Q, C, R))
    m, V = np.asarray(m0, dtype=dtype), np.asarray(V0, dtype=dtype)
    pred, filt = [], []
    for y in ys:
        mp, Vp = A @ m, _sym(A @ V @ A.T + Q)
        pred.append((mp, Vp))
        if y is None:
            m, V = mp, Vp
        else:
            S = C @ Vp @ C.T + R
            K = Vp @ C.T @ _inv(S)
            m = mp + K @ (np.asarray(y, dtype=dtype) - C @ mp)
            IKC = np.eye(len(m), dtype=dtype) - K @ C
            V = _sym(IKC @ Vp @ IKC.T + K @ R @ K.T)
        filt.append((m, V))
    smoothed = [filt[-1]]
    for t in range(len(ys) - 2, -1, -1):
        mf, Vf = filt[t]
        mp, Vp = pred[t + 1]
        G = Vf @ A.T @ _inv(Vp)
        ms, Vs = smoothed[0]
        smoothed.insert(0, (mf + G @ (ms - mp), _sym(Vf + G @ (Vs - Vp) @ G.T)))
    return filt, smoothed


def kalman_rts_mpmath(
    A: np.ndarray, Q: np.ndarray, C: np.ndarray, R: np.ndarray,
    m0: np.ndarray, V0: np.ndarray, ys: list[np.ndarray | None], dps: int = 40,
) -> tuple[list[tuple[np.ndarray, np.ndarray]], list[tuple[np.ndarray, np.ndarray]]]:
    """The same recursions in mpmath (``dps`` digits); results converted to float arrays."""
    with mpmath.workdps(dps):
        M = mpmath.matrix
        A_, Q_, C_, R_ = (M(np.asarray(x, dtype=float).tolist()) for x in (A, Q, C, R))
        m, V = M(np.asarray(m0, dtype=float).tolist()), M(np.asarray(V0, dtype=float).tolist())
        d = len(m0)
        pred, filt = [], []
        for y in ys:
            mp, Vp = A_ * m, A_ * V * A_.T + Q_
            pred.append((mp, Vp))
            if y is None:
                m, V = mp, Vp
            else:
                K = Vp * C_.T * (C_ * Vp * C_.T + R_) ** -1
                m = mp + K * (M(np.asarray(y, dtype=float).tolist()) - C_ * mp)
                V = (mpmath.eye(d) - K * C_) * Vp
            filt.append((m, V))
        smoothed = [filt[-1]]
        for t in range(len(ys) - 2, -1, -1):
            mf, Vf = filt[t]
            mp, Vp = pred[t + 1]
            G = Vf * A_.T * Vp**-1
            ms, Vs = smoothed[0]
            smoothed.insert(0, (mf + G * (ms - mp), Vf + G * (Vs - Vp) * G.T))

        def conv(pairs: list) -> list[tuple[np.ndarray, np.ndarray]]:
            return [
                (np.array(m.tolist(), dtype=float).reshape(-1), np.array(V.tolist(), dtype=float))
                for m, V in pairs
            ]

        return conv(filt), conv(smoothed)
