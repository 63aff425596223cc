"""numba versions of the simulator kernels (same algorithms as ``_numpy_kernels``).

Imported only when numba is installed. Compiled lazily on first call and cached on disk
(:mod:`rxspike._jit`); compile time is reported by ``benchmarks/nef_sim.py``.
"""

from __future__ import annotations

import math

import numpy as np

from rxspike._jit import jit

__all__ = ["constant_trains", "merge_sources", "network_post"]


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
    v_lo, v_hi = v, v_end
    if g0 * g1 < 0.0:
        t_ext = math.log(-(d * tau_s) / (c * tau_rc)) / (1.0 / tau_rc - 1.0 / tau_s)
        t_ext = min(max(t_ext, 0.0), dt)
        if g0 > 0.0:  # interior maximum
            v_hi = _voltage(beta, c, d, t_ext, tau_s, tau_rc)
            if v_hi < 1.0:
                return -1.0
            hi = t_ext
        else:  # interior minimum
            if v_end < 1.0:
                return -1.0
            lo = t_ext
            v_lo = _voltage(beta, c, d, t_ext, tau_s, tau_rc)
    elif v_end < 1.0:
        return -1.0
    # V is monotone on [lo, hi]: start Newton from the secant, nearly exact on short intervals
    x = hi
    if v_hi > v_lo:
        x = lo + (hi - lo) * (1.0 - v_lo) / (v_hi - v_lo)
        x = min(max(x, lo), hi)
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
        step = abs(xn - x)
        if step <= tol or hi - lo <= tol:
            return xn
        # Newton's next error is about |f'' / (2 f')| step^2: stop when that is below tol
        fpp = c * es / (tau_s * tau_s) + d * erc / (tau_rc * tau_rc)
        if fp != 0.0 and abs(fpp / fp) * step * step <= tol:
            return xn
        x = xn
    return x


@jit
def _locate(t_s, first, cell, i, t):  # pragma: no cover - jitted
    """Largest ``k >= i`` with ``t_s[k] <= t`` (``t_s`` sorted, ``t_s[i] <= t < t_s[-1]``),
    starting from the lookup table ``first`` of grid cells of width ``cell``."""
    c = min(int(t / cell), first.size - 1)
    k = max(i, first[c])
    n = t_s.size - 1
    while k + 1 < n and t_s[k + 1] <= t:
        k += 1
    return k


_BLOCK = 32  # intervals per bound block of the feed-forward kernel


