"""numba versions of the simulator kernels (same algorithms as ``_numpy_kernels``).

Imported only when numba is installed. Compiled lazily on first call and cached on disk
(:mod:`rxspike._jit`); compile time is reported by ``benchmarks/nef_sim.py``.
"""

from __future__ import annotations

import math

import numpy as np

from rxspike._jit import jit

__all__ = ["constant_trains", "network_post"]


@jit
def constant_trains(j, v0, tau_rc, tau_ref, t_end, t0, tau_s):  # pragma: no cover - jitted
    rows = j.shape[0]
    t1 = np.empty(rows)
    period = np.empty(rows)
    counts = np.zeros(rows, dtype=np.int64)
    total = 0
    for r in range(rows):
        if j[r] > 1.0:
            a = tau_rc * math.log1p((1.0 - v0[r]) / (j[r] - 1.0))
            p = tau_ref + tau_rc * math.log1p(1.0 / (j[r] - 1.0))
            t1[r] = a
            period[r] = p
            if a < t_end:
                n = math.ceil((t_end - a) / p)
                if a + (n - 1) * p >= t_end:
                    n -= 1
                if a + n * p < t_end:
                    n += 1
                counts[r] = n
                total += n
    times = np.empty(total)
    act = np.zeros(rows)
    w = t_end - t0
    pos = 0
    for r in range(rows):
        n = counts[r]
        if n == 0:
            continue
        a, p = t1[r], period[r]
        acc = 0.0
        if tau_s == 0.0:
            for k in range(n):
                t = a + k * p
                times[pos + k] = t
                if t >= t0:
                    acc += 1.0
        else:
            # walk backwards: g = exp(-(t_end - t)/tau_s) shrinks by exp(-p/tau_s) per spike
            q = math.exp(-p / tau_s)
            boost = math.expm1(w / tau_s)
            t = a + (n - 1) * p
            g = math.exp(-(t_end - t) / tau_s)
            for k in range(n - 1, -1, -1):
                t = a + k * p
                times[pos + k] = t
                if t >= t0:
                    acc += 1.0 - g
                else:
                    acc += g * boost
                g *= q
        act[r] = acc / w
        pos += n
    return times, counts, act


@jit
def _voltage(beta, c, d, x, tau_s, tau_rc):  # pragma: no cover - jitted
    return beta + c * math.exp(-x / tau_s) + d * math.exp(-x / tau_rc)


@jit
def _first_crossing(v, beta, c, dt, e_s, e_rc, tau_s, tau_rc, tol):  # pragma: no cover
    """First tau in (0, dt] with V(tau) >= 1, or -1.0 (see the numpy version)."""
    d = v - beta - c
    bound = beta + max(c, c * e_s) + max(d, d * e_rc)
    if bound < 1.0 or dt <= 0.0:
        return -1.0
    v_end = beta + c * e_s + d * e_rc
    g0 = -(c / tau_s + d / tau_rc)
    g1 = -(c * e_s / tau_s + d * e_rc / tau_rc)
    lo, hi = 0.0, dt
    if g0 * g1 < 0.0:
        t_ext = math.log(-(d * tau_s) / (c * tau_rc)) / (1.0 / tau_rc - 1.0 / tau_s)
        t_ext = min(max(t_ext, 0.0), dt)
        if g0 > 0.0:  # interior maximum
            if _voltage(beta, c, d, t_ext, tau_s, tau_rc) < 1.0:
                return -1.0
            hi = t_ext
        else:  # interior minimum
            if v_end < 1.0:
                return -1.0
            lo = t_ext
    elif v_end < 1.0:
        return -1.0
    x = hi
    for _ in range(100):
        es = math.exp(-x / tau_s)
        erc = math.exp(-x / tau_rc)
        f = beta + c * es + d * erc - 1.0
        fp = -(c * es / tau_s + d * erc / tau_rc)
        if f < 0.0:
            lo = x
        else:
            hi = x
        xn = x - f / fp if fp != 0.0 else 0.5 * (lo + hi)
        if not (xn > lo and xn < hi):
            xn = 0.5 * (lo + hi)
        if abs(xn - x) <= tol or hi - lo <= tol:
            return xn
        x = xn
    return x


@jit
def network_post(
    ev_t, ev_off, s, k_enc, beta, v0, tau_rc, tau_ref, tau_s, t_end, tol, cap
):  # pragma: no cover - jitted
    """Post spikes for all batch elements.

    ``ev_t`` flat event times with ``ev_off`` (b + 1) offsets; ``s`` flat decoded synaptic state
    right after each event, shape ``(total_events, k)``; ``k_enc`` ``(n, k)`` normalised drive
    encoders. Per batch: one pass over the events per post neuron, drive ``u = k_enc[i] . s``.
    Returns ``(times (b, n, cap), counts (b, n), overflow)``.
    """
    nb, n = v0.shape
    m = s.shape[1]
    out = np.empty((nb, n, cap))
    counts = np.zeros((nb, n), dtype=np.int64)
    rho = tau_s / (tau_s - tau_rc)
    overflow = False
    for b in range(nb):
        lo_e, hi_e = ev_off[b], ev_off[b + 1]
        ne = hi_e - lo_e
        # shared per-interval decay factors
        es_k = np.empty(ne + 1)
        erc_k = np.empty(ne + 1)
        for k in range(ne + 1):
            ta = 0.0 if k == 0 else ev_t[lo_e + k - 1]
            tb = t_end if k == ne else ev_t[lo_e + k]
            es_k[k] = math.exp(-(tb - ta) / tau_s)
            erc_k[k] = math.exp(-(tb - ta) / tau_rc)
        for i in range(n):
            v = v0[b, i]
            ref = 0.0
            for k in range(ne + 1):
                ta = 0.0 if k == 0 else ev_t[lo_e + k - 1]
                tb = t_end if k == ne else ev_t[lo_e + k]
                if tb <= ta or ref >= tb:
                    continue
                u = 0.0
                if k > 0:
                    for q in range(m):
                        u += k_enc[i, q] * s[lo_e + k - 1, q]
                start = ta
                e_s, e_rc = es_k[k], erc_k[k]
                while True:
                    if ref > start:
                        u *= math.exp(-(ref - start) / tau_s)
                        start = ref
                        v = 0.0
                        e_s = math.exp(-(tb - start) / tau_s)
                        e_rc = math.exp(-(tb - start) / tau_rc)
                    dt = tb - start
                    c = u * rho
                    tau = _first_crossing(v, beta[i], c, dt, e_s, e_rc, tau_s, tau_rc, tol)
                    if tau < 0.0:
                        v = beta[i] + c * e_s + (v - beta[i] - c) * e_rc
                        break
                    ts = start + tau
                    if ts < t_end:
                        nc = counts[b, i]
                        if nc < cap:
                            out[b, i, nc] = ts
                        else:
                            overflow = True
                        counts[b, i] = nc + 1
                    v = 0.0
                    ref = ts + tau_ref
                    if ref >= tb:
                        break
    return out, counts, overflow
