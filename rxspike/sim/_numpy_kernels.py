"""Pure-numpy kernels of the event-driven simulator (always available; reference for numba).

All voltages and currents are normalised (threshold 1, reset 0); times in seconds.
"""

from __future__ import annotations

import numpy as np

__all__ = ["constant_trains", "first_crossing", "network_post"]

_ROW_CHUNK_ELEMENTS = 1 << 22  # padded (rows x spikes) elements processed at once


def periodic(
    j: np.ndarray, v0: np.ndarray, tau_rc: float, tau_ref: float, t_end: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """First spike time, period and spike count in ``[0, t_end)`` of constant-current neurons.

    ``t1 = tau_rc log1p((1 - v0) / (j - 1))``, ``T = tau_ref + tau_rc log1p(1 / (j - 1))`` for
    ``j > 1``; silent neurons get ``t1 = T = inf`` and count 0.
    """
    on = j > 1.0
    jm1 = np.where(on, j - 1.0, 1.0)
    t1 = np.where(on, tau_rc * np.log1p((1.0 - v0) / jm1), np.inf)
    period = np.where(on, tau_ref + tau_rc * np.log1p(1.0 / jm1), np.inf)
    fire = t1 < t_end
    safe_t1 = np.where(fire, t1, 0.0)
    safe_p = np.where(fire, period, 1.0)
    n = np.where(fire, np.ceil((t_end - safe_t1) / safe_p), 0.0).astype(np.int64)
    # exact fix-up of floating-point rounding: n = #{k >= 0 : t1 + k T < t_end}
    n = np.where(fire & (safe_t1 + (n - 1) * safe_p >= t_end), n - 1, n)
    n = np.where(fire & (safe_t1 + n * safe_p < t_end), n + 1, n)
    return t1, period, n


def constant_trains(
    j: np.ndarray,
    v0: np.ndarray,
    tau_rc: float,
    tau_ref: float,
    t_end: float,
    t0: float,
    tau_s: float,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """All spikes in ``[0, t_end)`` of independent neurons under constant normalised currents.

    Returns ``(times, counts, activity)``: flat spike times sorted by (row, time), counts per
    row, and the mean over ``[t0, t_end]`` of the spike train filtered by
    ``exp(-t/tau_s)/tau_s`` (Hz; ``tau_s = 0``: window count / window length).
    """
    t1, period, n = periodic(j, v0, tau_rc, tau_ref, t_end)
    rows = j.shape[0]
    times_parts, act = [], np.zeros(rows)
    kmax = int(n.max(initial=0))
    step = max(1, _ROW_CHUNK_ELEMENTS // max(kmax, 1))
    w = t_end - t0
    for lo in range(0, rows, step):
        sl = slice(lo, min(rows, lo + step))
        k = np.arange(kmax)
        mask = k < n[sl, None]
        first = np.where(mask, t1[sl, None], 0.0)
        t = np.where(mask, first + k * np.where(mask, period[sl, None], 0.0), t_end)
        times_parts.append(t[mask])
        if tau_s == 0:
            c = (t >= t0) & mask
        else:
            c = np.exp(-np.maximum(t0 - t, 0.0) / tau_s) - np.exp(-(t_end - t) / tau_s)
        act[sl] = np.sum(c, axis=1) / w
    times = np.concatenate(times_parts) if times_parts else np.zeros(0)
    return times, n, act


def first_crossing(
    v: np.ndarray,
    beta: np.ndarray,
    c: np.ndarray,
    dt: np.ndarray,
    tau_s: float,
    tau_rc: float,
    tol: float,
) -> np.ndarray:
    """First ``tau`` in ``(0, dt]`` with ``V(tau) = beta + c e^{-tau/tau_s} + d e^{-tau/tau_rc}``
    reaching 1 (``d = v - beta - c``, ``V(0) = v < 1``); ``inf`` where there is none.

    ``V`` has at most one extremum; checking the end point and the extremum gives a bracket on
    which ``V`` is monotone, refined by safeguarded Newton to ``tol`` seconds.
    """
    out = np.full(v.shape, np.inf)
    d = v - beta - c
    e_s, e_rc = np.exp(-dt / tau_s), np.exp(-dt / tau_rc)
    bound = beta + np.maximum(c, c * e_s) + np.maximum(d, d * e_rc)
    idx = np.flatnonzero((bound >= 1.0) & (dt > 0))
    if idx.size == 0:
        return out
    v, beta, c, d, dt = v[idx], beta[idx], c[idx], d[idx], dt[idx]
    e_s, e_rc = e_s[idx], e_rc[idx]
    v_end = beta + c * e_s + d * e_rc
    g0 = -(c / tau_s + d / tau_rc)
    g1 = -(c * e_s / tau_s + d * e_rc / tau_rc)
    interior = g0 * g1 < 0
    ratio = np.where(interior, -(d * tau_s) / np.where(interior, c * tau_rc, 1.0), 1.0)
    t_ext = np.where(interior, np.log(np.abs(ratio)) / (1.0 / tau_rc - 1.0 / tau_s), 0.0)
    t_ext = np.clip(t_ext, 0.0, dt)
    v_ext = beta + c * np.exp(-t_ext / tau_s) + d * np.exp(-t_ext / tau_rc)
    is_max = interior & (g0 > 0)
    is_min = interior & (g0 < 0)
    lo = np.where(is_min & (v_end >= 1.0), t_ext, 0.0)
    hi = np.where(is_max, t_ext, dt)
    hit = (v_end >= 1.0) | (is_max & (v_ext >= 1.0))
    lo, hi = lo[hit], hi[hit]
    beta, c, d = beta[hit], c[hit], d[hit]
    x = hi.copy()
    for _ in range(100):
        es, erc = np.exp(-x / tau_s), np.exp(-x / tau_rc)
        f = beta + c * es + d * erc - 1.0
        fp = -(c * es / tau_s + d * erc / tau_rc)
        lo = np.where(f < 0, x, lo)
        hi = np.where(f >= 0, x, hi)
        with np.errstate(divide="ignore", invalid="ignore"):
            xn = x - f / fp
        bad = ~((xn > lo) & (xn < hi)) | ~np.isfinite(xn)
        xn = np.where(bad, 0.5 * (lo + hi), xn)
        done = (np.abs(xn - x) <= tol) | (hi - lo <= tol)
        x = xn
        if np.all(done):
            break
    out[idx[hit]] = x
    return out


def network_post(
    ev_t: list[np.ndarray],
    drive: list[np.ndarray],
    beta: np.ndarray,
    v0: np.ndarray,
    tau_rc: float,
    tau_ref: float,
    tau_s: float,
    t_end: float,
    tol: float,
) -> tuple[np.ndarray, np.ndarray]:
    """Post-population spikes driven by a decaying synaptic drive that jumps at input events.

    Args:
        ev_t: per batch element, the input event times (sorted), shape ``(K_b,)``.
        drive: per batch element, post drive right after each event, shape ``(K_b, n)``
            (normalised current; it decays as ``exp(-t / tau_s)`` between events).
        beta: constant normalised post current, shape ``(n,)``; v0: ``(b, n)`` start voltages.

    Returns ``(times, counts)``: flat spike times sorted by (batch, neuron, time); ``(b, n)``.
    Interval by interval, vectorised over batch and neurons.
    """
    nb, n = v0.shape
    kmax = max((t.size for t in ev_t), default=0)
    starts = np.full((nb, kmax + 1), t_end)
    ends = np.full((nb, kmax + 1), t_end)
    for b, t in enumerate(ev_t):
        starts[b, 0] = 0.0
        starts[b, 1 : t.size + 1] = t
        ends[b, : t.size] = t
    v = v0.astype(float).copy()
    ref = np.zeros((nb, n))  # end of the refractory period
    beta2 = np.broadcast_to(beta, (nb, n))
    spk_b, spk_i, spk_t = [], [], []
    for k in range(kmax + 1):
        ta, tb = starts[:, k : k + 1], ends[:, k : k + 1]
        u = np.zeros((nb, n))
        for b, dr in enumerate(drive):
            if 0 < k <= dr.shape[0]:
                u[b] = dr[k - 1]
        active = np.broadcast_to(tb > ta, (nb, n)) & (ref < tb)
        while np.any(active):
            bi, ii = np.nonzero(active)
            start = np.maximum(ta[bi, 0], ref[bi, ii])
            late = start > ta[bi, 0]
            uu = u[bi, ii] * np.exp(-(start - ta[bi, 0]) / tau_s)
            vv = np.where(late, 0.0, v[bi, ii])
            dt = tb[bi, 0] - start
            cc = uu * tau_s / (tau_s - tau_rc)
            bb = beta2[bi, ii]
            tau = first_crossing(vv, bb, cc, dt, tau_s, tau_rc, tol)
            fired = np.isfinite(tau)
            quiet = ~fired
            dq = dt[quiet]
            v[bi[quiet], ii[quiet]] = (
                bb[quiet]
                + cc[quiet] * np.exp(-dq / tau_s)
                + (vv[quiet] - bb[quiet] - cc[quiet]) * np.exp(-dq / tau_rc)
            )
            fb, fi = bi[fired], ii[fired]
            ts = start[fired] + tau[fired]
            spk_b.append(fb)
            spk_i.append(fi)
            spk_t.append(ts)
            v[fb, fi] = 0.0
            ref[fb, fi] = ts + tau_ref
            # a neuron can fire again in this interval once its refractory period is over
            active = np.zeros((nb, n), dtype=bool)
            still = ts + tau_ref < tb[fb, 0]
            active[fb[still], fi[still]] = True
    sb = np.concatenate(spk_b) if spk_b else np.zeros(0, dtype=np.int64)
    si = np.concatenate(spk_i) if spk_i else np.zeros(0, dtype=np.int64)
    st = np.concatenate(spk_t) if spk_t else np.zeros(0)
    keep = st < t_end
    sb, si, st = sb[keep], si[keep], st[keep]
    order = np.lexsort((st, si, sb))
    counts = np.bincount(sb * n + si, minlength=nb * n).reshape(nb, n)
    return st[order], counts
