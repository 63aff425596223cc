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

from types import ModuleType

import numpy as np

from rxspike.errors import SimulationError
from rxspike.sim.backend import kernels
from rxspike.sim.spikes import SpikeTrains, filtered_mean

__all__ = ["decoded_state", "feedforward_layer"]

_MAX_TAUS = 600.0  # longest run, in post tau_rc, of the closed-form read-out
_BLOCK_TAUS = 20.0  # time span (in tau_s) of one exponent-shifted cumulative-sum block


def decoded_state(times: np.ndarray, vectors: np.ndarray, tau_s: float) -> np.ndarray:
    """Synaptic state right after each event: ``s_k = sum_{n<=k} e^{-(t_k-t_n)/tau_s} v_n/tau_s``.

    ``times`` sorted, shape ``(K,)``; ``vectors`` ``(K, k)``. Computed with cumulative sums in
    blocks of ``20 tau_s`` (exponents shifted per block, so nothing overflows).
    """
    out = np.empty_like(vectors, dtype=np.float64)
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


def feedforward_layer(
    incoming: list[tuple[SpikeTrains, np.ndarray, int, float]],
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
    readout: tuple[float, float] | None = None,
) -> tuple[SpikeTrains, int, int, np.ndarray | None]:
    """Spikes of a post population driven by its source populations' known spikes, exactly.

    Args:
        incoming: one ``(trains, dec, col0, delay)`` per connection: the pre spike trains
            ``(b, n_pre)``, the decoders ``dec`` ``(n_pre, k_c)`` (a spike of pre neuron ``i``
            adds ``dec[i] / tau_s`` to the decoded coordinates ``col0 ... col0 + k_c`` of the
            synaptic state ``s``) and the transmission delay (s).
        k_enc: ``(n, k)`` normalised drive encoders: post neuron ``j`` receives
            ``beta_j + k_enc_j . s(t)``.
        beta: ``(b, n)`` constant normalised post currents.
        v0: ``(b, n)`` start voltages.
        tau_rc: post membrane time constant (s).
        tau_ref: post refractory period (s).
        tau_s: synaptic time constant (s), != ``tau_rc``.
        t_end: end of the run (s), at most 600 ``tau_rc``.
        tol: tolerance (s) on spike times.
        backend: ``numba`` (one merge of the pre spikes by a counting sort, then the post
            kernel skipping by bounds, see :func:`rxspike.sim._numba_kernels.network_post`) or
            ``numpy`` (the reference: every interval of every neuron checked).
        readout: ``(t0, tau)``: also return the post neurons' filtered mean activity (as
            :func:`rxspike.sim.spikes.filtered_mean`).

    Returns:
        ``(trains, checks, deliveries, activity)``: the post spike trains ``(b, n)`` in
        ``[0, t_end)``, the exact (neuron, interval) checks done, the pre spikes delivered
        (arriving before ``t_end``) and the activity ``(b, n)`` (None without ``readout``).
    """
    name, kern = kernels(backend)
    nb = v0.shape[0]
    if t_end > _MAX_TAUS * tau_rc:
        raise SimulationError(
            f"t_end = {t_end} s exceeds {_MAX_TAUS:g} tau_rc ({tau_rc} s): too long a run "
            "for the closed-form membrane of the feed-forward path (use method='queue')"
        )
    k = k_enc.shape[1]
    t0, tau_f = readout if readout is not None else (0.0, 0.0)
    if name == "numpy":
        trains, checks, delivered = _numpy_layer(
            incoming, k_enc, beta, v0, tau_rc, tau_ref, tau_s, t_end, tol, kern
        )
        act = None if readout is None else filtered_mean(trains, t0, t_end, tau_f)
        return trains, checks, delivered, act
    # the decoder table (one row per connection and pre neuron) and the CSR of all pre spikes
    n_pre = np.array([tr.n_neurons for tr, *_ in incoming], dtype=np.int64)
    dec0 = np.zeros(len(incoming), dtype=np.int64)
    np.cumsum(n_pre[:-1], out=dec0[1:])
    table = np.zeros((int(n_pre.sum()), k))
    for (_, dec, col0, _), d0, npre in zip(incoming, dec0, n_pre, strict=True):
        table[d0 : d0 + npre, col0 : col0 + dec.shape[1]] = dec
    rows = np.array([tr.batch * tr.n_neurons for tr, *_ in incoming], dtype=np.int64)
    row0 = np.zeros(len(incoming), dtype=np.int64)
    np.cumsum(rows[:-1], out=row0[1:])
    if len(incoming) == 1:
        times, offsets = incoming[0][0].times, incoming[0][0].offsets
    else:
        times = np.concatenate([tr.times for tr, *_ in incoming])
        base = np.cumsum([0] + [tr.n_spikes for tr, *_ in incoming])
        offsets = np.concatenate(
            [tr.offsets[:-1] + b0 for (tr, *_), b0 in zip(incoming, base, strict=False)]
            + [base[-1:]]
        )
    delay = np.array([float(dl) for *_, dl in incoming])
    ev_t, ev_idx, ev_off, h = kern.merge_sources(
        np.ascontiguousarray(times, dtype=np.float64),
        np.ascontiguousarray(offsets, dtype=np.int64),
        row0,
        n_pre,
        dec0,
        delay,
        nb,
        float(t_end),
    )
    cap = int(t_end / max(tau_ref, 1e-4)) + 2
    args = (
        np.exp(-h / tau_s),
        np.exp(-h / tau_rc),
        np.ascontiguousarray(k_enc, dtype=np.float64),
        np.ascontiguousarray(beta, dtype=np.float64),
        np.ascontiguousarray(v0, dtype=np.float64),
        float(tau_rc),
        float(tau_ref),
        float(tau_s),
        float(t_end),
        float(tol),
    )
    while True:
        out, counts, overflow, checks, act = kern.network_post(
            ev_t, ev_off, ev_idx, table, *args, cap, float(t0), float(tau_f)
        )
        if not overflow:
            break
        cap *= 4
    trains = SpikeTrains.from_counts(out, counts)
    return trains, int(checks), int(ev_t.size), None if readout is None else act


