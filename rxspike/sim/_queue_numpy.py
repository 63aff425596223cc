"""Vectorised numpy kernels of the event-queue simulator (reference for ``_queue_numba``).

One LIF population at a time. Per neuron the state is ``(t, v, u, ref)``: the time it was last
brought up to date, the normalised voltage and synaptic drive at that time, and the end of its
refractory period. Between events the drive decays as ``u e^{-t/tau_s}`` and the voltage is

    V(tau) = beta + c e^{-tau/tau_s} + d e^{-tau/tau_rc},   c = u tau_s/(tau_s - tau_rc),

``d = V(0) - beta - c``. All voltages and currents are normalised (threshold 1, reset 0).
"""

from __future__ import annotations

import numpy as np

__all__ = ["advance", "crossing", "predict"]

MAX_ITER = 200


def advance(
    tj: np.ndarray,
    v: np.ndarray,
    u: np.ndarray,
    ref: np.ndarray,
    t: float,
    beta: np.ndarray,
    tau_rc: float,
    tau_s: float,
) -> tuple[np.ndarray, np.ndarray]:
    """Voltage and drive at time ``t >= tj`` (no spike in between), shapes ``(n,)``.

    A neuron still refractory at ``t`` (``ref >= t``) is held at 0; one whose refractory period
    ended after ``tj`` restarts from 0 at ``ref``.
    """
    late = ref > tj
    start = np.where(late, np.minimum(ref, t), tj)
    u0 = np.where(late, u * np.exp(-(start - tj) / tau_s), u)
    v0 = np.where(late, 0.0, v)
    h = t - start
    e_s = np.exp(-h / tau_s)
    c = u0 * (tau_s / (tau_s - tau_rc))
    v_t = beta + c * e_s + (v0 - beta - c) * np.exp(-h / tau_rc)
    return np.where(ref >= t, 0.0, v_t), u0 * e_s


