"""The feed-forward implementation of :func:`rxspike.sim.simulate`: sources in closed form, one
layer of post populations driven by their spikes, exactly and event by event.

A population without incoming connections receives a constant current, so its spike train is
periodic and generated in closed form (:mod:`rxspike.sim.constant`'s kernel). A population fed
by sources receives, per connection, the pre spikes as events: a spike of pre neuron ``i``
adds ``d_i / tau_s`` to the connection's decoded synaptic state ``s`` (the dense weights
``W = K D^T`` are never formed), which decays as ``exp(-t / tau_s)``; post neuron ``j`` gets
``J_j(t) = beta_j + K_j . s(t)``. Connections into one population with the same encoders ``K``
share their decoded coordinates. Between events the membrane is closed form; the numba kernel
skips, by bounds on ``J``, the intervals in which a neuron cannot reach threshold (see
docs/event-simulator.md, section 2).
"""

from __future__ import annotations

import numpy as np

from rxspike.errors import SimulationError
from rxspike.sim.backend import kernels
from rxspike.sim.spikes import SpikeTrains

__all__ = ["decoded_state", "feedforward_post", "merge_events"]

_MAX_TAUS = 600.0  # longest run, in post tau_rc, of the closed-form read-out
_BLOCK_TAUS = 20.0  # time span (in tau_s) of one exponent-shifted cumulative-sum block


def decoded_state(times: np.ndarray, vectors: np.ndarray, tau_s: float) -> np.ndarray:
    """Synaptic state right after each event: ``s_k = sum_{n<=k} e^{-(t_k-t_n)/tau_s} v_n/tau_s``.

    ``times`` sorted, shape ``(K,)``; ``vectors`` ``(K, k)``. Computed with cumulative sums in
    blocks of ``20 tau_s`` (exponents shifted per block, so nothing overflows).
    """
    out = np.empty_like(vectors, dtype=float)
    if times.size == 0:
        return out
    block = np.floor((times - times[0]) / (_BLOCK_TAUS * tau_s)).astype(np.int64)
    cuts = np.flatnonzero(np.diff(block)) + 1
    carry, t_carry = np.zeros(vectors.shape[1]), times[0]
    for lo, hi in zip(np.r_[0, cuts], np.r_[cuts, times.size], strict=True):
        t0 = times[lo]
        w = np.exp((times[lo:hi] - t0) / tau_s)[:, None]
        acc = np.cumsum(w * vectors[lo:hi], axis=0) / tau_s
        acc += carry * np.exp(-(t0 - t_carry) / tau_s)
        out[lo:hi] = acc / w
        carry, t_carry = out[hi - 1], times[hi - 1]
    return out


def feedforward_post(
    ev_times: np.ndarray,
    ev_vectors: np.ndarray,
    ev_offsets: np.ndarray,
    k_enc: np.ndarray,
    beta: np.ndarray,
    v0: np.ndarray,
    tau_rc: float,
    tau_ref: float,
    tau_s: float,
    t_end: float,
    *,
    tol: float = 1e-12,
    backend: str = "auto",
) -> tuple[SpikeTrains, int]:
    """Spikes of a post population driven by known input events, exactly, for a batch.

    Args:
        ev_times: the input spike times (s), flat, sorted within each batch element; batch
            element ``b`` owns ``ev_times[ev_offsets[b]:ev_offsets[b + 1]]``.
        ev_vectors: ``(K, k)`` the decoded increment ``d_i`` carried by each event: the
            synaptic state ``s`` jumps by ``d_i / tau_s`` and decays with ``tau_s``; post
            neuron ``j`` receives the normalised current ``beta_j + k_enc_j . s(t)``.
        ev_offsets: ``(b + 1,)`` event offsets per batch element.
        k_enc: ``(n, k)`` normalised drive encoders (``alpha_j e_j / (scale span)``).
        beta: ``(b, n)`` constant normalised post currents; v0: ``(b, n)`` start voltages.
        tau_rc, tau_ref: post membrane time constant and refractory period (s).
        tau_s: synaptic time constant (s), != ``tau_rc``.
        t_end: end of the run (s), at most 600 ``tau_rc``; tol: tolerance (s) on spike times.
        backend: ``numba`` (skips by bounds, see :func:`rxspike.sim._numba_kernels.network_post`)
            or ``numpy`` (the reference: every interval of every neuron checked).

    Returns:
        ``(trains, checks)``: the post spike trains ``(b, n)`` in ``[0, t_end)`` and the exact
        (neuron, interval) checks done.
    """
    name, kern = kernels(backend)
    nb, n = v0.shape
    if t_end > _MAX_TAUS * tau_rc:
        raise SimulationError(
            f"t_end = {t_end} s exceeds {_MAX_TAUS:g} tau_rc ({tau_rc} s): too long a run "
            "for the closed-form membrane of the feed-forward path (use method='queue')"
        )
    ev_times = np.ascontiguousarray(ev_times, dtype=float)
    k = k_enc.shape[1]
    ev_vectors = np.ascontiguousarray(ev_vectors, dtype=float).reshape(-1, k)
    ev_offsets = np.asarray(ev_offsets, dtype=np.int64)
    if name == "numpy":
        parts = [slice(ev_offsets[b], ev_offsets[b + 1]) for b in range(nb)]
        times_b = [ev_times[p] for p in parts]
        drives = [decoded_state(ev_times[p], ev_vectors[p], tau_s) @ k_enc.T for p in parts]
        times, counts = kern.network_post(
            times_b, drives, beta, v0, tau_rc, tau_ref, tau_s, t_end, tol
        )
        return SpikeTrains.from_counts(times, counts), int((ev_times.size + nb) * n)
    # interval lengths: per batch element from 0 to its first event, ..., its last to t_end
    h = np.insert(ev_times, ev_offsets[1:], t_end) - np.insert(ev_times, ev_offsets[:-1], 0.0)
    cap = int(t_end / max(tau_ref, 1e-4)) + 2
    while True:
        out, counts, overflow, checks = kern.network_post(
            ev_times,
            ev_offsets,
            ev_vectors,
            np.exp(-h / tau_s),
            np.exp(-h / tau_rc),
            np.ascontiguousarray(k_enc, dtype=float),
            np.ascontiguousarray(beta, dtype=float),
            np.ascontiguousarray(v0, dtype=float),
            float(tau_rc),
            float(tau_ref),
            float(tau_s),
            float(t_end),
            float(tol),
            cap,
        )
        if not overflow:
            break
        cap *= 4
    mask = np.arange(cap)[None, None, :] < counts[:, :, None]
    return SpikeTrains.from_counts(out[mask], counts), int(checks)


def merge_events(
    times: np.ndarray, group: np.ndarray, n_groups: int, backend: str = "auto"
) -> tuple[np.ndarray, np.ndarray]:
    """Stable order sorting events by ``(group, time)`` and the ``(n_groups + 1,)`` group
    offsets; ``times`` ``(K,)`` finite and >= 0, ``group`` ``(K,)`` integers in
    ``[0, n_groups)``. numba: a counting sort, O(K); numpy: ``lexsort``."""
    times = np.ascontiguousarray(times, dtype=float)
    group = np.ascontiguousarray(group, dtype=np.int64)
    name, kern = kernels(backend)
    if name == "numba" and times.size:
        return kern.merge_order(
            times, group, int(n_groups), float(times.max()) * (1 + 1e-12) + 1e-300
        )
    offsets = np.zeros(n_groups + 1, dtype=np.int64)
    np.cumsum(np.bincount(group, minlength=n_groups), out=offsets[1:])
    return np.lexsort((times, group)), offsets