@jit
def network_post(
    ev_t,
    ev_off,
    ev_idx,
    dec,
    es_all,
    erc_all,
    k_enc,
    beta,
    v0,
    tau_rc,
    tau_ref,
    tau_s,
    t_end,
    tol,
    cap,
    t0,
    tau_f,
):  # pragma: no cover - jitted
    """Post spikes of a feed-forward layer for all batch elements, skipping by bounds.

    ``ev_t`` flat input event times (sorted per batch element) with ``ev_off`` ``(b + 1,)``
    offsets; event ``e`` carries the decoded increment ``dec[ev_idx[e]]`` (a pre spike of
    neuron ``i`` carries ``d_i``: the synaptic state jumps by ``d_i / tau_s``); ``k_enc``
    ``(n, k)`` normalised drive encoders; ``beta`` ``(b, n)`` constant normalised currents;
    ``v0`` ``(b, n)`` start voltages. Post neuron ``j`` receives ``J_j = beta_j + k_j . s(t)``.
    ``es_all``, ``erc_all`` ``(total_events + b,)``: ``exp(-h / tau_s)`` and ``exp(-h / tau_rc)``
    of every interval length ``h`` (per batch element its ``K_b + 1`` intervals, the last one
    ending at ``t_end``; :func:`merge_sources` gives ``h``), computed vectorised by the caller.
    ``t0``, ``tau_f``: the read-out window ``[t0, t_end]`` and filter of the returned activity
    (as :func:`rxspike.sim.spikes.filtered_mean`).

    The decoded state ``s`` and its membrane-filtered version ``X`` (``tau_rc dX/dt = s - X``)
    are computed once per batch element at the event times; below threshold every neuron's
    voltage is then closed form, ``v(t) = beta + k . X(t) - C e^{-t/tau_rc}`` (``C`` fixed at the
    start or the last reset). Per block of ``_BLOCK`` intervals the bound ``J <= J_max`` gives
    the earliest time the voltage can reach 1; the intervals before it are skipped, the others
    are checked exactly (bracketed root search where the voltage can reach 1).

    Returns ``(times, counts (b, n), overflow, scanned, activity (b, n))``: the spike times
    flat, sorted by (batch, neuron, time) (valid unless ``overflow``: a neuron fired more than
    ``cap`` times); ``scanned`` counts the exact interval checks.
    """
    nb, n = v0.shape
    m = dec.shape[1]
    out = np.empty((nb, n, cap))
    counts = np.zeros((nb, n), dtype=np.int64)
    rho = tau_s / (tau_s - tau_rc)
    overflow = False
    scanned = 0
    xr = np.empty(m)
    sr = np.empty(m)
    g_hi = np.empty(m)
    g_lo = np.empty(m)
    # scratch for the longest batch element, reused by all
    kmax = 0
    for b in range(nb):
        kmax = max(kmax, ev_off[b + 1] - ev_off[b])
    t_all = np.empty(kmax + 2)
    s_s = np.zeros((kmax + 1, m))  # synaptic state at each interval start (after the jump)
    x_s = np.zeros((kmax + 1, m))  # membrane-filtered state at each interval start
    es = np.empty(kmax + 1)
    erc = np.empty(kmax + 1)
    y_s = np.empty(kmax + 2)  # e^{-t / tau_rc} at the interval starts and at t_end
    first_all = np.empty(kmax + 2, dtype=np.int64)
    nblk_max = (kmax + _BLOCK) // _BLOCK
    s_hi = np.empty((nblk_max, m))  # range of s per block (s moves monotonically toward 0
    s_lo = np.empty((nblk_max, m))  # inside an interval)
    for b in range(nb):
        lo_e = ev_off[b]
        ne = ev_off[b + 1] - lo_e
        ni = ne + 1  # intervals [0, t_0), [t_0, t_1), ..., [t_{K-1}, t_end)
        t_s = t_all[: ni + 1]
        lo_i = lo_e + b  # this batch element's first interval in es_all / erc_all
        t_s[0] = 0.0
        y_s[0] = 1.0
        for q in range(m):
            s_s[0, q] = 0.0
            x_s[0, q] = 0.0
            g_hi[q] = -np.inf
            g_lo[q] = np.inf
        # one pass: interval ends, decays, s and X at the interval starts, block ranges of s
        for i in range(ni):
            t_s[i + 1] = ev_t[lo_e + i] if i < ne else t_end
            e1 = es_all[lo_i + i]
            e2 = erc_all[lo_i + i]
            es[i] = e1
            erc[i] = e2
            y_s[i + 1] = y_s[i] * e2
            bk = i // _BLOCK
            fresh = i == bk * _BLOCK
            for q in range(m):
                sp = s_s[i, q]
                c = sp * e1
                if fresh:
                    s_hi[bk, q] = max(sp, c)
                    s_lo[bk, q] = min(sp, c)
                else:
                    s_hi[bk, q] = max(s_hi[bk, q], max(sp, c))
                    s_lo[bk, q] = min(s_lo[bk, q], min(sp, c))
                if i + 1 < ni:
                    x_s[i + 1, q] = x_s[i, q] * e2 + rho * (e1 - e2) * sp
                    s_s[i + 1, q] = c + dec[ev_idx[lo_e + i], q] / tau_s
        nblk = (ni + _BLOCK - 1) // _BLOCK
        for bk in range(nblk):
            for q in range(m):
                g_hi[q] = max(g_hi[q], s_hi[bk, q])
                g_lo[q] = min(g_lo[q], s_lo[bk, q])
        # lookup table: grid cell c of width t_end / ni -> last interval starting at or before
        # its left edge (the interval holding a time is then a step or two away)
        cell = t_end / ni
        first = first_all[: ni + 1]
        i = 0
        for c in range(ni + 1):
            edge = c * cell
            while i + 1 < ni and t_s[i + 1] <= edge:
                i += 1
            first[c] = i
        for j in range(n):
            bj = beta[b, j]
            jmax = bj
            for q in range(m):
                jmax += max(k_enc[j, q] * g_hi[q], k_enc[j, q] * g_lo[q])
            if jmax < 1.0:
                continue  # its current never reaches threshold: it never fires
            # from a reset, no crossing can come sooner than under the constant current jmax
            t_min = tau_rc * math.log1p(1.0 / (jmax - 1.0)) if jmax > 1.0 else t_end
            cp = bj - v0[b, j]  # v(t) = bj + k . X(t) - cp e^{-t/tau_rc}
            i = 0
            tested = -1
            part = False
            jump = True
            tr = 0.0
            ur = 0.0
            pe_s = 1.0
            pe_r = 1.0
            while i < ni:
                if jump and not part:  # the run's bound: jump to the earliest possible crossing
                    jump = False
                    v = bj - cp * y_s[i]
                    for q in range(m):
                        v += k_enc[j, q] * x_s[i, q]
                    if v < 1.0:
                        t_lb = t_s[i] + tau_rc * math.log((jmax - v) / (jmax - 1.0))
                        if t_lb >= t_end:
                            break
                        i = _locate(t_s, first, cell, i, t_lb)
                if part:  # the rest of interval i after a refractory period, from v = 0
                    tau = _first_crossing(
                        0.0, bj, ur * rho, t_s[i + 1] - tr, pe_s, pe_r, tau_s, tau_rc, tol
                    )
                    scanned += 1
                    part = False
                    if tau < 0.0:
                        i += 1
                        continue
                    ts = tr + tau
                else:
                    bk = i // _BLOCK
                    if bk != tested:
                        tested = bk
                        v = bj - cp * y_s[i]
                        jb = bj
                        for q in range(m):
                            v += k_enc[j, q] * x_s[i, q]
                            jb += max(k_enc[j, q] * s_hi[bk, q], k_enc[j, q] * s_lo[bk, q])
                        end = min(ni, (bk + 1) * _BLOCK)
                        if v < 1.0:
                            if jb < 1.0:
                                i = end
                                continue
                            # log1p(y) >= y / (1 + y): a cheaper, still valid lower bound
                            t_lb = t_s[i] + tau_rc * (1.0 - v) / (jb - v)
                            if t_lb >= t_s[end]:
                                i = end
                                continue
                            while i + 1 < end and t_s[i + 1] <= t_lb:
                                i += 1
                    v = bj - cp * y_s[i]
                    u = 0.0
                    for q in range(m):
                        v += k_enc[j, q] * x_s[i, q]
                        u += k_enc[j, q] * s_s[i, q]
                    if v >= 1.0:  # reached at the boundary (rounding)
                        tau = 0.0
                    else:
                        tau = _first_crossing(
                            v, bj, u * rho, t_s[i + 1] - t_s[i], es[i], erc[i], tau_s, tau_rc, tol
                        )
                        scanned += 1
                    if tau < 0.0:
                        i += 1
                        continue
                    ts = t_s[i] + tau
                if ts >= t_end:
                    break
                nc = counts[b, j]
                if nc < cap:
                    out[b, j, nc] = ts
                else:
                    overflow = True
                counts[b, j] = nc + 1
                tr = ts + tau_ref
                if tr >= t_end:
                    break
                i = _locate(t_s, first, cell, i, tr)
                h = tr - t_s[i]
                eh_s = math.exp(-h / tau_s)
                eh_r = math.exp(-h / tau_rc)
                kx = 0.0
                ur = 0.0
                for q in range(m):
                    xr[q] = x_s[i, q] * eh_r + rho * (eh_s - eh_r) * s_s[i, q]
                    sr[q] = s_s[i, q] * eh_s
                    kx += k_enc[j, q] * xr[q]
                    ur += k_enc[j, q] * sr[q]
                cp = (bj + kx) / (y_s[i] * eh_r)
                tested = -1
                t_lb = tr + t_min
                if t_lb >= t_end:
                    break
                i_lb = _locate(t_s, first, cell, i, t_lb)
                if i_lb > i:  # the rest of interval i cannot hold a crossing
                    i = i_lb
                else:
                    pe_s = es[i] / eh_s  # decay over the rest of the interval
                    pe_r = erc[i] / eh_r
                    part = True
    act = np.zeros((nb, n))
    if overflow:
        return np.empty(0), counts, overflow, scanned, act
    times = np.empty(counts.sum())
    pos = 0
    w_len = t_end - t0
    for b in range(nb):
        for j in range(n):
            acc = 0.0
            for c in range(counts[b, j]):
                t = out[b, j, c]
                times[pos + c] = t
                if tau_f == 0.0:
                    if t >= t0:
                        acc += 1.0
                else:
                    acc += math.exp(-max(t0 - t, 0.0) / tau_f) - math.exp(-(t_end - t) / tau_f)
            pos += counts[b, j]
            act[b, j] = acc / w_len
    return times, counts, overflow, scanned, act