def crossing(
    v0: np.ndarray,
    beta: np.ndarray,
    c: np.ndarray,
    h: np.ndarray,
    tau_s: float,
    tau_rc: float,
    tol: float,
    guess: np.ndarray | None = None,
) -> np.ndarray:
    """First ``tau`` in ``(0, h]`` where ``V`` (``V(0) = v0 < 1``) reaches 1; ``inf`` if none.

    ``c == 0``: closed form ``tau_rc log1p((1 - v0)/(beta - 1))``. Otherwise ``V`` has at most
    one extremum, at ``t_e = ln(-d tau_s / (c tau_rc)) / (1/tau_rc - 1/tau_s)`` (a maximum iff
    ``c (1/tau_s - 1/tau_rc) < 0``; found from the coefficients, so it is not lost when the
    exponentials at a distant horizon underflow). The end point and the extremum give a bracket
    on which ``V`` is monotone and which always keeps the root. Newton steps; a step leaving the
    bracket is replaced by false position, every third fallback in a row by bisection. Stops
    when the Newton step at an iterate or the bracket is ``<= tol`` (s). Start: false position,
    or ``guess`` (``tau``, e.g. from the previous prediction) when it lies inside the bracket.
    """
    out = np.full(v0.shape, np.inf)
    pure = c == 0.0
    if np.any(pure):
        b, v = beta[pure], v0[pure]
        with np.errstate(divide="ignore", invalid="ignore"):
            tau = np.where(b > 1.0, tau_rc * np.log1p((1.0 - v) / (b - 1.0)), np.inf)
        out[pure] = np.where(tau <= h[pure], tau, np.inf)
    idx = np.flatnonzero(~pure & (h > 0))
    if idx.size == 0:
        return out
    v, b, cc, hh = v0[idx], beta[idx], c[idx], h[idx]
    d = v - b - cc
    e_s, e_rc = np.exp(-hh / tau_s), np.exp(-hh / tau_rc)
    bound = b + np.maximum(cc, cc * e_s) + np.maximum(d, d * e_rc)
    keep = bound >= 1.0
    idx, v, b, cc, hh, d, e_s, e_rc = (a[keep] for a in (idx, v, b, cc, hh, d, e_s, e_rc))
    v_end = b + cc * e_s + d * e_rc
    with np.errstate(divide="ignore", invalid="ignore"):
        r = -(d * tau_s) / (cc * tau_rc)
        t_e = np.where(r > 0, np.log(np.where(r > 0, r, 1.0)) / (1 / tau_rc - 1 / tau_s), -1.0)
    interior = (t_e > 0) & (t_e < hh)
    is_max = interior & (cc * (1 / tau_s - 1 / tau_rc) < 0)
    is_min = interior & ~is_max
    t_ec = np.where(interior, t_e, 0.0)
    v_ext = b + cc * np.exp(-t_ec / tau_s) + d * np.exp(-t_ec / tau_rc)
    hit = (v_end >= 1.0) | (is_max & (v_ext >= 1.0))
    lo = np.where(is_min, t_ec, 0.0)[hit]
    hi = np.where(is_max, t_ec, hh)[hit]
    f_lo = np.where(is_min, v_ext, v)[hit] - 1.0
    f_hi = np.where(is_max, v_ext, v_end)[hit] - 1.0
    idx, b, cc, d = idx[hit], b[hit], cc[hit], d[hit]
    x = lo - f_lo * (hi - lo) / (f_hi - f_lo)  # false position (f_lo < 0 <= f_hi)
    if guess is not None:
        g = guess[idx]
        inside = (g > lo) & (g < hi)
        x[inside] = g[inside]
    fallback = np.zeros(x.shape, dtype=np.int64)
    for _ in range(MAX_ITER):
        es, erc = np.exp(-x / tau_s), np.exp(-x / tau_rc)
        f = b + cc * es + d * erc - 1.0
        fp = -(cc * es / tau_s + d * erc / tau_rc)
        neg = f < 0
        lo, f_lo = np.where(neg, x, lo), np.where(neg, f, f_lo)
        hi, f_hi = np.where(neg, hi, x), np.where(neg, f_hi, f)
        with np.errstate(divide="ignore", invalid="ignore"):
            newton = x - f / fp
            regula = lo - f_lo * (hi - lo) / (f_hi - f_lo)
        ok_n = (newton > lo) & (newton < hi)
        ok_r = (regula >= lo) & (regula <= hi)
        fallback = np.where(ok_n, 0, fallback + 1)
        xn = np.where(ok_n, newton, np.where(ok_r & (fallback % 3 != 0), regula, 0.5 * (lo + hi)))
        close = np.abs(newton - x) <= tol
        done = close | (hi - lo <= tol) | (f == 0)
        xn = np.where((f == 0) | (close & ~ok_n), x, xn)
        out[idx[done]] = xn[done]
        if np.all(done):
            break
        keep = ~done
        idx, b, cc, d, lo, hi, f_lo, f_hi, x, fallback = (
            a[keep] for a in (idx, b, cc, d, lo, hi, f_lo, f_hi, xn, fallback)
        )
    else:
        out[idx] = x
    return out


def predict(
    tj: np.ndarray,
    v: np.ndarray,
    u: np.ndarray,
    ref: np.ndarray,
    beta: np.ndarray,
    tau_rc: float,
    tau_s: float,
    t_end: float,
    tol: float,
    previous: np.ndarray | None = None,
) -> np.ndarray:
    """Absolute time of each neuron's next threshold crossing before ``t_end`` if it receives
    no further input (``inf``: none). A voltage already at or above 1 fires at once.
    ``previous``: earlier predictions (absolute), used as Newton starting points."""
    late = ref > tj
    start = np.where(late, ref, tj)
    u0 = np.where(late, u * np.exp(-(start - tj) / tau_s), u)
    v0 = np.where(late, 0.0, v)
    h = t_end - start
    out = np.full(tj.shape, np.inf)
    now = (v0 >= 1.0) & (h > 0)
    out[now] = start[now]
    rest = np.flatnonzero((v0 < 1.0) & (h > 0))
    if rest.size:
        c = u0[rest] * (tau_s / (tau_s - tau_rc))
        guess = None if previous is None else previous[rest] - start[rest]
        tau = crossing(v0[rest], beta[rest], c, h[rest], tau_s, tau_rc, tol, guess)
        out[rest] = start[rest] + tau
    return out