def _numpy_layer(
    incoming: list[tuple[SpikeTrains, np.ndarray, int, float]],
    k_enc: np.ndarray,
    beta: np.ndarray,
    v0: np.ndarray,
    tau_rc: float,
    tau_ref: float,
    tau_s: float,
    t_end: float,
    tol: float,
    kern: ModuleType,
) -> tuple[SpikeTrains, int, int]:
    """The numpy reference of :func:`feedforward_layer` (without the read-out)."""
    nb = v0.shape[0]
    parts_t: list[np.ndarray] = []
    parts_g: list[np.ndarray] = []
    parts_w: list[np.ndarray] = []
    for trains, dec, col0, delay in incoming:
        row = np.repeat(np.arange(trains.batch * trains.n_neurons), np.diff(trains.offsets))
        t = trains.times + delay
        keep = t < t_end
        w = np.zeros((int(np.count_nonzero(keep)), k_enc.shape[1]))
        w[:, col0 : col0 + dec.shape[1]] = dec[row[keep] % trains.n_neurons]
        parts_t.append(t[keep])
        parts_g.append(row[keep] // trains.n_neurons)
        parts_w.append(w)
    flat_t, group, w = (np.concatenate(p) for p in (parts_t, parts_g, parts_w))
    order = np.lexsort((flat_t, group))
    ev_off = np.zeros(nb + 1, dtype=np.int64)
    np.cumsum(np.bincount(group, minlength=nb), out=ev_off[1:])
    flat_t, w = flat_t[order], w[order]
    parts = [slice(ev_off[b], ev_off[b + 1]) for b in range(nb)]
    drives = [decoded_state(flat_t[p], w[p], tau_s) @ k_enc.T for p in parts]
    times, counts = kern.network_post(
        [flat_t[p] for p in parts], drives, beta, v0, tau_rc, tau_ref, tau_s, t_end, tol
    )
    n = v0.shape[1]
    return SpikeTrains.from_counts(times, counts), int((flat_t.size + nb) * n), int(flat_t.size)