@jit
def merge_sources(times, offsets, row0, n_pre, dec0, delay, nb, t_end):  # pragma: no cover
    """The pre spikes of every connection into one post population as events, sorted by
    (batch element, arrival time), stable in (connection, row, spike) order.

    ``times``/``offsets``: the pre spike trains in CSR layout (rows concatenated over the
    connections); connection ``c`` owns rows ``row0[c] + b * n_pre[c] + i`` (batch element
    ``b``, pre neuron ``i``), its spikes arrive ``delay[c]`` later and carry decoder row
    ``dec0[c] + i``. Arrivals at or after ``t_end`` are dropped. A counting sort by (batch
    element, time bin) with about one event per bin, then insertion sort inside each bin: O(K).

    Returns ``(ev_t (K,), ev_idx (K,), ev_off (nb + 1,), h (K + nb,))``: ``h`` the interval
    lengths per batch element (from 0 to its first event, ..., from its last event to ``t_end``).
    """
    nc = row0.size
    k_ub = 0  # spikes of the connections' rows: every arrival when no delay pushes one out
    for c in range(nc):
        k_ub += offsets[row0[c] + nb * n_pre[c]] - offsets[row0[c]]
    nbins = max(1, k_ub // max(nb, 1))
    cnt = np.zeros(nb * nbins + 1, dtype=np.int64)
    key = np.empty(k_ub, dtype=np.int64)
    raw_t = np.empty(k_ub)
    raw_i = np.empty(k_ub, dtype=np.int64)
    scale = nbins / t_end  # monotone in t: a bin never holds a later time than the next one
    k = 0
    for c in range(nc):
        npre = n_pre[c]
        dl = delay[c]
        for r in range(nb * npre):
            b = r // npre
            rr = row0[c] + r
            for e in range(offsets[rr], offsets[rr + 1]):
                t = times[e] + dl
                if t < t_end:
                    bn = min(max(int(t * scale), 0), nbins - 1)
                    key[k] = b * nbins + bn
                    cnt[key[k] + 1] += 1
                    raw_t[k] = t
                    raw_i[k] = dec0[c] + r - b * npre
                    k += 1
    for q in range(nb * nbins):
        cnt[q + 1] += cnt[q]
    fill = cnt[:-1].copy()
    ev_t = np.empty(k)
    ev_i = np.empty(k, dtype=np.int64)
    for e in range(k):
        a = fill[key[e]]
        ev_t[a] = raw_t[e]
        ev_i[a] = raw_i[e]
        fill[key[e]] = a + 1
    for q in range(nb * nbins):
        for a in range(cnt[q] + 1, cnt[q + 1]):
            t = ev_t[a]
            d = ev_i[a]
            c = a - 1
            while c >= cnt[q] and ev_t[c] > t:
                ev_t[c + 1] = ev_t[c]
                ev_i[c + 1] = ev_i[c]
                c -= 1
            ev_t[c + 1] = t
            ev_i[c + 1] = d
    ev_off = np.empty(nb + 1, dtype=np.int64)
    for b in range(nb + 1):
        ev_off[b] = cnt[b * nbins]
    h = np.empty(k + nb)
    for b in range(nb):
        prev = 0.0
        for e in range(ev_off[b], ev_off[b + 1]):
            h[e + b] = ev_t[e] - prev
            prev = ev_t[e]
        h[ev_off[b + 1] + b] = t_end - prev
    return ev_t, ev_i, ev_off, h
