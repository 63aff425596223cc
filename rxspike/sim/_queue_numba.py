"""numba event loop of the queue implementation (same algorithm as ``queue._run_numpy``).

Imported only when numba is installed; compiled on first call and cached on disk
(:mod:`rxspike._jit`). Two array heaps: an indexed binary heap over all neurons keyed by
``(predicted crossing, neuron)`` whose keys are updated in place (sift up/down; no stale
entries), and a binary heap of in-flight delayed deliveries keyed by ``(time, sequence)``.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np

from rxspike._jit import jit

if TYPE_CHECKING:
    from rxspike.sim.network import _RunView as _Net

__all__ = ["run"]

_MAX_ITER = 200


@jit
def _crossing(v0, beta, c, h, tau_s, tau_rc, tol, guess):  # pragma: no cover - jitted
    """Scalar version of ``_queue_numpy.crossing``: ``tau`` in ``(0, h]`` or ``inf``."""
    inf = math.inf
    if c == 0.0:
        if beta <= 1.0:
            return inf
        tau = tau_rc * math.log1p((1.0 - v0) / (beta - 1.0))
        return tau if tau <= h else inf
    if h <= 0.0:
        return inf
    d = v0 - beta - c
    e_s = math.exp(-h / tau_s)
    e_rc = math.exp(-h / tau_rc)
    if beta + max(c, c * e_s) + max(d, d * e_rc) < 1.0:
        return inf
    v_end = beta + c * e_s + d * e_rc
    r = -(d * tau_s) / (c * tau_rc)
    t_e = math.log(r) / (1.0 / tau_rc - 1.0 / tau_s) if r > 0.0 else -1.0
    interior = t_e > 0.0 and t_e < h
    is_max = interior and c * (1.0 / tau_s - 1.0 / tau_rc) < 0.0
    is_min = interior and not is_max
    t_ec = t_e if interior else 0.0
    v_ext = beta + c * math.exp(-t_ec / tau_s) + d * math.exp(-t_ec / tau_rc)
    if not (v_end >= 1.0 or (is_max and v_ext >= 1.0)):
        return inf
    lo = t_ec if is_min else 0.0
    hi = t_ec if is_max else h
    f_lo = (v_ext if is_min else v0) - 1.0
    f_hi = (v_ext if is_max else v_end) - 1.0
    x = lo - f_lo * (hi - lo) / (f_hi - f_lo)
    if guess > lo and guess < hi:
        x = guess
    fallback = 0
    for _ in range(_MAX_ITER):
        es = math.exp(-x / tau_s)
        erc = math.exp(-x / tau_rc)
        f = beta + c * es + d * erc - 1.0
        fp = -(c * es / tau_s + d * erc / tau_rc)
        if f == 0.0:
            return x
        if f < 0.0:
            lo, f_lo = x, f
        else:
            hi, f_hi = x, f
        newton = x - f / fp if fp != 0.0 else math.nan
        regula = lo - f_lo * (hi - lo) / (f_hi - f_lo)
        ok_n = newton > lo and newton < hi
        if abs(newton - x) <= tol:
            return newton if ok_n else x
        if ok_n:
            fallback = 0
            xn = newton
        else:
            fallback += 1
            if regula >= lo and regula <= hi and fallback % 3 != 0:
                xn = regula
            else:
                xn = 0.5 * (lo + hi)
        if hi - lo <= tol:
            return xn
        x = xn
    return x


@jit
def _predict(tj, v, u, ref, beta, tau_rc, tau_s, t_end, tol, previous):  # pragma: no cover
    """Absolute next crossing time of one neuron without further input (``inf``: none)."""
    if ref > tj:
        start = ref
        u0 = u * math.exp(-(ref - tj) / tau_s)
        v0 = 0.0
    else:
        start = tj
        u0 = u
        v0 = v
    h = t_end - start
    if h <= 0.0:
        return math.inf
    if v0 >= 1.0:
        return start
    c = u0 * (tau_s / (tau_s - tau_rc))
    return start + _crossing(v0, beta, c, h, tau_s, tau_rc, tol, previous - start)


@jit
def _less(key, a, b):  # pragma: no cover - jitted
    return key[a] < key[b] or (key[a] == key[b] and a < b)


@jit
def _sift(heap, pos, key, i, n):  # pragma: no cover - jitted
    """Restore the heap order around slot ``i`` after its key changed (the rest a valid heap)."""
    g = heap[i]
    while i > 0:
        parent = (i - 1) >> 1
        if not _less(key, g, heap[parent]):
            break
        heap[i] = heap[parent]
        pos[heap[i]] = i
        i = parent
    while True:
        child = 2 * i + 1
        if child >= n:
            break
        if child + 1 < n and _less(key, heap[child + 1], heap[child]):
            child += 1
        if not _less(key, heap[child], g):
            break
        heap[i] = heap[child]
        pos[heap[i]] = i
        i = child
    heap[i] = g
    pos[g] = i


@jit
def _loop(
    pop_off,
    beta,
    v0,
    tau_rc,
    tau_ref,
    tau_s,
    c_pre,
    c_post,
    c_delay,
    c_rank,
    c_aoff,
    c_koff,
    out_off,
    out_conn,
    a_flat,
    k_flat,
    t_end,
    tol,
    max_events,
):  # pragma: no cover - jitted
    """Event loop. ``a_flat`` holds per connection the kick rows (dense ``(W/tau_s)^T`` or
    ``D/tau_s``) from ``c_aoff``; ``k_flat`` the low-rank ``K`` from ``c_koff`` (``c_rank``
    0: dense). Returns ``(spike neurons, spike times, [spikes, deliveries, updates], status)``,
    status 1 when ``max_events`` was exceeded."""
    n_pop = pop_off.size - 1
    n = pop_off[n_pop]
    pop_of = np.empty(n, dtype=np.int64)
    for p in range(n_pop):
        pop_of[pop_off[p] : pop_off[p + 1]] = p
    tj = np.zeros(n)
    v = v0.copy()
    u = np.zeros(n)
    ref = np.zeros(n)
    pred = np.empty(n)
    for g in range(n):
        p = pop_of[g]
        pred[g] = _predict(0.0, v[g], 0.0, 0.0, beta[g], tau_rc[p], tau_s[p], t_end, tol, -1.0)
    heap = np.argsort(pred, kind="mergesort")  # sorted by (key, neuron): a valid heap
    pos = np.empty(n, dtype=np.int64)
    for i in range(n):
        pos[heap[i]] = i
    cap = 64
    d_time = np.empty(cap)
    d_seq = np.empty(cap, dtype=np.int64)
    d_conn = np.empty(cap, dtype=np.int64)
    d_src = np.empty(cap, dtype=np.int64)
    d_size = 0
    seq = 0
    out_cap = 1024
    out_g = np.empty(out_cap, dtype=np.int64)
    out_t = np.empty(out_cap)
    n_spk = 0
    n_del = 0
    n_upd = n
    status = 0
    kick = np.empty(n)
    while True:
        tn = pred[heap[0]] if n > 0 else math.inf
        td = d_time[0] if d_size > 0 else math.inf
        if tn <= td:
            if tn >= t_end:
                break
            t = tn
            g = heap[0]
            p = pop_of[g]
            if n_spk == out_cap:
                out_cap *= 2
                out_g = np.concatenate((out_g, np.empty(out_cap - n_spk, dtype=np.int64)))
                out_t = np.concatenate((out_t, np.empty(out_cap - n_spk)))
            out_g[n_spk] = g
            out_t[n_spk] = t
            n_spk += 1
            u[g] *= math.exp(-(t - tj[g]) / tau_s[p])
            tj[g] = t
            v[g] = 0.0
            ref[g] = t + tau_ref[p]
            n_now = 0
            self_fed = False
            for m in range(out_off[p], out_off[p + 1]):
                c = out_conn[m]
                if c_delay[c] == 0.0:
                    n_now += 1
                    if c_post[c] == p:
                        self_fed = True
                else:
                    if d_size == cap:
                        cap *= 2
                        d_time = np.concatenate((d_time, np.empty(cap - d_size)))
                        d_seq = np.concatenate((d_seq, np.empty(cap - d_size, dtype=np.int64)))
                        d_conn = np.concatenate((d_conn, np.empty(cap - d_size, dtype=np.int64)))
                        d_src = np.concatenate((d_src, np.empty(cap - d_size, dtype=np.int64)))
                    # push (t + delay, seq)
                    i = d_size
                    d_size += 1
                    ta = t + c_delay[c]
                    while i > 0:
                        parent = (i - 1) >> 1
                        if d_time[parent] < ta or (d_time[parent] == ta and d_seq[parent] < seq):
                            break
                        d_time[i] = d_time[parent]
                        d_seq[i] = d_seq[parent]
                        d_conn[i] = d_conn[parent]
                        d_src[i] = d_src[parent]
                        i = parent
                    d_time[i] = ta
                    d_seq[i] = seq
                    d_conn[i] = c
                    d_src[i] = g - pop_off[c_pre[c]]
                    seq += 1
            pending = np.empty(n_now, dtype=np.int64)
            k = 0
            for m in range(out_off[p], out_off[p + 1]):
                c = out_conn[m]
                if c_delay[c] == 0.0:
                    pending[k] = c
                    k += 1
            if not self_fed:
                pred[g] = _predict(
                    tj[g], v[g], u[g], ref[g], beta[g], tau_rc[p], tau_s[p], t_end, tol, -1.0
                )
                n_upd += 1
                _sift(heap, pos, pred, pos[g], n)
            src = g - pop_off[p]
        else:
            if td >= t_end:
                break
            t = td
            pending = np.empty(1, dtype=np.int64)
            pending[0] = d_conn[0]
            src = d_src[0]
            # pop the delivery heap
            d_size -= 1
            lt, ls, lc, lsr = d_time[d_size], d_seq[d_size], d_conn[d_size], d_src[d_size]
            i = 0
            while True:
                child = 2 * i + 1
                if child >= d_size:
                    break
                if child + 1 < d_size and (
                    d_time[child + 1] < d_time[child]
                    or (d_time[child + 1] == d_time[child] and d_seq[child + 1] < d_seq[child])
                ):
                    child += 1
                if lt < d_time[child] or (lt == d_time[child] and ls < d_seq[child]):
                    break
                d_time[i] = d_time[child]
                d_seq[i] = d_seq[child]
                d_conn[i] = d_conn[child]
                d_src[i] = d_src[child]
                i = child
            if d_size > 0:
                d_time[i] = lt
                d_seq[i] = ls
                d_conn[i] = lc
                d_src[i] = lsr
        for k in range(pending.size):
            c = pending[k]
            q = c_post[c]
            lo, hi = pop_off[q], pop_off[q + 1]
            nq = hi - lo
            ts, trc = tau_s[q], tau_rc[q]
            rho = ts / (ts - trc)
            a0 = c_aoff[c]
            rank = c_rank[c]
            if rank == 0:
                for j in range(nq):
                    kick[j] = a_flat[a0 + src * nq + j]
            else:
                k0 = c_koff[c]
                for j in range(nq):
                    acc = 0.0
                    for r in range(rank):
                        acc += k_flat[k0 + j * rank + r] * a_flat[a0 + src * rank + r]
                    kick[j] = acc
            for j in range(nq):
                g2 = lo + j
                # advance to t (no spike in between)
                if ref[g2] >= t:
                    u[g2] *= math.exp(-(t - tj[g2]) / ts)
                    v[g2] = 0.0
                else:
                    if ref[g2] > tj[g2]:
                        s0 = ref[g2]
                        uu = u[g2] * math.exp(-(s0 - tj[g2]) / ts)
                        vv = 0.0
                    else:
                        s0 = tj[g2]
                        uu = u[g2]
                        vv = v[g2]
                    hh = t - s0
                    es = math.exp(-hh / ts)
                    cc = uu * rho
                    v[g2] = beta[g2] + cc * es + (vv - beta[g2] - cc) * math.exp(-hh / trc)
                    u[g2] = uu * es
                tj[g2] = t
                u[g2] += kick[j]
                prev = pred[g2] if pred[g2] < math.inf else -1.0
                pred[g2] = _predict(t, v[g2], u[g2], ref[g2], beta[g2], trc, ts, t_end, tol, prev)
                _sift(heap, pos, pred, pos[g2], n)
            n_del += 1
            n_upd += nq
        if n_spk + n_del > max_events:
            status = 1
            break
    counters = np.array([n_spk, n_del, n_upd], dtype=np.int64)
    return out_g[:n_spk].copy(), out_t[:n_spk].copy(), counters, status


def run(
    net: _Net, v0: list[np.ndarray], t_end: float, tol: float, max_events: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Flatten the network, run :func:`_loop`, raise SimulationError on a runaway."""
    from rxspike.errors import SimulationError
    from rxspike.sim.queue import kick_matrix

    n_c = len(net.conns)
    beta = np.concatenate([pop.bias for pop in net.pops])
    c_rank = np.zeros(n_c, dtype=np.int64)
    c_aoff = np.zeros(n_c, dtype=np.int64)
    c_koff = np.zeros(n_c, dtype=np.int64)
    a_parts, k_parts = [], []
    a_len = k_len = 0
    for c, con in enumerate(net.conns):
        a, k = kick_matrix(con)
        c_aoff[c] = a_len
        a_parts.append(a.ravel())
        a_len += a.size
        if k is not None:
            c_rank[c] = k.shape[1]
            c_koff[c] = k_len
            k_parts.append(k.ravel())
            k_len += k.size
    out_off = np.zeros(len(net.pops) + 1, dtype=np.int64)
    np.cumsum([len(o) for o in net.outgoing], out=out_off[1:])
    out_conn = np.array([c for o in net.outgoing for c in o], dtype=np.int64)
    gids, times, counters, status = _loop(
        net.offsets,
        beta,
        np.concatenate(v0),
        np.array([pop.tau_rc for pop in net.pops]),
        np.array([pop.tau_ref for pop in net.pops]),
        np.asarray(net.tau_s, dtype=np.float64),
        np.array(net.pre_of, dtype=np.int64),
        np.array(net.post_of, dtype=np.int64),
        np.array([con.delay for con in net.conns], dtype=np.float64),
        c_rank,
        c_aoff,
        c_koff,
        out_off,
        out_conn,
        np.concatenate(a_parts) if a_parts else np.zeros(0),
        np.concatenate(k_parts) if k_parts else np.zeros(0),
        float(t_end),
        float(tol),
        int(max_events),
    )
    if status:
        raise SimulationError(
            f"more than max_events = {max_events} spikes + deliveries "
            "(runaway recurrent excitation?)"
        )
    return gids, times, counters
